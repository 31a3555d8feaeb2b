# The Cortex-M board: the firmware on a SmartFusion2 M2S010 (Cortex-M3, soft float), run under
# QEMU's emcraft-sf2 machine with the joint plant (boards/cortex-m/board_cortex_m.c). Toolchain:
# cmake/arm-none-eabi.cmake. Run it with boards/cortex-m/run-qemu.
set(ASN_CM_DIR ${CMAKE_CURRENT_LIST_DIR})
set(ASN_CM_LD ${ASN_CM_DIR}/m2s010.ld)

add_executable(asneeded-fw-cortex-m
  ${ASN_CM_DIR}/board_cortex_m.c ${ASN_CM_DIR}/sf2.c ${ASN_CM_DIR}/startup_sf2.c)
set_target_properties(asneeded-fw-cortex-m PROPERTIES SUFFIX .elf LINK_DEPENDS ${ASN_CM_LD})
target_link_libraries(asneeded-fw-cortex-m PRIVATE asn_core asn_plant m)
set(ASN_CORTEX_M_RATE_HZ 500 CACHE STRING "the Cortex-M board's default sample rate, Hz (1 to 1000)")
target_compile_definitions(asneeded-fw-cortex-m PRIVATE ASN_CM_RATE_HZ=${ASN_CORTEX_M_RATE_HZ}u)
# own start-up code (no crt0), the board's memory map, a map file, and the regions' use
target_link_options(asneeded-fw-cortex-m PRIVATE
  -nostartfiles -T${ASN_CM_LD}
  -Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/asneeded-fw-cortex-m.map -Wl,--print-memory-usage)
add_custom_command(TARGET asneeded-fw-cortex-m POST_BUILD
  COMMAND ${ASN_SIZE} $<TARGET_FILE:asneeded-fw-cortex-m>
  COMMENT "size of the Cortex-M image (flash = text + data, RAM = data + bss)"
  VERBATIM)
