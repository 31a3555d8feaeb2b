/* Linker script of the Cortex-M board: a SmartFusion2 M2S010 (a Cortex-M3 at 142 MHz), QEMU's
 * emcraft-sf2 machine.
 *
 * Memory (QEMU hw/arm/msf2-som.c and msf2-soc.c, as on the chip): 256 KiB of eNVM (flash) at
 * 0x60000000, mapped at 0x00000000 at power-on, where the core fetches its vector table; 64 KiB
 * of eSRAM at 0x20000000. QEMU's -kernel writes each ELF segment at its load address, so
 * .data's initial values sit in the eNVM and the reset handler copies them (startup_sf2.c).
 */
ENTRY(sf2_reset_handler)

MEMORY
{
  FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 64K
}

/* The main stack grows down from the top of the eSRAM; the link fails if .data + .bss leave
 * less than this (the deepest call chain, the device's frame handling, needs under 2 KiB). */
ASN_STACK_BYTES = 8K;
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
  .isr_vector : ALIGN(512)  /* VTOR: aligned to the table's size rounded up to a power of 2 */
  {
    KEEP(*(.isr_vector))
  } > FLASH

  .text :
  {
    *(.text .text.*)
    *(.rodata .rodata.*)
    . = ALIGN(4);
  } > FLASH

  /* unwind tables that libgcc's or libm's objects may bring (the C code itself needs none) */
  .ARM.exidx :
  {
    *(.ARM.exidx .ARM.exidx.*)
  } > FLASH

  .data : ALIGN(4)
  {
    _sdata = .;
    *(.data .data.*)
    . = ALIGN(4);
    _edata = .;
  } > RAM AT > FLASH
  _sidata = LOADADDR(.data);

  .bss (NOLOAD) : ALIGN(4)
  {
    _sbss = .;
    *(.bss .bss.*)
    *(COMMON)
    . = ALIGN(4);
    _ebss = .;
  } > RAM

  end = .;   /* newlib's _sbrk (nosys) refers to it; the firmware never allocates */
  _end = .;

  ASSERT(_estack - _ebss >= ASN_STACK_BYTES, "RAM: not enough room left for the stack")
}
