/* The Cortex-M board: the firmware on a SmartFusion2 M2S010 (Cortex-M3, 142 MHz, no FPU: soft
 * float), run under QEMU's emcraft-sf2 machine (boards/cortex-m/run-qemu), driving the joint
 * plant of firmware/plant, the same elbow as the posix board's. The host opens MMUART_0's pty
 * as it would open a board's /dev/ttyACM0; MMUART_1 carries the firmware's log.
 *
 * The HAL (asn_hal.h) over the drivers of sf2.h:
 * - clock: SysTick, µs since reset, 64-bit;
 * - idle: WFI until the deadline (timer 1) or a byte from the host;
 * - serial: MMUART_0 through interrupt-driven rings (no byte lost on receive; a stalled line
 *   drops what does not fit on send, so the loop never stops);
 * - motor: the plant's torque, the plant first advanced to now with the old one;
 * - encoder: the plant's angle, advanced to now, as a whole count of 2 pi / 40,000 rad;
 * - adc: 0 (no FSR, no EMG on this joint);
 * - log: one line per tick and DOF on MMUART_1, "t_us dof output_nm state cause" (the posix
 *   board's format; the output with six decimals).
 *
 * Unlike the posix board, this one does not reset when a host opens the port (QEMU cannot see
 * an open as a DTR pulse): it behaves like a native-USB board (sect. 1), which keeps a latched
 * fault from one connection to the next until a CMD_RESET.
 */
#include <math.h>
#include <string.h>

#include "asn_device.h"
#include "asn_hal.h"
#include "asn_elbow_board.h"
#include "asn_plant.h"
#include "sf2.h"

/* The default SAMPLE_RATE_HZ (board.cmake: ASN_CORTEX_M_RATE_HZ). 500 Hz, not the emulator's
 * 1 kHz: under QEMU the UART moves one byte per host system call, and on a loaded 2-core host
 * (measured with a fuzzer and test suites running) a 1 kHz session kept 855-893 ticks/s of
 * 1000 and the host missed 7.9 % of its deadlines, while 500 Hz kept 497-499 ticks/s with 0.24 %
 * missed (tests/test_firmware_boards.py measures it on every run). */
#ifndef ASN_CM_RATE_HZ
#define ASN_CM_RATE_HZ 500u
#endif


int main(void);

/* The elbow the plant simulates (plant/asn_elbow_board.c, the posix board's too), filled in
 * main(); QEMU on an idle host keeps 1 kHz (30 % of a core), not more. */
static asn_board s_board;

static asn_device s_dev;
static asn_plant s_plant;

/* ------------------------------------------------------------------ the HAL */

uint64_t asn_hal_micros(void) { return sf2_micros(); }

void asn_hal_idle_until(uint64_t t_us) { sf2_idle_until(t_us); }

size_t asn_hal_serial_read(uint8_t *buf, size_t cap) { return sf2_uart0_read(buf, cap); }

void asn_hal_serial_write(const uint8_t *p, size_t n) { sf2_uart0_write(p, n); }

void asn_hal_motor(uint8_t dof, float command) {
  if (dof == 0u) asn_plant_command(&s_plant, sf2_micros(), command);
}

int32_t asn_hal_encoder(uint8_t dof) {
  return dof == 0u ? asn_plant_encoder(&s_plant, sf2_micros(), s_board.encoder_counts_per_rev[0])
                   : 0;
}

uint16_t asn_hal_adc(uint8_t channel) {
  (void)channel;
  return 0u;
}

/* Decimal digits of v at out; returns their count. */
static size_t put_u64(uint8_t *out, uint64_t v) {
  uint8_t digits[20];
  size_t n = 0, i;
  do {
    digits[n++] = (uint8_t)('0' + (int)(v % 10u));
    v /= 10u;
  } while (v != 0u);
  for (i = 0; i < n; i++) out[i] = digits[n - 1u - i];
  return n;
}

/* x with six decimals ("-1.250000"), "nan" or "inf"; |x| above 4e9 is written as 4e9. */
static size_t put_float(uint8_t *out, float x) {
  size_t n = 0;
  uint32_t whole, micro;
  if (isnan(x)) {
    memcpy(out, "nan", 3);
    return 3;
  }
  if (x < 0.0f) {
    out[n++] = '-';
    x = -x;
  }
  if (isinf(x)) {
    memcpy(out + n, "inf", 3);
    return n + 3u;
  }
  if (x > 4.0e9f) x = 4.0e9f;
  whole = (uint32_t)x;
  micro = (uint32_t)((x - (float)whole) * 1.0e6f + 0.5f);
  if (micro >= 1000000u) {
    whole++;
    micro -= 1000000u;
  }
  n += put_u64(out + n, whole);
  out[n++] = '.';
  for (uint32_t div = 100000u; div != 0u; div /= 10u) out[n++] = (uint8_t)('0' + (int)(micro / div % 10u));
  return n;
}

void asn_hal_log_tick(uint64_t t_us, uint8_t dof, float output, uint8_t state, uint8_t cause) {
  uint8_t line[64];
  size_t n = put_u64(line, t_us);
  line[n++] = ' ';
  n += put_u64(line + n, dof);
  line[n++] = ' ';
  n += put_float(line + n, output);
  line[n++] = ' ';
  n += put_u64(line + n, state);
  line[n++] = ' ';
  n += put_u64(line + n, cause);
  line[n++] = '\n';
  sf2_uart1_write(line, n);
}

/* ------------------------------------------------------------------ reset */

int main(void) {
  const asn_plant_params params = asn_plant_elbow();
  sf2_init();
  asn_plant_init(&s_plant, &params, 0.0f, sf2_micros()); /* the forearm hangs at rest */
  asn_elbow_board(&s_board, "asneeded-cortex-m-elbow", "asneeded-fw-0.1.0+cortex-m3",
                  ASN_CM_RATE_HZ, 1000u);
  asn_device_init(&s_dev, &s_board);                      /* 0x00 and HELLO */
  asn_device_run(&s_dev);                                 /* never returns */
  return 0;
}
