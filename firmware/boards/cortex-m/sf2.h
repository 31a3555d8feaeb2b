/* Drivers of the Cortex-M board: a SmartFusion2 M2S010 microcontroller subsystem (a Cortex-M3
 * at 142 MHz), as QEMU's emcraft-sf2 machine emulates it: the clock, a wake-up timer and two
 * 16550-compatible UARTs (MMUART).
 *
 * - Clock: SysTick on the processor clock interrupts every 100 ms (a long period: under QEMU
 *   without -icount the SysTick follows the host clock, but a short period loses time to late
 *   interrupts) and counts the periods; sf2_micros() adds the counter's progress within the
 *   period, so the clock has 1 µs resolution.
 * - Wake-up: timer 1 of the MSS timer (APB0, 71 MHz) counts down once to the deadline, so
 *   sf2_idle_until() sleeps in WFI to the microsecond.
 * - MMUART_0 (0x40000000, IRQ 10): the protocol's port, 8N1 with its 16-byte FIFOs on. The RX
 *   interrupt (FIFO at 14 bytes, or the character timeout) moves the bytes into a ring; when
 *   the ring is full the interrupt is masked and the bytes stay in the UART's FIFO (under QEMU
 *   the pty then holds the rest: nothing is lost). Sending goes through a ring drained by the
 *   TX interrupt; a write waits for room, and drops what does not fit once the line has moved
 *   nothing for SF2_TX_STALL_US (a host that stopped reading must not stall the control loop
 *   and its safety checks).
 * - MMUART_1 (0x40010000): the firmware's log, written with busy waiting (QEMU: a file).
 *
 * The API is called from the main loop; the ISRs are the vector table's (startup_sf2.c).
 */
#ifndef SF2_H
#define SF2_H

#include <stddef.h>
#include <stdint.h>

#define SF2_CPU_HZ 142000000u  /* M3_CLK of the Emcraft SOM (QEMU msf2-som.c), Hz */
#define SF2_APB0_HZ 71000000u  /* M3_CLK / 2: the MSS timer's clock, Hz */
#define SF2_RX_RING 2048u      /* bytes, a power of two */
#define SF2_TX_RING 2048u      /* bytes, a power of two */
#define SF2_TX_STALL_US 2000u  /* a write drops its bytes after this long without progress */

/* SysTick, the timer and both UARTs; enables the interrupts. */
void sf2_init(void);

/* Microseconds since sf2_init(), 64-bit, monotonic. */
uint64_t sf2_micros(void);

/* Sleep (WFI) until sf2_micros() >= t_us, or until a received byte is waiting. */
void sf2_idle_until(uint64_t t_us);

/* MMUART_0: read up to cap received bytes (0: none); queue n bytes for sending. */
size_t sf2_uart0_read(uint8_t *buf, size_t cap);
void sf2_uart0_write(const uint8_t *p, size_t n);
/* Bytes sf2_uart0_write() dropped because the line stalled. */
uint32_t sf2_uart0_dropped(void);

/* MMUART_1: write n bytes, waiting for the FIFO. */
void sf2_uart1_write(const uint8_t *p, size_t n);

/* Reset the chip (SCB AIRCR SYSRESETREQ). */
void sf2_system_reset(void);

/* Interrupt and exception handlers (the vector table's). */
void sf2_systick_isr(void);
void sf2_timer1_isr(void);
void sf2_uart0_isr(void);
void sf2_fault_isr(void);

#endif
