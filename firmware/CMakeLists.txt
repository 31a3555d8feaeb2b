# The asneeded reference firmware (docs/firmware.md).
#
#   cmake -S firmware -B firmware/build/posix         # the host board, the C tests, the fuzzer
#   cmake -S firmware -B firmware/build/cortex-m -DASN_BOARD=cortex-m \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/firmware/cmake/arm-none-eabi.cmake
#   cmake -S firmware -B firmware/build/avr -DASN_BOARD=avr \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/firmware/cmake/avr.cmake
#
# (a relative toolchain path is taken from the build folder). Every build treats warnings as
# errors; docs/firmware.md has the rest.
cmake_minimum_required(VERSION 3.20)
project(asneeded_firmware C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(ASN_BOARD posix CACHE STRING "the board to build: posix, cortex-m or avr")
set_property(CACHE ASN_BOARD PROPERTY STRINGS posix cortex-m avr)

add_compile_options(-Wall -Wextra -Wpedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes
                    -Wdouble-promotion -Wformat=2 -Werror)

# The portable core: the codec, the safety state machine and the device application.
add_library(asn_core STATIC core/asn_protocol.c core/asn_safety.c core/asn_device.c)
target_include_directories(asn_core PUBLIC core)

# The boards' shared joint plant and its elbow (posix and cortex-m run a session against it;
# the AVR board drives a real stepper).
if(NOT ASN_BOARD STREQUAL "avr")
  add_library(asn_plant STATIC plant/asn_plant.c plant/asn_elbow_board.c)
  target_include_directories(asn_plant PUBLIC plant)
  target_link_libraries(asn_plant PUBLIC asn_core)
endif()

include(boards/${ASN_BOARD}/board.cmake)

if(ASN_BOARD STREQUAL "posix")
  enable_testing()
  include(tests/tests.cmake)
  include(fuzz/fuzz.cmake)
endif()
