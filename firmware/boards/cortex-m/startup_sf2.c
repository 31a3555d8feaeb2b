/* Start-up of the Cortex-M board (SmartFusion2 M2S010, QEMU emcraft-sf2): the vector table and
 * the reset handler.
 *
 * The Cortex-M3 takes its initial stack pointer and reset vector from words 0 and 1 of the
 * table at 0x00000000 (ARMv7-M ARM B1.5.3; the eNVM is mapped there). The reset handler copies
 * .data's initial values from their load address in the eNVM to the eSRAM, zeroes .bss and
 * calls main(). Symbols: m2s010.ld.
 */
#include <stdint.h>

#include "sf2.h"

typedef void (*sf2_vector)(void);

#define SF2_N_IRQS 81 /* the MSS's external interrupts (QEMU msf2-soc.c num-irq) */

extern uint32_t _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _estack[];
int main(void);
void sf2_reset_handler(void);

void sf2_reset_handler(void) {
  const uint32_t *src = _sidata;
  uint32_t *dst;
  for (dst = _sdata; dst < _edata; dst++) *dst = *src++; /* .data: copy */
  for (dst = _sbss; dst < _ebss; dst++) *dst = 0u;       /* .bss: zero */
  (void)main();
  for (;;) sf2_system_reset(); /* main never returns; if it did, start again */
}

typedef struct {
  void *stack_top;
  sf2_vector vector[15 + SF2_N_IRQS];
} sf2_vector_table;

/* an interrupt nothing enabled is a bug: the fault handler logs it and resets */
#define U sf2_fault_isr
#define U4 U, U, U, U
#define U16 U4, U4, U4, U4

__attribute__((section(".isr_vector"), used)) const sf2_vector_table sf2_vectors = {
    _estack,
    {
        sf2_reset_handler, /* 1 Reset */
        U,                 /* 2 NMI */
        U,                 /* 3 HardFault */
        U,                 /* 4 MemManage */
        U,                 /* 5 BusFault */
        U,                 /* 6 UsageFault */
        0, 0, 0, 0,        /* 7-10 reserved */
        U,                 /* 11 SVCall */
        U,                 /* 12 DebugMonitor */
        0,                 /* 13 reserved */
        U,                 /* 14 PendSV */
        sf2_systick_isr,   /* 15 SysTick */
        /* external interrupts (SmartFusion2 MSS) */
        U4, U4,            /* 0-7 */
        U, U,              /* 8-9 */
        sf2_uart0_isr,     /* 10 MMUART_0 */
        U, U, U,           /* 11-13 (11: MMUART_1, polled) */
        sf2_timer1_isr,    /* 14 timer 1 */
        U,                 /* 15 timer 2 */
        U16, U16, U16, U16, /* 16-79 */
        U,                 /* 80 */
    },
};
