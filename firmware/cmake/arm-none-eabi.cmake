# CMake toolchain file: the GNU Arm Embedded toolchain (arm-none-eabi-gcc, newlib-nano) for the
# Cortex-M board (firmware/boards/cortex-m: a SmartFusion2's Cortex-M3, no FPU, under QEMU).
#
#   cmake -S firmware -B firmware/build/cortex-m -DASN_BOARD=cortex-m \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/firmware/cmake/arm-none-eabi.cmake   (an absolute path)
#
# The CPU flags are here, not in the board, so that every target (the core, the plant, the
# board) and CMake's own compiler checks are built for the same CPU and float ABI.
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

set(ASN_ARM_PREFIX arm-none-eabi- CACHE STRING "prefix of the GNU Arm toolchain's programs")
find_program(CMAKE_C_COMPILER ${ASN_ARM_PREFIX}gcc REQUIRED)
find_program(ASN_SIZE ${ASN_ARM_PREFIX}size REQUIRED)
find_program(CMAKE_OBJCOPY ${ASN_ARM_PREFIX}objcopy)

# A bare-metal compiler cannot link a test program without a startup file and a linker script:
# CMake's check compiles a static library instead.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

# Cortex-M3: Thumb-2, soft float (no FPU); -O2 (QEMU runs the plant's soft-float maths).
set(ASN_CPU_FLAGS "-mcpu=cortex-m3 -mthumb -mfloat-abi=soft")
set(CMAKE_C_FLAGS_INIT "${ASN_CPU_FLAGS} -O2 -ffunction-sections -fdata-sections")
# newlib-nano (small printf-free libc) with the no-OS stubs; drop unused sections.
set(CMAKE_EXE_LINKER_FLAGS_INIT "${ASN_CPU_FLAGS} --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections")
