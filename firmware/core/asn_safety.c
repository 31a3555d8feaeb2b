/* The device-side safety state machine of one DOF (asn_safety.h): a port of the host's
 * supervise_tick, fade_torque, _reset_blockers and stop() (src/asneeded/session/supervisor.py)
 * to float and uint64 microseconds, with the motor's i2t thermal limit.
 *
 * Float rules: every comparison is made on float32 values, so a command the host clamped to
 * its limit (float64, then rounded to float32 on the wire) is never beyond the device's float32
 * copy of that limit (rounding is monotonic): a command within float32 rounding of the limit is
 * the limit. No libm: finiteness and |x| are bit tests on the IEEE-754 binary32 encoding.
 */
#include "asn_safety.h"

#include "asn_float.h"

#include <string.h>

/* The bit tests below need IEEE-754 binary32 floats (every target board has them). */
typedef char asn_float_is_binary32[(sizeof(float) == 4 && sizeof(uint32_t) == 4) ? 1 : -1];

#define ASN_US_PER_S 1000000.0f
/* A fade this close to its end is over: half the clock's resolution (1 µs), so that a fade of
 * a whole number of µs ends exactly on the tick at fade_time_s (the host uses 1e-9 s for its
 * float clock; fade_torque in supervisor.py). */
#define ASN_FADE_TOLERANCE_S 0.5e-6f

/* later - earlier in s; negative when earlier is the later one. The difference is taken in
 * integer µs first, so hours of uptime lose nothing. */
static float seconds_between(uint64_t later, uint64_t earlier) {
  if (later >= earlier) return (float)(later - earlier) / ASN_US_PER_S;
  return -((float)(earlier - later) / ASN_US_PER_S);
}

/* ±limit with the sign of v (the event's limit is signed like its value). */
static float signed_limit(float v, float limit) { return v < 0.0f ? -limit : limit; }

/* The sensor-side fault of one tick's inputs (supervisor.py sensor_fault, less DEVICE_FAULT
 * which only the host has): WATCHDOG, NONFINITE_SENSOR, POSITION_LIMIT, VELOCITY_LIMIT. */
static uint8_t sensor_fault(const asn_limits *l, float age_s, float pos, float vel,
                            float *value, float *limit) {
  if (!(asn_abs_f(age_s) <= l->watchdog_timeout_s)) { /* NaN age is stale too */
    *value = age_s;
    *limit = signed_limit(age_s, l->watchdog_timeout_s);
    return ASN_CAUSE_WATCHDOG;
  }
  if (!asn_is_finite(pos) || !asn_is_finite(vel)) {
    *value = asn_is_finite(pos) ? vel : pos;
    *limit = asn_nan_f();
    return ASN_CAUSE_NONFINITE_SENSOR;
  }
  if (pos < l->position_min_rad) {
    *value = pos;
    *limit = l->position_min_rad;
    return ASN_CAUSE_POSITION_LIMIT;
  }
  if (pos > l->position_max_rad) {
    *value = pos;
    *limit = l->position_max_rad;
    return ASN_CAUSE_POSITION_LIMIT;
  }
  if (asn_abs_f(vel) > l->velocity_max_rad_s) {
    *value = vel;
    *limit = signed_limit(vel, l->velocity_max_rad_s);
    return ASN_CAUSE_VELOCITY_LIMIT;
  }
  return ASN_CAUSE_NONE;
}

/* Linear fade from tau0 (N·m) to 0 over fade_s (s) after elapsed_s (s); *done when it has
 * reached zero (supervisor.py fade_torque): tau = tau0 (1 - elapsed / fade), clipped to [0, 1]. */
static float fade_torque(float tau0, float elapsed_s, float fade_s, int *done) {
  float frac;
  if (!(elapsed_s < fade_s - ASN_FADE_TOLERANCE_S) || tau0 == 0.0f) {
    *done = 1;
    return 0.0f;
  }
  *done = 0;
  frac = 1.0f - elapsed_s / fade_s;
  if (frac < 0.0f) frac = 0.0f;
  if (frac > 1.0f) frac = 1.0f; /* never beyond the trip torque, whatever the clock did */
  return tau0 * frac;
}

int asn_limits_check(const asn_limits *l) {
  /* As SupervisorLimits: first every value must be a number (finite; the thermal pair may be
   * +inf, "off"), then the relations, each in field order. */
  const float finite[7] = {l->position_min_rad,   l->position_max_rad, l->velocity_max_rad_s,
                           l->torque_max_nm,      l->fade_time_s,      l->watchdog_timeout_s,
                           l->saturation_fault_s};
  int i;
  for (i = 0; i < 7; ++i)
    if (!asn_is_finite(finite[i])) return i + 1;
  if (!asn_is_finite(l->thermal_continuous_nm) && !asn_is_pos_inf(l->thermal_continuous_nm)) return 8;
  if (!asn_is_finite(l->thermal_capacity_nm2s) && !asn_is_pos_inf(l->thermal_capacity_nm2s)) return 9;
  if (!(l->position_min_rad < l->position_max_rad)) return 1; /* an empty range */
  if (!(l->velocity_max_rad_s > 0.0f)) return 3;
  if (!(l->torque_max_nm > 0.0f)) return 4;
  if (!(l->fade_time_s >= 0.0f)) return 5;
  if (!(l->watchdog_timeout_s > 0.0f)) return 6;
  if (!(l->saturation_fault_s >= 0.0f)) return 7;
  if (!(l->thermal_continuous_nm > 0.0f)) return 8;
  if (!(l->thermal_capacity_nm2s > 0.0f)) return 9;
  return 0;
}

void asn_safety_init(asn_safety *s) {
  memset(s, 0, sizeof *s);
  s->state = ASN_STATE_OK;
  s->cause = ASN_CAUSE_NONE;
  s->last_out = 0.0f;
  s->fade_tau0 = 0.0f;
  s->thermal_e = 0.0f; /* a cold motor */
  /* no tick yet: the reset checks see a stale, non-finite sample (as the host's NaN rows) */
  s->last_age_s = asn_nan_f();
  s->last_pos = asn_nan_f();
  s->last_vel = asn_nan_f();
  s->last_cmd = asn_nan_f();
}

float asn_safety_tick(asn_safety *s, const asn_limits *l, uint64_t t_us, uint64_t last_rx_us,
                      float pos, float vel, float cmd, asn_event *ev) {
  uint8_t st = s->state;
  uint8_t kind = ASN_EVENT_NONE, cause = ASN_CAUSE_NONE;
  float value = 0.0f, limit = 0.0f, out;
  const float tmax = l->torque_max_nm;
  const float age_s = seconds_between(t_us, last_rx_us); /* the host frame's age, s */

  /* i2t, in every state (the motor cools while stopped): E <- max(0, E + (tau_prev^2 -
   * tau_c^2) dt), tau_prev the output held since the previous tick, dt = 0 on the first tick.
   * tau_c = inf gives -inf and so E = 0 (dt > 0 here: never inf * 0). */
  if (s->started && t_us > s->last_t_us) {
    const float dt = seconds_between(t_us, s->last_t_us);
    const float tau_c = l->thermal_continuous_nm;
    const float e = s->thermal_e + (s->last_out * s->last_out - tau_c * tau_c) * dt;
    s->thermal_e = e > 0.0f ? e : 0.0f;
  }
  s->started = 1;
  s->last_t_us = t_us;
  s->last_age_s = age_s;
  s->last_pos = pos;
  s->last_vel = vel;
  s->last_cmd = cmd;

  if (st != ASN_STATE_FAULT && st != ASN_STATE_FAULT_FADING) { /* a latched fault trips once */
    cause = sensor_fault(l, age_s, pos, vel, &value, &limit);
    if (cause == ASN_CAUSE_NONE && s->thermal_e > l->thermal_capacity_nm2s) {
      cause = ASN_CAUSE_THERMAL; /* the motor is too hot */
      value = s->thermal_e;
      limit = l->thermal_capacity_nm2s;
    }
    if (cause == ASN_CAUSE_NONE && st == ASN_STATE_OK) { /* the command matters where sent */
      if (!asn_is_finite(cmd)) {
        cause = ASN_CAUSE_NONFINITE_COMMAND;
        value = cmd;
        limit = asn_nan_f();
      } else if (asn_abs_f(cmd) > tmax) {
        if (!s->sat_active) { /* a new saturation episode: one CLAMPED event */
          s->sat_active = 1;
          s->sat_t0_us = t_us;
          kind = ASN_EVENT_CLAMPED;
          value = cmd;
          limit = signed_limit(cmd, tmax);
        }
        if (seconds_between(t_us, s->sat_t0_us) >= l->saturation_fault_s) {
          cause = ASN_CAUSE_TORQUE_SATURATION;
          value = cmd;
          limit = signed_limit(cmd, tmax);
        }
      } else {
        s->sat_active = 0;
      }
    }
    if (cause != ASN_CAUSE_NONE) {
      kind = ASN_EVENT_FAULT;
      s->cause = cause;
      s->sat_active = 0;
      if (st == ASN_STATE_OK) { /* fade from the last output (never from the new command) */
        s->fade_t0_us = t_us;
        s->fade_started = 1;
        s->fade_tau0 = s->last_out;
        st = ASN_STATE_FAULT_FADING;
      } else if (st == ASN_STATE_FADING_STOP) { /* keep the stop's fade: it ends no later */
        st = ASN_STATE_FAULT_FADING;
      } else { /* STOPPED: the output is already zero */
        st = ASN_STATE_FAULT;
      }
    }
  }

  if (st == ASN_STATE_OK) {
    out = asn_abs_f(cmd) <= tmax ? cmd : signed_limit(cmd, tmax); /* clamp to ±tmax */
  } else if (st == ASN_STATE_FADING_STOP || st == ASN_STATE_FAULT_FADING) {
    int done;
    float elapsed_s;
    if (!s->fade_started) { /* an operator stop starts its fade on this tick */
      s->fade_t0_us = t_us;
      s->fade_started = 1;
    }
    elapsed_s = t_us > s->fade_t0_us ? seconds_between(t_us, s->fade_t0_us) : 0.0f;
    out = fade_torque(s->fade_tau0, elapsed_s, l->fade_time_s, &done);
    if (done) st = st == ASN_STATE_FADING_STOP ? ASN_STATE_STOPPED : ASN_STATE_FAULT;
  } else {
    out = 0.0f;
  }
  s->state = st;
  s->last_out = out;
  if (ev != NULL) {
    ev->kind = kind; /* a CLAMPED event's cause is TORQUE_SATURATION, as the host logs it */
    ev->cause = kind == ASN_EVENT_CLAMPED ? (uint8_t)ASN_CAUSE_TORQUE_SATURATION : cause;
    ev->value = value;
    ev->limit = limit;
  }
  return out;
}

int asn_safety_trip(asn_safety *s, uint64_t t_us, uint8_t cause) {
  if (cause == ASN_CAUSE_NONE || cause >= ASN_N_CAUSES) return 0;
  switch (s->state) {
    case ASN_STATE_OK: /* fade from the last output, starting now */
      s->fade_t0_us = t_us;
      s->fade_started = 1;
      s->fade_tau0 = s->last_out;
      s->state = ASN_STATE_FAULT_FADING;
      break;
    case ASN_STATE_FADING_STOP: /* keep the stop's fade */
      s->state = ASN_STATE_FAULT_FADING;
      break;
    case ASN_STATE_STOPPED: /* already at zero */
      s->state = ASN_STATE_FAULT;
      break;
    default: /* FAULT_FADING, FAULT: the first cause stays */
      return 0;
  }
  s->cause = cause;
  s->sat_active = 0;
  return 1;
}

void asn_safety_stop(asn_safety *s) {
  if (s->state != ASN_STATE_OK) return; /* already stopping, stopped or faulted */
  s->state = ASN_STATE_FADING_STOP;
  s->cause = ASN_CAUSE_OPERATOR_STOP;
  s->fade_started = 0; /* the fade starts on the next tick */
  s->fade_tau0 = s->last_out;
  s->sat_active = 0;
}

int asn_safety_reset(asn_safety *s, const asn_limits *l) {
  float value, limit, cool;
  uint8_t cause;
  if (s->state == ASN_STATE_OK) return ASN_CAUSE_NONE;
  if (s->state == ASN_STATE_FADING_STOP || s->state == ASN_STATE_FAULT_FADING) return -1;
  /* supervisor.py _reset_blockers: would the last tick's inputs trip again, or does the
   * latched cause persist? */
  cause = sensor_fault(l, s->last_age_s, s->last_pos, s->last_vel, &value, &limit);
  /* E > Q would trip again; a THERMAL latch waits until E <= Q/2 (the motor has cooled:
   * (E - Q/2) / tau_c^2 s at zero torque) */
  cool = s->cause == ASN_CAUSE_THERMAL ? 0.5f * l->thermal_capacity_nm2s
                                       : l->thermal_capacity_nm2s;
  if (cause == ASN_CAUSE_NONE && s->thermal_e > cool) cause = ASN_CAUSE_THERMAL;
  if (cause == ASN_CAUSE_NONE && s->cause == ASN_CAUSE_NONFINITE_COMMAND &&
      !asn_is_finite(s->last_cmd))
    cause = ASN_CAUSE_NONFINITE_COMMAND;
  if (cause == ASN_CAUSE_NONE && s->cause == ASN_CAUSE_TORQUE_SATURATION &&
      !(asn_abs_f(s->last_cmd) <= l->torque_max_nm))
    cause = ASN_CAUSE_TORQUE_SATURATION;
  if (cause != ASN_CAUSE_NONE) return cause;
  s->state = ASN_STATE_OK;
  s->cause = ASN_CAUSE_NONE;
  s->sat_active = 0;
  s->last_out = 0.0f; /* the heat is kept */
  return ASN_CAUSE_NONE;
}
