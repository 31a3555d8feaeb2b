# The AVR board: an Arduino Mega 2560 (ATmega2560 at 16 MHz) driving Delgado & Yihun's elbow
# exoskeleton: a stepper from a timer, an FSR on the ADC, CMD_VELOCITY at 100 Hz over USB serial
# at 1 Mbaud (boards/avr/board_avr.c). Toolchain: cmake/avr.cmake (the chip: ASN_AVR_MCU).
#
# RAM is the limit on 8 KiB: one DOF, frame buffers sized to this board's frames (the longest
# the host sends, CONFIG_SET of 4 entries, is 39 bytes encoded; the longest the device sends is
# an ACK with its reason, at most 21 + 160 body bytes), and the core's terse operator texts
# (string constants are copied to RAM on AVR).
set(ASN_AVR_DIR ${CMAKE_CURRENT_LIST_DIR})
target_compile_definitions(asn_core PUBLIC
  ASN_MAX_DOFS=1 ASN_RX_BYTES=64 ASN_TX_BODY_BYTES=192 ASN_TERSE_TEXT)

add_executable(asneeded-fw-avr ${ASN_AVR_DIR}/board_avr.c)
set_target_properties(asneeded-fw-avr PROPERTIES SUFFIX .elf)
target_compile_definitions(asneeded-fw-avr PRIVATE F_CPU=16000000UL)
target_link_libraries(asneeded-fw-avr PRIVATE asn_core)
target_link_options(asneeded-fw-avr PRIVATE
  -Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/asneeded-fw-avr.map)
# flash and RAM against the chip's (avr-size's AVR format), and the Intel HEX image to flash
add_custom_command(TARGET asneeded-fw-avr POST_BUILD
  COMMAND ${ASN_SIZE} --format=avr --mcu=${ASN_AVR_MCU} $<TARGET_FILE:asneeded-fw-avr>
  COMMAND ${CMAKE_OBJCOPY} -O ihex -R .eeprom $<TARGET_FILE:asneeded-fw-avr>
          ${CMAKE_CURRENT_BINARY_DIR}/asneeded-fw-avr.hex
  COMMENT "flash (Program) and RAM (Data: .data + .bss, the stack not included) of the AVR image"
  VERBATIM)
