# The posix board: the firmware as a host process on a pseudo-terminal, driving the joint plant
# (boards/posix/board_posix.c). Run build/posix/asneeded-fw-posix --help.
add_executable(asneeded-fw-posix ${CMAKE_CURRENT_LIST_DIR}/board_posix.c)
target_link_libraries(asneeded-fw-posix PRIVATE asn_core asn_plant m)
