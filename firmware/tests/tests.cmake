# The C tests (CTest). Both read the shared data files of tests/data/, the same files the
# Python tests read: ctest --test-dir build/posix --output-on-failure
find_path(CJSON_INCLUDE_DIR cjson/cJSON.h REQUIRED)
find_library(CJSON_LIBRARY cjson REQUIRED)
set(ASN_TEST_DATA ${CMAKE_CURRENT_SOURCE_DIR}/../tests/data)

foreach(t vectors safety)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_${t}.c)
    add_executable(test_${t} tests/test_${t}.c)
    target_include_directories(test_${t} PRIVATE ${CJSON_INCLUDE_DIR})
    target_link_libraries(test_${t} PRIVATE asn_core ${CJSON_LIBRARY} m)
  endif()
endforeach()
if(TARGET test_vectors)
  add_test(NAME protocol_vectors COMMAND test_vectors ${ASN_TEST_DATA}/protocol_vectors.json)
endif()
if(TARGET test_safety)
  add_test(NAME safety_vectors COMMAND test_safety ${ASN_TEST_DATA}/safety_vectors.json)
endif()

# A line-driven harness of asn_safety for the host's C-vs-Python property test
# (tests/test_safety_vectors.py).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tests/safety_driver.c)
  add_executable(safety_driver tests/safety_driver.c)
  target_link_libraries(safety_driver PRIVATE asn_core)
endif()

# The device application (core/asn_device.c) through a scripted HAL: the program is its own
# board (it defines asn_hal_*), so it links asn_core and no board.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_device.c)
  add_executable(test_device tests/test_device.c)
  target_link_libraries(test_device PRIVATE asn_core m)
  add_test(NAME device_application COMMAND test_device)
endif()
