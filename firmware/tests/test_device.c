/* Unit tests of the device application (core/asn_device.c, docs/protocol.md sect. 5) through a
 * scripted HAL: the behaviour the posix board's plant cannot produce (an encoder jump, bad
 * frames, every CONFIG_SET bound, the CMD_TORQUE refusals in their order, i2t, a fault of one
 * DOF of two, the reset rules, the host timeout, HEARTBEAT when not streaming).
 *
 * This program is the board: it implements asn_hal_* itself (asn_hal.h) with a scripted clock
 * (µs), a byte queue from the "host", a capture of what the device writes (decoded with the
 * firmware's own asn_decode), scripted encoder counts and the motor command of every tick. Host
 * frames are built with asn_encode, or by hand for the malformed ones. Each test boots a fresh
 * device and steps it tick by tick: poll the serial queue, then tick, at the same time.
 *
 * Prints each failed check as "FAIL <test>: <check> ..." and a summary line
 * "test_device: N passed, M failed"; exits 1 on any failure.
 *
 *   test_device
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "asn_device.h"
#include "asn_hal.h"

#define TWO_PI_D 6.283185307179586
#define MARGIN_RAD_D 0.0872665 /* asn_device.c: the HELLO range widened by 5 degrees */
#define N_TEST_DOFS 2

/* ------------------------------------------------------------------ checks */

static unsigned long g_pass, g_fail, g_printed;
static const char *g_test = "";

static void report(const char *name, const char *detail) {
  g_fail++;
  if (g_printed++ < 300u) printf("FAIL %s: %s %s\n", g_test, name, detail);
}

static void expect(const char *name, int ok) {
  if (ok) g_pass++;
  else report(name, "");
}

static void expect_u(const char *name, unsigned long got, unsigned long want) {
  char detail[80];
  if (got == want) {
    g_pass++;
    return;
  }
  snprintf(detail, sizeof detail, "got %lu, want %lu", got, want);
  report(name, detail);
}

/* |got - want| <= tol; a NaN want needs a NaN got. */
static void expect_f(const char *name, double got, double want, double tol) {
  char detail[96];
  int ok = isnan(want) ? isnan(got) : (!isnan(got) && fabs(got - want) <= tol);
  if (ok) {
    g_pass++;
    return;
  }
  snprintf(detail, sizeof detail, "got %.9g, want %.9g (tol %.3g)", got, want, tol);
  report(name, detail);
}

/* the same float, bit for bit */
static void expect_bits(const char *name, float got, float want) {
  uint32_t a, b;
  memcpy(&a, &got, sizeof a);
  memcpy(&b, &want, sizeof b);
  expect_f(name, (double)got, (double)want, 0.0);
  if (!isnan(want) && a != b) report(name, "(not the same bits)");
}

static void expect_has(const char *name, const char *text, const char *needle) {
  char detail[300];
  if (strstr(text, needle) != NULL) {
    g_pass++;
    return;
  }
  snprintf(detail, sizeof detail, "\"%.200s\" lacks \"%.60s\"", text, needle);
  report(name, detail);
}

/* ------------------------------------------------------------------ the scripted board */

static uint64_t g_now;       /* µs since reset */
static uint64_t g_period_us; /* the test's tick period, µs */

/* host -> device */
#define HOST_Q_BYTES 65536u
static uint8_t g_hq[HOST_Q_BYTES];
static size_t g_hq_head, g_hq_tail;
static unsigned long g_hq_overflow;

/* device -> host: every frame decoded; SAMPLEs kept as the last one and a count */
typedef struct {
  asn_message m; /* its strings cleared: the text is in text */
  char text[256];  /* ACK reason, FAULT message or HELLO name */
  uint64_t at_us;  /* the test clock when it was written */
} cap;
#define LOG_MAX 4096u
static cap g_log[LOG_MAX];
static size_t g_nlog;
static unsigned long g_log_overflow;
static cap g_sample;
static unsigned long g_n_samples;
static unsigned long g_out_bad;       /* device frames that did not decode */
static unsigned long g_out_ack_unknown; /* ACKs naming a type code version 1 lacks */
static unsigned long g_seq_gaps;      /* device seq not +1 per frame (sect. 3) */
static int g_have_seq;
static uint16_t g_last_seq;
static long g_first_byte;             /* the device's first byte after reset (sect. 1: 0x00) */
static uint8_t g_out_rx_buf[ASN_MAX_WIRE_BYTES];
static asn_rx g_out_rx;

/* the motors, sensors and the firmware's tick log */
static float g_motor[N_TEST_DOFS];
static unsigned long g_motor_calls[N_TEST_DOFS], g_bad_dof_calls;
static int32_t g_enc[N_TEST_DOFS];
static uint8_t g_state[N_TEST_DOFS], g_cause[N_TEST_DOFS];

static void copy_str(char *dst, size_t cap_bytes, asn_str s) {
  size_t n = s.len < cap_bytes - 1u ? s.len : cap_bytes - 1u;
  if (s.p != NULL && n > 0u) memcpy(dst, s.p, n);
  dst[n] = '\0';
}

static void capture(const uint8_t *wire, size_t n) {
  static uint8_t body[ASN_MAX_WIRE_BYTES];
  asn_decode_result r;
  cap c;
  memset(&c, 0, sizeof c);
  r = asn_decode(wire, n, body, sizeof body, &c.m);
  if (r == ASN_DECODE_PAYLOAD && c.m.type == ASN_ACK) {
    /* an ACK naming a type code unknown to protocol version 1 (sect. 5: the code received):
     * this codec refuses it by design (only a newer host knows the code), so read it here:
     * seq u16, type u8, status u8, reason str (sect. 4, ACK) */
    const long len = asn_cobs_decode(wire, n, body);
    if (len < 21 || len != 21 + (long)body[16] || body[15] > ASN_ACK_UNSUPPORTED) {
      g_out_bad++;
      return;
    }
    c.m.u.ack.seq = (uint16_t)(body[12] | (body[13] << 8));
    c.m.u.ack.type = body[14];
    c.m.u.ack.status = body[15];
    c.m.u.ack.reason.p = body + 17;
    c.m.u.ack.reason.len = body[16];
    g_out_ack_unknown++;
  } else if (r != ASN_DECODE_OK) {
    g_out_bad++;
    return;
  }
  if (g_have_seq && c.m.seq != (uint16_t)(g_last_seq + 1u)) g_seq_gaps++;
  g_have_seq = 1;
  g_last_seq = c.m.seq;
  c.at_us = g_now;
  switch (c.m.type) {
    case ASN_ACK:
      copy_str(c.text, sizeof c.text, c.m.u.ack.reason);
      c.m.u.ack.reason.p = NULL;
      break;
    case ASN_FAULT:
      copy_str(c.text, sizeof c.text, c.m.u.fault.message);
      c.m.u.fault.message.p = NULL;
      break;
    case ASN_HELLO:
      copy_str(c.text, sizeof c.text, c.m.u.hello.name);
      c.m.u.hello.name.p = NULL;
      c.m.u.hello.firmware.p = NULL;
      for (uint8_t i = 0; i < c.m.u.hello.n; i++) c.m.u.hello.dofs[i].name.p = NULL;
      break;
    default: break;
  }
  if (c.m.type == ASN_SAMPLE) {
    g_sample = c;
    g_n_samples++;
    return;
  }
  if (g_nlog < LOG_MAX) g_log[g_nlog++] = c;
  else g_log_overflow++;
}

uint64_t asn_hal_micros(void) { return g_now; }

void asn_hal_idle_until(uint64_t t_us) {
  if (t_us > g_now) g_now = t_us;
}

size_t asn_hal_serial_read(uint8_t *buf, size_t cap_bytes) {
  size_t n = g_hq_tail - g_hq_head;
  if (n > cap_bytes) n = cap_bytes;
  memcpy(buf, g_hq + g_hq_head, n);
  g_hq_head += n;
  if (g_hq_head == g_hq_tail) g_hq_head = g_hq_tail = 0;
  return n;
}

void asn_hal_serial_write(const uint8_t *p, size_t n) {
  for (size_t k = 0; k < n; k++) {
    int r;
    if (g_first_byte < 0) g_first_byte = p[k];
    r = asn_rx_push(&g_out_rx, p[k]);
    if (r == 1) capture(g_out_rx.buf, g_out_rx.len);
    else if (r < 0) g_out_bad++;
  }
}

void asn_hal_motor(uint8_t dof, float command) {
  if (dof >= N_TEST_DOFS) {
    g_bad_dof_calls++;
    return;
  }
  g_motor[dof] = command;
  g_motor_calls[dof]++;
}

int32_t asn_hal_encoder(uint8_t dof) { return dof < N_TEST_DOFS ? g_enc[dof] : 0; }

uint16_t asn_hal_adc(uint8_t channel) {
  (void)channel;
  return 0;
}

void asn_hal_log_tick(uint64_t t_us, uint8_t dof, float output, uint8_t state, uint8_t cause) {
  (void)t_us;
  (void)output;
  if (dof >= N_TEST_DOFS) return;
  g_state[dof] = state;
  g_cause[dof] = cause;
}

/* ------------------------------------------------------------------ the host's frames */

static uint16_t g_host_seq;

static void host_bytes(const uint8_t *p, size_t n) {
  if (g_hq_tail + n > HOST_Q_BYTES) {
    g_hq_overflow++;
    return;
  }
  memcpy(g_hq + g_hq_tail, p, n);
  g_hq_tail += n;
}

/* A frame built with the firmware's encoder; its seq. */
static uint16_t host_msg(asn_message *m) {
  static uint8_t body[ASN_MAX_FRAME_BYTES], wire[ASN_MAX_WIRE_BYTES];
  size_t n;
  m->seq = g_host_seq++;
  m->time_us = 1000u + g_now; /* the host's own clock: any value */
  n = asn_encode(m, body, sizeof body, wire, sizeof wire);
  expect("a host frame encodes", n > 0u);
  host_bytes(wire, n);
  return m->seq;
}

static uint16_t host_empty(uint8_t type) {
  asn_message m;
  memset(&m, 0, sizeof m);
  m.type = type;
  return host_msg(&m);
}

static uint16_t host_cmd(uint8_t type, uint8_t n, const float *v) {
  asn_message m;
  memset(&m, 0, sizeof m);
  m.type = type;
  m.u.cmd.n = n;
  for (uint8_t i = 0; i < n; i++) m.u.cmd.value[i] = v[i];
  return host_msg(&m);
}

static uint16_t host_torque1(float tau) { return host_cmd(ASN_CMD_TORQUE, 1, &tau); }

static uint16_t host_torque2(float tau0, float tau1) {
  const float v[2] = {tau0, tau1};
  return host_cmd(ASN_CMD_TORQUE, 2, v);
}

static uint16_t host_config_set(uint8_t k, const uint8_t *keys, const float *values) {
  asn_message m;
  memset(&m, 0, sizeof m);
  m.type = ASN_CONFIG_SET;
  m.u.config.k = k;
  for (uint8_t j = 0; j < k; j++) {
    m.u.config.key[j] = keys[j];
    m.u.config.value[j] = values[j];
  }
  return host_msg(&m);
}

static uint16_t host_config1(uint8_t key, float value) { return host_config_set(1, &key, &value); }

/* A frame built by hand (sect. 3): version, type, a payload, the CRC xor crc_xor (0: good),
 * COBS and the delimiter. */
static uint16_t host_raw(uint8_t version, uint8_t type, const uint8_t *payload, size_t len,
                         uint32_t crc_xor) {
  uint8_t body[64], wire[80];
  uint32_t crc;
  size_t n;
  const uint16_t seq = g_host_seq++;
  body[0] = version;
  body[1] = type;
  body[2] = (uint8_t)seq;
  body[3] = (uint8_t)(seq >> 8);
  for (int k = 0; k < 8; k++) body[4 + k] = (uint8_t)(g_now >> (8 * k));
  if (len > 0u) memcpy(body + 12, payload, len);
  crc = asn_crc32(body, 12u + len) ^ crc_xor;
  for (int k = 0; k < 4; k++) body[12u + len + (size_t)k] = (uint8_t)(crc >> (8 * k));
  n = asn_cobs_encode(body, 16u + len, wire);
  wire[n++] = 0x00;
  host_bytes(wire, n);
  return seq;
}

/* The kinds of dropped frame (sect. 2 checks 1-4, and a run longer than any frame). */
enum { BAD_CRC, BAD_COBS, BAD_SHORT, BAD_VERSION, BAD_LONG };

static void host_bad(int kind) {
  static const uint8_t cobs[] = {0x05, 0x11, 0x22, 0x00};  /* a code byte beyond the end */
  static const uint8_t shrt[] = {0x06, 0x01, 0x21, 0x01, 0x02, 0x03, 0x00}; /* 5 bytes */
  static uint8_t run[ASN_MAX_WIRE_BYTES + 64u];
  switch (kind) {
    case BAD_CRC: (void)host_raw(1, ASN_HEARTBEAT, NULL, 0, 0x00010000u); break;
    case BAD_COBS: host_bytes(cobs, sizeof cobs); break;
    case BAD_SHORT: host_bytes(shrt, sizeof shrt); break;
    case BAD_VERSION: (void)host_raw(2, ASN_HEARTBEAT, NULL, 0, 0); break;
    default:
      memset(run, 0x41, sizeof run - 1u);
      run[sizeof run - 1u] = 0x00;
      host_bytes(run, sizeof run);
      break;
  }
}

/* ------------------------------------------------------------------ the device under test */

static asn_device g_dev;
static asn_board g_board;

static void boot(const asn_board *b) {
  g_now = 0;
  g_period_us = 1000u;
  g_hq_head = g_hq_tail = 0;
  g_nlog = 0;
  g_n_samples = 0;
  memset(&g_sample, 0, sizeof g_sample);
  g_have_seq = 0;
  g_first_byte = -1;
  asn_rx_init(&g_out_rx, g_out_rx_buf, sizeof g_out_rx_buf);
  for (int i = 0; i < N_TEST_DOFS; i++) {
    g_motor[i] = 12345.0f; /* no command yet */
    g_motor_calls[i] = 0;
    g_enc[i] = 0;
    g_state[i] = 255u;
    g_cause[i] = 255u;
  }
  g_board = *b;
  asn_device_init(&g_dev, &g_board);
}

/* One tick at the next period: the serial port is read, then the tick runs. */
static void step(void) {
  g_now += g_period_us;
  asn_device_poll(&g_dev, g_now);
  asn_device_tick(&g_dev, g_now);
}

static void steps(int n) {
  for (int k = 0; k < n; k++) step();
}

/* n ticks with a host HEARTBEAT every 20 (the watchdog fed) */
static void steps_fed(int n) {
  for (int k = 0; k < n; k++) {
    if (k % 20 == 0) (void)host_empty(ASN_HEARTBEAT);
    step();
  }
}

static size_t mark(void) { return g_nlog; }

static const cap *find(size_t from, uint8_t type) {
  for (size_t k = from; k < g_nlog; k++)
    if (g_log[k].m.type == type) return &g_log[k];
  return NULL;
}

static unsigned long count(size_t from, uint8_t type) {
  unsigned long c = 0;
  for (size_t k = from; k < g_nlog; k++) c += g_log[k].m.type == type;
  return c;
}

static char g_name[160];

static const char *nm(const char *what, long k) {
  snprintf(g_name, sizeof g_name, "%s [%ld]", what, k);
  return g_name;
}

/* The one ACK written since from: its seq, answered type and status (and the reason kept). */
static const cap *expect_ack(const char *name, size_t from, uint16_t seq, uint8_t type,
                             uint8_t status) {
  const cap *a = find(from, ASN_ACK);
  char what[120];
  snprintf(what, sizeof what, "%s: one ACK", name);
  expect_u(what, count(from, ASN_ACK), 1);
  if (a == NULL) return NULL;
  snprintf(what, sizeof what, "%s: ACK seq", name);
  expect_u(what, a->m.u.ack.seq, seq);
  snprintf(what, sizeof what, "%s: ACK type", name);
  expect_u(what, a->m.u.ack.type, type);
  snprintf(what, sizeof what, "%s: ACK status", name);
  expect_u(what, a->m.u.ack.status, status);
  return a;
}

/* The one FAULT written since from: its code and dof. */
static const cap *expect_fault(const char *name, size_t from, uint8_t code, uint8_t dof) {
  const cap *f = find(from, ASN_FAULT);
  char what[120];
  snprintf(what, sizeof what, "%s: one FAULT", name);
  expect_u(what, count(from, ASN_FAULT), 1);
  if (f == NULL) return NULL;
  snprintf(what, sizeof what, "%s: FAULT code", name);
  expect_u(what, f->m.u.fault.code, code);
  snprintf(what, sizeof what, "%s: FAULT dof", name);
  expect_u(what, f->m.u.fault.dof, dof);
  return f;
}

/* The last SAMPLE: written at this tick, with this status and ack_seq. */
static void expect_sample(const char *name, uint32_t status, uint16_t ack_seq) {
  char what[120];
  snprintf(what, sizeof what, "%s: SAMPLE this tick", name);
  expect_u(what, (unsigned long)g_sample.at_us, (unsigned long)g_now);
  snprintf(what, sizeof what, "%s: SAMPLE time_us", name);
  expect_u(what, (unsigned long)g_sample.m.time_us, (unsigned long)g_now);
  snprintf(what, sizeof what, "%s: SAMPLE status", name);
  expect_u(what, g_sample.m.u.sample.status, status);
  snprintf(what, sizeof what, "%s: SAMPLE ack_seq", name);
  expect_u(what, g_sample.m.u.sample.ack_seq, ack_seq);
}

/* The linear fade of sect. 5: tau0 (1 - (t - t_trip) / fade), exactly 0 from t_trip + fade. */
static double fade_of(double tau0, uint64_t t_us, uint64_t t_trip_us, double fade_s) {
  double e = (double)(t_us - t_trip_us) / 1e6;
  if (t_us < t_trip_us) return tau0;
  if (e >= fade_s) return 0.0;
  return tau0 * (1.0 - e / fade_s);
}

/* Steps n ticks and checks every DOF's motor command each tick against the fade of tau0[i]
 * begun at t_trip (1e-6 relative: the device computes in float). */
static void expect_fade(const char *name, int n, int dofs, const double *tau0, uint64_t t_trip,
                        double fade_s) {
  for (int k = 0; k < n; k++) {
    step();
    for (int i = 0; i < dofs; i++) {
      const double want = fade_of(tau0[i], g_now, t_trip, fade_s);
      char what[120];
      snprintf(what, sizeof what, "%s: DOF %d output at t_trip + %lu us", name, i,
               (unsigned long)(g_now - t_trip));
      if (want == 0.0) expect_f(what, (double)g_motor[i], 0.0, 0.0); /* exactly zero */
      else expect_f(what, (double)g_motor[i], want, 1e-6 * fabs(tau0[i]) + 1e-9);
      snprintf(what, sizeof what, "%s: DOF %d state at t_trip + %lu us", name, i,
               (unsigned long)(g_now - t_trip));
      expect_u(what, g_state[i], want == 0.0 ? ASN_STATE_FAULT : ASN_STATE_FAULT_FADING);
    }
  }
}

/* ------------------------------------------------------------------ the boards */

/* One DOF with a torque sensor (SAMPLE's torque is the output applied): 10 N·m, -0.5..2.5 rad,
 * 40000 counts, 1 kHz, host timeout 0.1 s, fade 0.2 s, i2t off. The device's speed limit is
 * above the jump speed, so that a large one-tick move is an encoder jump, not a speed fault. */
static asn_board board_one(void) {
  asn_board b;
  memset(&b, 0, sizeof b);
  b.name = "test-elbow";
  b.firmware = "0.1.0+test";
  b.sensors = ASN_SENSOR_POSITION | ASN_SENSOR_VELOCITY | ASN_SENSOR_TORQUE;
  b.commands = ASN_COMMAND_TORQUE;
  b.n_dofs = 1;
  b.dof_name[0] = "elbow";
  b.torque_limit_nm[0] = 10.0f;
  b.position_min_rad[0] = -0.5f;
  b.position_max_rad[0] = 2.5f;
  b.position_offset_rad[0] = 0.0f;
  b.encoder_counts_per_rev[0] = 40000u;
  b.velocity_max_rad_s[0] = 60.0f;
  b.jump_speed_rad_s = 50.0f;
  b.fade_time_s = 0.2f;
  b.thermal_continuous_nm = INFINITY;
  b.thermal_capacity_nm2s = INFINITY;
  b.rate_hz = 1000u;
  b.max_rate_hz = 10000u;
  b.host_timeout_s = 0.1f;
  b.bad_frames_limit = 10u;
  return b;
}

/* Two DOFs: a 10 N·m shoulder and a 5 N·m elbow, each -1..1 rad, the elbow's zero at 0.5 rad. */
static asn_board board_two(void) {
  asn_board b = board_one();
  b.name = "test-arm";
  b.n_dofs = 2;
  b.dof_name[0] = "shoulder";
  b.dof_name[1] = "elbow";
  b.torque_limit_nm[1] = 5.0f;
  b.position_min_rad[0] = b.position_min_rad[1] = -1.0f;
  b.position_max_rad[0] = b.position_max_rad[1] = 1.0f;
  b.position_offset_rad[1] = 0.5f;
  b.encoder_counts_per_rev[1] = 40000u;
  b.velocity_max_rad_s[1] = 60.0f;
  return b;
}

/* the link up and the watchdog relaxed to 10 s (tests not about the watchdog) */
static void link_relaxed(void) {
  size_t m0 = mark();
  const uint16_t s = host_config1(ASN_KEY_HOST_TIMEOUT_S, 10.0f);
  step();
  expect_ack("host timeout 10 s", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
}

/* ------------------------------------------------------------------ the tests */

static void test_boot_and_link(void) {
  asn_board b = board_one();
  const cap *h;
  g_test = "boot_and_link";
  boot(&b);
  expect_u("first byte after reset is 0x00", (unsigned long)g_first_byte, 0);
  h = find(0, ASN_HELLO);
  expect("HELLO after reset", h != NULL && g_nlog == 1u);
  if (h != NULL) {
    expect_has("HELLO name", h->text, "test-elbow");
    expect_u("HELLO rate_hz", h->m.u.hello.rate_hz, 1000);
    expect_u("HELLO host_timeout_ms", h->m.u.hello.host_timeout_ms, 100);
    expect_u("HELLO commands", h->m.u.hello.commands, ASN_COMMAND_TORQUE);
    expect_u("HELLO n", h->m.u.hello.n, 1);
    expect_bits("HELLO torque limit", h->m.u.hello.dofs[0].torque_limit_nm, 10.0f);
    expect_u("HELLO counts", h->m.u.hello.dofs[0].encoder_counts_per_rev, 40000);
  }
  /* two seconds with no host: the motor at zero each tick, nothing sent (no SAMPLE, no
   * HEARTBEAT, no FAULT: the watchdog is disarmed) */
  steps(2000);
  expect_u("no frame before the link is up", g_nlog, 1);
  expect_u("no SAMPLE before the link is up", g_n_samples, 0);
  expect_u("motor commanded every tick", g_motor_calls[0], 2000);
  expect_bits("motor at zero", g_motor[0], 0.0f);
  /* the first sound host frame brings the link up: a SAMPLE each tick from then on */
  (void)host_empty(ASN_HEARTBEAT);
  step();
  expect_u("a SAMPLE after the first host frame", g_n_samples, 1);
  expect_sample("first SAMPLE", ASN_STATUS_STREAMING, 0);
  expect_u("SAMPLE n", g_sample.m.u.sample.n, 1);
  expect_bits("SAMPLE position at count 0", g_sample.m.u.sample.position_rad[0], 0.0f);
  steps_fed(9);
  expect_u("a SAMPLE each tick", g_n_samples, 10);
  expect_u("device seq +1 per frame", g_seq_gaps, 0);
}

static void test_encoder_jump(void) {
  asn_board b = board_one();
  const double step_rad = TWO_PI_D / 40000.0; /* rad per count */
  size_t m0;
  uint16_t s_cmd;
  uint64_t t_trip;
  const cap *f, *a;
  g_test = "encoder_jump";
  boot(&b);
  link_relaxed();
  s_cmd = host_torque1(2.0f);
  step();
  expect_bits("2 N m applied", g_motor[0], 2.0f);
  expect_sample("torque applied", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED, s_cmd);
  expect_bits("SAMPLE torque is the output", g_sample.m.u.sample.torque_nm[0], 2.0f);
  steps_fed(3);
  /* 320 counts in one tick: 0.05027 rad, within jump_speed * dt + 2 counts = 0.05031 rad;
   * its speed estimate is the low-pass's first step, delta / dt * dt / (tau + dt) = 1/3 of it */
  m0 = mark();
  g_enc[0] = 320;
  step();
  expect_u("320 counts in a tick: no FAULT", count(m0, ASN_FAULT), 0);
  expect_bits("320 counts: output kept", g_motor[0], 2.0f);
  expect_f("SAMPLE position after 320 counts", (double)g_sample.m.u.sample.position_rad[0],
           320.0 * step_rad, 1e-6);
  expect_f("velocity estimate after one step", (double)g_sample.m.u.sample.velocity_rad_s[0],
           320.0 * step_rad / 0.001 / 3.0, 1e-3);
  steps_fed(5);
  /* back by 321 counts (0.05042 rad) in one tick: ENCODER_JUMP, dof 0, fading from 2 N m */
  m0 = mark();
  g_enc[0] = -1;
  step();
  t_trip = g_now;
  f = expect_fault("321 counts back", m0, ASN_WIRE_ENCODER_JUMP, 0);
  if (f != NULL) expect_has("FAULT message", f->text, "moved");
  expect_bits("trip tick: the output the fade starts from", g_motor[0], 2.0f);
  expect_u("trip tick: state", g_state[0], ASN_STATE_FAULT_FADING);
  expect_u("trip tick: cause", g_cause[0], ASN_CAUSE_ENCODER_JUMP);
  expect_sample("trip tick", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_cmd);
  {
    const double tau0 = 2.0;
    expect_fade("jump fade", 99, 1, &tau0, t_trip, 0.2);
    /* a reset while fading is refused, and the fade goes on */
    m0 = mark();
    {
      const uint16_t s = host_empty(ASN_CMD_RESET);
      expect_fade("jump fade", 1, 1, &tau0, t_trip, 0.2);
      a = expect_ack("reset while fading", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
      if (a != NULL) expect_has("reset while fading: reason", a->text, "fading");
    }
    /* another jump while latched: no second FAULT (one per code per latch) */
    g_enc[0] = 2000;
    expect_fade("jump fade", 150, 1, &tau0, t_trip, 0.2);
  }
  expect_u("a second jump while latched: no second FAULT", count(m0, ASN_FAULT), 0);
  expect_sample("latched", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_cmd);
  m0 = mark();
  {
    const uint16_t s = host_torque1(1.0f);
    step();
    a = expect_ack("torque while latched", m0, s, ASN_CMD_TORQUE, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("torque while latched: reason", a->text, "ENCODER_JUMP");
    expect_bits("refused: motor at zero", g_motor[0], 0.0f);
  }
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    expect_ack("reset after the fade", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
    expect_sample("after the reset", ASN_STATUS_STREAMING, s_cmd);
    expect_bits("after the reset: zero until a command", g_motor[0], 0.0f);
    expect_u("after the reset: state", g_state[0], ASN_STATE_OK);
  }
  s_cmd = host_torque1(1.5f);
  step();
  expect_bits("a command after the reset is applied", g_motor[0], 1.5f);
  expect_sample("applied after the reset", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED,
                s_cmd);
}

/* A NaN sensor. The HAL gives an encoder count (int32_t, asn_hal.h) and asn_device.c computes
 * the angle as position_offset_rad + count * 2 pi / counts: a count is always finite, so a
 * board has no way to report a failed or missing reading, and a real encoder fault cannot reach
 * FAULT SENSOR. The one way a NaN angle reaches the device's NaN-sensor path is a non-finite
 * offset in the board description (board_problem() does not check it): that path is tested
 * here, from the first tick, so it never recovers. (A NaN that came and went would not recover
 * either: the velocity low-pass keeps a NaN once it has taken one, and CMD_RESET is refused
 * for good; a HAL with a missing-reading path must restart the estimate.) */
static void test_nan_angle(void) {
  asn_board b = board_one();
  size_t m0;
  const cap *f, *a;
  uint64_t t_trip;
  g_test = "nan_angle";
  boot(&b);
  link_relaxed();
  const uint16_t s_cmd = host_torque1(2.0f);
  step();
  expect_bits("2 N m applied", g_motor[0], 2.0f);
  /* the encoder has no reading (ASN_ENCODER_NO_READING): NaN, FAULT SENSOR on its DOF, the
   * fade from 2 N m */
  m0 = mark();
  g_enc[0] = ASN_ENCODER_NO_READING;
  (void)host_empty(ASN_HEARTBEAT);
  step();
  t_trip = g_now;
  f = expect_fault("no reading", m0, ASN_WIRE_SENSOR, 0);
  if (f != NULL) expect_has("FAULT message", f->text, "NaN");
  expect_u("cause", g_cause[0], ASN_CAUSE_NONFINITE_SENSOR);
  expect_sample("no reading", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_cmd);
  expect_f("SAMPLE position NaN", (double)g_sample.m.u.sample.position_rad[0], (double)NAN, 0.0);
  {
    const double tau0 = 2.0;
    expect_fade("no reading: fade", 210, 1, &tau0, t_trip, 0.2);
  }
  expect_u("one FAULT in 0.2 s", count(m0, ASN_FAULT), 1);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    a = expect_ack("reset while NaN", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("reset while NaN: reason", a->text, "NaN");
  }
  /* the reading is back: two ticks restart the velocity estimate, then the reset is taken */
  g_enc[0] = 100;
  steps_fed(2);
  expect_f("SAMPLE position back", (double)g_sample.m.u.sample.position_rad[0],
           (double)(100.0f * (6.28318531f / (float)b.encoder_counts_per_rev[0])), 1e-6);
  expect_f("SAMPLE velocity finite again", (double)g_sample.m.u.sample.velocity_rad_s[0], 0.0, 0.0);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    expect_ack("reset once the reading is back", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  }
  /* a board whose encoder offset is not a number is refused as a board, not run */
  b = board_one();
  b.position_offset_rad[0] = NAN;
  boot(&b);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    a = expect_ack("NaN offset: reset", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("NaN offset: reason", a->text, "offset");
  }
}

/* A velocity drive (a stepper): a speed beyond its top speed is clamped to it, not a fault
 * (HELLO carries no speed limit, so the host cannot clamp); a NaN speed is refused and faults;
 * HELLO's torque limit is the actuator's torque, not the speed. */
static void test_velocity_drive(void) {
  asn_board b = board_one();
  size_t m0;
  float v;
  g_test = "velocity_drive";
  b.commands = ASN_COMMAND_VELOCITY;
  b.torque_limit_nm[0] = 87.4f;
  b.speed_limit_rad_s[0] = 0.5f;
  boot(&b);
  expect_f("HELLO torque limit: the actuator's", (double)g_log[0].m.u.hello.dofs[0].torque_limit_nm,
           (double)87.4f, 0.0);
  link_relaxed();
  m0 = mark();
  v = 0.25f;
  (void)host_cmd(ASN_CMD_VELOCITY, 1, &v);
  step();
  expect_bits("0.25 rad/s applied", g_motor[0], 0.25f);
  v = 3.0f;
  (void)host_cmd(ASN_CMD_VELOCITY, 1, &v);
  step();
  expect_bits("3 rad/s clamped to the top speed", g_motor[0], 0.5f);
  v = -3.0f;
  (void)host_cmd(ASN_CMD_VELOCITY, 1, &v);
  step();
  expect_bits("-3 rad/s clamped", g_motor[0], -0.5f);
  expect_u("beyond the top speed: no FAULT", count(m0, ASN_FAULT), 0);
  expect_u("beyond the top speed: no ACK", count(m0, ASN_ACK), 0);
  v = NAN;
  {
    const uint16_t s = host_cmd(ASN_CMD_VELOCITY, 1, &v);
    step();
    expect_ack("NaN speed", m0, s, ASN_CMD_VELOCITY, ASN_ACK_BAD_VALUE);
    expect_fault("NaN speed", m0, ASN_WIRE_OVER_TORQUE, 0);
  }
  /* a velocity board without a speed limit is refused as a board */
  b.speed_limit_rad_s[0] = 0.0f;
  boot(&b);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    const cap *a = expect_ack("no speed limit: reset", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("no speed limit: reason", a->text, "speed limit");
  }
}

static void test_bad_frames(void) {
  asn_board b = board_one();
  size_t m0;
  const cap *f;
  uint64_t t_trip;
  uint16_t s_cmd;
  g_test = "bad_frames";
  b.bad_frames_limit = 11u; /* 11 within one second fault: "more than 10" */
  boot(&b);
  /* before the link is up: each kind is dropped and counted, and never faults */
  for (int kind = BAD_CRC; kind <= BAD_LONG; kind++) {
    const uint32_t before = g_dev.counters.bad_frames;
    for (int k = 0; k < 5; k++) host_bad(kind);
    do step(); /* a poll reads at most 2048 bytes (asn_device.c): the 1 KB runs take three */
    while (g_hq_tail > g_hq_head);
    expect_u(nm("boot garbage: 5 counted, kind", kind), g_dev.counters.bad_frames - before, 5);
  }
  expect_u("boot garbage: nothing answered", g_nlog, 1); /* the HELLO */
  expect_u("boot garbage: no SAMPLE (link down)", g_n_samples, 0);
  expect_u("boot garbage: frames_in", g_dev.counters.frames_in, 0);
  /* the host comes (10 ms after the garbage): one bad frame now is the first since the link came
   * up, not the 26th (garbage at boot does not fault, asn_device.c) */
  m0 = mark();
  steps(9);
  link_relaxed();
  host_bad(BAD_CRC);
  step();
  expect_u("one bad frame after the link came up: no FAULT", count(m0, ASN_FAULT), 0);
  expect_sample("after boot garbage", ASN_STATUS_STREAMING, 0);
  steps_fed(1100); /* that window closes */
  s_cmd = host_torque1(3.0f);
  step();
  expect_bits("3 N m applied", g_motor[0], 3.0f);
  /* 10 within one second: 4 dropped, 3 of an unknown type (ACK UNSUPPORTED naming the code),
   * 3 with a malformed payload (ACK BAD_VALUE); all counted, none faults */
  m0 = mark();
  {
    static const uint8_t bad_payload[] = {2, 0x00, 0x00, 0x80, 0x3f}; /* n = 2, one float */
    uint16_t s_unknown[3], s_payload[3];
    const uint32_t before = g_dev.counters.bad_frames;
    for (int k = 0; k < 4; k++) host_bad(k % 2 ? BAD_CRC : BAD_VERSION);
    for (int k = 0; k < 3; k++) s_unknown[k] = host_raw(1, 0x7f, NULL, 0, 0);
    for (int k = 0; k < 3; k++)
      s_payload[k] = host_raw(1, ASN_CMD_TORQUE, bad_payload, sizeof bad_payload, 0);
    step();
    expect_u("10 bad frames counted", g_dev.counters.bad_frames - before, 10);
    expect_u("10 bad frames: no FAULT", count(m0, ASN_FAULT), 0);
    expect_u("10 bad frames: 6 ACKs", count(m0, ASN_ACK), 6);
    for (int k = 0; k < 3 && m0 + 5u < g_nlog; k++) {
      const cap *u = &g_log[m0 + (size_t)k], *p = &g_log[m0 + 3u + (size_t)k];
      expect_u(nm("unknown type: ACK seq", k), u->m.u.ack.seq, s_unknown[k]);
      expect_u(nm("unknown type: ACK type is the code received", k), u->m.u.ack.type, 0x7f);
      expect_u(nm("unknown type: ACK UNSUPPORTED", k), u->m.u.ack.status, ASN_ACK_UNSUPPORTED);
      expect_u(nm("malformed payload: ACK seq", k), p->m.u.ack.seq, s_payload[k]);
      expect_u(nm("malformed payload: ACK type", k), p->m.u.ack.type, ASN_CMD_TORQUE);
      expect_u(nm("malformed payload: ACK BAD_VALUE", k), p->m.u.ack.status, ASN_ACK_BAD_VALUE);
    }
    expect_bits("10 bad frames: torque kept", g_motor[0], 3.0f);
  }
  steps_fed(499);
  /* the 11th, 0.5 s later: more than 10 within 1 s, FAULT BAD_FRAMES (dof 255), the fade from
   * 3 N m begins when it arrived */
  m0 = mark();
  host_bad(BAD_COBS);
  step();
  t_trip = g_now;
  f = expect_fault("11th bad frame", m0, ASN_WIRE_BAD_FRAMES, 255);
  if (f != NULL) expect_has("FAULT message", f->text, "11");
  expect_sample("11th bad frame", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_cmd);
  expect_bits("trip tick output", g_motor[0], 3.0f);
  expect_u("trip tick cause", g_cause[0], ASN_CAUSE_BAD_FRAMES);
  {
    const double tau0 = 3.0;
    for (int k = 0; k < 30; k++) host_bad(BAD_CRC);
    expect_fade("bad frames fade", 210, 1, &tau0, t_trip, 0.2);
  }
  expect_u("more bad frames: still one FAULT", count(m0, ASN_FAULT), 1);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    expect_ack("reset", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  }
  /* the window: 10 bad, a second later 10 more (a new window), no FAULT; one more faults */
  steps_fed(1100);
  m0 = mark();
  for (int k = 0; k < 10; k++) host_bad(BAD_CRC);
  step();
  steps_fed(1000);
  for (int k = 0; k < 10; k++) host_bad(BAD_SHORT);
  step();
  expect_u("10 + 10 in two windows: no FAULT", count(m0, ASN_FAULT), 0);
  steps_fed(990);
  host_bad(BAD_LONG);
  step();
  expect_fault("11 in the second window", m0, ASN_WIRE_BAD_FRAMES, 255);
  /* the window slides: 1 bad frame, 6 at +0.9 s and 5 at +1.1 s are 11 within 0.2 s (a window
   * fixed at the first frame would hold 7, then 5, and miss them) */
  steps_fed(300);
  m0 = mark();
  {
    const uint16_t s = host_empty(ASN_CMD_RESET);
    step();
    expect_ack("reset before the sliding case", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  }
  steps_fed(1100);
  m0 = mark();
  host_bad(BAD_CRC);
  step();
  steps_fed(899);
  for (int k = 0; k < 6; k++) host_bad(BAD_CRC);
  step();
  steps_fed(199);
  for (int k = 0; k < 4; k++) host_bad(BAD_CRC);
  step();
  expect_u("10 within 0.2 s: no FAULT yet", count(m0, ASN_FAULT), 0);
  host_bad(BAD_CRC);
  step();
  expect_fault("11 within 0.2 s across a second's boundary", m0, ASN_WIRE_BAD_FRAMES, 255);
}

typedef struct {
  uint8_t key;
  float value;
  int ok;
} config_case;

/* CONFIG after an ACK: k = 4, keys ascending, the values of want (bit for bit). */
static void expect_config(const char *name, const cap *c, const float *want) {
  char what[120];
  if (c == NULL) {
    snprintf(what, sizeof what, "%s: CONFIG", name);
    expect(what, 0);
    return;
  }
  snprintf(what, sizeof what, "%s: CONFIG k", name);
  expect_u(what, c->m.u.config.k, 4);
  for (uint8_t j = 0; j < 4 && j < c->m.u.config.k; j++) {
    snprintf(what, sizeof what, "%s: CONFIG key %u", name, j);
    expect_u(what, c->m.u.config.key[j], (unsigned long)j + 1u);
    snprintf(what, sizeof what, "%s: CONFIG value of key %u", name, j + 1u);
    expect_bits(what, c->m.u.config.value[j], want[j]);
  }
}

static void test_config_set(void) {
  asn_board b = board_one();
  float model[4] = {1000.0f, 0.1f, 10.0f, 1.0f}; /* rate, timeout, torque limit, stream */
  const config_case cases[] = {
      {ASN_KEY_SAMPLE_RATE_HZ, 0.0f, 0},
      {ASN_KEY_SAMPLE_RATE_HZ, nextafterf(1.0f, 0.0f), 0}, /* the float below 1 */
      {ASN_KEY_SAMPLE_RATE_HZ, -5.0f, 0},
      {ASN_KEY_SAMPLE_RATE_HZ, 1.0f, 1},
      {ASN_KEY_SAMPLE_RATE_HZ, 10000.0f, 1},
      {ASN_KEY_SAMPLE_RATE_HZ, nextafterf(10000.0f, INFINITY), 0}, /* above the board's max */
      {ASN_KEY_SAMPLE_RATE_HZ, NAN, 0},
      {ASN_KEY_SAMPLE_RATE_HZ, INFINITY, 0},
      {ASN_KEY_SAMPLE_RATE_HZ, 1000.0f, 1},
      {ASN_KEY_HOST_TIMEOUT_S, 0.0f, 0},
      {ASN_KEY_HOST_TIMEOUT_S, -0.1f, 0},
      {ASN_KEY_HOST_TIMEOUT_S, nextafterf(0.005f, 0.0f), 0}, /* the float below 0.005 */
      {ASN_KEY_HOST_TIMEOUT_S, 0.005f, 1},
      {ASN_KEY_HOST_TIMEOUT_S, 10.0f, 1},
      {ASN_KEY_HOST_TIMEOUT_S, nextafterf(10.0f, INFINITY), 0}, /* the float above 10 */
      {ASN_KEY_HOST_TIMEOUT_S, 65.535f, 0},   /* the protocol's bound, beyond the device's */
      {ASN_KEY_HOST_TIMEOUT_S, NAN, 0},
      {ASN_KEY_HOST_TIMEOUT_S, -INFINITY, 0},
      {ASN_KEY_HOST_TIMEOUT_S, 10.0f, 1},
      {ASN_KEY_TORQUE_LIMIT_NM, 0.0f, 0},
      {ASN_KEY_TORQUE_LIMIT_NM, -1.0f, 0},
      {ASN_KEY_TORQUE_LIMIT_NM, 1e-30f, 1},
      {ASN_KEY_TORQUE_LIMIT_NM, 10.0f, 1},
      {ASN_KEY_TORQUE_LIMIT_NM, nextafterf(10.0f, INFINITY), 0}, /* above the actuator's 10 */
      {ASN_KEY_TORQUE_LIMIT_NM, 11.0f, 0},
      {ASN_KEY_TORQUE_LIMIT_NM, NAN, 0},
      {ASN_KEY_TORQUE_LIMIT_NM, INFINITY, 0},
      {ASN_KEY_TORQUE_LIMIT_NM, 4.0f, 1},
      {ASN_KEY_STREAM, 0.5f, 0},
      {ASN_KEY_STREAM, 2.0f, 0},
      {ASN_KEY_STREAM, -1.0f, 0},
      {ASN_KEY_STREAM, NAN, 0},
      {ASN_KEY_STREAM, 0.0f, 1},
      {ASN_KEY_STREAM, 1.0f, 1},
  };
  size_t m0;
  const cap *c, *a;
  g_test = "config_set";
  boot(&b);
  /* CONFIG_GET: a CONFIG alone, the defaults (rate and timeout as in HELLO) */
  m0 = mark();
  (void)host_empty(ASN_CONFIG_GET);
  step();
  expect_u("CONFIG_GET: no ACK", count(m0, ASN_ACK), 0);
  expect_u("CONFIG_GET: one CONFIG", count(m0, ASN_CONFIG), 1);
  expect_config("defaults", find(m0, ASN_CONFIG), model);
  /* one key at a time, each bound: ACK OK or BAD_VALUE (seq, type), then the read-back */
  for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
    const config_case *cc = &cases[k];
    uint16_t s;
    m0 = mark();
    s = host_config1(cc->key, cc->value);
    step();
    if (cc->ok) model[cc->key - 1u] = cc->value;
    a = expect_ack(nm("case", (long)k), m0, s, ASN_CONFIG_SET,
                   cc->ok ? ASN_ACK_OK : ASN_ACK_BAD_VALUE);
    expect_u(nm("case: two frames (ACK, CONFIG)", (long)k), g_nlog - m0, 2);
    if (a != NULL && g_nlog == m0 + 2u) {
      expect_u(nm("case: ACK first", (long)k), g_log[m0].m.type, ASN_ACK);
      expect_u(nm("case: CONFIG second", (long)k), g_log[m0 + 1u].m.type, ASN_CONFIG);
      if (cc->ok) expect_u(nm("case: OK has no reason", (long)k), strlen(a->text), 0);
      else expect(nm("case: BAD_VALUE has a reason", (long)k), strlen(a->text) > 0u);
    }
    expect_config(nm("case", (long)k), find(m0, ASN_CONFIG), model);
    steps_fed(2);
  }
  /* all or nothing: three good entries and a bad one change nothing */
  {
    const uint8_t keys[4] = {ASN_KEY_SAMPLE_RATE_HZ, ASN_KEY_HOST_TIMEOUT_S,
                             ASN_KEY_TORQUE_LIMIT_NM, ASN_KEY_STREAM};
    const float bad[4] = {200.0f, 0.5f, 3.0f, 2.0f}, two_bad[4] = {0.0f, 0.5f, 3.0f, 2.0f};
    const float good[4] = {200.0f, 0.5f, 3.0f, 0.0f};
    uint16_t s;
    m0 = mark();
    s = host_config_set(4, keys, bad);
    step();
    a = expect_ack("3 good + 1 bad", m0, s, ASN_CONFIG_SET, ASN_ACK_BAD_VALUE);
    if (a != NULL) expect_has("3 good + 1 bad: reason names STREAM", a->text, "STREAM");
    expect_config("3 good + 1 bad: nothing changed", find(m0, ASN_CONFIG), model);
    m0 = mark();
    s = host_config_set(4, keys, two_bad);
    step();
    a = expect_ack("2 good + 2 bad", m0, s, ASN_CONFIG_SET, ASN_ACK_BAD_VALUE);
    if (a != NULL) {
      expect_has("2 good + 2 bad: reason names the rate", a->text, "SAMPLE_RATE_HZ");
      expect_has("2 good + 2 bad: reason names STREAM", a->text, "STREAM");
    }
    expect_config("2 good + 2 bad: nothing changed", find(m0, ASN_CONFIG), model);
    m0 = mark();
    s = host_config_set(4, keys, good);
    step();
    expect_ack("4 good", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
    memcpy(model, good, sizeof model);
    expect_config("4 good: all applied", find(m0, ASN_CONFIG), model);
    /* in force: HELLO says so, and STREAM = 0 silences the SAMPLEs */
    m0 = mark();
    {
      const unsigned long n0 = g_n_samples;
      (void)host_empty(ASN_HELLO_REQUEST);
      steps(5);
      expect_u("STREAM 0: no SAMPLE", g_n_samples - n0, 0);
    }
    c = find(m0, ASN_HELLO);
    expect("HELLO_REQUEST: HELLO", c != NULL);
    if (c != NULL) {
      expect_u("HELLO rate in force", c->m.u.hello.rate_hz, 200);
      expect_u("HELLO host timeout in force", c->m.u.hello.host_timeout_ms, 500);
    }
    /* an empty CONFIG_SET: ACK OK and the read-back */
    m0 = mark();
    s = host_config_set(0, keys, good);
    step();
    expect_ack("k = 0", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
    expect_config("k = 0", find(m0, ASN_CONFIG), model);
  }
  /* a key the protocol does not have, and a key twice: the codec finds the payload malformed,
   * so the answer is ACK BAD_VALUE alone (no CONFIG: sect. 5's row for a malformed payload),
   * counted as a bad frame, and nothing changed */
  {
    static const uint8_t key5[] = {1, 5, 0x00, 0x00, 0x80, 0x3f};
    static const uint8_t twice[] = {2, 3, 0x00, 0x00, 0x80, 0x3f, 3, 0x00, 0x00, 0x00, 0x40};
    const uint32_t before = g_dev.counters.bad_frames;
    uint16_t s;
    m0 = mark();
    s = host_raw(1, ASN_CONFIG_SET, key5, sizeof key5, 0);
    step();
    expect_ack("key 5", m0, s, ASN_CONFIG_SET, ASN_ACK_BAD_VALUE);
    expect_u("key 5: no CONFIG", count(m0, ASN_CONFIG), 0);
    m0 = mark();
    s = host_raw(1, ASN_CONFIG_SET, twice, sizeof twice, 0);
    step();
    expect_ack("a key twice", m0, s, ASN_CONFIG_SET, ASN_ACK_BAD_VALUE);
    expect_u("a key twice: no CONFIG", count(m0, ASN_CONFIG), 0);
    expect_u("both counted as bad frames", g_dev.counters.bad_frames - before, 2);
    m0 = mark();
    (void)host_empty(ASN_CONFIG_GET);
    step();
    expect_config("after the malformed ones", find(m0, ASN_CONFIG), model);
  }
}

static void test_cmd_torque_refusals(void) {
  asn_board b = board_one();
  size_t m0;
  uint16_t s_ok, s;
  const cap *a, *f;
  uint64_t t_trip;
  g_test = "cmd_torque_refusals";
  boot(&b);
  link_relaxed();
  s_ok = host_torque1(2.0f);
  step();
  expect_bits("2 N m applied", g_motor[0], 2.0f);
  /* 1. the kind: CMD_VELOCITY and CMD_POSITION to a torque board, UNSUPPORTED, safe state at
   * once (zero, not a fade: no fault), ack_seq unchanged */
  m0 = mark();
  {
    const float v = 1.0f;
    s = host_cmd(ASN_CMD_VELOCITY, 1, &v);
    step();
    expect_ack("velocity", m0, s, ASN_CMD_VELOCITY, ASN_ACK_UNSUPPORTED);
    expect_bits("velocity refused: motor at zero", g_motor[0], 0.0f);
    expect_sample("velocity refused", ASN_STATUS_STREAMING, s_ok);
  }
  m0 = mark();
  {
    asn_message m;
    memset(&m, 0, sizeof m);
    m.type = ASN_CMD_POSITION;
    m.u.position.n = 1;
    m.u.position.position_rad[0] = 0.1f;
    m.u.position.speed_rad_s[0] = 1.0f;
    s = host_msg(&m);
    step();
    expect_ack("position", m0, s, ASN_CMD_POSITION, ASN_ACK_UNSUPPORTED);
  }
  m0 = mark();
  {
    const float v[2] = {NAN, NAN};
    s = host_cmd(ASN_CMD_VELOCITY, 2, v);
    step();
    expect_ack("velocity, 2 DOFs, NaN: the kind first", m0, s, ASN_CMD_VELOCITY,
               ASN_ACK_UNSUPPORTED);
    expect_u("velocity, 2 DOFs, NaN: no FAULT", count(m0, ASN_FAULT), 0);
  }
  /* 2. the DOF count: BAD_VALUE before any value is looked at */
  s_ok = host_torque1(2.0f);
  step();
  m0 = mark();
  s = host_torque2(1.0f, 1.0f);
  step();
  a = expect_ack("2 DOFs", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
  if (a != NULL) expect_has("2 DOFs: reason", a->text, "2 DOFs");
  expect_bits("2 DOFs: motor at zero", g_motor[0], 0.0f);
  expect_sample("2 DOFs refused", ASN_STATUS_STREAMING, s_ok);
  m0 = mark();
  s = host_torque2(NAN, 1e9f);
  step();
  expect_ack("2 DOFs of NaN", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
  expect_u("2 DOFs of NaN: no FAULT", count(m0, ASN_FAULT), 0);
  m0 = mark();
  s = host_cmd(ASN_CMD_TORQUE, 0, NULL);
  step();
  expect_ack("0 DOFs", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
  /* the limit in force: TORQUE_LIMIT_NM 4; 4 and the float above it (within rounding) apply,
   * clamped to 4 */
  m0 = mark();
  s = host_config1(ASN_KEY_TORQUE_LIMIT_NM, 4.0f);
  step();
  expect_ack("limit 4", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
  s_ok = host_torque1(4.0f);
  step();
  expect_bits("4 N m applied", g_motor[0], 4.0f);
  s_ok = host_torque1(nextafterf(4.0f, INFINITY));
  step();
  expect_bits("4 + 1 ulp: applied, clamped to 4", g_motor[0], 4.0f);
  expect_sample("4 + 1 ulp", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED, s_ok);
  s_ok = host_torque1(nextafterf(-4.0f, -INFINITY));
  step();
  expect_bits("-4 - 1 ulp: clamped to -4", g_motor[0], -4.0f);
  s_ok = host_torque1(3.0f);
  step();
  /* 4. beyond the limit in force: BAD_VALUE, then FAULT OVER_TORQUE (dof 0), fade from 3 */
  m0 = mark();
  s = host_torque1(4.01f);
  step();
  t_trip = g_now;
  a = expect_ack("4.01 N m", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
  if (a != NULL) expect_has("4.01 N m: reason", a->text, "beyond");
  f = expect_fault("4.01 N m", m0, ASN_WIRE_OVER_TORQUE, 0);
  expect("4.01 N m: ACK before FAULT", a != NULL && f != NULL && a < f);
  expect_sample("4.01 N m", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_ok);
  expect_bits("4.01 N m: trip tick output", g_motor[0], 3.0f);
  expect_u("4.01 N m: cause", g_cause[0], ASN_CAUSE_TORQUE_SATURATION);
  {
    const double tau0 = 3.0;
    expect_fade("over-torque fade", 20, 1, &tau0, t_trip, 0.2);
    /* 3. while latched: the kind and the count still come first; then REFUSED, also for a
     * NaN (no second FAULT); CMD_STOP is never refused */
    m0 = mark();
    {
      const float v = 1.0f;
      s = host_cmd(ASN_CMD_VELOCITY, 1, &v);
      expect_fade("over-torque fade", 1, 1, &tau0, t_trip, 0.2);
      expect_ack("latched: velocity", m0, s, ASN_CMD_VELOCITY, ASN_ACK_UNSUPPORTED);
    }
    m0 = mark();
    s = host_torque2(1.0f, 1.0f);
    expect_fade("over-torque fade", 1, 1, &tau0, t_trip, 0.2);
    expect_ack("latched: 2 DOFs", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
    m0 = mark();
    s = host_torque1(1.0f);
    expect_fade("over-torque fade", 1, 1, &tau0, t_trip, 0.2);
    a = expect_ack("latched: 1 N m", m0, s, ASN_CMD_TORQUE, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("latched: reason", a->text, "OVER_TORQUE");
    m0 = mark();
    s = host_torque1(NAN);
    expect_fade("over-torque fade", 1, 1, &tau0, t_trip, 0.2);
    expect_ack("latched: NaN", m0, s, ASN_CMD_TORQUE, ASN_ACK_REFUSED);
    expect_u("latched: NaN, no second FAULT", count(m0, ASN_FAULT), 0);
    m0 = mark();
    s = host_empty(ASN_CMD_STOP);
    expect_fade("over-torque fade", 1, 1, &tau0, t_trip, 0.2);
    expect_u("latched: CMD_STOP not answered", g_nlog - m0, 0);
    expect_sample("latched: CMD_STOP applied", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s);
    expect_fade("over-torque fade", 200, 1, &tau0, t_trip, 0.2);
  }
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  expect_ack("reset", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  /* NaN, +inf, -inf, -4.01: each BAD_VALUE and FAULT OVER_TORQUE, fading from 1 N m */
  {
    const float bad[4] = {NAN, INFINITY, -INFINITY, -4.01f};
    const char *why[4] = {"not a number", "not a number", "not a number", "beyond"};
    const uint8_t cause[4] = {ASN_CAUSE_NONFINITE_COMMAND, ASN_CAUSE_NONFINITE_COMMAND,
                              ASN_CAUSE_NONFINITE_COMMAND, ASN_CAUSE_TORQUE_SATURATION};
    for (int k = 0; k < 4; k++) {
      const double tau0 = 1.0;
      s_ok = host_torque1(1.0f);
      steps(3);
      expect_bits(nm("1 N m applied", k), g_motor[0], 1.0f);
      m0 = mark();
      s = host_torque1(bad[k]);
      step();
      t_trip = g_now;
      a = expect_ack(nm("bad torque", k), m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
      if (a != NULL) expect_has(nm("bad torque: reason", k), a->text, why[k]);
      expect_fault(nm("bad torque", k), m0, ASN_WIRE_OVER_TORQUE, 0);
      expect_u(nm("bad torque: cause", k), g_cause[0], cause[k]);
      expect_sample(nm("bad torque", k), ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_ok);
      expect_fade(nm("bad torque fade", k), 201, 1, &tau0, t_trip, 0.2);
      m0 = mark();
      s = host_empty(ASN_CMD_RESET);
      step();
      expect_ack(nm("bad torque: reset", k), m0, s, ASN_CMD_RESET, ASN_ACK_OK);
    }
  }
  /* a device with nothing latched answers CMD_RESET with ACK OK */
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  expect_ack("reset with nothing latched", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
}

/* i2t on the device: tau_c = 1 N m, Q = 0.5 N^2 m^2 s. E <- max(0, E + (tau_prev^2 - tau_c^2)
 * dt) each tick (asn_safety.h); at 3 N m E grows 8 N^2 m^2 per s, 0.008 a tick, so E > Q on the
 * 63rd tick after the first at 3 N m (0.504 > 0.5 > 0.496). The model here runs the same
 * recurrence in double on the outputs the motor was given: it predicts the trip, the heat of
 * the fade and the cooling (tau_c^2 dt a tick at zero torque), and the reset rule (refused while
 * E > Q/2) is tested 5 ticks either side of the predicted moment. */
static double g_e, g_prev; /* the model's E, N^2 m^2 s, and the output held since the last tick */

static void thermal_step(void) {
  step();
  g_e = fmax(0.0, g_e + (g_prev * g_prev - 1.0 * 1.0) * 0.001);
  g_prev = (double)g_motor[0];
}

static void test_thermal(void) {
  asn_board b = board_one();
  const double q = 0.5;
  size_t m0;
  uint16_t s;
  uint64_t t_trip = 0;
  int trip_k = -1, k_cool;
  const cap *f, *a;
  g_test = "thermal";
  b.thermal_continuous_nm = 1.0f;
  b.thermal_capacity_nm2s = 0.5f;
  boot(&b);
  link_relaxed();
  g_e = 0.0;
  g_prev = (double)g_motor[0];
  (void)host_torque1(3.0f);
  m0 = mark();
  for (int k = 0; k < 100 && trip_k < 0; k++) {
    if (k % 20 == 0) (void)host_empty(ASN_HEARTBEAT);
    thermal_step();
    if (count(m0, ASN_FAULT) > 0u) {
      trip_k = k;
      t_trip = g_now;
    } else {
      expect(nm("no trip while the model's E <= Q", k), g_e <= q);
      expect_bits(nm("3 N m until the trip", k), g_motor[0], 3.0f);
    }
  }
  expect_u("trip on the 63rd tick after the first at 3 N m", (unsigned long)trip_k, 63);
  expect("the model's E > Q at the trip", g_e > q);
  f = expect_fault("i2t", m0, ASN_WIRE_INTERNAL, 0);
  if (f != NULL) expect_has("FAULT message names i2t", f->text, "i2t");
  expect_u("cause", g_cause[0], ASN_CAUSE_THERMAL);
  expect_sample("i2t", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT,
                g_sample.m.u.sample.ack_seq);
  expect_bits("trip tick output", g_motor[0], 3.0f);
  /* the fade (E still grows while the output is above 1 N m); a reset half-way is refused */
  for (int k = 1; k <= 210; k++) {
    const double want = fade_of(3.0, g_now + g_period_us, t_trip, 0.2);
    size_t m1 = mark();
    s = 0;
    if (k % 20 == 0) (void)host_empty(ASN_HEARTBEAT);
    if (k == 100) s = host_empty(ASN_CMD_RESET);
    thermal_step();
    if (want == 0.0) expect_f(nm("i2t fade output", k), (double)g_motor[0], 0.0, 0.0);
    else expect_f(nm("i2t fade output", k), (double)g_motor[0], want, 3e-6);
    if (k == 100) {
      a = expect_ack("reset while fading", m1, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
      if (a != NULL) expect_has("reset while fading: reason", a->text, "fading");
    }
  }
  expect_u("one FAULT", count(m0, ASN_FAULT), 1);
  /* at zero torque: the first tick after which E <= Q/2 */
  k_cool = (int)ceil((g_e - q / 2.0) / 0.001);
  expect("the motor needs time to cool", k_cool > 20);
  for (int k = 0; k < k_cool - 5; k++) {
    if (k % 20 == 0) (void)host_empty(ASN_HEARTBEAT);
    thermal_step();
  }
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  thermal_step();
  a = expect_ack("reset 5 ticks before E <= Q/2", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
  if (a != NULL) expect_has("reset before cooling: reason", a->text, "cooled");
  expect_sample("not cooled", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT,
                g_sample.m.u.sample.ack_seq);
  for (int k = 0; k < 9; k++) thermal_step();
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  thermal_step();
  expect_ack("reset 5 ticks after E <= Q/2", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  expect_sample("cooled", ASN_STATUS_STREAMING, g_sample.m.u.sample.ack_seq);
  /* the heat is kept over the reset: 3 N m again trips after (Q - E) / 0.008 ticks */
  {
    int trip2 = -1;
    double want;
    (void)host_torque1(3.0f);
    thermal_step(); /* the first tick at 3 N m */
    want = ceil((q - g_e) / 0.008 + 1e-9);
    m0 = mark();
    for (int k = 1; k < 100 && trip2 < 0; k++) {
      thermal_step();
      if (count(m0, ASN_FAULT) > 0u) trip2 = k;
    }
    expect_f("second trip: as soon as the kept heat says", (double)trip2, want, 1.0);
    expect_fault("second trip: a new FAULT", m0, ASN_WIRE_INTERNAL, 0);
  }
}

/* count of the first tick at which angle offset + c * step passes max + margin, stepping by
 * inc counts a tick */
static int ticks_to_leave(double offset, double max, int inc) {
  const double step_rad = TWO_PI_D / 40000.0;
  int k = 0;
  while (offset + (double)(k * inc) * step_rad <= max + MARGIN_RAD_D) k++;
  return k;
}

static void test_two_dofs(void) {
  asn_board b = board_two();
  const double step_rad = TWO_PI_D / 40000.0;
  size_t m0;
  uint16_t s_ok, s;
  uint64_t t_trip;
  const cap *a;
  int leave, k;
  g_test = "two_dofs";
  boot(&b);
  link_relaxed();
  s_ok = host_torque2(6.0f, -4.0f);
  step();
  expect_bits("DOF 0 at 6 N m", g_motor[0], 6.0f);
  expect_bits("DOF 1 at -4 N m", g_motor[1], -4.0f);
  expect_u("SAMPLE n", g_sample.m.u.sample.n, 2);
  expect_f("SAMPLE DOF 1 position at its zero", (double)g_sample.m.u.sample.position_rad[1], 0.5,
           1e-7);
  expect_sample("both applied", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED, s_ok);
  /* part A: DOF 1 leaves its range plus the margin at 3.1 rad/s (20 counts a tick): FAULT
   * SENSOR dof 1 on that tick, and both DOFs fade from their own output */
  leave = ticks_to_leave(0.5, 1.0, 20);
  m0 = mark();
  for (k = 1; k < leave; k++) {
    if (k % 20 == 0) (void)host_empty(ASN_HEARTBEAT);
    g_enc[1] = 20 * k;
    step();
  }
  expect_u("no FAULT within the range", count(m0, ASN_FAULT), 0);
  expect_bits("DOF 0 kept", g_motor[0], 6.0f);
  expect_bits("DOF 1 kept", g_motor[1], -4.0f);
  expect_f("SAMPLE DOF 1 position", (double)g_sample.m.u.sample.position_rad[1],
           0.5 + (double)g_enc[1] * step_rad, 1e-6);
  g_enc[1] = 20 * leave;
  step();
  t_trip = g_now;
  expect_fault("DOF 1 out of range", m0, ASN_WIRE_SENSOR, 1);
  expect_u("DOF 0 tripped too", g_state[0], ASN_STATE_FAULT_FADING);
  expect_u("DOF 0 cause", g_cause[0], ASN_CAUSE_POSITION_LIMIT);
  expect_u("DOF 1 state", g_state[1], ASN_STATE_FAULT_FADING);
  expect_u("DOF 1 cause", g_cause[1], ASN_CAUSE_POSITION_LIMIT);
  expect_sample("DOF 1 out of range", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_ok);
  {
    const double tau0[2] = {6.0, -4.0};
    expect_bits("trip tick: DOF 0 output", g_motor[0], 6.0f);
    expect_bits("trip tick: DOF 1 output", g_motor[1], -4.0f);
    expect_fade("range fade", 50, 2, tau0, t_trip, 0.2);
    m0 = mark();
    s = host_empty(ASN_CMD_RESET);
    expect_fade("range fade", 1, 2, tau0, t_trip, 0.2);
    a = expect_ack("reset while fading", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("reset while fading: reason", a->text, "fading");
    expect_fade("range fade", 160, 2, tau0, t_trip, 0.2);
  }
  expect_u("one FAULT", count(m0, ASN_FAULT), 0);
  /* after the fade, DOF 1 still out: refused, naming the range and DOF 1 */
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  a = expect_ack("reset while out of range", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
  if (a != NULL) {
    expect_has("reset while out of range: reason", a->text, "range");
    expect_has("reset while out of range: the DOF", a->text, "DOF 1");
  }
  expect_sample("still latched", ASN_STATUS_STREAMING | ASN_STATUS_DEVICE_FAULT, s_ok);
  m0 = mark();
  s = host_torque2(1.0f, 1.0f);
  step();
  expect_ack("torque while out of range", m0, s, ASN_CMD_TORQUE, ASN_ACK_REFUSED);
  expect_bits("DOF 0 at zero", g_motor[0], 0.0f);
  expect_bits("DOF 1 at zero", g_motor[1], 0.0f);
  /* back into range (20 counts a tick, so no jump), then the reset succeeds */
  for (; g_enc[1] > 0; g_enc[1] -= 20) steps_fed(1);
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  expect_ack("reset back in range", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  expect_u("DOF 0 OK", g_state[0], ASN_STATE_OK);
  expect_u("DOF 1 OK", g_state[1], ASN_STATE_OK);
  expect_sample("reset", ASN_STATUS_STREAMING, s_ok);
  /* part B: each DOF's own limit is in force: 5.5 N m on DOF 1 (5 N m) is beyond it although
   * TORQUE_LIMIT_NM is 10: FAULT OVER_TORQUE dof 1, both fade */
  steps_fed(20);
  s_ok = host_torque2(1.0f, 2.0f);
  step();
  s_ok = host_torque2(-9.9f, 5.0f);
  step();
  expect_bits("B: DOF 0 at -9.9", g_motor[0], -9.9f);
  expect_bits("B: DOF 1 at its limit", g_motor[1], 5.0f);
  m0 = mark();
  s = host_torque2(4.0f, 5.5f);
  step();
  t_trip = g_now;
  a = expect_ack("B: 5.5 on DOF 1", m0, s, ASN_CMD_TORQUE, ASN_ACK_BAD_VALUE);
  if (a != NULL) expect_has("B: reason names DOF 1", a->text, "DOF 1");
  expect_fault("B: 5.5 on DOF 1", m0, ASN_WIRE_OVER_TORQUE, 1);
  {
    const double tau0[2] = {-9.9, 5.0};
    expect_bits("B: trip tick DOF 0", g_motor[0], -9.9f);
    expect_fade("B fade", 210, 2, tau0, t_trip, 0.2);
  }
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  expect_ack("B: reset", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  /* part C: an encoder jump on DOF 0 trips DOF 1 too */
  s_ok = host_torque2(2.0f, 3.0f);
  steps_fed(3);
  m0 = mark();
  g_enc[0] = 1000; /* 0.157 rad in 1 ms */
  step();
  t_trip = g_now;
  expect_fault("C: jump on DOF 0", m0, ASN_WIRE_ENCODER_JUMP, 0);
  expect_u("C: DOF 1 cause", g_cause[1], ASN_CAUSE_ENCODER_JUMP);
  {
    const double tau0[2] = {2.0, 3.0};
    expect_fade("C fade", 210, 2, tau0, t_trip, 0.2);
  }
}

static void test_host_timeout(void) {
  asn_board b = board_one();
  size_t m0, m_all;
  uint16_t s_cmd, s;
  uint64_t t_rx, t_trip;
  const cap *f, *a;
  unsigned long n0;
  g_test = "host_timeout";
  boot(&b);
  (void)host_empty(ASN_HEARTBEAT);
  step();
  m0 = mark();
  s = host_config1(ASN_KEY_HOST_TIMEOUT_S, 0.05f);
  step();
  expect_ack("timeout 0.05 s", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
  s_cmd = host_torque1(2.0f);
  step();
  t_rx = g_now;
  expect_bits("2 N m applied", g_motor[0], 2.0f);
  /* silence: nothing at 50 ms (not more than the timeout yet), FAULT HOST_TIMEOUT (dof 255)
   * on the tick after; the trip is dated t_rx + 50 ms + 1 us (asn_device.c) */
  m_all = mark();
  steps(50);
  expect_u("silent 50 ms: no FAULT", count(m_all, ASN_FAULT), 0);
  expect_bits("silent 50 ms: 2 N m kept", g_motor[0], 2.0f);
  expect_sample("silent 50 ms", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED, s_cmd);
  step();
  t_trip = t_rx + 50001u;
  f = expect_fault("silent 51 ms", m_all, ASN_WIRE_HOST_TIMEOUT, 255);
  if (f != NULL) expect_has("FAULT message names the timeout", f->text, "50 ms");
  expect_sample("silent 51 ms", ASN_STATUS_STREAMING | ASN_STATUS_HOST_TIMEOUT, s_cmd);
  expect_f("trip tick output", (double)g_motor[0], fade_of(2.0, g_now, t_trip, 0.2), 2e-6);
  expect_u("cause", g_cause[0], ASN_CAUSE_WATCHDOG);
  {
    const double tau0 = 2.0;
    expect_fade("timeout fade", 99, 1, &tau0, t_trip, 0.2);
    m0 = mark();
    s = host_empty(ASN_CMD_RESET);
    expect_fade("timeout fade", 1, 1, &tau0, t_trip, 0.2);
    a = expect_ack("reset while fading", m0, s, ASN_CMD_RESET, ASN_ACK_REFUSED);
    if (a != NULL) expect_has("reset while fading: reason", a->text, "fading");
    expect_sample("reset refused", ASN_STATUS_STREAMING | ASN_STATUS_HOST_TIMEOUT, s_cmd);
    expect_fade("timeout fade", 150, 1, &tau0, t_trip, 0.2);
  }
  /* still silent for 2 s: one FAULT in all, and the SAMPLEs go on, one a tick */
  n0 = g_n_samples;
  steps(2000);
  expect_u("2 s more: a SAMPLE each tick", g_n_samples - n0, 2000);
  expect_sample("latched", ASN_STATUS_STREAMING | ASN_STATUS_HOST_TIMEOUT, s_cmd);
  m0 = mark();
  s = host_torque1(1.0f);
  step();
  a = expect_ack("torque while latched", m0, s, ASN_CMD_TORQUE, ASN_ACK_REFUSED);
  if (a != NULL) expect_has("torque while latched: reason", a->text, "HOST_TIMEOUT");
  steps(500); /* silent again: no new latch */
  expect_u("one FAULT for the whole latch", count(m_all, ASN_FAULT), 1);
  expect_bits("motor at zero", g_motor[0], 0.0f);
  /* CMD_RESET: ACK OK, bit 0 clear, the timer restarted by the reset frame */
  m0 = mark();
  s = host_empty(ASN_CMD_RESET);
  step();
  t_rx = g_now;
  expect_ack("reset", m0, s, ASN_CMD_RESET, ASN_ACK_OK);
  expect_sample("after reset", ASN_STATUS_STREAMING, s_cmd);
  s_cmd = host_torque1(1.0f);
  step();
  t_rx = g_now;
  expect_sample("torque after reset", ASN_STATUS_STREAMING | ASN_STATUS_MOTORS_ENABLED, s_cmd);
  m0 = mark();
  steps(50);
  expect_u("after reset, silent 50 ms: no FAULT", count(m0, ASN_FAULT), 0);
  step();
  t_trip = t_rx + 50001u;
  expect_fault("a second silence: a new latch, a new FAULT", m0, ASN_WIRE_HOST_TIMEOUT, 255);
  {
    const double tau0 = 1.0;
    expect_fade("second timeout fade", 200, 1, &tau0, t_trip, 0.2);
  }
}

static void test_heartbeat(void) {
  asn_board b = board_one();
  size_t m0;
  uint16_t s;
  unsigned long n0;
  g_test = "heartbeat";
  boot(&b);
  link_relaxed();
  m0 = mark();
  s = host_config1(ASN_KEY_STREAM, 0.0f);
  step();
  expect_ack("stream 0", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
  /* 1 kHz: a HEARTBEAT every 1000 ticks, 1 s apart exactly; no SAMPLE */
  for (int pass = 0; pass < 2; pass++) {
    const unsigned long ticks = pass == 0 ? 3500u : 875u; /* 3.5 s at 1 kHz, then at 250 Hz */
    uint64_t last = 0;
    unsigned long beats;
    if (pass == 1) {
      m0 = mark();
      s = host_config1(ASN_KEY_SAMPLE_RATE_HZ, 250.0f);
      step();
      expect_ack("250 Hz", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
      g_period_us = 4000u;
    }
    n0 = g_n_samples;
    m0 = mark();
    for (unsigned long k = 0; k < ticks; k++) {
      if (k % 25u == 0u) (void)host_empty(ASN_HEARTBEAT);
      step();
    }
    beats = count(m0, ASN_HEARTBEAT);
    expect(nm("3 or 4 HEARTBEATs in 3.5 s, pass", pass), beats == 3u || beats == 4u);
    expect_u(nm("STREAM 0: no SAMPLE, pass", pass), g_n_samples - n0, 0);
    expect_u(nm("nothing else sent, pass", pass), g_nlog - m0, beats);
    for (size_t k = m0; k < g_nlog; k++) {
      if (g_log[k].m.type != ASN_HEARTBEAT) continue;
      if (last != 0u)
        expect_u(nm("HEARTBEATs 1 s apart, pass", pass),
                 (unsigned long)(g_log[k].m.time_us - last), 1000000u);
      else
        expect(nm("the first HEARTBEAT within 1 s, pass", pass),
               g_log[k].m.time_us - (g_now - ticks * g_period_us) <= 1000000u);
      last = g_log[k].m.time_us;
    }
  }
  /* STREAM 1 again: SAMPLEs, no HEARTBEAT */
  m0 = mark();
  s = host_config1(ASN_KEY_STREAM, 1.0f);
  step();
  expect_ack("stream 1", m0, s, ASN_CONFIG_SET, ASN_ACK_OK);
  n0 = g_n_samples;
  m0 = mark();
  steps_fed(500); /* 2 s at 250 Hz */
  expect_u("streaming: a SAMPLE each tick", g_n_samples - n0, 500);
  expect_u("streaming: no HEARTBEAT", count(m0, ASN_HEARTBEAT), 0);
}

int main(void) {
  test_boot_and_link();
  test_encoder_jump();
  test_nan_angle();
  test_velocity_drive();
  test_bad_frames();
  test_config_set();
  test_cmd_torque_refusals();
  test_thermal();
  test_two_dofs();
  test_host_timeout();
  test_heartbeat();
  g_test = "harness";
  expect_u("device frames all decode", g_out_bad, 0);
  expect_u("ACKs naming an unknown code (the 3 of bad_frames)", g_out_ack_unknown, 3);
  expect_u("device seq +1 per frame", g_seq_gaps, 0);
  expect_u("log not overflowed", g_log_overflow, 0);
  expect_u("host queue not overflowed", g_hq_overflow, 0);
  expect_u("no motor call beyond the DOFs", g_bad_dof_calls, 0);
  printf("test_device: %lu passed, %lu failed\n", g_pass, g_fail);
  return g_fail == 0u ? 0 : 1;
}
