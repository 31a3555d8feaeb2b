/* The device-side safety of one DOF: the state machine of the host's SafetySupervisor
 * (src/asneeded/session/supervisor.py, supervise_tick), in C, with the same causes and numbers
 * (asn_causes.h), the same order of checks and the same linear fade; plus the motor's i2t
 * thermal limit, which the host supervisor checks with the same parameters.
 *
 * Per tick, in this order: WATCHDOG (the host's last frame is older than watchdog_timeout_s),
 * NONFINITE_SENSOR, POSITION_LIMIT, VELOCITY_LIMIT, THERMAL (i2t), then in OK only
 * NONFINITE_COMMAND and TORQUE_SATURATION (a command beyond torque_max_nm for
 * saturation_fault_s; the device uses 0: at once). A trip fades the output linearly from the
 * last output to zero over fade_time_s and latches FAULT; asn_safety_reset() is refused while
 * the cause persists.
 *
 * i2t (thermal): E <- max(0, E + (tau_prev^2 - tau_c^2) * dt) every tick, tau_prev the output
 * held since the previous tick; E > thermal_capacity_nm2s trips THERMAL, and a reset is refused
 * while E > thermal_capacity_nm2s / 2 (the motor has not cooled). tau_c = thermal_continuous_nm;
 * an infinite tau_c or capacity turns the limit off.
 *
 * Times are uint64 microseconds (a float second would lose resolution after hours); values are
 * float (N·m, rad, rad/s, s).
 */
#ifndef ASN_SAFETY_H
#define ASN_SAFETY_H

#include <stdint.h>

#include "asn_causes.h"

typedef struct {
  float position_min_rad, position_max_rad; /* allowed range, rad (min < max) */
  float velocity_max_rad_s;                 /* largest |velocity|, rad/s (> 0) */
  float torque_max_nm;                      /* largest |command|, N·m (> 0) (a velocity drive: rad/s) */
  float fade_time_s;                        /* linear fade to zero on a trip, s (>= 0) */
  float watchdog_timeout_s;                 /* host silence that trips WATCHDOG, s (> 0) */
  float saturation_fault_s;                 /* a command beyond torque_max this long trips, s (>= 0) */
  float thermal_continuous_nm;              /* i2t: torque the motor holds forever, N·m (> 0; inf: off) */
  float thermal_capacity_nm2s;              /* i2t: heat budget above it, N²·m²·s (> 0; inf: off) */
} asn_limits;

/* 0 when the limits are valid, else the index (1-based, in field order) of the first bad one. */
int asn_limits_check(const asn_limits *l);

enum asn_event_kind { ASN_EVENT_NONE = 0, ASN_EVENT_FAULT = 1, ASN_EVENT_CLAMPED = 2 };

typedef struct {
  uint8_t kind;  /* enum asn_event_kind */
  uint8_t cause; /* enum asn_cause */
  float value;   /* the offending value (rad, rad/s, N·m, s of silence, N²·m²·s) */
  float limit;   /* the limit it crossed, signed like the value (NaN when none) */
} asn_event;

typedef struct {
  uint8_t state; /* enum asn_state */
  uint8_t cause; /* enum asn_cause, NONE while OK */
  uint8_t started, sat_active;
  float last_out;        /* the output of the last tick, N·m */
  uint64_t fade_t0_us;   /* when the fade began */
  uint8_t fade_started;
  float fade_tau0;       /* the output the fade began from, N·m */
  uint64_t sat_t0_us;    /* when the saturation episode began */
  float thermal_e;       /* i2t accumulator, N²·m²·s */
  uint64_t last_t_us;    /* the last tick */
  /* the last tick's inputs, for reset checks */
  float last_age_s, last_pos, last_vel, last_cmd;
} asn_safety;

/* State OK, no fault, output 0, cold motor. */
void asn_safety_init(asn_safety *s);

/* One tick at t_us: last_rx_us is when the host's last frame arrived (the supervisor's sample
 * time), pos/vel the sensors, cmd the command. Returns the output to send; *ev tells the event
 * of this tick (kind NONE if none). */
float asn_safety_tick(asn_safety *s, const asn_limits *l, uint64_t t_us, uint64_t last_rx_us,
                      float pos, float vel, float cmd, asn_event *ev);

/* Trip a fault found outside the tick's checks (another DOF's fault, ENCODER_JUMP,
 * BAD_FRAMES): OK fades from the last output, FADING_STOP keeps its fade, STOPPED latches at
 * once. A unit already in FAULT_FADING or FAULT keeps its first cause. Returns 1 if it tripped. */
int asn_safety_trip(asn_safety *s, uint64_t t_us, uint8_t cause);

/* An operator stop (the supervisor's stop()): OK fades to STOPPED. */
void asn_safety_stop(asn_safety *s);

/* Reset to OK. Returns ASN_CAUSE_NONE (0) when done, else the cause that persists (judged on
 * the last tick's inputs), or -1 while the output is still fading. A STOPPED or FAULT unit
 * resets; an OK unit stays OK. */
int asn_safety_reset(asn_safety *s, const asn_limits *l);

#endif
