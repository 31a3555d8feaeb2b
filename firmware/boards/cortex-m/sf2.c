/* Drivers of the Cortex-M board (SmartFusion2 M2S010, QEMU emcraft-sf2): see sf2.h. Registers:
 * the ARMv7-M Architecture Reference Manual (SysTick, NVIC, SCB), the SmartFusion2 MSS user
 * guide (MSS timer; MMUART, whose registers are those of a 16550 at a 4-byte stride). */
#include "sf2.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

/* SysTick (ARMv7-M ARM B3.3) */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE 0x1u
#define SYST_CSR_TICKINT 0x2u
#define SYST_CSR_CLKSOURCE 0x4u /* the processor clock */
/* SCB and NVIC */
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SCB_AIRCR REG(0xE000ED0Cu)
#define SCB_AIRCR_RESET ((0x05FAu << 16) | (1u << 2)) /* VECTKEY | SYSRESETREQ */
#define NVIC_ISER0 REG(0xE000E100u)
#define IRQ_UART0 10u
#define IRQ_TIMER1 14u

/* MMUART (16550 registers, 4-byte stride) */
#define UART0 0x40000000u
#define UART1 0x40010000u
#define U_RBR(b) REG((b) + 0x00u) /* read: receive buffer; write: THR; DLAB: divisor low */
#define U_IER(b) REG((b) + 0x04u) /* DLAB: divisor high */
#define U_IIR(b) REG((b) + 0x08u) /* read: interrupt identification; write: FCR */
#define U_LCR(b) REG((b) + 0x0Cu)
#define U_LSR(b) REG((b) + 0x14u)
#define U_MSR(b) REG((b) + 0x18u)
#define IER_RX 0x1u     /* received data available, and the character timeout */
#define IER_TX 0x2u     /* transmit holding register empty */
#define LCR_8N1 0x03u
#define LCR_DLAB 0x80u
#define FCR_ON_RX14 0xC7u /* FIFOs on and cleared, RX trigger at 14 bytes */
#define LSR_DR 0x01u
#define LSR_THRE 0x20u
#define IIR_NONE 0x01u
#define IIR_ID 0x0Fu
#define IIR_LINE 0x06u
#define IIR_RX 0x04u
#define IIR_TIMEOUT 0x0Cu
#define IIR_TX 0x02u
#define UART_FIFO 16u
/* Divisor 1: the fastest rate of QEMU's model (its base is 115200 baud), which sets its
 * character timeout to 4 characters of 86.8 µs. On the chip the divisor is APB1 / (16 baud). */
#define UART_DIVISOR 1u

/* MSS timer 1 */
#define TIM1_LOADVAL REG(0x40004004u)
#define TIM1_CTRL REG(0x4000400Cu)
#define TIM1_RIS REG(0x40004010u)
#define TIM_CTRL_ENABLE 0x1u
#define TIM_CTRL_ONESHOT 0x2u
#define TIM_CTRL_IRQ 0x4u

#define CYCLES_PER_US (SF2_CPU_HZ / 1000000u)   /* 142 */
#define TIMER_PER_US (SF2_APB0_HZ / 1000000u)   /* 71 */
#define SYSTICK_PERIOD_US 100000u               /* 100 ms: 14.2 M cycles < 2^24 */
#define SYSTICK_RELOAD (SYSTICK_PERIOD_US * CYCLES_PER_US - 1u)

static volatile uint32_t s_periods; /* SysTick periods since sf2_init() (13 years to wrap) */

static volatile uint8_t s_rx[SF2_RX_RING];
static volatile uint32_t s_rx_head, s_rx_tail; /* written by the ISR / by the loop */
static volatile uint8_t s_tx[SF2_TX_RING];
static volatile uint32_t s_tx_head, s_tx_tail; /* written by the loop / by the ISR */
static volatile uint32_t s_tx_moved_us;        /* when bytes last left the ring (low 32 bits) */
static uint32_t s_tx_dropped;

static inline uint32_t irq_save(void) {
  uint32_t primask;
  __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
  return primask;
}

static inline void irq_restore(uint32_t primask) {
  __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}

static void uart_setup(uint32_t base, uint32_t ier) {
  U_LCR(base) = LCR_DLAB | LCR_8N1;
  U_RBR(base) = UART_DIVISOR & 0xFFu;
  U_IER(base) = UART_DIVISOR >> 8;
  U_LCR(base) = LCR_8N1;
  U_IIR(base) = FCR_ON_RX14;
  U_IER(base) = ier;
}

void sf2_init(void) {
  s_periods = 0u;
  s_rx_head = s_rx_tail = s_tx_head = s_tx_tail = 0u;
  SYST_CSR = 0u;
  SYST_RVR = SYSTICK_RELOAD;
  SYST_CVR = 0u; /* any write clears the counter, which reloads on the next cycle */
  SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
  /* the cleared counter reads 0 until it first reloads, which sf2_micros() would take for the
   * end of a period (100 ms): wait for the reload (one cycle on the chip) */
  for (uint32_t k = 0; k < 1000000u && SYST_CVR == 0u; k++) {
  }
  TIM1_CTRL = 0u;
  TIM1_RIS = 1u;
  uart_setup(UART0, IER_RX | IER_TX);
  uart_setup(UART1, 0u);
  NVIC_ISER0 = (1u << IRQ_UART0) | (1u << IRQ_TIMER1);
  __asm__ volatile("cpsie i" ::: "memory");
}

void sf2_systick_isr(void) { s_periods = s_periods + 1u; }

/* t = 100000 periods + (reload - counter) / 142 µs. A wrap whose interrupt is still pending
 * (interrupts masked: PENDSTSET) means the period count is one behind: read the counter again,
 * now past the wrap, and count the pending period. */
uint64_t sf2_micros(void) {
  uint32_t primask = irq_save();
  uint32_t periods = s_periods;
  uint32_t cvr = SYST_CVR;
  if (SCB_ICSR & SCB_ICSR_PENDSTSET) {
    cvr = SYST_CVR;
    periods += 1u;
  }
  irq_restore(primask);
  return (uint64_t)periods * SYSTICK_PERIOD_US + (SYSTICK_RELOAD - cvr) / CYCLES_PER_US;
}

void sf2_timer1_isr(void) {
  TIM1_RIS = 1u; /* acknowledge */
  TIM1_CTRL = 0u;
}

/* ------------------------------------------------------------------ MMUART_0 */

/* Called with interrupts masked: the UART's received bytes into the ring. A full ring masks
 * the RX interrupt, and the bytes wait in the UART. */
static void rx_drain(void) {
  while (U_LSR(UART0) & LSR_DR) {
    uint32_t head = s_rx_head;
    if (head - s_rx_tail >= SF2_RX_RING) {
      U_IER(UART0) = IER_TX;
      return;
    }
    s_rx[head % SF2_RX_RING] = (uint8_t)U_RBR(UART0);
    s_rx_head = head + 1u;
  }
}

/* Called with interrupts masked: move the ring into the TX FIFO, 16 bytes each time the FIFO
 * is empty (THRE). On the chip that fills the FIFO once; under QEMU, which sends each byte as
 * it is written, it sends a whole frame in one burst (so the host reads it in few chunks). */
static void tx_fill(void) {
  uint32_t tail = s_tx_tail;
  while (tail != s_tx_head && (U_LSR(UART0) & LSR_THRE)) {
    for (uint32_t k = 0; k < UART_FIFO && tail != s_tx_head; k++, tail++)
      U_RBR(UART0) = s_tx[tail % SF2_TX_RING];
  }
  if (tail != s_tx_tail) s_tx_moved_us = (uint32_t)sf2_micros();
  s_tx_tail = tail;
}

void sf2_uart0_isr(void) {
  for (;;) {
    uint32_t iir = U_IIR(UART0) & IIR_ID; /* reading it acknowledges a TX interrupt */
    if (iir & IIR_NONE) return;
    if (iir == IIR_RX || iir == IIR_TIMEOUT) rx_drain();
    else if (iir == IIR_TX) tx_fill();
    else if (iir == IIR_LINE) (void)U_LSR(UART0); /* an overrun or a break: reading clears it */
    else (void)U_MSR(UART0);                      /* modem status: reading clears it */
  }
}

size_t sf2_uart0_read(uint8_t *buf, size_t cap) {
  size_t n = 0;
  uint32_t tail, primask = irq_save();
  /* the bytes below the FIFO's trigger level, without waiting for the character timeout; and
   * after a full ring, the bytes held in the UART */
  rx_drain();
  if (s_rx_head - s_rx_tail < SF2_RX_RING) U_IER(UART0) = IER_RX | IER_TX;
  irq_restore(primask);
  tail = s_rx_tail;
  while (n < cap && tail != s_rx_head) {
    buf[n++] = s_rx[tail % SF2_RX_RING];
    tail++;
  }
  s_rx_tail = tail;
  return n;
}

void sf2_uart0_write(const uint8_t *p, size_t n) {
  size_t i = 0;
  while (i < n) {
    uint32_t primask;
    if (s_tx_head - s_tx_tail >= SF2_TX_RING) {
      /* full: wait for the line while it moves; once it has moved nothing for SF2_TX_STALL_US
       * (a host that stopped reading) drop the rest at once (32-bit µs times, compared by
       * wrapping differences) */
      if ((uint32_t)sf2_micros() - s_tx_moved_us > SF2_TX_STALL_US) {
        s_tx_dropped += (uint32_t)(n - i);
        return;
      }
      continue;
    }
    s_tx[s_tx_head % SF2_TX_RING] = p[i++];
    primask = irq_save();
    s_tx_head = s_tx_head + 1u;
    tx_fill(); /* an idle line takes it now; a busy one on its next TX interrupt */
    irq_restore(primask);
  }
}

uint32_t sf2_uart0_dropped(void) { return s_tx_dropped; }

/* ------------------------------------------------------------------ idle, MMUART_1, reset */

void sf2_idle_until(uint64_t t_us) {
  for (;;) {
    uint32_t primask = irq_save();
    uint64_t now = sf2_micros(), wait_us;
    if (now >= t_us || s_rx_head != s_rx_tail || (U_LSR(UART0) & LSR_DR)) {
      irq_restore(primask);
      return;
    }
    wait_us = t_us - now;
    if (wait_us > 1000000u) wait_us = 1000000u; /* the timer's 32 bits hold 60 s at 71 MHz */
    TIM1_CTRL = 0u;
    TIM1_RIS = 1u;
    TIM1_LOADVAL = (uint32_t)wait_us * TIMER_PER_US;
    TIM1_CTRL = TIM_CTRL_ENABLE | TIM_CTRL_ONESHOT | TIM_CTRL_IRQ;
    /* WFI with interrupts masked: a pending interrupt still wakes the core, and none can slip
     * in between the checks above and the sleep (ARMv7-M ARM B1.5.19) */
    __asm__ volatile("wfi" ::: "memory");
    irq_restore(primask); /* the interrupt that woke the core is taken here */
  }
}

void sf2_uart1_write(const uint8_t *p, size_t n) {
  size_t i;
  for (i = 0; i < n; i++) {
    while (!(U_LSR(UART1) & LSR_THRE)) {
    }
    U_RBR(UART1) = p[i];
  }
}

void sf2_system_reset(void) {
  __asm__ volatile("dsb" ::: "memory");
  SCB_AIRCR = SCB_AIRCR_RESET;
  __asm__ volatile("dsb" ::: "memory");
  for (;;) {
  }
}

/* A fault, or an interrupt nothing enabled: say so on the log port and reset the chip, which
 * puts the motor at zero torque, as a watchdog reset would. */
void sf2_fault_isr(void) {
  static const uint8_t msg[] = "# fault: reset\n";
  sf2_uart1_write(msg, sizeof msg - 1u);
  sf2_system_reset();
}
