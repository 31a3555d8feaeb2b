"""Writes tests/data/safety_vectors.json from hand-derived closed forms (no supervisor code).

Run:  python tests/data/make_safety_vectors.py   (rewrites the file beside it)

Every expected value below is written out or computed with the formulas of the supervisor's
documented semantics: the fade tau0 (1 - (t - t0) / F), the i2t E_k = E_{k-1} + (tau_{k-1}^2 -
tau_c^2) h floored at 0, thresholds age > W, |cmd| > T, t - t_sat >= S, E > Q, reset at E <= Q/2.
"""

import json
from pathlib import Path

H = 1.0 / 64  # s, the tick: 15625 µs, exact in binary and in whole µs
INF = "inf"
NAN = "nan"

BASE = {
    "position_min_rad": -1.0,
    "position_max_rad": 1.0,
    "velocity_max_rad_s": 4.0,
    "torque_max_nm": 2.0,
    "fade_time_s": 4 * H,  # 0.0625 s: the fade is tau0 * (1, 3/4, 1/2, 1/4, then 0)
    "watchdog_timeout_s": 3 * H,  # 0.046875 s
    "saturation_fault_s": 2 * H,  # 0.03125 s
    "thermal_continuous_nm": INF,
    "thermal_capacity_nm2s": INF,
}


def limits(**kw):
    out = dict(BASE)
    out.update(kw)
    return out


class Scenario:
    def __init__(self, name, description, lim, t0=0.0, device_only=False):
        self.d = {"name": name, "description": description}
        if device_only:
            self.d["device_only"] = True
        self.d["limits"] = lim
        self.d["ticks"] = []
        self.t0 = t0
        self.k = 0
        self.pending = []

    def stop(self):
        self.pending.append({"do": "stop"})

    def reset(self, expect):
        self.pending.append({"do": "reset", "expect": expect})

    def trip(self, cause, expect):
        self.pending.append({"do": "trip", "cause": cause, "expect": expect})

    def tick(
        self, out, state, cause="NONE", *, cmd=0.0, pos=0.0, vel=0.0, age=0.0, event=None, heat=None
    ):
        t = self.t0 + self.k * H
        row = {"k": self.k}
        if self.pending:
            row["actions"] = self.pending
            self.pending = []
        row.update({"t_s": t, "sample_t_s": t - age, "pos": pos, "vel": vel, "cmd": cmd})
        row["out"] = out
        row["state"] = state
        row["cause"] = cause
        if event is not None:
            kind, ecause, value, limit = event
            row["event"] = {"kind": kind, "cause": ecause, "value": value, "limit": limit}
        if heat is not None:
            row["heat"] = heat
        self.d["ticks"].append(row)
        self.k += 1


def fade(tau0, n):
    """The fade over F = 4 ticks: the n-th tick after the trip (n = 0 at the trip)."""
    return tau0 * max(0.0, 1.0 - n / 4)


scenarios = []

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "pass_and_clamp",
    "OK passes |cmd| <= torque_max (the limit itself included), clamps beyond it with one "
    "CLAMPED event per episode (episodes shorter than saturation_fault_s = 2 ticks); a reset "
    "of an OK unit does nothing",
    limits(),
)
s.tick(1.5, "OK", cmd=1.5)
s.tick(-2.0, "OK", cmd=-2.0)
s.tick(2.0, "OK", cmd=2.5, event=("CLAMPED", "TORQUE_SATURATION", 2.5, 2.0))
s.tick(-2.0, "OK", cmd=-3.0)  # the same episode (1 tick < 2 ticks): no new event
s.tick(0.5, "OK", cmd=0.5)  # the episode ends
s.tick(-2.0, "OK", cmd=-2.5, event=("CLAMPED", "TORQUE_SATURATION", -2.5, -2.0))
s.tick(1.0, "OK", cmd=1.0)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "watchdog_stale_frame",
    "the host's last frame stays at t = 2 ticks: age 3 ticks = watchdog_timeout_s passes, 4 "
    "ticks (0.0625 s) trips WATCHDOG; the fade runs from the last output 1.5 over 4 ticks; a "
    "reset is refused while fading and while the frame is stale, allowed once it is fresh",
    limits(),
)
for _ in range(3):
    s.tick(1.5, "OK", cmd=1.5)
for age in (1, 2, 3):
    s.tick(1.5, "OK", cmd=1.5, age=age * H)
s.tick(
    1.5, "FAULT_FADING", "WATCHDOG", cmd=1.5, age=4 * H, event=("FAULT", "WATCHDOG", 4 * H, 3 * H)
)
s.reset("FADING")
for n in (1, 2, 3):
    s.tick(fade(1.5, n), "FAULT_FADING", "WATCHDOG", cmd=1.5, age=(4 + n) * H)
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.5, age=8 * H)
s.reset("WATCHDOG")
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.5)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "watchdog_future_frame_fade_zero",
    "a host frame 4 ticks ahead of the clock (age -0.0625 s) trips WATCHDOG with the limit "
    "signed like the age; fade_time_s 0 cuts the output on the tripping tick",
    limits(fade_time_s=0.0),
)
s.tick(1.5, "OK", cmd=1.5)
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.5, age=-4 * H, event=("FAULT", "WATCHDOG", -4 * H, -3 * H))
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.5, age=-3 * H)
s.reset("NONE")  # the last frame was 3 ticks ahead: |age| <= watchdog_timeout_s
s.tick(1.5, "OK", cmd=1.5, age=-3 * H)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "nonfinite_sensor",
    "a NaN position trips NONFINITE_SENSOR (value NaN, no limit); later NaN/inf readings add no "
    "event (latched); reset refused while a reading is non-finite",
    limits(),
)
s.tick(1.0, "OK", cmd=1.0)
s.tick(
    1.0,
    "FAULT_FADING",
    "NONFINITE_SENSOR",
    cmd=1.0,
    pos=NAN,
    event=("FAULT", "NONFINITE_SENSOR", NAN, NAN),
)
s.tick(0.75, "FAULT_FADING", "NONFINITE_SENSOR", cmd=1.0, pos=NAN)
s.tick(0.5, "FAULT_FADING", "NONFINITE_SENSOR", cmd=1.0, vel=INF)
s.tick(0.25, "FAULT_FADING", "NONFINITE_SENSOR", cmd=1.0)
s.tick(0.0, "FAULT", "NONFINITE_SENSOR", cmd=1.0, vel="-inf")
s.reset("NONFINITE_SENSOR")
s.tick(0.0, "FAULT", "NONFINITE_SENSOR", cmd=1.0)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "nonfinite_velocity_first",
    "an infinite velocity with a position out of range: NONFINITE_SENSOR comes before "
    "POSITION_LIMIT, its value the velocity; fade_time_s 0",
    limits(fade_time_s=0.0),
)
s.tick(-0.5, "OK", cmd=-0.5)
s.tick(
    0.0,
    "FAULT",
    "NONFINITE_SENSOR",
    cmd=-0.5,
    pos=1.5,
    vel="-inf",
    event=("FAULT", "NONFINITE_SENSOR", "-inf", NAN),
)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "position_limit",
    "position 1.25 beyond position_max 1 trips POSITION_LIMIT (limit 1), fading from the last "
    "output -1; the range ends are allowed; reset refused while out of range; then -1.5 below "
    "the minimum trips with the limit -1",
    limits(),
)
s.tick(-1.0, "OK", cmd=-1.0, pos=0.5)
s.tick(
    -1.0,
    "FAULT_FADING",
    "POSITION_LIMIT",
    cmd=-1.0,
    pos=1.25,
    event=("FAULT", "POSITION_LIMIT", 1.25, 1.0),
)
for n in (1, 2, 3):
    s.tick(fade(-1.0, n), "FAULT_FADING", "POSITION_LIMIT", cmd=-1.0, pos=1.25)
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=-1.0, pos=1.25)
s.reset("POSITION_LIMIT")
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=-1.0, pos=1.0)
s.reset("NONE")
s.tick(-1.0, "OK", cmd=-1.0, pos=-1.0)
s.tick(
    -1.0,
    "FAULT_FADING",
    "POSITION_LIMIT",
    cmd=-1.0,
    pos=-1.5,
    event=("FAULT", "POSITION_LIMIT", -1.5, -1.0),
)
s.tick(-0.75, "FAULT_FADING", "POSITION_LIMIT", cmd=-1.0, pos=0.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "velocity_limit",
    "|velocity| = velocity_max 4 passes, -4.5 trips VELOCITY_LIMIT with the limit -4; reset "
    "refused while too fast",
    limits(),
)
s.tick(0.5, "OK", cmd=0.5, vel=4.0)
s.tick(
    0.5,
    "FAULT_FADING",
    "VELOCITY_LIMIT",
    cmd=0.5,
    vel=-4.5,
    event=("FAULT", "VELOCITY_LIMIT", -4.5, -4.0),
)
for n in (1, 2, 3):
    s.tick(fade(0.5, n), "FAULT_FADING", "VELOCITY_LIMIT", cmd=0.5, vel=-4.5)
s.tick(0.0, "FAULT", "VELOCITY_LIMIT", cmd=0.5, vel=-4.5)
s.reset("VELOCITY_LIMIT")
s.tick(0.0, "FAULT", "VELOCITY_LIMIT", cmd=0.5, vel=-4.0)
s.reset("NONE")
s.tick(0.5, "OK", cmd=0.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "nonfinite_command",
    "an infinite command trips NONFINITE_COMMAND and never reaches the output: the fade runs "
    "from the last output 1.25; reset refused while the command is non-finite",
    limits(),
)
s.tick(1.25, "OK", cmd=1.25)
s.tick(
    1.25,
    "FAULT_FADING",
    "NONFINITE_COMMAND",
    cmd=INF,
    event=("FAULT", "NONFINITE_COMMAND", INF, NAN),
)
s.tick(0.9375, "FAULT_FADING", "NONFINITE_COMMAND", cmd=NAN)
s.tick(0.625, "FAULT_FADING", "NONFINITE_COMMAND", cmd="-inf")
s.tick(0.3125, "FAULT_FADING", "NONFINITE_COMMAND", cmd=NAN)
s.tick(0.0, "FAULT", "NONFINITE_COMMAND", cmd="-inf")
s.reset("NONFINITE_COMMAND")
s.tick(0.0, "FAULT", "NONFINITE_COMMAND", cmd=0.5)
s.reset("NONE")
s.tick(0.5, "OK", cmd=0.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "saturation_at_once",
    "saturation_fault_s 0 (the device's setting): a command beyond the limit is the fault at "
    "once (one FAULT event, no CLAMPED), fading from the last output 1; reset refused while the "
    "command is beyond the limit, allowed at the limit; a trip right after a reset fades from "
    "the output 0 and so ends at once",
    limits(saturation_fault_s=0.0),
)
s.tick(1.0, "OK", cmd=1.0)
s.tick(
    1.0,
    "FAULT_FADING",
    "TORQUE_SATURATION",
    cmd=3.0,
    event=("FAULT", "TORQUE_SATURATION", 3.0, 2.0),
)
for n in (1, 2, 3):
    s.tick(fade(1.0, n), "FAULT_FADING", "TORQUE_SATURATION", cmd=3.0)
s.tick(0.0, "FAULT", "TORQUE_SATURATION", cmd=3.0)
s.reset("TORQUE_SATURATION")
s.tick(0.0, "FAULT", "TORQUE_SATURATION", cmd=2.0)
s.reset("NONE")
s.tick(
    0.0, "FAULT", "TORQUE_SATURATION", cmd=-2.5, event=("FAULT", "TORQUE_SATURATION", -2.5, -2.0)
)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "saturation_after_time",
    "saturation_fault_s = 2 ticks: the first tick beyond the limit is CLAMPED (output 2), the "
    "episode trips TORQUE_SATURATION when it has lasted 2 ticks (t - t_sat >= 0.03125 s), "
    "fading from the clamped output 2",
    limits(),
)
s.tick(1.5, "OK", cmd=1.5)
s.tick(2.0, "OK", cmd=3.0, event=("CLAMPED", "TORQUE_SATURATION", 3.0, 2.0))
s.tick(2.0, "OK", cmd=3.0)
s.tick(
    2.0,
    "FAULT_FADING",
    "TORQUE_SATURATION",
    cmd=3.0,
    event=("FAULT", "TORQUE_SATURATION", 3.0, 2.0),
)
for n in (1, 2, 3):
    s.tick(fade(2.0, n), "FAULT_FADING", "TORQUE_SATURATION", cmd=3.0)
s.tick(0.0, "FAULT", "TORQUE_SATURATION", cmd=3.0)
s.reset("TORQUE_SATURATION")
s.tick(0.0, "FAULT", "TORQUE_SATURATION", cmd=1.0)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
# i2t: tau_c = 1, Q = 6 ticks * 1 N²m² = 0.09375; a constant 1.5 heats at 1.25 N²m² per s.
TAU_C, Q = 1.0, 6 * H
s = Scenario(
    "thermal_trip_and_cooling",
    "i2t with tau_c 1 N·m and Q 0.09375 N²·m²·s: a constant 1.5 N·m from cold heats "
    "E = 1.25 t and trips THERMAL at the first tick after Q / (1.5² - 1²) = 0.075 s (tick 5, "
    "E = 0.09765625); the fade's output keeps heating while above tau_c; at zero torque E "
    "falls by tau_c² h per tick, and a reset is refused until E <= Q/2, that is "
    "(E_9 - Q/2) / tau_c² = 3.46875 ticks after the fade ended at tick 9",
    limits(thermal_continuous_nm=TAU_C, thermal_capacity_nm2s=Q),
)
e = 0.0
prev = 0.0
outs = []


def heat_after(e, prev):
    return max(0.0, e + (prev * prev - TAU_C * TAU_C) * H)


for k in range(5):
    e = heat_after(e, prev) if k else 0.0
    s.tick(1.5, "OK", cmd=1.5, heat=e)
    prev = 1.5
e = heat_after(e, prev)
assert e == 6.25 * H and e > Q
s.tick(1.5, "FAULT_FADING", "THERMAL", cmd=1.5, heat=e, event=("FAULT", "THERMAL", e, Q))
prev = 1.5
for n in (1, 2, 3, 4):
    e = heat_after(e, prev)
    prev = fade(1.5, n)
    s.tick(prev, "FAULT" if n == 4 else "FAULT_FADING", "THERMAL", cmd=1.5, heat=e)
assert e == 6.46875 * H  # tick 9, the fade over
for _ in (10, 11):
    e = heat_after(e, prev)
    prev = 0.0
    s.tick(0.0, "FAULT", "THERMAL", cmd=1.5, heat=e)
s.reset("THERMAL")  # judged on tick 11: E = 4.46875 h > Q/2 = 3 h
e = heat_after(e, prev)
s.tick(0.0, "FAULT", "THERMAL", cmd=1.5, heat=e)
s.reset("THERMAL")  # tick 12: 3.46875 h > 3 h
e = heat_after(e, prev)
s.tick(0.0, "FAULT", "THERMAL", cmd=1.5, heat=e)
assert e <= Q / 2 < e + H  # tick 13 = 9 + ceil(3.46875): cooled
s.reset("NONE")
e = heat_after(e, prev)
s.tick(1.5, "OK", cmd=1.5, heat=e)
prev = 1.5
e = heat_after(e, prev)
s.tick(1.5, "OK", cmd=1.5, heat=e)
assert e == 2.71875 * H
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "thermal_at_tau_c_and_floor",
    "i2t with tau_c 1, Q = 1 tick * 1 N²m² = 0.015625, fade_time_s 0: torque at tau_c never "
    "heats, below it the heat stays at its floor 0; 1.25 N·m heats 0.5625 h per tick and trips "
    "THERMAL on the second heating tick (E = 1.125 h > h); reset refused until E <= Q/2",
    limits(thermal_continuous_nm=1.0, thermal_capacity_nm2s=H, fade_time_s=0.0),
)
for _ in range(4):
    s.tick(1.0, "OK", cmd=1.0, heat=0.0)
s.tick(0.5, "OK", cmd=0.5, heat=0.0)
s.tick(0.5, "OK", cmd=0.5, heat=0.0)
s.tick(1.25, "OK", cmd=1.25, heat=0.0)
s.tick(1.25, "OK", cmd=1.25, heat=0.5625 * H)
s.tick(0.0, "FAULT", "THERMAL", cmd=1.25, heat=1.125 * H, event=("FAULT", "THERMAL", 1.125 * H, H))
s.reset("THERMAL")  # 1.125 h > h / 2
s.tick(0.0, "FAULT", "THERMAL", cmd=1.0, heat=0.125 * H)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0, heat=0.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "thermal_thresholds",
    "the i2t thresholds are strict: tau_c 1, Q = 7.5 h, fade_time_s 0, 1.5 N·m heats 1.25 h a "
    "tick: E = Q at tick 6 passes, E = 8.75 h at tick 7 trips THERMAL; at zero torque E falls "
    "h a tick, and the reset judged on E = 3.75 h = Q/2 is allowed",
    limits(thermal_continuous_nm=1.0, thermal_capacity_nm2s=7.5 * H, fade_time_s=0.0),
)
for k in range(7):
    s.tick(1.5, "OK", cmd=1.5, heat=1.25 * k * H)
s.tick(
    0.0, "FAULT", "THERMAL", cmd=1.5, heat=8.75 * H, event=("FAULT", "THERMAL", 8.75 * H, 7.5 * H)
)
for heat in (7.75, 6.75, 5.75, 4.75):
    s.tick(0.0, "FAULT", "THERMAL", cmd=1.5, heat=heat * H)
s.reset("THERMAL")
s.tick(0.0, "FAULT", "THERMAL", cmd=1.5, heat=3.75 * H)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5, heat=2.75 * H)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
for name, tc, q, heats in (
    ("thermal_off_tau_c_inf", INF, 0.5, [0.0, 0.0, 0.0]),
    ("thermal_off_capacity_inf", 1.0, INF, [0.0, 3.0, 6.0]),
):
    s = Scenario(
        name,
        "an infinite thermal limit turns i2t off: 2 N·m held for 1 s ticks never trips (with "
        "tau_c inf the heat stays 0, never NaN; with Q inf it grows by (2² - 1²) * 1 s a tick)",
        limits(thermal_continuous_nm=tc, thermal_capacity_nm2s=q, watchdog_timeout_s=0.5),
    )
    for k, heat in enumerate(heats):
        row_t = float(k)
        s.d["ticks"].append(
            {
                "k": k,
                "t_s": row_t,
                "sample_t_s": row_t,
                "pos": 0.0,
                "vel": 0.0,
                "cmd": 2.0,
                "out": 2.0,
                "state": "OK",
                "cause": "NONE",
                "heat": heat,
            }
        )
    scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "operator_stop",
    "stop() in OK fades from the last output 1.5 from the next tick on (OPERATOR_STOP), to "
    "STOPPED at fade_time_s; reset refused while fading; a stop while STOPPED changes nothing; "
    "reset from STOPPED lets commands pass again",
    limits(),
)
s.tick(1.5, "OK", cmd=1.5)
s.tick(1.5, "OK", cmd=1.5)
s.stop()
s.tick(1.5, "FADING_STOP", "OPERATOR_STOP", cmd=1.5)
s.reset("FADING")
for n in (1, 2, 3):
    s.tick(fade(1.5, n), "FADING_STOP", "OPERATOR_STOP", cmd=1.5)
s.tick(0.0, "STOPPED", "OPERATOR_STOP", cmd=1.5)
s.stop()
s.tick(0.0, "STOPPED", "OPERATOR_STOP", cmd=1.5)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "operator_stop_fade_zero",
    "stop() with fade_time_s 0: STOPPED with output 0 on the next tick",
    limits(fade_time_s=0.0),
)
s.tick(1.5, "OK", cmd=1.5)
s.stop()
s.tick(0.0, "STOPPED", "OPERATOR_STOP", cmd=1.5)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "fault_during_stop_fade",
    "a position fault during a stop's fade records POSITION_LIMIT and keeps the stop's fade "
    "(from -1.5 at tick 1, zero at tick 5), then latches FAULT",
    limits(),
)
s.tick(-1.5, "OK", cmd=-1.5)
s.stop()
s.tick(-1.5, "FADING_STOP", "OPERATOR_STOP", cmd=-1.5)
s.tick(-1.125, "FADING_STOP", "OPERATOR_STOP", cmd=-1.5)
s.tick(
    -0.75,
    "FAULT_FADING",
    "POSITION_LIMIT",
    cmd=-1.5,
    pos=1.25,
    event=("FAULT", "POSITION_LIMIT", 1.25, 1.0),
)
s.tick(-0.375, "FAULT_FADING", "POSITION_LIMIT", cmd=-1.5, pos=1.25)
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=-1.5, pos=1.25)
s.reset("POSITION_LIMIT")
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=-1.5)
s.reset("NONE")
s.tick(-1.5, "OK", cmd=-1.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "fault_while_stopped",
    "a velocity fault while STOPPED latches FAULT at once (output already 0), one event; reset "
    "refused while too fast",
    limits(),
)
s.tick(1.0, "OK", cmd=1.0)
s.stop()
s.tick(1.0, "FADING_STOP", "OPERATOR_STOP", cmd=1.0)
for n in (1, 2, 3):
    s.tick(fade(1.0, n), "FADING_STOP", "OPERATOR_STOP", cmd=1.0)
s.tick(0.0, "STOPPED", "OPERATOR_STOP", cmd=1.0)
s.tick(
    0.0, "FAULT", "VELOCITY_LIMIT", cmd=1.0, vel=5.0, event=("FAULT", "VELOCITY_LIMIT", 5.0, 4.0)
)
s.tick(0.0, "FAULT", "VELOCITY_LIMIT", cmd=1.0, vel=5.0)
s.reset("VELOCITY_LIMIT")
s.tick(0.0, "FAULT", "VELOCITY_LIMIT", cmd=1.0)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "latched_fault_trips_once",
    "after a POSITION_LIMIT trip (fade_time_s 0), later stale, NaN and over-limit inputs add no "
    "event and keep the first cause; a reset is refused by the first condition that persists "
    "in the check order (WATCHDOG before POSITION_LIMIT), allowed when none does; clock from "
    "1 s",
    limits(fade_time_s=0.0),
    t0=1.0,
)
s.tick(1.0, "OK", cmd=1.0)
s.tick(
    0.0, "FAULT", "POSITION_LIMIT", cmd=1.0, pos=1.5, event=("FAULT", "POSITION_LIMIT", 1.5, 1.0)
)
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=NAN, pos=1.5, vel=NAN, age=4 * H)
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=9.0, pos=1.5, age=5 * H)
s.reset("WATCHDOG")
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=1.0, pos=1.5)
s.reset("POSITION_LIMIT")
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=1.0)
s.reset("NONE")
s.tick(1.0, "OK", cmd=1.0)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "check_order",
    "one tick with several bad inputs trips the first cause of the order WATCHDOG, "
    "NONFINITE_SENSOR, POSITION_LIMIT, VELOCITY_LIMIT, NONFINITE_COMMAND (fade_time_s 0, a "
    "reset between trips); clock from 1 s",
    limits(fade_time_s=0.0),
    t0=1.0,
)
s.tick(
    0.0,
    "FAULT",
    "WATCHDOG",
    cmd=INF,
    pos=NAN,
    vel=9.0,
    age=4 * H,
    event=("FAULT", "WATCHDOG", 4 * H, 3 * H),
)
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.0, pos=NAN, vel=9.0)
s.reset("NONFINITE_SENSOR")
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.0)
s.reset("NONE")
s.tick(
    0.0,
    "FAULT",
    "POSITION_LIMIT",
    cmd=NAN,
    pos=1.5,
    vel=9.0,
    event=("FAULT", "POSITION_LIMIT", 1.5, 1.0),
)
s.tick(0.0, "FAULT", "POSITION_LIMIT", cmd=1.0)
s.reset("NONE")
s.tick(
    0.0, "FAULT", "VELOCITY_LIMIT", cmd=INF, vel=-9.0, event=("FAULT", "VELOCITY_LIMIT", -9.0, -4.0)
)
s.tick(0.0, "FAULT", "VELOCITY_LIMIT", cmd=1.0)
s.reset("NONE")
s.tick(0.0, "FAULT", "NONFINITE_COMMAND", cmd=NAN, event=("FAULT", "NONFINITE_COMMAND", NAN, NAN))
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "thermal_before_command_checks",
    "THERMAL is a sensor-side check: with the motor over Q and an infinite command on the same "
    "tick the cause is THERMAL (tau_c 1, Q = h/2: 2 N·m for one tick heats (2² - 1²) h = 3 h)",
    limits(thermal_continuous_nm=1.0, thermal_capacity_nm2s=0.5 * H, fade_time_s=0.0),
)
s.tick(2.0, "OK", cmd=2.0, heat=0.0)
s.tick(0.0, "FAULT", "THERMAL", cmd=INF, heat=3.0 * H, event=("FAULT", "THERMAL", 3.0 * H, 0.5 * H))
scenarios.append(s)

s = Scenario(
    "thermal_during_stop_fade",
    "the i2t check runs during a stop's fade: stop() after 2 N·m (tau_c 1, Q = 7 h); the fade "
    "2, 1.5, 1, 0.5, 0 heats E = 3 h, 6 h, 7.25 h (> Q: THERMAL at tick 3, the stop's fade "
    "kept), 7.25 h, 6.5 h; reset refused while E > Q/2",
    limits(thermal_continuous_nm=1.0, thermal_capacity_nm2s=7 * H),
)
s.tick(2.0, "OK", cmd=2.0, heat=0.0)
s.stop()
s.tick(2.0, "FADING_STOP", "OPERATOR_STOP", cmd=2.0, heat=3 * H)
s.tick(1.5, "FADING_STOP", "OPERATOR_STOP", cmd=2.0, heat=6 * H)
s.tick(
    1.0,
    "FAULT_FADING",
    "THERMAL",
    cmd=2.0,
    heat=7.25 * H,
    event=("FAULT", "THERMAL", 7.25 * H, 7 * H),
)
s.tick(0.5, "FAULT_FADING", "THERMAL", cmd=2.0, heat=7.25 * H)
s.tick(0.0, "FAULT", "THERMAL", cmd=2.0, heat=6.5 * H)
s.reset("THERMAL")
s.tick(0.0, "FAULT", "THERMAL", cmd=2.0, heat=5.5 * H)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
s = Scenario(
    "device_trip",
    "asn_safety_trip (the device only: another DOF's fault, ENCODER_JUMP, BAD_FRAMES): from OK "
    "it fades from the last output starting at the trip's time; a unit already faulted keeps "
    "its first cause; during a stop's fade it keeps that fade; while STOPPED it latches at once",
    limits(),
    device_only=True,
)
s.tick(1.5, "OK", cmd=1.5)
s.trip("ENCODER_JUMP", 1)
s.tick(1.5, "FAULT_FADING", "ENCODER_JUMP", cmd=1.5)
s.trip("BAD_FRAMES", 0)
s.tick(1.125, "FAULT_FADING", "ENCODER_JUMP", cmd=1.5)
s.tick(0.75, "FAULT_FADING", "ENCODER_JUMP", cmd=1.5)
s.tick(0.375, "FAULT_FADING", "ENCODER_JUMP", cmd=1.5)
s.tick(0.0, "FAULT", "ENCODER_JUMP", cmd=1.5)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5)
s.stop()
s.tick(1.5, "FADING_STOP", "OPERATOR_STOP", cmd=1.5)
s.trip("BAD_FRAMES", 1)
s.tick(1.125, "FAULT_FADING", "BAD_FRAMES", cmd=1.5)
s.tick(0.75, "FAULT_FADING", "BAD_FRAMES", cmd=1.5)
s.tick(0.375, "FAULT_FADING", "BAD_FRAMES", cmd=1.5)
s.tick(0.0, "FAULT", "BAD_FRAMES", cmd=1.5)
s.reset("NONE")
s.tick(1.5, "OK", cmd=1.5)
s.stop()
s.tick(1.5, "FADING_STOP", "OPERATOR_STOP", cmd=1.5)
for n in (1, 2, 3):
    s.tick(fade(1.5, n), "FADING_STOP", "OPERATOR_STOP", cmd=1.5)
s.tick(0.0, "STOPPED", "OPERATOR_STOP", cmd=1.5)
s.trip("WATCHDOG", 1)
s.tick(0.0, "FAULT", "WATCHDOG", cmd=1.5)
scenarios.append(s)

# ---------------------------------------------------------------------------------------------
FIELDS = list(BASE)
invalid = []


def bad(field, note, **kw):
    invalid.append(
        {"field": field, "index": FIELDS.index(field) + 1, "why": note, "limits": limits(**kw)}
    )


bad("position_min_rad", "min >= max: an empty range", position_min_rad=1.0)
bad("position_max_rad", "NaN", position_max_rad=NAN)
bad("velocity_max_rad_s", "0", velocity_max_rad_s=0.0)
bad("velocity_max_rad_s", "inf (only the thermal pair may be off)", velocity_max_rad_s=INF)
bad("torque_max_nm", "-1", torque_max_nm=-1.0)
bad("fade_time_s", "-0.125", fade_time_s=-0.125)
bad("watchdog_timeout_s", "0", watchdog_timeout_s=0.0)
bad("saturation_fault_s", "-1", saturation_fault_s=-1.0)
bad("thermal_continuous_nm", "0", thermal_continuous_nm=0.0)
bad("thermal_continuous_nm", "NaN", thermal_continuous_nm=NAN)
bad("thermal_capacity_nm2s", "-inf", thermal_capacity_nm2s="-inf")
bad("thermal_capacity_nm2s", "-0.5", thermal_capacity_nm2s=-0.5)
valid = [
    limits(),
    limits(thermal_continuous_nm=1.0, thermal_capacity_nm2s=0.5),
    limits(fade_time_s=0.0, saturation_fault_s=0.0),
]

doc = {
    "comment": (
        "Safety vectors for one supervised unit, run by the host's SafetySupervisor "
        "(tests/test_safety_vectors.py) and the device's asn_safety (firmware/tests/"
        "test_safety.c). Each scenario starts from a fresh unit (OK, cold motor) with its "
        'limits (every field of SupervisorLimits; "inf", "-inf" and "nan" stand for the '
        "non-finite numbers, here and in pos/vel/cmd/values). Each tick: first its actions in "
        "order (stop: the operator stop; reset, whose result must be expect: NONE when done, "
        "FADING when refused because the output still fades (the device's -1), else the cause "
        "that persists; trip: asn_safety_trip with cause, expect its return, the device only), "
        "then one tick at clock t_s (a trip happens at t_s too) with the host's last frame "
        "(the supervisor's sample time) "
        "at sample_t_s, position pos (rad), velocity vel (rad/s), command cmd (N·m); expected: "
        "the output out (N·m), the state and cause after the tick, the tick's event (absent: "
        "none; kind FAULT or CLAMPED, cause, value, limit; a CLAMPED event's cause is "
        "TORQUE_SATURATION) and, where given, the i2t heat E after the tick (N²·m²·s). "
        "Scenarios with device_only hold a trip, which the host supervisor does not have; the "
        "Python test skips them. Times are multiples of 1/64 s (15625 µs): exact in binary "
        "and in whole microseconds, the device's clock; every value is dyadic, so float32 and "
        "float64 compute them exactly. The expected values are closed forms of the documented "
        "semantics (each scenario's description says which), not recordings: the fade "
        "tau0 (1 - (t - t0) / fade_time_s), the i2t E <- max(0, E + (tau_prev² - tau_c²) dt) "
        "with tau_prev the previous tick's output, a trip at E > Q and a THERMAL reset at "
        "E <= Q/2. invalid_limits: limits that must be refused, field naming the first bad "
        "one (index: its 1-based position, what asn_limits_check returns); valid_limits must "
        "be accepted (asn_limits_check 0)."
    ),
    "tolerance": {
        "abs": 1e-6,
        "rel": 1e-6,
        "reason": (
            "|got - expected| <= abs + rel * |expected| for out, heat, event value and limit; "
            "NaN matches NaN and an infinity only itself. Every operation on these dyadic "
            "values is exact in float32, so both implementations should match exactly; the "
            "margin (2e-6 at 1, about 17 float32 ulps) only absorbs a rounding in the device's "
            "conversion of µs to s, never a wrong tick."
        ),
    },
    "scenarios": [sc.d for sc in scenarios],
    "invalid_limits": invalid,
    "valid_limits": valid,
}


def dump(obj, indent=0):
    """JSON with one tick (or one small object) per line."""
    pad = "  " * indent
    if isinstance(obj, dict) and ("t_s" in obj or "kind" in obj or "do" in obj):
        return json.dumps(obj, separators=(", ", ": "))
    if isinstance(obj, dict):
        items = [f"{pad}  {json.dumps(k)}: {dump(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(obj, list) and obj and isinstance(obj[0], dict):
        items = [f"{pad}  {dump(v, indent + 1)}" for v in obj]
        return "[\n" + ",\n".join(items) + f"\n{pad}]"
    return json.dumps(obj)


for sc in scenarios:
    for row in sc.d["ticks"]:
        for key in ("t_s", "sample_t_s"):
            us = row[key] * 1e6
            assert us == round(us) and us >= 0, (sc.d["name"], row)
text = dump(doc) + "\n"


def _no_constant(c):
    raise ValueError(f"a bare {c} in the JSON")


json.loads(text, parse_constant=_no_constant)
(Path(__file__).parent / "safety_vectors.json").write_text(text)
print(len(scenarios), "scenarios", sum(len(s.d["ticks"]) for s in scenarios), "ticks")
