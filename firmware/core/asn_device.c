/* The device application (asn_device.h): docs/protocol.md sect. 5 over the codec, the safety
 * state machine of each DOF and the board's HAL.
 *
 * It mirrors the choices of the Python emulator (src/asneeded/devices/emulator.py, module
 * docstring) where the protocol leaves them open, and departs from it where a real board must:
 *
 * - After reset: all motors at zero, nothing latched, the watchdog disarmed, STREAM = 1; the
 *   device sends one 0x00 and a HELLO from asn_device_init() (sect. 1). The link comes up with
 *   the host's first sound frame (CRC and version good): from then on SAMPLEs stream and the
 *   watchdog is armed.
 * - Every sound host frame feeds the watchdog, whatever its type, also one of an unknown type
 *   or with a malformed payload (sect. 5, Watchdog); those two are answered (ACK UNSUPPORTED,
 *   ACK BAD_VALUE) and, as in the emulator, also counted as bad frames.
 * - Bad frames: board->bad_frames_limit of them within one second (a sliding window: the
 *   emulator's 10) latch FAULT BAD_FRAMES (dof 255), once the link is up (garbage at boot,
 *   before any host spoke, is counted but does not fault).
 * - Motion commands: refused (and the motors go to the safe state until an accepted one) for a
 *   kind not in HELLO's commands (UNSUPPORTED), a DOF count other than HELLO's (BAD_VALUE), a
 *   latched fault (REFUSED), in this order (the emulator's); then a value that is NaN/inf or
 *   beyond the limit in force by more than float32 rounding (1e-6 relative, the emulator's) is
 *   refused with BAD_VALUE and latches FAULT OVER_TORQUE. A value within the limit is applied,
 *   clamped to it. Applied ones are confirmed by SAMPLE's ack_seq only.
 * - CMD_STOP: zero at once on every motor (not a fade: "zero torque now", sect. 4), motors
 *   disabled, ack_seq. It is never refused and does not need a reset.
 * - Faults: the device checks the host's silence each tick, and dates a host timeout when the
 *   silence passed HOST_TIMEOUT_S (last frame + timeout), not when the tick noticed it, so the
 *   motor is at zero on the first tick after last frame + host timeout + fade time. The DOF's
 *   safety (asn_safety.c) checks, per tick, the host's silence too (WATCHDOG), NaN sensors,
 *   the position range, the speed limit and i2t. The device adds ENCODER_JUMP
 *   (|delta angle| > jump_speed_rad_s * dt + 2 counts, the emulator's), OVER_TORQUE and
 *   BAD_FRAMES. Any fault trips every DOF (a fault of one joint stops the robot): the output
 *   fades linearly from its last value to zero over fade_time_s, then stays at zero. One
 *   FAULT frame is sent per wire code per latch (HOST_TIMEOUT with dof 255, the others with the
 *   DOF concerned or 255), and the status bit is set: bit 0 for WATCHDOG, bit 1 for the rest.
 * - The device's position check is the HELLO range widened by ASN_POSITION_MARGIN_RAD: the
 *   host supervises the range itself; an angle well beyond the mechanical stops is a broken
 *   encoder or a broken stop (FAULT SENSOR), not a patient at the end of the range.
 * - CMD_RESET: every DOF's asn_safety_reset(); the reset frame itself shows the host is back,
 *   so the safety judges the host's silence as ended (last_age_s = 0). ACK OK when nothing
 *   stays latched; ACK REFUSED naming the cause otherwise (a sensor still NaN, the joint out of
 *   range, a motor not cooled, or a fade still running: reset once it has reached zero). The
 *   motors stay at zero until the next accepted command.
 * - SAMPLE (each tick while the link is up and STREAM = 1), stamped with the tick's time (when
 *   the sensors were read): the angle from the encoder count, the velocity estimated from the
 *   count difference by a first-order low-pass of time constant ASN_VELOCITY_TAU_S (2 ticks at
 *   1 kHz). Once the angle stands still the estimate decays, a new value every tick, and is set
 *   to exactly 0 below ASN_VELOCITY_ZERO: it never repeats a non-zero value bit for bit while
 *   the angle is frozen, which the host takes for a stalled sensor (StallDetector). And the
 *   torque: the output this device applied when the board declares a torque sensor in HELLO
 *   (a current-controlled drive whose current follows its command), NaN otherwise, as sect. 4
 *   says for a device without one. A board that does not declare position or velocity sends
 *   NaN for it.
 * - A device that does not stream sends a HEARTBEAT once a second while the link is up.
 * - The loop (asn_device_run): tick k is due at t0 + k * period, the period 1 / rate_hz rounded
 *   to whole µs (a rate that does not divide 1e6 runs at most 0.5 µs per tick off). A tick
 *   served one period or more after its deadline counts late, and the deadlines passed
 *   meanwhile are missed (counted, not served: no burst of SAMPLEs); serial input is polled
 *   between ticks, and the board idles until the next deadline or input.
 *
 * Float arithmetic only (a board may have no double FPU); no libm; no dynamic allocation. The
 * frame buffers are static (one device per firmware).
 */
#include "asn_device.h"

#include <string.h>

#include "asn_float.h"
#include "asn_hal.h"


#define ASN_TWO_PI 6.28318531f
#define ASN_US_PER_S 1000000.0f
#define ASN_POSITION_MARGIN_RAD 0.0872665f /* 5 degrees beyond the HELLO range */
#define ASN_VELOCITY_TAU_S 0.002f          /* the velocity estimate's low-pass, s */
#define ASN_VELOCITY_ZERO 1e-6f            /* rad/s: a decayed estimate below this is 0 */
#define ASN_LIMIT_ROUNDING 1e-6f           /* relative: float32 rounding of a clamped command */
#define ASN_HOST_TIMEOUT_MIN_S 0.005f      /* CONFIG_SET bounds (the emulator's) */
#define ASN_HOST_TIMEOUT_MAX_S 10.0f
#define ASN_BAD_WINDOW_US 1000000u         /* the bad-frame window, 1 s */
#define ASN_POLL_BYTES 2048u               /* bytes read per poll at most (the loop must tick) */
#define ASN_TEXT_BYTES 160u                /* an ACK reason or a FAULT message */

/* The operator's texts (ACK reasons, FAULT messages): full sentences, or with ASN_TERSE_TEXT
 * a few words each, for a board whose string constants live in a small RAM (AVR). */
#ifdef ASN_TERSE_TEXT
#define TXT(full, terse) terse
#else
#define TXT(full, terse) full
#endif

#define ASN_BODY_BYTES (ASN_RX_BYTES > ASN_TX_BODY_BYTES ? ASN_RX_BYTES : ASN_TX_BODY_BYTES)

/* The decoded body (strings of a decoded message point into it) and the body of the frame
 * being sent: one buffer, since a frame is answered only after its fields were read. */
static uint8_t s_body[ASN_BODY_BYTES];
static uint8_t s_wire[ASN_MAX_ENCODED_BYTES(ASN_TX_BODY_BYTES) + 1u];
static asn_message s_in, s_out;
static const uint8_t s_wire_of[ASN_N_CAUSES] = ASN_WIRE_FAULT_TABLE;

/* ------------------------------------------------------------------ floats without libm */

static float clamp_f(float x, float lim) { return x > lim ? lim : (x < -lim ? -lim : x); }

/* ------------------------------------------------------------------ operator texts */

typedef struct {
  char s[ASN_TEXT_BYTES];
  size_t n;
} text;

static void t_init(text *t) { t->n = 0; }

static void t_str(text *t, const char *s) {
  while (*s != '\0' && t->n < sizeof t->s) t->s[t->n++] = *s++;
}

static void t_uint(text *t, uint32_t v) {
  char digits[10];
  int k = 0;
  do {
    digits[k++] = (char)('0' + (int)(v % 10u));
    v /= 10u;
  } while (v != 0u && k < 10);
  while (k > 0 && t->n < sizeof t->s) t->s[t->n++] = digits[--k];
}

/* v with up to three decimals, trailing zeros dropped (0.25, -1.5, 10). */
static void t_num(text *t, float v) {
  uint32_t whole, milli;
  if (asn_is_nan(v)) {
    t_str(t, "NaN");
    return;
  }
  if (v < 0.0f) {
    t_str(t, "-");
    v = -v;
  }
  if (!asn_is_finite(v) || v >= 4.0e9f) {
    t_str(t, asn_is_finite(v) ? "4e9+" : "inf");
    return;
  }
  whole = (uint32_t)v;
  milli = (uint32_t)((v - (float)whole) * 1000.0f + 0.5f);
  if (milli >= 1000u) {
    whole += 1u;
    milli -= 1000u;
  }
  t_uint(t, whole);
  if (milli != 0u) {
    char d[3];
    int k = 3;
    d[0] = (char)('0' + (int)(milli / 100u));
    d[1] = (char)('0' + (int)(milli / 10u % 10u));
    d[2] = (char)('0' + (int)(milli % 10u));
    while (k > 0 && d[k - 1] == '0') k--;
    t_str(t, ".");
    for (int i = 0; i < k && t->n < sizeof t->s; i++) t->s[t->n++] = d[i];
  }
}

static asn_str t_wire(const text *t) {
  asn_str s;
  s.p = (const uint8_t *)t->s;
  s.len = (uint8_t)(t->n > 255u ? 255u : t->n);
  return s;
}

static asn_str c_wire(const char *c) {
  asn_str s;
  size_t n = strlen(c);
  s.p = (const uint8_t *)c;
  s.len = (uint8_t)(n > 255u ? 255u : n);
  return s;
}

static const char *wire_fault_name(uint8_t code) {
  switch (code) {
    case ASN_WIRE_HOST_TIMEOUT: return "HOST_TIMEOUT";
    case ASN_WIRE_SENSOR: return "SENSOR";
    case ASN_WIRE_ENCODER_JUMP: return "ENCODER_JUMP";
    case ASN_WIRE_OVER_TORQUE: return "OVER_TORQUE";
    case ASN_WIRE_BAD_FRAMES: return "BAD_FRAMES";
    default: return "INTERNAL";
  }
}

/* What keeps a fault latched, for an ACK REFUSED of CMD_RESET. */
static const char *persisting(int cause) {
  switch (cause) {
    case ASN_CAUSE_POSITION_LIMIT: return TXT("the joint is out of its range", "range");
    case ASN_CAUSE_VELOCITY_LIMIT: return TXT("the joint moves faster than its limit", "speed");
    case ASN_CAUSE_TORQUE_SATURATION: return TXT("the command is beyond the torque limit", "limit");
    case ASN_CAUSE_NONFINITE_COMMAND: return TXT("the command is not finite", "NaN cmd");
    case ASN_CAUSE_NONFINITE_SENSOR: return TXT("a sensor still reads NaN", "NaN sensor");
    case ASN_CAUSE_WATCHDOG: return TXT("the host is silent", "host silent");
    case ASN_CAUSE_THERMAL:
      return TXT("the motor has not cooled (i2t above half its capacity)", "not cooled");
    default: return TXT("the fault persists", "persists");
  }
}

static const char *type_name(uint8_t type) {
  switch (type) {
    case ASN_HELLO: return "HELLO";
    case ASN_HELLO_REQUEST: return "HELLO_REQUEST";
    case ASN_CONFIG_SET: return "CONFIG_SET";
    case ASN_CONFIG_GET: return "CONFIG_GET";
    case ASN_CONFIG: return "CONFIG";
    case ASN_CMD_TORQUE: return "CMD_TORQUE";
    case ASN_CMD_POSITION: return "CMD_POSITION";
    case ASN_CMD_VELOCITY: return "CMD_VELOCITY";
    case ASN_CMD_STOP: return "CMD_STOP";
    case ASN_CMD_RESET: return "CMD_RESET";
    case ASN_SAMPLE: return "SAMPLE";
    case ASN_HEARTBEAT: return "HEARTBEAT";
    case ASN_FAULT: return "FAULT";
    case ASN_ACK: return "ACK";
    case ASN_TRIAL: return "TRIAL";
    case ASN_CURSOR: return "CURSOR";
    case ASN_PATIENT: return "PATIENT";
    default: return TXT("an unknown type", "?");
  }
}

/* ------------------------------------------------------------------ small helpers */

static uint8_t n_dofs(const asn_device *d) {
  uint8_t n = d->board->n_dofs;
  if (n < 1u) return 1u;
  return n > ASN_MAX_DOFS ? (uint8_t)ASN_MAX_DOFS : n;
}

static uint64_t period_us(const asn_device *d) {
  float p = ASN_US_PER_S / d->rate_hz + 0.5f; /* rounded to whole µs (rate error < 0.5 µs/tick) */
  return p < 1.0f ? 1u : (uint64_t)p;
}

static uint64_t host_timeout_us(const asn_device *d) {
  return (uint64_t)(d->host_timeout_s * ASN_US_PER_S + 0.5f);
}

/* The torque limit in force of DOF i: TORQUE_LIMIT_NM, at most the DOF's own (sect. 4). */
/* The limit of DOF i's command in its unit: a torque drive's torque (N·m, the smaller of
 * TORQUE_LIMIT_NM and the actuator's), a velocity drive's top speed (rad/s). */
static float limit_in_force(const asn_device *d, uint8_t i) {
  float own = d->board->torque_limit_nm[i];
  if (!(d->board->commands & ASN_COMMAND_TORQUE)) return d->board->speed_limit_rad_s[i];
  return d->torque_limit_nm < own ? d->torque_limit_nm : own;
}

static uint8_t latched(const asn_device *d) {
  return (uint8_t)(d->host_timeout_latched || d->device_fault_latched);
}

/* The safe state (sect. 5): zero on every motor until an accepted motion command. */
static void safe_state(asn_device *d) {
  for (uint8_t i = 0; i < ASN_MAX_DOFS; i++) d->command[i] = 0.0f;
  d->motors_enabled = 0;
}

static void set_limits(asn_device *d) {
  const asn_board *b = d->board;
  for (uint8_t i = 0; i < n_dofs(d); i++) {
    asn_limits *l = &d->limits[i];
    l->position_min_rad = b->position_min_rad[i] - ASN_POSITION_MARGIN_RAD;
    l->position_max_rad = b->position_max_rad[i] + ASN_POSITION_MARGIN_RAD;
    l->velocity_max_rad_s = b->velocity_max_rad_s[i];
    l->torque_max_nm = limit_in_force(d, i);
    l->fade_time_s = b->fade_time_s;
    l->watchdog_timeout_s = d->host_timeout_s;
    l->saturation_fault_s = 0.0f; /* the device refuses an over-limit command at once */
    l->thermal_continuous_nm = b->thermal_continuous_nm;
    l->thermal_capacity_nm2s = b->thermal_capacity_nm2s;
  }
}

/* 0 when the board's description and every DOF's limits are sound, else a reason. */
static const char *board_problem(const asn_device *d) {
  const asn_board *b = d->board;
  if (b->n_dofs < 1u || b->n_dofs > ASN_MAX_DOFS)
    return TXT("the board's DOF count is out of range", "bad board");
  if (!(b->rate_hz >= 1u && b->rate_hz <= b->max_rate_hz))
    return TXT("the board's rate is out of range", "bad board");
  if (b->bad_frames_limit < 1u || b->bad_frames_limit > ASN_BAD_FRAMES_MAX)
    return TXT("the board's bad-frame limit is out of range", "bad board");
  for (uint8_t i = 0; i < n_dofs(d); i++) {
    if (!(b->commands & ASN_COMMAND_TORQUE) && !(b->speed_limit_rad_s[i] > 0.0f))
      return TXT("the board's speed limit is not > 0", "bad board");
    if (asn_limits_check(&d->limits[i]) != 0)
      return TXT("the board's limits are not valid", "bad board");
    if (b->encoder_counts_per_rev[i] == 0u)
      return TXT("the board's encoder has 0 counts", "bad board");
    if (!asn_is_finite(b->position_offset_rad[i]))
      return TXT("the board's encoder offset is not finite", "bad board");
  }
  return NULL;
}

/* ------------------------------------------------------------------ sending */

static void send(asn_device *d, asn_message *m, uint64_t t_us) {
  size_t n;
  m->seq = d->tx_seq;
  m->time_us = t_us;
  n = asn_encode(m, s_body, sizeof s_body, s_wire, sizeof s_wire);
  if (n == 0u) return; /* cannot be encoded (a bad board string): nothing is sent */
  d->tx_seq++;         /* sect. 3: +1 for every frame sent, wrapping */
  asn_hal_serial_write(s_wire, n);
  d->counters.frames_out++;
}

static asn_message *new_msg(uint8_t type) {
  memset(&s_out, 0, sizeof s_out);
  s_out.type = type;
  return &s_out;
}

static void send_hello(asn_device *d, uint64_t now) {
  const asn_board *b = d->board;
  asn_message *m = new_msg(ASN_HELLO);
  float ms = d->host_timeout_s * 1000.0f + 0.5f;
  m->u.hello.rate_hz = (uint16_t)(d->rate_hz + 0.5f);
  m->u.hello.host_timeout_ms = (uint16_t)(ms > 65535.0f ? 65535.0f : ms);
  m->u.hello.sensors = b->sensors;
  m->u.hello.commands = b->commands;
  m->u.hello.name = c_wire(b->name);
  m->u.hello.firmware = c_wire(b->firmware);
  m->u.hello.n = n_dofs(d);
  for (uint8_t i = 0; i < m->u.hello.n; i++) {
    asn_hello_dof *h = &m->u.hello.dofs[i];
    h->name = c_wire(b->dof_name[i]);
    h->torque_limit_nm = b->torque_limit_nm[i];
    h->position_min_rad = b->position_min_rad[i];
    h->position_max_rad = b->position_max_rad[i];
    h->encoder_counts_per_rev = b->encoder_counts_per_rev[i];
  }
  send(d, m, now);
}

static void send_config(asn_device *d, uint64_t now) {
  asn_message *m = new_msg(ASN_CONFIG); /* every key, ascending (sect. 4) */
  m->u.config.k = 4;
  m->u.config.key[0] = ASN_KEY_SAMPLE_RATE_HZ;
  m->u.config.value[0] = d->rate_hz;
  m->u.config.key[1] = ASN_KEY_HOST_TIMEOUT_S;
  m->u.config.value[1] = d->host_timeout_s;
  m->u.config.key[2] = ASN_KEY_TORQUE_LIMIT_NM;
  m->u.config.value[2] = d->torque_limit_nm;
  m->u.config.key[3] = ASN_KEY_STREAM;
  m->u.config.value[3] = d->stream ? 1.0f : 0.0f;
  send(d, m, now);
}

static void send_ack(asn_device *d, uint64_t now, uint16_t seq, uint8_t type, uint8_t status,
                     const text *reason) {
  asn_message *m = new_msg(ASN_ACK);
  m->u.ack.seq = seq;
  m->u.ack.type = type;
  m->u.ack.status = status;
  if (reason != NULL) m->u.ack.reason = t_wire(reason);
  send(d, m, now);
}

static void send_fault(asn_device *d, uint64_t now, uint8_t code, uint8_t dof, const text *msg) {
  asn_message *m = new_msg(ASN_FAULT);
  m->u.fault.code = code;
  m->u.fault.dof = dof;
  m->u.fault.message = t_wire(msg);
  send(d, m, now);
}

static uint32_t status_bits(const asn_device *d) { /* SAMPLE status, sect. 4 */
  uint32_t s = 0;
  if (d->host_timeout_latched) s |= ASN_STATUS_HOST_TIMEOUT;
  if (d->device_fault_latched) s |= ASN_STATUS_DEVICE_FAULT;
  if (d->stream) s |= ASN_STATUS_STREAMING;
  if (d->motors_enabled && !latched(d)) s |= ASN_STATUS_MOTORS_ENABLED;
  return s;
}

static void send_sample(asn_device *d, uint64_t t_us) {
  const uint8_t sensors = d->board->sensors;
  asn_message *m = new_msg(ASN_SAMPLE);
  m->u.sample.ack_seq = d->ack_seq;
  m->u.sample.status = status_bits(d);
  m->u.sample.n = n_dofs(d);
  for (uint8_t i = 0; i < m->u.sample.n; i++) {
    m->u.sample.position_rad[i] = (sensors & ASN_SENSOR_POSITION) ? d->pos[i] : asn_nan_f();
    m->u.sample.velocity_rad_s[i] = (sensors & ASN_SENSOR_VELOCITY) ? d->vel[i] : asn_nan_f();
    m->u.sample.torque_nm[i] = (sensors & ASN_SENSOR_TORQUE) ? d->out[i] : asn_nan_f();
  }
  send(d, m, t_us);
}

/* ------------------------------------------------------------------ faults */

/* Latch a fault (sect. 5): the safe state, every DOF's safety tripped at t_us (each fades
 * from its last output), the status bit, and one FAULT per wire code until a reset clears
 * it. */
static void latch(asn_device *d, uint64_t t_us, uint8_t cause, uint8_t dof, const text *msg) {
  uint8_t code = cause < ASN_N_CAUSES ? s_wire_of[cause] : (uint8_t)ASN_WIRE_INTERNAL;
  uint8_t bit = (uint8_t)(1u << code); /* codes 1-6: bits 1-6 */
  if (cause == ASN_CAUSE_WATCHDOG) d->host_timeout_latched = 1;
  else d->device_fault_latched = 1;
  safe_state(d);
  for (uint8_t i = 0; i < n_dofs(d); i++) (void)asn_safety_trip(&d->safety[i], t_us, cause);
  if (!(d->fault_sent & bit)) {
    d->fault_sent |= bit;
    send_fault(d, asn_hal_micros(), code, dof, msg); /* time_us: when it is sent */
  }
}

/* The operator's message of a safety trip found by asn_safety_tick(). */
static void describe(text *t, const asn_device *d, uint8_t cause, const asn_event *ev) {
  t_init(t);
  switch (cause) {
    case ASN_CAUSE_WATCHDOG:
      t_str(t, TXT("no frame from the host for ", "host silent "));
      t_uint(t, (uint32_t)(d->host_timeout_s * 1000.0f + 0.5f));
      t_str(t, TXT(" ms: safe torque until CMD_RESET", " ms"));
      return;
    case ASN_CAUSE_NONFINITE_SENSOR:
      t_str(t, TXT("a sensor reads NaN or infinity", "NaN sensor"));
      return;
    case ASN_CAUSE_POSITION_LIMIT:
      t_str(t, "angle ");
      t_num(t, ev->value);
      t_str(t, TXT(" rad beyond the device's limit ", " > "));
      t_num(t, ev->limit);
      t_str(t, " rad");
      return;
    case ASN_CAUSE_VELOCITY_LIMIT:
      t_str(t, "speed ");
      t_num(t, ev->value);
      t_str(t, TXT(" rad/s beyond the device's limit ", " > "));
      t_num(t, ev->limit);
      t_str(t, " rad/s");
      return;
    case ASN_CAUSE_THERMAL:
      t_str(t, TXT("motor too hot: i2t heat ", "i2t "));
      t_num(t, ev->value);
      t_str(t, " beyond ");
      t_num(t, ev->limit);
      t_str(t, " N2m2s");
      return;
    default:
      t_str(t, "command ");
      t_num(t, ev->value);
      t_str(t, TXT(" beyond the limit in force", " > limit"));
      return;
  }
}

/* A frame the device drops (sect. 2 checks 1-4, an over-long run; also, as in the emulator,
 * one it answers as unknown or malformed): counted; too many within a second fault. */
static void bad_frame(asn_device *d, uint64_t now) {
  d->counters.bad_frames++;
  if (!d->link_up) return; /* garbage at boot, before any host spoke: counted, not in the window */
  /* a sliding window: the last bad_frames_limit bad frames, the oldest at bad_next once full */
  const uint8_t limit = d->board->bad_frames_limit;
  if (limit < 1u || limit > ASN_BAD_FRAMES_MAX) return; /* a bad board: board_problem() says so */
  d->bad_times_us[d->bad_next] = now;
  d->bad_next = (uint8_t)((d->bad_next + 1u) % limit);
  if (d->bad_count < limit) d->bad_count++;
  /* the oldest of the last `limit` bad frames (the slot written next) within 1 s: fault */
  if (d->bad_count == limit && now - d->bad_times_us[d->bad_next] < ASN_BAD_WINDOW_US) {
    text t;
    t_init(&t);
    t_uint(&t, limit);
    t_str(&t, TXT(" malformed frames from the host within 1 s: safe torque until CMD_RESET",
                  " bad frames in 1 s"));
    latch(d, now, ASN_CAUSE_BAD_FRAMES, 255u, &t);
  }
}

/* ------------------------------------------------------------------ the host's frames */

static void on_config_set(asn_device *d, uint64_t now, const asn_message *m) {
  const asn_board *b = d->board;
  float rate = d->rate_hz, timeout = d->host_timeout_s, limit = d->torque_limit_nm;
  float actuator = 0.0f;
  uint8_t stream = d->stream, status = ASN_ACK_OK;
  text why;
  t_init(&why);
  for (uint8_t i = 0; i < n_dofs(d); i++)
    if (b->torque_limit_nm[i] > actuator) actuator = b->torque_limit_nm[i];
  /* all or nothing: check every entry, then apply (sect. 4, CONFIG_SET); the bounds are
   * float32 values, as the entries travel */
  for (uint8_t j = 0; j < m->u.config.k && j < ASN_MAX_CONFIG_ENTRIES; j++) {
    const float v = m->u.config.value[j];
    const int finite = asn_is_finite(v);
    const char *bad = NULL;
    switch (m->u.config.key[j]) {
      case ASN_KEY_SAMPLE_RATE_HZ:
        if (finite && v >= 1.0f && v <= (float)b->max_rate_hz) rate = v;
        else bad = TXT("SAMPLE_RATE_HZ must be from 1 Hz to the board's maximum", "rate");
        break;
      case ASN_KEY_HOST_TIMEOUT_S:
        if (finite && v >= ASN_HOST_TIMEOUT_MIN_S && v <= ASN_HOST_TIMEOUT_MAX_S) timeout = v;
        else bad = TXT("HOST_TIMEOUT_S must be from 0.005 to 10 s", "timeout");
        break;
      case ASN_KEY_TORQUE_LIMIT_NM:
        if (finite && v > 0.0f && v <= actuator) limit = v;
        else
          bad = TXT("TORQUE_LIMIT_NM must be > 0 and at most the actuator's limit", "torque limit");
        break;
      case ASN_KEY_STREAM:
        if (v == 0.0f || v == 1.0f) stream = (uint8_t)(v == 1.0f);
        else bad = TXT("STREAM must be 0 or 1", "stream");
        break;
      default: /* the codec refuses unknown keys; a key this device lacks */
        bad = TXT("a key this device does not implement", "key");
        status = ASN_ACK_UNSUPPORTED;
        break;
    }
    if (bad != NULL) {
      if (status == ASN_ACK_OK) status = ASN_ACK_BAD_VALUE;
      if (why.n > 0u) t_str(&why, "; ");
      t_str(&why, bad);
      t_str(&why, ", got ");
      t_num(&why, v);
    }
  }
  if (status != ASN_ACK_OK) {
    t_str(&why, TXT(" (nothing changed)", ""));
    send_ack(d, now, m->seq, m->type, status, &why);
  } else {
    if (rate != d->rate_hz) {
      d->rate_hz = rate;
      d->next_tick_us = now + period_us(d); /* the new period from now on */
    }
    d->host_timeout_s = timeout;
    d->torque_limit_nm = limit;
    d->stream = stream;
    set_limits(d);
    for (uint8_t i = 0; i < n_dofs(d); i++)
      d->command[i] = clamp_f(d->command[i], limit_in_force(d, i));
    send_ack(d, now, m->seq, m->type, ASN_ACK_OK, NULL);
  }
  send_config(d, now); /* the read-back, in every case */
}

static void name_latches(text *t, const asn_device *d) {
  uint8_t first = 1;
  for (uint8_t code = ASN_WIRE_HOST_TIMEOUT; code <= ASN_WIRE_INTERNAL; code++) {
    if (!(d->fault_sent & (1u << code))) continue;
    if (!first) t_str(t, ", ");
    t_str(t, wire_fault_name(code));
    first = 0;
  }
  if (first) t_str(t, "a fault");
}

/* CMD_TORQUE (a torque board) or CMD_VELOCITY (a velocity board): sect. 5. */
static void on_motion(asn_device *d, uint64_t now, const asn_message *m, uint8_t kind_bit) {
  const int torque = m->type == ASN_CMD_TORQUE;
  const char *what = torque ? "torque" : "speed";
  const char *unit = torque ? " Nm" : " rad/s";
  const uint8_t n = n_dofs(d);
  text t;
  t_init(&t);
  if (!(d->board->commands & kind_bit)) {
    safe_state(d);
    if (d->board->commands & ASN_COMMAND_TORQUE)
      t_str(&t, TXT("this device takes torque commands only", "torque only"));
    else
      t_str(&t, TXT("this device takes velocity commands only", "velocity only"));
    send_ack(d, now, m->seq, m->type, ASN_ACK_UNSUPPORTED, &t);
    return;
  }
  if (m->u.cmd.n != n) {
    safe_state(d);
    t_str(&t, type_name(m->type));
    t_str(&t, " for ");
    t_uint(&t, m->u.cmd.n);
    t_str(&t, TXT(" DOFs; this device has ", " DOFs, not "));
    t_uint(&t, n);
    send_ack(d, now, m->seq, m->type, ASN_ACK_BAD_VALUE, &t);
    return;
  }
  if (latched(d)) {
    safe_state(d);
    t_str(&t, TXT("safe torque: ", ""));
    name_latches(&t, d);
    t_str(&t, TXT(" latched; send CMD_RESET", " latched"));
    send_ack(d, now, m->seq, m->type, ASN_ACK_REFUSED, &t);
    return;
  }
  for (uint8_t i = 0; i < n; i++) {
    const float v = m->u.cmd.value[i], lim = limit_in_force(d, i);
    /* a speed beyond a stepper's top speed is clamped to it (the host does not know it: HELLO
     * carries no speed limit); a torque beyond the limit means a broken host */
    if (asn_is_finite(v) && (!torque || !(asn_abs_f(v) > lim + lim * ASN_LIMIT_ROUNDING))) continue;
    /* a host that sends this is broken: zero is the only safe answer (sect. 5) */
    t_str(&t, what);
    t_str(&t, " ");
    t_num(&t, v);
    t_str(&t, unit);
    if (asn_is_finite(v)) {
      t_str(&t, TXT(" is beyond the limit of ", " > "));
      t_num(&t, lim);
      t_str(&t, unit);
    } else {
      t_str(&t, TXT(" is not a number", " NaN"));
    }
    t_str(&t, " (DOF ");
    t_uint(&t, i);
    t_str(&t, TXT("): safe torque until CMD_RESET", ")"));
    safe_state(d);
    send_ack(d, now, m->seq, m->type, ASN_ACK_BAD_VALUE, &t);
    latch(d, now, asn_is_finite(v) ? (uint8_t)ASN_CAUSE_TORQUE_SATURATION
                               : (uint8_t)ASN_CAUSE_NONFINITE_COMMAND, i, &t);
    return;
  }
  for (uint8_t i = 0; i < n; i++) d->command[i] = clamp_f(m->u.cmd.value[i], limit_in_force(d, i));
  d->motors_enabled = 1;
  d->ack_seq = m->seq; /* applied: confirmed by SAMPLE's ack_seq, no ACK */
}

static void on_reset(asn_device *d, uint64_t now, const asn_message *m) {
  const uint8_t n = n_dofs(d);
  const char *board = board_problem(d);
  int fading = 0, cause = ASN_CAUSE_NONE;
  uint8_t cause_dof = 0, ht = 0, df = 0;
  text t;
  t_init(&t);
  safe_state(d); /* the motors stay at zero until the next accepted command */
  for (uint8_t i = 0; i < n; i++) {
    int r;
    d->safety[i].last_age_s = 0.0f; /* this frame: the host is back */
    r = asn_safety_reset(&d->safety[i], &d->limits[i]);
    if (r < 0) fading = 1;
    else if (r != ASN_CAUSE_NONE && cause == ASN_CAUSE_NONE) {
      cause = r;
      cause_dof = i;
    }
  }
  /* what stays latched: the units that did not reset (sect. 5: a reset clears the latched
   * faults whose cause is gone) */
  for (uint8_t i = 0; i < n; i++) {
    if (d->safety[i].state == ASN_STATE_OK) continue;
    if (d->safety[i].cause == ASN_CAUSE_WATCHDOG) ht = 1;
    else df = 1;
  }
  if (board != NULL) df = 1;
  d->host_timeout_latched = ht;
  d->device_fault_latched = df;
  if (!ht) d->fault_sent &= (uint8_t) ~(1u << ASN_WIRE_HOST_TIMEOUT);
  if (!df) d->fault_sent &= (uint8_t)(1u << ASN_WIRE_HOST_TIMEOUT);
  d->bad_count = 0; /* the emulator forgets the bad frames too */
  d->bad_next = 0;
  if (!ht && !df) {
    send_ack(d, now, m->seq, m->type, ASN_ACK_OK, NULL);
    return;
  }
  if (board != NULL) {
    t_str(&t, board);
  } else if (fading) {
    t_str(&t, TXT("the torque is still fading to zero: reset once it has stopped", "still fading"));
  } else {
    t_str(&t, TXT("the cause persists: ", ""));
    t_str(&t, persisting(cause));
    t_str(&t, " (DOF ");
    t_uint(&t, cause_dof);
    t_str(&t, ")");
  }
  send_ack(d, now, m->seq, m->type, ASN_ACK_REFUSED, &t);
}

static void dispatch(asn_device *d, uint64_t now, const asn_message *m) {
  text t;
  switch (m->type) {
    case ASN_HELLO_REQUEST: send_hello(d, now); return;
    case ASN_CONFIG_GET: send_config(d, now); return;
    case ASN_CONFIG_SET: on_config_set(d, now, m); return;
    case ASN_CMD_TORQUE: on_motion(d, now, m, ASN_COMMAND_TORQUE); return;
    case ASN_CMD_VELOCITY: on_motion(d, now, m, ASN_COMMAND_VELOCITY); return;
    case ASN_CMD_POSITION: /* not implemented by this firmware, whatever the board says */
      safe_state(d);
      t_init(&t);
      t_str(&t, TXT("this firmware takes no position commands", "no position commands"));
      send_ack(d, now, m->seq, m->type, ASN_ACK_UNSUPPORTED, &t);
      return;
    case ASN_CMD_STOP: /* zero now, never refused */
      safe_state(d);
      d->ack_seq = m->seq;
      return;
    case ASN_CMD_RESET: on_reset(d, now, m); return;
    case ASN_HEARTBEAT: return; /* it fed the watchdog */
    case ASN_TRIAL:
    case ASN_CURSOR: return;    /* a real device ignores them (they fed the watchdog) */
    default:                    /* a device-to-host type */
      t_init(&t);
      t_str(&t, type_name(m->type));
      t_str(&t, TXT(" is sent by a device, not a host", " is device-to-host"));
      send_ack(d, now, m->seq, m->type, ASN_ACK_UNSUPPORTED, &t);
      return;
  }
}

static void handle_frame(asn_device *d, const uint8_t *wire, size_t n, uint64_t now) {
  asn_decode_result r = asn_decode(wire, n, s_body, sizeof s_body, &s_in);
  text t;
  if (r == ASN_DECODE_EMPTY) return; /* an idle line */
  if (r != ASN_DECODE_OK && r != ASN_DECODE_TYPE && r != ASN_DECODE_PAYLOAD) {
    bad_frame(d, now); /* COBS, length, CRC, version: dropped and counted (sect. 5) */
    return;
  }
  /* CRC and version good: the host is there (sect. 5, Watchdog) */
  d->counters.frames_in++;
  d->last_rx_us = now;
  d->link_up = 1;
  if (r == ASN_DECODE_OK) {
    dispatch(d, now, &s_in);
    return;
  }
  t_init(&t);
  if (r == ASN_DECODE_TYPE) {
    t_str(&t, TXT("unknown message type ", "unknown type "));
    t_uint(&t, s_in.type);
  } else {
    t_str(&t, "malformed ");
    t_str(&t, type_name(s_in.type));
    t_str(&t, " payload");
  }
  send_ack(d, now, s_in.seq, s_in.type,
           r == ASN_DECODE_TYPE ? (uint8_t)ASN_ACK_UNSUPPORTED : (uint8_t)ASN_ACK_BAD_VALUE, &t);
  bad_frame(d, now);
}

/* ------------------------------------------------------------------ the public calls */

void asn_device_init(asn_device *d, const asn_board *board) {
  static const uint8_t zero = 0x00;
  const char *problem;
  memset(d, 0, sizeof *d);
  d->board = board;
  d->rate_hz = (float)board->rate_hz;
  d->host_timeout_s = board->host_timeout_s;
  d->torque_limit_nm = 0.0f; /* TORQUE_LIMIT_NM: the largest DOF limit (sect. 4) */
  for (uint8_t i = 0; i < n_dofs(d); i++)
    if (board->torque_limit_nm[i] > d->torque_limit_nm)
      d->torque_limit_nm = board->torque_limit_nm[i];
  d->stream = 1;
  for (uint8_t i = 0; i < ASN_MAX_DOFS; i++) asn_safety_init(&d->safety[i]);
  set_limits(d);
  asn_rx_init(&d->rx, d->rx_buf, sizeof d->rx_buf);
  d->next_tick_us = 0; /* the first tick at once */
  /* sect. 1 and 5: after reset one 0x00, then HELLO */
  asn_hal_serial_write(&zero, 1);
  send_hello(d, asn_hal_micros());
  problem = board_problem(d);
  if (problem != NULL) {
    text t;
    t_init(&t);
    t_str(&t, problem);
    latch(d, asn_hal_micros(), ASN_CAUSE_DEVICE_FAULT, 255u, &t); /* FAULT INTERNAL */
  }
}

void asn_device_poll(asn_device *d, uint64_t now_us) {
  uint8_t chunk[64];
  size_t total = 0;
  while (total < ASN_POLL_BYTES) {
    size_t n = asn_hal_serial_read(chunk, sizeof chunk);
    if (n == 0u) break;
    total += n;
    for (size_t k = 0; k < n; k++) {
      int r = asn_rx_push(&d->rx, chunk[k]);
      if (r == 1) handle_frame(d, d->rx.buf, d->rx.len, now_us);
      else if (r < 0) bad_frame(d, now_us); /* longer than any frame the device takes */
    }
  }
}

void asn_device_tick(asn_device *d, uint64_t now_us) {
  const asn_board *b = d->board;
  const uint8_t n = n_dofs(d);
  float dt = 1.0f / d->rate_hz; /* s: the nominal period on the first tick */
  uint64_t rx;
  text t;
  d->counters.ticks++;
  if (d->have_pos && now_us > d->last_tick_us)
    dt = (float)(now_us - d->last_tick_us) / ASN_US_PER_S;

  /* sensors: the angle from the encoder count; the velocity from the count difference,
   * low-passed: v += dt / (tau + dt) * (delta / dt - v) */
  for (uint8_t i = 0; i < n; i++) {
    const uint32_t cpr = b->encoder_counts_per_rev[i] ? b->encoder_counts_per_rev[i] : 1u;
    const float step = ASN_TWO_PI / (float)cpr; /* rad per count */
    const int32_t count = asn_hal_encoder(i);
    const float pos = count == ASN_ENCODER_NO_READING
                          ? asn_nan_f() /* no reading: NaN, the safety faults (SENSOR) */
                          : b->position_offset_rad[i] + (float)count * step;
    if (!asn_is_finite(pos) || !asn_is_finite(d->pos[i]) || !asn_is_finite(d->vel[i])) {
      /* no estimate across a missing reading: NaN now, restarted by the next two readings */
      d->vel[i] = asn_is_finite(pos) && asn_is_finite(d->pos[i]) ? 0.0f : asn_nan_f();
    } else if (d->have_pos) {
      const float delta = pos - d->pos[i];
      const float most = b->jump_speed_rad_s * dt + 2.0f * step; /* rad, the emulator's */
      if (asn_abs_f(delta) > most && asn_is_finite(delta)) {
        t_init(&t);
        t_str(&t, "the angle moved ");
        t_num(&t, delta);
        t_str(&t, TXT(" rad in one tick (at most ", " rad in a tick (max "));
        t_num(&t, most);
        t_str(&t, ")");
        latch(d, now_us, ASN_CAUSE_ENCODER_JUMP, i, &t);
      } else {
        const float alpha = dt / (ASN_VELOCITY_TAU_S + dt);
        float v = d->vel[i] + alpha * (delta / dt - d->vel[i]);
        if (delta == 0.0f && asn_abs_f(v) < ASN_VELOCITY_ZERO) v = 0.0f;
        d->vel[i] = v;
      }
    } else {
      d->vel[i] = 0.0f;
    }
    d->pos[i] = pos;
  }
  d->have_pos = 1;
  d->last_tick_us = now_us;

  /* the host timeout (sect. 5, Watchdog), also while another fault is latched (its own FAULT,
   * bit 0). The trip is dated when the silence passed HOST_TIMEOUT_S, last_rx + timeout (at or
   * after the previous tick, which found it shorter), not when this tick noticed it: the fade
   * then ends fade_time_s after that moment, and the motor is at zero by the first tick after
   * last_rx + host_timeout + fade_time. */
  if (d->link_up && !d->host_timeout_latched && now_us - d->last_rx_us > host_timeout_us(d)) {
    describe(&t, d, ASN_CAUSE_WATCHDOG, NULL);
    latch(d, d->last_rx_us + host_timeout_us(d) + 1u, ASN_CAUSE_WATCHDOG, 255u, &t);
  }

  /* safety, per DOF: the host's last frame (none yet: no silence counts), the sensors and
   * the command in force; any fault trips every DOF */
  rx = d->link_up ? d->last_rx_us : now_us;
  for (uint8_t i = 0; i < n; i++) {
    asn_event ev;
    const float cmd = (d->motors_enabled && !latched(d)) ? d->command[i] : 0.0f;
    d->out[i] = asn_safety_tick(&d->safety[i], &d->limits[i], now_us, rx, d->pos[i], d->vel[i],
                                cmd, &ev);
    if (ev.kind == ASN_EVENT_FAULT) {
      describe(&t, d, ev.cause, &ev);
      latch(d, now_us, ev.cause, ev.cause == ASN_CAUSE_WATCHDOG ? (uint8_t)255u : i, &t);
    }
  }
  for (uint8_t i = 0; i < n; i++) {
    asn_hal_motor(i, d->out[i]);
    asn_hal_log_tick(now_us, i, d->out[i], d->safety[i].state, d->safety[i].cause);
  }

  if (d->link_up && d->stream) {
    send_sample(d, now_us);
  } else if (d->link_up) { /* not streaming: a HEARTBEAT once a second (sect. 4) */
    uint32_t every = (uint32_t)(d->rate_hz + 0.5f);
    if (every == 0u || d->counters.ticks % every == 0u) {
      asn_message *m = new_msg(ASN_HEARTBEAT);
      send(d, m, now_us);
    }
  }
}

void asn_device_run(asn_device *d) {
  for (;;) {
    uint64_t now = asn_hal_micros(), period;
    asn_device_poll(d, now);
    period = period_us(d);
    if (d->next_tick_us == 0u) d->next_tick_us = now; /* after init: tick at once */
    if (now >= d->next_tick_us) {
      const uint64_t late = now - d->next_tick_us;
      if (late >= period) { /* more than one period late: serve only the last deadline */
        const uint64_t missed = late / period;
        d->counters.late_ticks++;
        d->counters.missed_ticks += (uint32_t)(missed > 0xffffffffu ? 0xffffffffu : missed);
        d->next_tick_us += missed * period;
      }
      asn_device_tick(d, asn_hal_micros());
      d->next_tick_us += period;
      continue;
    }
    asn_hal_idle_until(d->next_tick_us);
  }
}
