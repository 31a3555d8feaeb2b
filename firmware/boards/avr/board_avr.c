/* The AVR board: the firmware on an Arduino Mega 2560 (ATmega2560, 16 MHz, 8 KiB RAM) driving
 * the elbow exoskeleton of Delgado & Yihun (2023), sect. 3: a NEMA 23 stepper (200 steps/rev)
 * through a micro-stepping driver (8 microsteps) and a 46:1 planetary gearbox, the joint's
 * angle counted from the steps sent (no encoder), and a force-sensing resistor read through a
 * 10 kOhm divider from 5 V by the 10-bit ADC at the board's 100 Hz sample rate (the paper's
 * FSR rate). The host sends CMD_VELOCITY (the joint speed, rad/s); the values are those of the
 * simulated exoskeleton (src/asneeded/devices/elbow_exo.py, ElbowExoParams).
 *
 * Pins (Arduino Mega numbering):
 *   STEP   D11 = PB5 = OC1A: toggled by timer 1's compare match (CTC), a step per rising edge
 *   DIR    D12 = PB6: high = flexion (+ angle); changed only while STEP is low
 *   ENABLE D10 = PB4: low = driver on (held on: at zero speed the stepper holds the arm)
 *   FSR    A0  = ADC0 (PF0), AVcc reference
 *   USB serial: USART0 (the 16U2), 1,000,000 baud 8N1 with U2X: UBRR0 = 16 MHz / (8 * 1e6) - 1
 *          = 1 exactly, 0.0 % error (460800, the protocol's suggestion for 1 kHz, is 8.5 % off
 *          at 16 MHz; 500000 and 1000000 are exact; SerialConfig's default is 1000000)
 *
 * Timers: 1 = the step train; 5 = the clock (prescaler 64: 4 µs per count, an overflow every
 * 262.144 ms extends it to 64 bits) and, by its compare B, the idle loop's wake-up.
 *
 * The motor: CMD_VELOCITY's speed v (rad/s at the joint) is a step rate of
 * |v| * counts_per_rev / (2 pi) steps/s, counts_per_rev = 200 * 8 * 46 = 73600 (HELLO's
 * encoder_counts_per_rev: the count is the step count). The rate changes by at most
 * ACCEL_RAD_S2 per second (a stepper that jumps to speed stalls), and the step train stops at
 * the ends of the mechanical range whatever the command. STEP toggles in hardware (jitter-free
 * pulses, each half a period long, far above a driver's 2 µs minimum); the compare interrupt
 * counts the rising edges and applies a new rate or direction at a falling edge.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <string.h>

#include "asn_device.h"
#include "asn_hal.h"

#ifndef F_CPU
#error "F_CPU must be defined (board.cmake)"
#endif

#define PI_F 3.14159265f
#define DEG (PI_F / 180.0f)
#define COUNTS_PER_REV 73600u        /* 200 full steps x 8 microsteps x 46 (gearbox) */
#define TOP_SPEED_RAD_S (40.0f * DEG) /* ElbowExoParams.max_speed_deg_s */
#define HOLDING_TORQUE_NM 1.9f         /* ElbowExoParams.holding_torque_nm (NEMA 23), N m */
#define GEAR_RATIO 46.0f               /* ElbowExoParams.gear_ratio */
#define ACCEL_RAD_S2 5.0f            /* the step rate's ramp, rad/s^2 at the joint (chosen) */
#define MIN_STEP_HZ 0.5f             /* slower than this is standing still */
#define RANGE_MIN_RAD (-5.0f * DEG)  /* ElbowExoParams.range_min_deg */
#define RANGE_MAX_RAD (95.0f * DEG)  /* ElbowExoParams.range_max_deg */

#define UART_BAUD 1000000ul
#define UBRR_U2X (F_CPU / (8ul * UART_BAUD) - 1ul) /* 1 */
#define US_PER_COUNT 4u                             /* timer 5 at F_CPU / 64 */

int main(void);

/* The board: HELLO and the device's limits. A velocity drive: HELLO's torque limit is the most
 * the geared stepper exerts (its holding torque times the gearbox), and its top speed bounds
 * CMD_VELOCITY (a faster command is clamped to it). */
static const asn_board s_board = {
    .name = "asneeded-mega-elbow-exo",
    .firmware = "asneeded-fw-0.1.0+avr",
    .sensors = ASN_SENSOR_POSITION | ASN_SENSOR_VELOCITY | ASN_SENSOR_FSR,
    .commands = ASN_COMMAND_VELOCITY,
    .n_dofs = 1,
    .dof_name = {"elbow"},
    .torque_limit_nm = {HOLDING_TORQUE_NM * GEAR_RATIO},
    .speed_limit_rad_s = {TOP_SPEED_RAD_S},
    .position_min_rad = {RANGE_MIN_RAD},
    .position_max_rad = {RANGE_MAX_RAD},
    .position_offset_rad = {0.0f}, /* the count is 0 at full extension, where the board starts */
    .encoder_counts_per_rev = {COUNTS_PER_REV},
    .velocity_max_rad_s = {1.5f * TOP_SPEED_RAD_S}, /* the estimate of a speed at the top */
    .jump_speed_rad_s = 2.0f * TOP_SPEED_RAD_S,     /* the steps sent cannot go faster */
    .fade_time_s = 0.2f,                            /* the top speed to 0: 3.5 rad/s^2 */
    .thermal_continuous_nm = __builtin_inff(),      /* i2t off: the driver limits the current */
    .thermal_capacity_nm2s = __builtin_inff(),
    .rate_hz = 100u,     /* the paper's FSR and control rate */
    .max_rate_hz = 200u, /* a SAMPLE is 0.37 ms of the line at 1 Mbaud; not measured on a chip */
    .host_timeout_s = 0.1f,
    .bad_frames_limit = 10u,
};

static asn_device s_dev;

/* ------------------------------------------------------------------ clock (timer 5) */

static volatile uint32_t s_overflows; /* of timer 5: 262.144 ms each (35 years to wrap) */

ISR(TIMER5_OVF_vect) { s_overflows++; }
ISR(TIMER5_COMPB_vect) {} /* the idle loop's deadline: waking is all it does */

uint64_t asn_hal_micros(void) {
  uint8_t sreg = SREG;
  uint32_t ovf;
  uint16_t count;
  cli();
  ovf = s_overflows;
  count = TCNT5;
  if ((TIFR5 & _BV(TOV5)) && count < 0x8000u) ovf++; /* wrapped, its interrupt still pending */
  SREG = sreg;
  return (((uint64_t)ovf << 16) | count) * US_PER_COUNT;
}

/* ------------------------------------------------------------------ serial (USART0) */

static volatile uint8_t s_rx[256], s_tx[256]; /* rings, indexed by a wrapping uint8_t */
static volatile uint8_t s_rx_head, s_rx_tail, s_tx_head, s_tx_tail;
static volatile uint16_t s_rx_overruns; /* bytes lost: ring full, or the UART's own overrun */

ISR(USART0_RX_vect) {
  uint8_t status = UCSR0A, byte = UDR0, next = (uint8_t)(s_rx_head + 1u);
  if ((status & _BV(DOR0)) || next == s_rx_tail) s_rx_overruns++;
  if (next != s_rx_tail) {
    s_rx[s_rx_head] = byte;
    s_rx_head = next;
  }
}

ISR(USART0_UDRE_vect) {
  if (s_tx_tail == s_tx_head) {
    UCSR0B &= (uint8_t)~_BV(UDRIE0); /* nothing left */
    return;
  }
  UDR0 = s_tx[s_tx_tail];
  s_tx_tail = (uint8_t)(s_tx_tail + 1u);
}

size_t asn_hal_serial_read(uint8_t *buf, size_t cap) {
  size_t n = 0;
  while (n < cap && s_rx_tail != s_rx_head) {
    buf[n++] = s_rx[s_rx_tail];
    s_rx_tail = (uint8_t)(s_rx_tail + 1u);
  }
  return n;
}

/* The UART drains at the line rate whatever the host does (the 16U2 reads it), so waiting for
 * room is bounded: a full ring empties in 2.6 ms at 1 Mbaud. */
void asn_hal_serial_write(const uint8_t *p, size_t n) {
  for (size_t i = 0; i < n; i++) {
    uint8_t next = (uint8_t)(s_tx_head + 1u);
    while (next == s_tx_tail) {
    }
    s_tx[s_tx_head] = p[i];
    s_tx_head = next;
    UCSR0B |= _BV(UDRIE0);
  }
}

/* ------------------------------------------------------------------ stepper (timer 1) */

#define STEP_BIT _BV(PB5)
#define DIR_BIT _BV(PB6)
#define EN_BIT _BV(PB4)

static const uint16_t k_prescaler[5] = {1u, 8u, 64u, 256u, 1024u};
static const uint8_t k_clock_bits[5] = {_BV(CS10), _BV(CS11), _BV(CS11) | _BV(CS10), _BV(CS12),
                                        _BV(CS12) | _BV(CS10)};

static volatile int32_t s_steps;     /* the step count: the joint angle in 2 pi / 73600 rad */
static volatile int8_t s_dir;        /* +1, -1: the direction of the running train; 0 stopped */
static volatile uint8_t s_pending;   /* a new train waits for the next falling edge */
static volatile int8_t s_next_dir;   /* the new train: direction (0: stop) */
static volatile uint16_t s_next_ocr; /* half a step period in counts of ... */
static volatile uint8_t s_next_clock; /* ... this clock (CS1x bits) */
static int32_t s_min_steps, s_max_steps; /* the ends of the range, in steps */
static float s_speed;                /* the ramped joint speed, rad/s */

/* Called with interrupts off and STEP low: start (or stop) the train now. */
static void train_apply(int8_t dir, uint16_t ocr, uint8_t clock) {
  TCCR1B = _BV(WGM12); /* CTC, clock off */
  s_dir = dir;
  if (dir == 0) return;
  if (dir > 0) PORTB |= DIR_BIT;
  else PORTB &= (uint8_t)~DIR_BIT;
  OCR1A = ocr;
  TCNT1 = 0;
  TCCR1B = (uint8_t)(_BV(WGM12) | clock);
}

/* A compare match: STEP has just toggled. */
ISR(TIMER1_COMPA_vect) {
  if (PINB & STEP_BIT) { /* a rising edge: one step */
    s_steps += s_dir;
    return;
  }
  /* a falling edge: the time to change the train; and at an end of the range, stop */
  if (s_pending) {
    s_pending = 0;
    train_apply(s_next_dir, s_next_ocr, s_next_clock);
  }
  if ((s_dir > 0 && s_steps >= s_max_steps) || (s_dir < 0 && s_steps <= s_min_steps))
    train_apply(0, 0u, 0u);
}

/* Set the step train for the joint speed v (rad/s). */
static void stepper_set(float v) {
  const float steps_per_rad = (float)COUNTS_PER_REV / (2.0f * PI_F);
  float rate = (v < 0.0f ? -v : v) * steps_per_rad; /* steps/s */
  int8_t dir = v > 0.0f ? 1 : -1;
  uint16_t ocr = 0u;
  uint8_t clock = 0u, sreg;
  if (rate < MIN_STEP_HZ) {
    dir = 0;
  } else {
    /* half a period = F_CPU / (prescaler * 2 * rate) counts: the finest prescaler that fits */
    for (uint8_t k = 0; k < 5u; k++) {
      float half = (float)F_CPU / ((float)k_prescaler[k] * 2.0f * rate);
      if (half <= 65536.0f) {
        ocr = (uint16_t)(half < 2.0f ? 1.0f : half - 1.0f + 0.5f); /* CTC period: OCR + 1 */
        clock = k_clock_bits[k];
        break;
      }
    }
    if (clock == 0u) dir = 0; /* slower than the slowest clock: still */
  }
  if ((dir > 0 && s_steps >= s_max_steps) || (dir < 0 && s_steps <= s_min_steps)) dir = 0;
  sreg = SREG;
  cli();
  if (s_dir == 0 || !(PINB & STEP_BIT)) {
    /* stopped, or between pulses: now (a falling edge's pending change is overtaken) */
    s_pending = 0;
    if (dir != s_dir || s_dir == 0) train_apply(dir, ocr, clock);
    else {
      OCR1A = ocr > TCNT1 ? ocr : (uint16_t)(TCNT1 + 1u); /* never below the count (CTC) */
      TCCR1B = (uint8_t)(_BV(WGM12) | clock);
    }
  } else { /* mid-pulse: at the falling edge */
    s_next_dir = dir;
    s_next_ocr = ocr;
    s_next_clock = clock;
    s_pending = 1;
  }
  SREG = sreg;
}

/* Once per tick: the command, ramped by ACCEL_RAD_S2 and clamped to the top speed. */
void asn_hal_motor(uint8_t dof, float command) {
  const float dv = ACCEL_RAD_S2 / (float)s_board.rate_hz; /* rad/s per tick */
  if (dof != 0u) return;
  if (command != command) command = 0.0f; /* NaN: stop (the core never sends one) */
  if (command > TOP_SPEED_RAD_S) command = TOP_SPEED_RAD_S;
  if (command < -TOP_SPEED_RAD_S) command = -TOP_SPEED_RAD_S;
  if (command > s_speed + dv) s_speed += dv;
  else if (command < s_speed - dv) s_speed -= dv;
  else s_speed = command;
  stepper_set(s_speed);
}

/* ------------------------------------------------------------------ FSR (ADC0) */

static volatile uint16_t s_fsr; /* the last reading, counts of 5 V / 1023 */

ISR(ADC_vect) { s_fsr = ADC; }

/* The step count; and the FSR's conversion of this tick starts (read with the sensors, at the
 * sample rate: 100 Hz). */
int32_t asn_hal_encoder(uint8_t dof) {
  int32_t steps;
  uint8_t sreg = SREG;
  if (dof != 0u) return 0;
  cli();
  steps = s_steps;
  SREG = sreg;
  if (!(ADCSRA & _BV(ADSC))) ADCSRA |= _BV(ADSC);
  return steps;
}

/* The FSR (channel 0): the reading of the last tick (protocol version 1 has no message for
 * it: it waits for one). Other channels: not wired, 0. */
uint16_t asn_hal_adc(uint8_t channel) {
  uint16_t v;
  uint8_t sreg = SREG;
  if (channel != 0u) return 0u;
  cli();
  v = s_fsr;
  SREG = sreg;
  return v;
}

void asn_hal_log_tick(uint64_t t_us, uint8_t dof, float output, uint8_t state, uint8_t cause) {
  (void)t_us; /* no log port: USART0 carries the protocol only (sect. 1) */
  (void)dof;
  (void)output;
  (void)state;
  (void)cause;
}

/* ------------------------------------------------------------------ idle */

void asn_hal_idle_until(uint64_t t_us) {
  for (;;) {
    uint64_t now;
    cli();
    now = asn_hal_micros();
    if (now >= t_us || s_rx_tail != s_rx_head) break;
    if (t_us - now < 250000u) { /* within the overflow period: wake at the deadline's count */
      uint32_t counts = (uint32_t)((t_us - now) / US_PER_COUNT);
      OCR5B = (uint16_t)(TCNT5 + (uint16_t)(counts > 2u ? counts : 2u));
      TIFR5 = _BV(OCF5B);
      TIMSK5 |= _BV(OCIE5B);
    }
    /* sei then sleep: the instruction after sei runs before any interrupt, so none is missed
     * between the checks and the sleep; an interrupt (byte, deadline, overflow) wakes it */
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
  }
  TIMSK5 &= (uint8_t)~_BV(OCIE5B);
  sei();
}

/* ------------------------------------------------------------------ reset */

int main(void) {
  const float steps_per_rad = (float)COUNTS_PER_REV / (2.0f * PI_F);
  s_min_steps = (int32_t)(RANGE_MIN_RAD * steps_per_rad - 0.5f);
  s_max_steps = (int32_t)(RANGE_MAX_RAD * steps_per_rad + 0.5f);
  /* pins: STEP, DIR, ENABLE outputs; STEP low, driver on */
  PORTB &= (uint8_t)~(STEP_BIT | DIR_BIT | EN_BIT);
  DDRB |= STEP_BIT | DIR_BIT | EN_BIT;
  /* timer 1: CTC on OCR1A, OC1A toggles, clock off until a train starts */
  TCCR1A = _BV(COM1A0);
  TCCR1B = _BV(WGM12);
  TIMSK1 = _BV(OCIE1A);
  /* timer 5: normal mode, F_CPU / 64, overflow interrupt */
  TCCR5A = 0;
  TCCR5B = _BV(CS51) | _BV(CS50);
  TIMSK5 = _BV(TOIE5);
  /* USART0: 1 Mbaud with U2X, 8N1, interrupts on receive (and on empty while sending) */
  UBRR0 = (uint16_t)UBRR_U2X;
  UCSR0A = _BV(U2X0);
  UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
  UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
  /* ADC: AVcc reference, channel 0, 16 MHz / 128 = 125 kHz (a conversion: 104 µs), interrupt */
  ADMUX = _BV(REFS0);
  ADCSRB = 0;
  DIDR0 = _BV(ADC0D);
  ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
  set_sleep_mode(SLEEP_MODE_IDLE);
  sei();
  asn_device_init(&s_dev, &s_board); /* 0x00 and HELLO */
  asn_device_run(&s_dev);            /* never returns */
  return 0;
}
