# CMake toolchain file: avr-gcc and avr-libc for the AVR board (firmware/boards/avr: an
# ATmega2560, the Arduino Mega of Delgado & Yihun's elbow exoskeleton, at 16 MHz).
#
#   cmake -S firmware -B firmware/build/avr -DASN_BOARD=avr \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/firmware/cmake/avr.cmake   (an absolute path)
#
# The MCU flag is here, not in the board, so that every target (the core and the board) and
# CMake's own compiler checks are built for the same chip.
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR avr)

set(ASN_AVR_MCU atmega2560 CACHE STRING "the AVR chip (avr-gcc -mmcu)")
set(ASN_AVR_PREFIX avr- CACHE STRING "prefix of the AVR toolchain's programs")
find_program(CMAKE_C_COMPILER ${ASN_AVR_PREFIX}gcc REQUIRED)
find_program(ASN_SIZE ${ASN_AVR_PREFIX}size REQUIRED)
find_program(CMAKE_OBJCOPY ${ASN_AVR_PREFIX}objcopy)

set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

# -Os: flash and RAM are what an 8-bit board runs out of.
set(CMAKE_C_FLAGS_INIT "-mmcu=${ASN_AVR_MCU} -Os -ffunction-sections -fdata-sections")
set(CMAKE_EXE_LINKER_FLAGS_INIT "-mmcu=${ASN_AVR_MCU} -Wl,--gc-sections")
