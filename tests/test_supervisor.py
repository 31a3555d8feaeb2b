"""The safety supervisor: trips, fades, latching, reset, operator stop, batch = single units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from asneeded._validation import ParameterError
from asneeded.session import (
    EventKind,
    FaultCause,
    ResetRefusedError,
    SafetySupervisor,
    SupervisorLimits,
    SupervisorState,
)

NAN, INF = math.nan, math.inf
DT = 1.0 / 1024  # a binary-exact tick (~1 kHz): k * DT and the fade's end are exact
FADE = 0.25  # s, = 256 ticks
FADE_TICKS = round(FADE / DT)
SAT_S = 0.125  # s, = 128 ticks
S = SupervisorState
C = FaultCause


def make_limits(**overrides: float) -> SupervisorLimits:
    kw = {
        "position_min_rad": -1.0,
        "position_max_rad": 1.0,
        "velocity_max_rad_s": 5.0,
        "torque_max_nm": 10.0,
        "fade_time_s": FADE,
        "watchdog_timeout_s": 0.05,
        "saturation_fault_s": SAT_S,
    }
    kw.update(overrides)
    return SupervisorLimits(**kw)


GOOD = {"position": 0.2, "velocity": 0.5, "torque_cmd": 4.0, "age": 0.0, "device_fault": 0}


def tick(sup: SafetySupervisor, k: int, **inputs: float) -> float:
    """One tick at t = k * DT with the good inputs, overridden by ``inputs``; unit 0's torque."""
    x = GOOD | inputs
    t = k * DT
    sample_time = inputs.get("sample_time", t - x["age"])
    return float(
        sup.filter(
            t, sample_time, x["position"], x["velocity"], x["torque_cmd"],
            device_fault=x["device_fault"],
        )[0]
    )  # fmt: skip


def faults(sup: SafetySupervisor) -> list:
    return [e for e in sup.events if e.kind == EventKind.FAULT]


def closed_form_fade(tau0: float, ticks_since_trip: np.ndarray, fade: float = FADE) -> np.ndarray:
    """The torque of a linear fade from tau0 to zero over ``fade`` s, sampled every DT."""
    elapsed = ticks_since_trip * DT
    return tau0 * np.clip(1.0 - elapsed / fade, 0.0, 1.0)


# name: (cause, bad inputs, persistent-cause word in the message)
CASES = {
    "position above max": (C.POSITION_LIMIT, {"position": 1.3}, "position 1.3 rad"),
    "position below min": (C.POSITION_LIMIT, {"position": -1.01}, "position -1.01 rad"),
    "velocity": (C.VELOCITY_LIMIT, {"velocity": -6.0}, "velocity -6 rad/s"),
    "nan position": (C.NONFINITE_SENSOR, {"position": NAN}, "non-finite position"),
    "inf velocity": (C.NONFINITE_SENSOR, {"velocity": INF}, "non-finite velocity"),
    "nan command": (C.NONFINITE_COMMAND, {"torque_cmd": NAN}, "non-finite torque"),
    "inf command": (C.NONFINITE_COMMAND, {"torque_cmd": INF}, "non-finite torque"),
    "-inf command": (C.NONFINITE_COMMAND, {"torque_cmd": -INF}, "non-finite torque"),
    "stale sample": (C.WATCHDOG, {"age": 0.1}, "0.1 s old"),
    "sample from the future": (C.WATCHDOG, {"age": -0.1}, "ahead of the supervisor's clock"),
    "no timestamp": (C.WATCHDOG, {"sample_time": NAN}, "no valid timestamp"),
    "persistent saturation": (C.TORQUE_SATURATION, {"torque_cmd": 50.0}, "beyond the limit"),
    "device's own fault": (C.DEVICE_FAULT, {"device_fault": 1}, "host watchdog tripped"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_cause_trips_fades_linearly_latches_and_resets(case):
    cause, bad, words = CASES[case]
    sup = SafetySupervisor(make_limits())
    k_bad = 100
    saturating = cause == C.TORQUE_SATURATION
    k_trip = k_bad + round(SAT_S / DT) if saturating else k_bad
    tau0 = 10.0 if saturating else GOOD["torque_cmd"]  # the torque last sent before the trip
    n_ticks = k_trip + FADE_TICKS + 200
    out = np.empty(n_ticks)
    states = np.empty(n_ticks, dtype=int)
    for k in range(n_ticks):
        out[k] = tick(sup, k, **(bad if k >= k_bad else {}))
        states[k] = sup.state[0]
    assert np.all(out[:k_bad] == GOOD["torque_cmd"])
    if saturating:  # clamped (one event, state OK) until the episode lasts SAT_S
        assert np.all(out[k_bad:k_trip] == 10.0)
        assert np.all(states[k_bad:k_trip] == S.OK)
        clamps = [e for e in sup.events if e.kind == EventKind.CLAMPED]
        assert len(clamps) == 1 and clamps[0].time_s == k_bad * DT
    # exactly one fault event, with the cause, at the trip
    (event,) = faults(sup)
    assert event.cause == cause and event.unit == 0
    assert event.time_s == k_trip * DT
    assert event.state == S.FAULT_FADING
    assert words in event.message and "fading" in event.message and "reset" in event.message
    # the fade: the closed form, exactly zero at fade_time_s, then latched at zero
    since = np.arange(n_ticks - k_trip)
    np.testing.assert_array_equal(out[k_trip:], closed_form_fade(tau0, since))
    assert out[k_trip] == tau0 and 0 < out[k_trip + FADE_TICKS - 1] < tau0
    assert np.all(out[k_trip + FADE_TICKS :] == 0.0)
    assert np.all(states[k_trip : k_trip + FADE_TICKS] == S.FAULT_FADING)
    assert np.all(states[k_trip + FADE_TICKS :] == S.FAULT)
    assert sup.cause[0] == cause
    assert sup.time_to_zero(0) == FADE
    # reset is refused while the cause persists, and says why
    with pytest.raises(ResetRefusedError, match="reset refused") as info:
        sup.reset()
    assert words in str(info.value) and info.value.units == [0]
    assert sup.state_of(0) == S.FAULT
    # good inputs again: still latched at zero until the reset, then commands pass
    k = n_ticks
    assert tick(sup, k) == 0.0 and sup.state_of(0) == S.FAULT
    assert sup.reset().tolist() == [0]
    assert sup.state_of(0) == S.OK and sup.cause[0] == C.NONE
    assert tick(sup, k + 1) == GOOD["torque_cmd"]
    assert len(faults(sup)) == 1
    assert sup.events[-1].kind == EventKind.RESET


@pytest.mark.parametrize("case", ["position above max", "nan command", "stale sample"])
def test_zero_fade_time_cuts_torque_on_the_tripping_tick(case):
    cause, bad, _ = CASES[case]
    sup = SafetySupervisor(make_limits(fade_time_s=0.0))
    for k in range(10):
        assert tick(sup, k) == GOOD["torque_cmd"]
    assert tick(sup, 10, **bad) == 0.0
    assert sup.state_of(0) == S.FAULT and sup.cause[0] == cause
    assert sup.time_to_zero() == 0.0
    assert "cut to zero" in faults(sup)[0].message
    for k in range(11, 20):
        assert tick(sup, k) == 0.0  # latched
    assert len(faults(sup)) == 1


def test_nan_command_fades_from_the_last_finite_torque_sent():
    sup = SafetySupervisor(make_limits())
    for k in range(20):
        tick(sup, k, torque_cmd=0.1 * k)  # ramping command, last one 1.9 N·m
    out = [tick(sup, 20 + k, torque_cmd=NAN if k == 0 else 9.0 * (-1) ** k) for k in range(300)]
    np.testing.assert_array_equal(out, closed_form_fade(0.1 * 19, np.arange(300)))
    assert all(math.isfinite(v) for v in out)


# --------------------------------------------------------------------------------------------
# A deliberately wrong controller in a closed loop: I θ'' = τ at 1 kHz


def run_closed_loop(controller, limits: SupervisorLimits, seconds: float = 2.0):
    inertia, dt = 0.5, 1e-3  # kg·m², s
    sup = SafetySupervisor(limits)
    theta = omega = 0.0
    t_s, cmd_s, tau_s = [], [], []
    for k in range(round(seconds / dt)):
        t = k * dt
        cmd = controller(k, theta, omega)
        tau = float(sup.filter(t, t, theta, omega, cmd)[0])
        t_s.append(t)
        cmd_s.append(cmd)
        tau_s.append(tau)
        omega += tau / inertia * dt  # semi-implicit Euler
        theta += omega * dt
    return sup, np.array(t_s), np.array(cmd_s), np.array(tau_s)


CONTROLLERS = {
    "pushes past the range": (lambda k, th, om: 4.0, C.POSITION_LIMIT, "position"),
    "huge torque toward the limit": (lambda k, th, om: 1e4, C.TORQUE_SATURATION, "torque"),
    "PD that emits NaN": (
        lambda k, th, om: NAN if k == 400 else 4.0 * (1.0 - th) - 2.0 * om,
        C.NONFINITE_COMMAND,
        "non-finite",
    ),
    "positive velocity feedback": (
        lambda k, th, om: 0.5 + 2.0 * om,
        C.VELOCITY_LIMIT,
        "velocity",
    ),
}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_a_wrong_controller_is_stopped(name):
    controller, cause, word = CONTROLLERS[name]
    fade = 0.2
    limits = SupervisorLimits(
        position_min_rad=-2.0,
        position_max_rad=2.0,
        velocity_max_rad_s=8.0 if cause != C.VELOCITY_LIMIT else 2.0,
        torque_max_nm=5.0,
        fade_time_s=fade,
        watchdog_timeout_s=0.01,
        saturation_fault_s=0.25,
    )
    sup, t, cmd, tau = run_closed_loop(controller, limits)
    (event,) = faults(sup)
    assert event.cause == cause and word in event.message
    trip = int(np.searchsorted(t, event.time_s))
    assert t[trip] == event.time_s
    assert np.all(np.abs(tau) <= 5.0) and np.all(np.isfinite(tau))
    tau0 = tau[trip - 1]  # the torque sent before the trip
    after = tau[trip:]
    # never more than the trip torque, never the wild command, linear to zero within the fade
    assert np.all(np.abs(after) <= abs(tau0))
    assert np.all(np.diff(np.abs(after)) <= 0)
    np.testing.assert_allclose(
        after, tau0 * np.clip(1 - (t[trip:] - t[trip]) / fade, 0, 1), rtol=0, atol=1e-12
    )
    assert np.all(after[t[trip:] >= t[trip] + fade] == 0.0)
    assert abs(sup.time_to_zero() - fade) < 1e-9
    assert sup.state_of(0) == S.FAULT
    if cause == C.TORQUE_SATURATION:  # the wild command never got through
        assert np.all(cmd[trip:] == 1e4) and np.all(after <= 5.0)


# --------------------------------------------------------------------------------------------
# Saturation: clamp episodes vs the persistent fault


def test_short_saturation_episodes_are_clamped_once_each_and_stay_ok():
    sup = SafetySupervisor(make_limits())
    k = 0
    out = []
    for cmd, ticks in [(30.0, 50), (4.0, 10), (-30.0, 50), (4.0, 10)]:
        for _ in range(ticks):
            out.append(tick(sup, k, torque_cmd=cmd))
            k += 1
    assert out[:50] == [10.0] * 50 and out[60:110] == [-10.0] * 50 and out[110:] == [4.0] * 10
    assert sup.state_of(0) == S.OK
    clamps = sup.events
    assert [e.kind for e in clamps] == [EventKind.CLAMPED, EventKind.CLAMPED]
    assert not any(e.is_fault for e in clamps)
    assert all(e.state == S.OK and e.cause == C.TORQUE_SATURATION for e in clamps)
    assert [e.limit for e in clamps] == [10.0, -10.0]
    assert "clamped" in clamps[0].message and "30 N·m" in clamps[0].message


def test_zero_saturation_time_faults_at_once_without_a_clamp_event():
    sup = SafetySupervisor(make_limits(saturation_fault_s=0.0))
    tick(sup, 0)
    tick(sup, 1, torque_cmd=-11.0)
    assert [e.kind for e in sup.events] == [EventKind.FAULT]
    assert sup.events[0].cause == C.TORQUE_SATURATION and sup.events[0].limit == -10.0


def test_saturation_reset_refused_while_the_controller_still_commands_too_much():
    sup = SafetySupervisor(make_limits(fade_time_s=0.0, saturation_fault_s=0.0))
    tick(sup, 0, torque_cmd=50.0)
    tick(sup, 1, position=0.0, torque_cmd=50.0)
    with pytest.raises(ResetRefusedError, match="within the limit"):
        sup.reset()
    tick(sup, 2, torque_cmd=3.0)
    sup.reset()
    assert tick(sup, 3, torque_cmd=3.0) == 3.0


# --------------------------------------------------------------------------------------------
# Operator stop


def test_operator_stop_fades_to_stopped_and_reset_works():
    sup = SafetySupervisor(make_limits())
    for k in range(50):
        tick(sup, k)
    sup.stop(reason="patient asked to rest")
    assert sup.state_of(0) == S.FADING_STOP and sup.cause[0] == C.OPERATOR_STOP
    (event,) = sup.events
    assert event.kind == EventKind.STOP and "patient asked to rest" in event.message
    assert "not an emergency stop" in event.message
    with pytest.raises(ResetRefusedError, match="fading"):
        sup.reset()
    out = np.array([tick(sup, 50 + k, torque_cmd=9.0) for k in range(400)])  # command ignored
    np.testing.assert_array_equal(out, closed_form_fade(4.0, np.arange(400)))
    assert sup.state_of(0) == S.STOPPED and sup.time_to_zero() == FADE
    sup.stop()  # already stopped: no new event
    assert len(sup.events) == 1
    sup.reset()
    assert sup.state_of(0) == S.OK
    assert tick(sup, 450, torque_cmd=3.0) == 3.0
    assert [e.kind for e in sup.events] == [EventKind.STOP, EventKind.RESET]


def test_stop_docstring_says_it_is_not_an_emergency_stop():
    assert "NOT an emergency stop" in SafetySupervisor.stop.__doc__


def test_stop_selected_units_only():
    sup = SafetySupervisor(make_limits(fade_time_s=0.0, position_min_rad=[-1, -1, -1]))
    sup.filter(0.0, 0.0, 0.0, 0.0, [1.0, 2.0, 3.0])
    sup.stop(units=[1])
    out = sup.filter(DT, DT, 0.0, 0.0, [1.0, 2.0, 3.0])
    assert out.tolist() == [1.0, 0.0, 3.0]
    assert sup.state.tolist() == [S.OK, S.STOPPED, S.OK]


def test_fault_during_a_stop_keeps_the_stop_fade_and_latches():
    sup = SafetySupervisor(make_limits())
    for k in range(50):
        tick(sup, k)
    sup.stop()
    out = np.array([tick(sup, 50 + k, position=1.5 if k >= 60 else 0.2) for k in range(400)])
    np.testing.assert_array_equal(out, closed_form_fade(4.0, np.arange(400)))
    assert sup.state_of(0) == S.FAULT and sup.cause[0] == C.POSITION_LIMIT
    assert len(faults(sup)) == 1 and "continues" in faults(sup)[0].message
    with pytest.raises(ResetRefusedError, match="back in range"):
        sup.reset()


def test_leaving_the_range_while_stopped_is_recorded_and_blocks_reset():
    sup = SafetySupervisor(make_limits(fade_time_s=0.0))
    tick(sup, 0)
    sup.stop()
    tick(sup, 1)
    assert sup.state_of(0) == S.STOPPED
    tick(sup, 2, position=-1.2)
    assert sup.state_of(0) == S.FAULT and "already zero" in faults(sup)[0].message
    with pytest.raises(ResetRefusedError):
        sup.reset()


# --------------------------------------------------------------------------------------------
# i2t thermal limit: E <- max(0, E + (tau_prev² - tau_c²) dt), THERMAL at E > Q, reset at Q/2


def thermal_limits(tau_c: float, q: float, **overrides: float) -> SupervisorLimits:
    return make_limits(thermal_continuous_nm=tau_c, thermal_capacity_nm2s=q, **overrides)


def run_constant(sup: SafetySupervisor, tau: float, n_ticks: int, dt: float, k0: int = 0):
    """n_ticks at t = k dt with a constant command; (outputs, heats) after each tick."""
    out, heat = np.empty(n_ticks), np.empty(n_ticks)
    for i in range(n_ticks):
        t = (k0 + i) * dt
        out[i] = sup.filter(t, t, 0.2, 0.5, tau)[0]
        heat[i] = sup.heat_nm2s[0]
    return out, heat


@pytest.mark.parametrize(
    ("tau", "tau_c", "q", "dt"),
    [
        (6.0, 4.0, 2.0, 1e-3),  # t* = 2 / (36 - 16) = 0.1 s
        (-6.0, 4.0, 2.0, 1e-3),  # the sign does not matter: tau² heats
        (9.5, 1.0, 30.0, 1e-3),  # t* = 30 / 89.25 = 0.33613... s
        (4.5, 4.0, 0.5, 1.0 / 1024),  # t* = 0.5 / 4.25 = 0.117647... s, a binary tick
        (10.0, 0.5, 1.0, 0.01),  # 100 Hz
    ],
)
def test_constant_torque_above_tau_c_trips_at_the_closed_form_time(tau, tau_c, q, dt):
    t_star = q / (tau * tau - tau_c * tau_c)  # E(t) = (tau² - tau_c²) t from cold
    sup = SafetySupervisor(thermal_limits(tau_c, q, saturation_fault_s=10.0))
    n = round(t_star / dt) + 50
    out, heat = run_constant(sup, tau, n, dt)
    (event,) = faults(sup)
    assert event.cause == C.THERMAL and event.state == S.FAULT_FADING
    k_trip = round(event.time_s / dt)
    assert t_star <= event.time_s < t_star + dt + 1e-12  # the first tick after t*, within one
    # E follows the closed form up to the trip (the torque sent is tau from tick 0 on)
    k = np.arange(k_trip + 1)
    np.testing.assert_allclose(heat[: k_trip + 1], (tau * tau - tau_c * tau_c) * k * dt, rtol=1e-12)
    assert event.value == heat[k_trip] > q and event.limit == q
    assert "i2t heat" in event.message and "N²·m²·s" in event.message
    assert "cool" in event.message
    np.testing.assert_array_equal(out[:k_trip], tau)
    assert out[k_trip] == tau  # the fade starts from the last torque sent
    assert np.all(np.abs(out[k_trip + 1 :]) < abs(tau))


@pytest.mark.parametrize("tau", [4.0, -4.0, 3.999, 1.0, 0.0])
def test_torque_at_or_below_tau_c_never_heats(tau):
    sup = SafetySupervisor(thermal_limits(4.0, 1e-6, torque_max_nm=10.0))
    out, heat = run_constant(sup, tau, 5000, 1e-3)
    assert np.all(heat == 0.0) and np.all(out == tau)
    assert sup.state_of(0) == S.OK and not sup.events


def test_heat_never_goes_below_zero_and_cools_at_tau_c_squared():
    sup = SafetySupervisor(thermal_limits(2.0, 100.0))
    _, heat = run_constant(sup, 6.0, 11, DT)  # ten heating ticks: E = 10 (36 - 4) DT
    assert heat[-1] == 10 * 32 * DT
    _, cool = run_constant(sup, 0.0, 100, DT, k0=11)
    # the first tick still heats with the last 6 N·m; then -4 DT a tick, floored at 0
    expected = np.maximum(0.0, heat[-1] + 32 * DT - 4 * DT * np.arange(100))
    np.testing.assert_array_equal(cool, expected)
    assert cool[-1] == 0.0


def test_thermal_reset_refused_while_hot_then_allowed_after_the_cooling_time():
    # 6 N·m over tau_c 1 heats 35 DT a tick; E = Q = 70 DT at tick 2 passes (strictly above
    # trips), E = 105 DT at tick 3 trips; fade 0: zero torque from tick 3, cooling DT a tick
    tau, tau_c, q = 6.0, 1.0, 70 * DT
    sup = SafetySupervisor(thermal_limits(tau_c, q, fade_time_s=0.0))
    out, heat = run_constant(sup, tau, 4, DT)
    (event,) = faults(sup)
    assert heat.tolist() == [0.0, 35 * DT, 70 * DT, 105 * DT]
    assert event.time_s == 3 * DT and event.value == 105 * DT and event.limit == q
    assert out.tolist() == [tau, tau, tau, 0.0] and sup.state_of(0) == S.FAULT
    cool_ticks = round((105 * DT - q / 2) / tau_c**2 / DT)  # the closed form: 70 ticks
    assert cool_ticks == 70
    for k in range(4, 3 + cool_ticks + 1):  # judged on tick k - 1: E > Q/2, refused
        with pytest.raises(ResetRefusedError) as info:
            sup.reset()
        assert info.value.causes == [C.THERMAL]
        left = (float(sup.heat_nm2s[0]) - q / 2) / tau_c**2
        assert left > 0 and f"cools to that in {left:.3g} s" in str(info.value)
        assert "still hot" in str(info.value) and "half its thermal capacity" in str(info.value)
        run_constant(sup, tau, 1, DT, k0=k)  # the command is ignored: zero torque
    assert float(sup.heat_nm2s[0]) == q / 2  # cooled after exactly the closed-form time
    assert sup.reset().tolist() == [0]
    assert sup.heat_nm2s[0] == q / 2  # a reset does not cool the motor
    assert run_constant(sup, 1.0, 1, DT, k0=3 + cool_ticks + 1)[0][0] == 1.0


def test_a_hot_motor_blocks_the_reset_of_another_fault():
    """A watchdog trip whose fade heats the motor past Q: the reset would trip THERMAL at once,
    so it is refused while E > Q (not Q/2: the latched cause is not THERMAL)."""
    sup = SafetySupervisor(thermal_limits(1.0, 10 * DT))
    run_constant(sup, 5.0, 1, DT)  # E = 0 at tick 0; 24 DT a tick from then on
    tick(sup, 1, torque_cmd=5.0, age=0.1)  # stale: WATCHDOG, E = 24 DT > Q already
    assert sup.cause[0] == C.WATCHDOG
    k = 2
    while sup.state_of(0) != S.FAULT:
        tick(sup, k)
        k += 1
    with pytest.raises(ResetRefusedError, match=r"above .* \(its thermal capacity\)") as info:
        sup.reset()
    assert info.value.causes == [C.THERMAL]
    while sup.heat_nm2s[0] > 10 * DT:
        tick(sup, k, torque_cmd=0.0)
        k += 1
    assert sup.reset().tolist() == [0]  # E <= Q: allowed (no half-capacity wait)
    assert len(faults(sup)) == 1


def test_thermal_trips_while_stopping_and_keeps_the_stop_fade():
    sup = SafetySupervisor(thermal_limits(1.0, 0.5))  # the fade from 8 N·m passes Q at tick 9
    run_constant(sup, 8.0, 1, DT)
    sup.stop()
    out, _ = run_constant(sup, 8.0, FADE_TICKS + 2, DT, k0=1)
    (event,) = faults(sup)
    assert event.cause == C.THERMAL and "continues the stop's fade" in event.message
    assert 1 < round(event.time_s / DT) < FADE_TICKS
    np.testing.assert_array_equal(out, closed_form_fade(8.0, np.arange(FADE_TICKS + 2)))
    assert sup.state_of(0) == S.FAULT


@pytest.mark.parametrize(("tau_c", "q"), [(INF, 1e-9), (1e-3, INF), (INF, INF)])
def test_an_infinite_thermal_limit_is_off(tau_c, q):
    sup = SafetySupervisor(thermal_limits(tau_c, q))
    _, heat = run_constant(sup, 10.0, 2000, 1e-3)
    assert sup.state_of(0) == S.OK and not faults(sup)
    assert np.all(np.isfinite(heat)) and np.all(heat >= 0)
    if tau_c == INF:
        assert np.all(heat == 0.0)  # -inf heat floored, never inf * 0 = NaN
    sup.stop()
    run_constant(sup, 0.0, FADE_TICKS + 1, 1e-3, k0=2000)
    assert sup.reset().tolist() == [0]


def test_default_limits_have_no_thermal_limit():
    lim = make_limits()
    assert lim.thermal_continuous_nm.tolist() == [INF]
    assert lim.thermal_capacity_nm2s.tolist() == [INF]
    sup = SafetySupervisor(lim)
    run_constant(sup, 10.0, 100, DT)
    assert sup.heat_nm2s.tolist() == [0.0]


@st.composite
def torque_sequences(draw):
    tau_c = draw(st.floats(0.1, 5.0))
    q = draw(st.floats(1e-3, 1.0))
    taus = draw(st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=200))
    dts = draw(st.lists(st.sampled_from([0.0, 1e-3, 1.0 / 1024, 0.01]), min_size=len(taus),
                        max_size=len(taus)))  # fmt: skip
    return tau_c, q, taus, dts


@settings(max_examples=80, deadline=None)
@given(torque_sequences())
def test_property_heat_is_the_i2t_recurrence_and_trips_when_it_passes_q(case):
    tau_c, q, taus, dts = case
    sup = SafetySupervisor(thermal_limits(tau_c, q, torque_max_nm=10.0, fade_time_s=0.0))
    t, e, sent_before, tripped = 0.0, 0.0, 0.0, None
    for k, (tau, dt) in enumerate(zip(taus, dts, strict=True)):
        t += dt if k else 0.0
        out = float(sup.filter(t, t, 0.0, 0.0, tau)[0])
        if k:
            e = max(0.0, e + (sent_before**2 - tau_c**2) * dt)
        got = float(sup.heat_nm2s[0])
        assert got >= 0.0 and math.isfinite(got)
        assert got == pytest.approx(e, rel=1e-9, abs=1e-12)
        if tripped is None and got > q:
            tripped = k
        sent_before = out
    if all(abs(x) <= tau_c for x in taus):
        assert sup.heat_nm2s[0] == 0.0
    thermal = [ev for ev in faults(sup) if ev.cause == C.THERMAL]
    if tripped is None:
        assert not faults(sup)
    else:
        (ev,) = thermal
        assert ev.time_s == pytest.approx(sum(dts[1 : tripped + 1]))
        assert ev.value > q and ev.limit == q


# --------------------------------------------------------------------------------------------
# Batch = each unit alone


def _random_case(rng: np.random.Generator, n: int, n_ticks: int):
    limits = SupervisorLimits(
        position_min_rad=rng.uniform(-2.0, -0.5, n),
        position_max_rad=rng.uniform(0.5, 2.0, n),
        velocity_max_rad_s=rng.uniform(1.0, 5.0, n),
        torque_max_nm=rng.uniform(1.0, 20.0, n),
        fade_time_s=np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.0, 0.03, n)),
        watchdog_timeout_s=rng.uniform(0.002, 0.05, n),
        saturation_fault_s=np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.0, 0.03, n)),
        thermal_continuous_nm=np.where(rng.random(n) < 0.3, INF, rng.uniform(1.0, 6.0, n)),
        thermal_capacity_nm2s=np.where(rng.random(n) < 0.1, INF, rng.uniform(0.02, 0.5, n)),
    )
    shape = (n_ticks, n)
    pos = rng.normal(0.0, 0.8, shape)
    vel = rng.normal(0.0, 2.0, shape)
    cmd = rng.normal(0.0, 10.0, shape)
    age = np.where(rng.random(shape) < 0.02, rng.uniform(-0.1, 0.1, shape), 0.0)
    for arr in (pos, vel, cmd, age):
        arr[rng.random(shape) < 0.01] = rng.choice([NAN, INF, -INF])
    actions = rng.integers(0, 8, n_ticks)  # 0: stop some units, 1: reset each unit, else none
    chosen = rng.random(shape) < 0.3
    # the device's own latched fault (its code), in episodes of a few ticks
    dev = np.where(rng.random(shape) < 0.01, rng.integers(1, 7, shape), 0).astype(float)
    dev = np.maximum.accumulate(dev * (rng.random(shape) < 0.5), axis=0) * (dev > 0)
    return limits, pos, vel, cmd, age, actions, chosen, dev


def _drive(sups, unit_sets, pos, vel, cmd, age, actions, chosen, dev=None, dt=1e-3):
    """Run the supervisors over the inputs; each supervisor owns the units in its unit set."""
    n_ticks, n = pos.shape
    dev = np.zeros((n_ticks, n)) if dev is None else dev
    out = np.empty((n_ticks, n))
    state = np.empty((n_ticks, n), dtype=int)
    refused = np.zeros((n_ticks, n), dtype=bool)
    for k in range(n_ticks):
        t = k * dt
        for sup, cols in zip(sups, unit_sets, strict=True):
            if actions[k] == 0 and chosen[k, cols].any():
                sup.stop(reason="test", units=np.flatnonzero(chosen[k, cols]))
            elif actions[k] == 1:
                for i, j in enumerate(cols):
                    if chosen[k, j]:
                        try:
                            sup.reset(units=[i])
                        except ResetRefusedError:
                            refused[k, j] = True
            out[k, cols] = sup.filter(
                t, t - age[k, cols], pos[k, cols], vel[k, cols], cmd[k, cols],
                device_fault=dev[k, cols],
            )  # fmt: skip
            state[k, cols] = sup.state
    return out, state, refused


def _event_log(sup: SafetySupervisor, n: int) -> list[list[tuple]]:
    """Each unit's events in order, as comparable tuples (NaN-safe)."""
    log: list[list[tuple]] = [[] for _ in range(n)]
    for e in sup.events:
        fields = (e.time_s, e.kind, e.state, e.cause, e.value, e.limit, e.message)
        log[e.unit].append(tuple(repr(f) if isinstance(f, float) else f for f in fields))
    return log


def _check_batch_equals_singles(limits, pos, vel, cmd, age, actions, chosen, dev=None):
    n = limits.n
    batch = SafetySupervisor(limits)
    out_b, state_b, refused_b = _drive(
        [batch], [np.arange(n)], pos, vel, cmd, age, actions, chosen, dev
    )
    singles = [SafetySupervisor(limits.unit(j)) for j in range(n)]
    out_s, state_s, refused_s = _drive(
        singles, [np.array([j]) for j in range(n)], pos, vel, cmd, age, actions, chosen, dev
    )
    np.testing.assert_array_equal(out_b, out_s)
    np.testing.assert_array_equal(state_b, state_s)
    np.testing.assert_array_equal(refused_b, refused_s)
    assert _event_log(batch, n) == [_event_log(s, 1)[0] for s in singles]
    for j in range(n):
        assert batch.time_to_zero(j) == singles[j].time_to_zero() or (
            math.isnan(batch.time_to_zero(j)) and math.isnan(singles[j].time_to_zero())
        )
    return batch, out_b, state_b


def _check_invariants(limits, out, state):
    tmax = limits.torque_max_nm
    assert np.all(np.isfinite(out))
    assert np.all(np.abs(out) <= tmax)
    assert np.all(out[(state == S.FAULT) | (state == S.STOPPED)] == 0.0)
    prev = np.vstack([np.zeros((1, out.shape[1])), out[:-1]])
    fading = (state == S.FAULT_FADING) | (state == S.FADING_STOP)
    # a fade never grows and never changes sign: never beyond the torque at the trip
    assert np.all(np.abs(out[fading]) <= np.abs(prev[fading]))
    assert np.all(out[fading] * prev[fading] >= 0.0)


def test_thousand_units_in_one_batch_equal_each_unit_alone():
    rng = np.random.default_rng(20240611)
    limits, *inputs = _random_case(rng, 1000, 40)
    batch, out, state = _check_batch_equals_singles(limits, *inputs)
    _check_invariants(limits, out, state)
    kinds = {e.kind for e in batch.events}
    assert kinds == set(EventKind)  # the mix exercised every kind of event
    causes = {e.cause for e in batch.events if e.is_fault}
    device_only = {C.ENCODER_JUMP, C.BAD_FRAMES}  # raised by the firmware, never by the host
    assert causes == set(FaultCause) - {C.NONE, C.OPERATOR_STOP} - device_only


special = st.sampled_from([NAN, INF, -INF])


def _inputs(lo: float, hi: float, n_ticks: int, n: int):
    value = st.one_of(st.floats(lo, hi), special)
    return hnp.arrays(np.float64, (n_ticks, n), elements=value)


@st.composite
def cases(draw):
    n = draw(st.integers(1, 4))
    n_ticks = draw(st.integers(1, 30))
    positive = hnp.arrays(np.float64, n, elements=st.floats(0.001, 10.0))
    lo = draw(hnp.arrays(np.float64, n, elements=st.floats(-3.0, 0.0)))
    limits = SupervisorLimits(
        position_min_rad=lo,
        position_max_rad=lo + draw(positive),
        velocity_max_rad_s=draw(positive),
        torque_max_nm=draw(positive),
        fade_time_s=draw(hnp.arrays(np.float64, n, elements=st.floats(0.0, 0.02))),
        watchdog_timeout_s=draw(hnp.arrays(np.float64, n, elements=st.floats(0.001, 0.02))),
        saturation_fault_s=draw(hnp.arrays(np.float64, n, elements=st.floats(0.0, 0.02))),
        thermal_continuous_nm=draw(
            hnp.arrays(np.float64, n, elements=st.one_of(st.just(INF), st.floats(0.1, 20.0)))
        ),
        thermal_capacity_nm2s=draw(
            hnp.arrays(np.float64, n, elements=st.one_of(st.just(INF), st.floats(1e-4, 1.0)))
        ),
    )
    pos = draw(_inputs(-4.0, 4.0, n_ticks, n))
    vel = draw(_inputs(-12.0, 12.0, n_ticks, n))
    cmd = draw(_inputs(-20.0, 20.0, n_ticks, n))
    age = draw(
        hnp.arrays(
            np.float64,
            (n_ticks, n),
            elements=st.one_of(st.just(0.0), st.floats(-0.05, 0.05), st.just(NAN)),
        )
    )
    actions = draw(hnp.arrays(np.int64, n_ticks, elements=st.integers(0, 5)))
    chosen = draw(hnp.arrays(np.bool_, (n_ticks, n)))
    return limits, pos, vel, cmd, age, actions, chosen


@settings(max_examples=40, deadline=None)
@given(cases())
def test_property_batch_equals_singles_and_output_is_safe(case):
    limits, *inputs = case
    _, out, state = _check_batch_equals_singles(limits, *inputs)
    _check_invariants(limits, out, state)


# --------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    ("overrides", "words"),
    [
        ({"position_min_rad": 1.0}, ["position_min_rad must be below position_max_rad", "empty"]),
        ({"position_min_rad": [0.0, 2.0]}, ["unit(s) [1]", "rad", "°"]),
        ({"fade_time_s": -0.1}, ["fade_time_s must be >= 0 s", "-0.1 s"]),
        ({"torque_max_nm": 0.0}, ["torque_max_nm must be > 0 N·m"]),
        ({"velocity_max_rad_s": -1.0}, ["velocity_max_rad_s must be > 0 rad/s"]),
        ({"watchdog_timeout_s": 0.0}, ["watchdog_timeout_s must be > 0 s", "every sample"]),
        ({"saturation_fault_s": -1.0}, ["saturation_fault_s must be >= 0 s"]),
        ({"torque_max_nm": [1.0, NAN]}, ["torque_max_nm must be finite", "unit(s) [1]"]),
        ({"velocity_max_rad_s": INF}, ["velocity_max_rad_s must be finite", "cannot be enforced"]),
        ({"torque_max_nm": "lots"}, ["torque_max_nm must be a number"]),
        ({"torque_max_nm": [1.0, 2.0], "fade_time_s": [0, 1, 2]}, ["different lengths"]),
        ({"torque_max_nm": [[1.0]]}, ["1-D array over units"]),
        ({"thermal_continuous_nm": 0.0}, ["thermal_continuous_nm must be > 0 N·m", "inf"]),
        ({"thermal_continuous_nm": -2.0}, ["thermal_continuous_nm must be > 0 N·m", "-2 N·m"]),
        ({"thermal_continuous_nm": NAN}, ["thermal_continuous_nm must be a number or +inf"]),
        ({"thermal_capacity_nm2s": -INF}, ["thermal_capacity_nm2s must be a number or +inf"]),
        ({"thermal_capacity_nm2s": 0.0}, ["thermal_capacity_nm2s must be > 0 N²·m²·s"]),
        ({"thermal_capacity_nm2s": [1.0, NAN]}, ["unit(s) [1]", "NaN or -inf"]),
        ({"thermal_capacity_nm2s": "hot"}, ["thermal_capacity_nm2s must be a number"]),
    ],
)
def test_limits_validation_messages(overrides, words):
    with pytest.raises(ParameterError) as info:
        make_limits(**overrides)
    for word in words:
        assert word in str(info.value)


def test_limits_from_degrees_and_broadcast():
    lim = SupervisorLimits.from_degrees(-30, [90, 120], 180, torque_max_nm=12.0)
    assert lim.n == 2
    np.testing.assert_allclose(lim.position_min_rad, np.deg2rad([-30, -30]))
    np.testing.assert_allclose(lim.position_max_rad, np.deg2rad([90, 120]))
    np.testing.assert_allclose(lim.velocity_max_rad_s, [np.pi, np.pi])
    assert lim.torque_max_nm.tolist() == [12.0, 12.0]
    assert not lim.position_min_rad.flags.writeable
    assert lim.unit(1).position_max_rad.tolist() == [np.deg2rad(120)]
    assert set(lim.to_dict()) >= {"position_min_rad", "fade_time_s"}
    with pytest.raises(ParameterError, match=r"\(130°\) >= .*\(120°\)"):
        SupervisorLimits.from_degrees(130, 120, 180, 12.0)
    with pytest.raises(ParameterError, match="position_min_deg must be a number"):
        SupervisorLimits.from_degrees("low", 120, 180, 12.0)


def test_thermal_limits_in_from_degrees_unit_to_dict_and_packed():
    lim = SupervisorLimits.from_degrees(
        -30, [90, 120], 180, 12.0, thermal_continuous_nm=[3.0, INF], thermal_capacity_nm2s=2.5
    )
    assert lim.thermal_continuous_nm.tolist() == [3.0, INF]
    assert lim.thermal_capacity_nm2s.tolist() == [2.5, 2.5]
    assert lim.unit(1).thermal_continuous_nm.tolist() == [INF]
    d = lim.to_dict()
    assert d["thermal_continuous_nm"] == [3.0, None]  # JSON has no infinity
    assert d["thermal_capacity_nm2s"] == [2.5, 2.5]
    again = SupervisorLimits(**d)
    np.testing.assert_array_equal(again.packed(), lim.packed())
    assert lim.packed().shape == (9, 2)
    assert SupervisorLimits(-1, 1, 1, 1, thermal_continuous_nm=None).thermal_continuous_nm[0] == INF
    assert make_limits().to_dict()["thermal_capacity_nm2s"] == [None]


def test_filter_rejects_bad_clock_and_shapes_and_keeps_its_state():
    sup = SafetySupervisor(make_limits(position_min_rad=[-1.0, -1.0]))
    out = sup.filter(1.0, 1.0, 0.0, 0.0, [1.0, 2.0])
    assert out.shape == (2,)
    with pytest.raises(ParameterError, match="backwards"):
        sup.filter(0.5, 0.5, 0.0, 0.0, 1.0)
    with pytest.raises(ParameterError, match="finite"):
        sup.filter(NAN, 1.0, 0.0, 0.0, 1.0)
    with pytest.raises(ParameterError, match=r"torque_cmd \(N·m\) must be a number or 2 numbers"):
        sup.filter(1.1, 1.1, 0.0, 0.0, [1.0, 2.0, 3.0])
    assert sup.clock_s == 1.0 and sup.last_torque_nm.tolist() == [1.0, 2.0]
    buf = np.empty(2)
    assert sup.filter(1.2, 1.2, 0.0, 0.0, 3.0, out=buf) is buf
    with pytest.raises(ParameterError, match="limits must be a SupervisorLimits"):
        SafetySupervisor({"torque_max_nm": 1.0})
    with pytest.raises(ParameterError, match="unit 5 does not exist"):
        sup.time_to_zero(5)
    assert math.isnan(sup.time_to_zero(0))  # no fade yet


def test_scalar_inputs_for_one_unit():
    sup = SafetySupervisor(make_limits())
    out = sup.filter(0.0, 0.0, 0.1, 0.0, 2.5)
    assert out.shape == (1,) and out[0] == 2.5
