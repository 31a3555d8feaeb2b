"""Injected device faults, end to end: emulator process -> pty -> SerialDevice -> RealtimeRunner.

Each test injects one fault into a running emulator (its stdin commands, as an operator or a
fault-injection script would), ~0.4 s into a movement in which a small hold controller lifts
the virtual isci-moderate elbow to 1.2 rad and holds it there against gravity (a 3 N·m
feed-forward and a soft PD; with the patient's own effort 1-4 N·m reach the joint), so the
supervisor's output is clearly non-zero when the fault strikes and its fade is visible.
From the recorded ticks and the supervisor's events it checks what the issue asks:

1. the supervisor leaves OK within a bounded time of the injection (FAULT_FADING, then FAULT),
   measured on the runner's clock from the moment the injection was written to the first tick
   that is not OK;
2. the FAULT event names the expected cause;
3. the torque fades linearly from the last torque sent to exactly zero, reached on the first
   tick at or after ``fade_time_s``, and stays zero;
4. the event's message is a plain sentence for the operator that names the problem;

and then that the session resumes: the injection is cleared, the device's latch is reset
(``SerialDevice.reset_fault``), the supervisor sees a fresh sample with no command and is reset
(as ``therapy._Dof.operator_reset`` does), and a further movement runs without a fault, its
commands passing the supervisor unchanged and the device's motors enabled again.

``duplicate`` is the one injection that must not trip: the host drops the repeated frames.
``disconnect`` ends the emulator, so it has its own.

This machine may be a shared, noisy VM (tens of ms of scheduling stalls), against a 50 ms
watchdog. A trip before the injection, or a WATCHDOG / device host-timeout trip that is not
the fault under test, is scheduler noise: the attempt is retried (at most ATTEMPTS times), and
the failure message lists every attempt. Bounds are generous for the same reason (SLACK_S).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from asneeded.control.base import Observation, TrialSpec
from asneeded.devices.connect import emulator_device
from asneeded.devices.serial_device import DeviceRefusedError, SerialDevice, SerialDeviceError
from asneeded.session.realtime import (
    STALL_SAMPLES,
    RealtimeConfig,
    RealtimeRunner,
    device_fault,
)
from asneeded.session.runner import MovementResult
from asneeded.session.supervisor import (
    FaultCause,
    ResetRefusedError,
    SafetySupervisor,
    SupervisorLimits,
    SupervisorState,
)

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="the emulator needs a POSIX pty")

OK, FADING, FAULT = SupervisorState.OK, SupervisorState.FAULT_FADING, SupervisorState.FAULT

#: The supervisor's limits under test.
FADE_S = 0.2
WATCHDOG_S = 0.05
#: The emulator's own host-silence watchdog (``emulator_device``'s default host_timeout_s).
HOST_TIMEOUT_S = 0.1
#: Tick rate of the emulated MAHI Exo-II joint.
RATE_HZ = 1000.0
#: How long the host's stall detector needs (new samples that repeat exactly).
STALL_S = STALL_SAMPLES / RATE_HZ
#: Allowance for scheduling on a loaded machine, on top of each fault's own detection time.
SLACK_S = 0.2

#: The hold: ramp from the start angle to HOLD_RAD over RAMP_S, a soft PD around it plus a
#: constant feed-forward (the relaxed elbow needs about 2 N·m there against gravity).
HOLD_RAD = 1.2
FEEDFORWARD_NM = 3.0
KP, KD = 5.0, 1.0
RAMP_S = 0.25
#: A faulted movement: the injection at INJECT_AT_S, then time to trip, fade and stay at zero.
MOVE_S = 1.1
INJECT_AT_S = 0.4
#: A movement after the reset, which must run without a fault.
RESUME_S = 0.4
#: Tries per fault when scheduler noise trips the watchdog first (see the module).
ATTEMPTS = 8
#: A sample this fresh (host clock) counts as fresh between movements.
FRESH_S = 0.02


# ---------------------------------------------------------------------------------------------
# The torque source


class HoldController:
    """Lift to HOLD_RAD and hold there: what RealtimeRunner needs of a controller, no more."""

    def __init__(self) -> None:
        self.n = 1
        self.cursor = np.full((4, 1), np.nan)  # nothing shown to the patient
        self.estimated_torque = np.zeros(1)
        self._from = np.full(1, HOLD_RAD)
        self._xd = np.full(1, HOLD_RAD)
        self._t0: float | None = None

    @property
    def desired_rad(self) -> np.ndarray:
        return self._xd

    def begin_trial(self, spec: TrialSpec) -> None:
        self._from = np.asarray(spec.start_rad, dtype=np.float64).copy()
        self._t0 = None

    def step(self, obs: Observation) -> np.ndarray:
        if self._t0 is None:
            self._t0 = obs.t_s
        s = min(1.0, max(0.0, (obs.t_s - self._t0) / RAMP_S))
        s = s * s * (3.0 - 2.0 * s)  # smooth start and end of the lift
        self._xd = self._from + (HOLD_RAD - self._from) * s
        return FEEDFORWARD_NM + KP * (self._xd - obs.position_rad) - KD * obs.velocity_rad_s

    def end_trial(self, learn: Any = None) -> dict[str, Any]:
        return {}


# ---------------------------------------------------------------------------------------------
# The rig


@dataclass
class Rig:
    dev: SerialDevice
    sup: SafetySupervisor
    ctrl: HoldController
    runner: RealtimeRunner


def _warm_up_kernels() -> None:
    """Load the supervisor's numba kernels before a device is open: the first filter() holds the
    interpreter for ~250 ms, long enough for the emulator's host watchdog (100 ms) to trip for
    want of heartbeats and latch for the whole first movement (therapy._warm_up does the same;
    RealtimeRunner does not)."""
    s = SafetySupervisor(SupervisorLimits(-1.0, 1.0, 8.0, 10.0, fade_time_s=0.0))
    s.filter(0.0, 0.0, 0.0, 0.0, 1.0)
    s.filter(0.001, 0.001, 2.0, 0.0, 1.0)  # a trip: the event log's kernel
    s.filter(0.002, 0.002, 0.0, 0.0, 0.0)
    s.reset()  # the reset check's kernel


@contextlib.contextmanager
def _open_rig() -> Iterator[Rig]:
    with emulator_device("elbow", "isci-moderate", 0, pace="realtime") as dev:
        info = dev.info
        sup = SafetySupervisor(
            SupervisorLimits(
                info.position_min_rad,
                info.position_max_rad,
                8.0,
                info.torque_limit_nm,
                fade_time_s=FADE_S,
                watchdog_timeout_s=WATCHDOG_S,
            )
        )
        ctrl = HoldController()
        runner = RealtimeRunner(dev, ctrl, sup, RealtimeConfig(pace="clock"))
        assert dev.wait_sample(2.0) is not None, "the emulator streams no samples"
        yield Rig(dev, sup, ctrl, runner)


@pytest.fixture(scope="module")
def kernels() -> None:
    _warm_up_kernels()


@pytest.fixture(scope="module")
def rig(kernels: None) -> Iterator[Rig]:
    """One emulator for every test but the disconnect (its start costs seconds)."""
    with _open_rig() as r:
        yield r


# ---------------------------------------------------------------------------------------------
# Injecting, measuring, recovering


def _say(dev: SerialDevice, line: str) -> None:
    """One stdin command to the emulator; its reply must be ``ok: ...``."""
    reply = dev.emulator.command(line)
    assert reply.startswith("ok:"), reply


def _clear(dev: SerialDevice) -> None:
    """End every injection (the emulator's reply says it has)."""
    if dev.emulator.proc.poll() is not None:
        return  # after a disconnect the emulator has stopped
    _say(dev, "clear")


@dataclass
class Trial:
    """One movement with an injection: its result and when (runner clock) it was injected."""

    command: str
    result: MovementResult
    injected_s: float
    sup_time_to_zero: float  # SafetySupervisor.time_to_zero(0) right after the movement
    link_before: dict[str, Any]  # SerialDevice.link_stats() before and after the movement
    link_after: dict[str, Any]
    link_span_s: float  # the time between them (host clock)
    time_s: np.ndarray = field(init=False)
    state: np.ndarray = field(init=False)
    applied: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.time_s = self.result.ticks["time_s"][:, 0]
        self.state = self.result.ticks["supervisor_state"][:, 0].astype(int)
        self.applied = self.result.ticks["applied_nm"][:, 0]

    @property
    def trip(self) -> int | None:
        """Index of the first tick that is not OK, or None."""
        idx = np.flatnonzero(self.state != OK)
        return int(idx[0]) if idx.size else None

    @property
    def faults(self) -> list[Any]:
        return [e for e in self.result.events if e.is_fault]

    def describe(self) -> str:
        i = self.trip
        if i is None:
            return f"{self.command}: no trip"
        f = self.faults
        what = f"{f[0].cause.name}: {f[0].message}" if f else "no FAULT event"
        return (
            f"{self.command}: left OK {self.time_s[i] - self.injected_s:+.3f} s after it ({what})"
        )


def _movement(rig: Rig, duration_s: float) -> MovementResult:
    start = rig.dev.read().position_rad
    target = np.full(1, HOLD_RAD)
    if abs(float(start[0]) - HOLD_RAD) < 1e-3:
        target = target + 0.01  # a movement needs a length; the hold is what matters
    spec = TrialSpec(start, target, bool(target[0] > start[0]), 1.5)
    return rig.runner.run_movement(spec, duration_s, record=True)


def _inject(rig: Rig, command: str, clear: bool = True) -> Trial:
    """A movement with ``command`` written to the emulator INJECT_AT_S into it."""
    box: dict[str, float] = {}

    def fire() -> None:
        box["t"] = rig.runner.now()
        _say(rig.dev, command)

    before, t_before = rig.dev.link_stats(), time.monotonic()
    timer = threading.Timer(INJECT_AT_S, fire)
    timer.start()
    try:
        result = _movement(rig, MOVE_S)
    finally:
        timer.cancel()
        timer.join()
    after, span = rig.dev.link_stats(), time.monotonic() - t_before
    if clear:
        _clear(rig.dev)
    if "t" not in box:  # the movement ended before the injection: only a trip can end it so
        assert result.ended_by == "fault", f"{command!r} was not sent during the movement"
    injected = box.get("t", math.nan)
    return Trial(command, result, injected, rig.sup.time_to_zero(0), before, after, span)


def _settled_sample(rig: Rig, *, clean: bool, timeout_s: float = 3.0) -> Any:
    """A fresh sample the supervisor would accept (and, ``clean``, with no device fault)."""
    dev, lim = rig.dev, rig.sup.limits
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        s = dev.wait_sample(0.1)
        if s is None:
            continue
        last = s
        pos, vel = float(s.position_rad[0]), float(s.velocity_rad_s[0])
        if (
            time.monotonic() - s.t_s < FRESH_S
            and math.isfinite(pos)
            and lim.position_min_rad[0] < pos < lim.position_max_rad[0]
            and abs(vel) < 0.5 * lim.velocity_max_rad_s[0]
            and not (clean and s.status & 0b11)
        ):
            return s
    raise AssertionError(
        f"no fresh, valid{' fault-free' if clean else ''} sample within {timeout_s} s after the "
        f"injection was cleared; last {last}; link {dev.link_stats()}; last error {dev.last_error}"
    )


def _reset(rig: Rig) -> None:
    """The operator's reset: the device's latch first, then the supervisor (as
    therapy._Dof.operator_reset): fresh samples with no command (until a fade in progress has
    ended on the supervisor's clock: reset() is refused while fading), then reset()."""
    dev, sup, runner = rig.dev, rig.sup, rig.runner
    sample = _settled_sample(rig, clean=False)
    try:
        dev.reset_fault()
    except DeviceRefusedError:
        if sample.status & 0b11:  # something is latched: the refusal is a failure
            raise
    for _ in range(1000):  # a fade ends fade_time_s after the trip on the supervisor's clock
        sample = _settled_sample(rig, clean=True)
        sup.filter(
            runner.now(), sample.t_s - runner.origin, sample.position_rad,
            sample.velocity_rad_s, np.zeros(1), device_fault=device_fault(sample, dev),
        )  # fmt: skip
        if sup.state_of(0) not in (FADING, SupervisorState.FADING_STOP):
            break
    sup.reset()
    assert sup.state_of(0) is OK


def _noise(trial: Trial, expected: set[FaultCause]) -> bool:
    """Whether the trip is scheduler noise rather than the fault under test (see the module)."""
    i = trial.trip
    if i is None:
        return False
    if math.isnan(trial.injected_s):
        return True  # a trip (a stall) ended the movement before anything was injected
    if trial.time_s[i] < trial.injected_s:
        return True  # before the injection: nothing was injected yet
    f = trial.faults
    if not f or f[0].cause in expected:
        return False
    host_watchdog = f[0].cause is FaultCause.DEVICE_FAULT and f[0].value == 1
    return f[0].cause is FaultCause.WATCHDOG or host_watchdog


def _attempt(
    rig: Rig,
    command: str,
    expected: set[FaultCause],
    before_clear: Callable[[Rig, Trial], None] | None = None,
) -> Trial:
    """Inject ``command`` until an attempt is not spoiled by scheduler noise (ATTEMPTS)."""
    seen = []
    for _ in range(ATTEMPTS):
        _reset(rig)
        trial = _inject(rig, command, clear=before_clear is None)
        if before_clear is not None:
            try:
                before_clear(rig, trial)
            finally:
                _clear(rig.dev)
        seen.append(trial.describe())
        if math.isnan(trial.injected_s):  # a trip before the injection ended the movement
            continue
        if not _noise(trial, expected):
            if len(seen) > 1:
                print(f"\n{command}: retried after scheduler noise: {seen[:-1]}")
            return trial
    pytest.fail(f"every attempt was spoiled by scheduler noise: {seen}")


def _check_trip(
    trial: Trial, expected: set[FaultCause], bound_s: float, ended_by: str = "fault"
) -> dict[str, float]:
    """Checks 1-3 of the module; returns the trip delay and the time to zero."""
    t, st, ap = trial.time_s, trial.state, trial.applied
    i = trial.trip
    assert i is not None, (
        f"{trial.command}: the supervisor never left OK in {t[-1] - trial.injected_s:.3f} s after "
        f"the injection; events {trial.result.events}"
    )
    delay = float(t[i] - trial.injected_s)
    # 1. a named state within the bound
    assert 0.0 <= delay <= bound_s, f"{trial.describe()}; bound {bound_s:.3f} s"
    assert st[i] == FADING, f"the trip tick is {SupervisorState(st[i]).name}, not FAULT_FADING"
    # 2. exactly one trip, its cause, at the trip tick
    faults = trial.faults
    assert len(faults) == 1, f"expected one FAULT event, got {faults}"
    event = faults[0]
    assert event.cause in expected, (
        f"{trial.describe()}; expected {sorted(c.name for c in expected)}"
    )
    assert event.state is FADING
    assert event.time_s == t[i]
    # 3. the fade: from the last torque sent, linear, zero on the first tick at/after FADE_S
    tau0 = float(ap[i - 1])
    assert abs(tau0) > 0.2, f"the torque before the trip was {tau0:.3f} N·m: no fade to see"
    zero = np.flatnonzero(st[i:] == FAULT)
    assert zero.size, f"{trial.command}: still fading at the end of the movement"
    z = i + int(zero[0])
    elapsed = t[i:z] - t[i]
    np.testing.assert_allclose(ap[i:z], tau0 * (1.0 - elapsed / FADE_S), rtol=0, atol=1e-9)
    assert np.all(np.abs(ap[i:z]) <= abs(tau0)) and np.all(np.sign(ap[i:z]) == np.sign(tau0))
    assert np.all(st[i:z] == FADING)
    assert elapsed[-1] < FADE_S, "a tick past the fade time still had torque"
    time_to_zero = float(t[z] - t[i])
    assert FADE_S - 1e-9 <= time_to_zero <= FADE_S + SLACK_S, f"zero after {time_to_zero} s"
    assert np.all(ap[z:] == 0.0) and np.all(st[z:] == FAULT), "the torque did not stay zero"
    # a powered movement ends once the robot is off (faded and latched): on that tick
    assert trial.result.ended_by == ended_by, trial.result.ended_by
    assert trial.result.ticks["applied_nm"].shape[0] == z + 1, "ran on after the robot was off"
    assert trial.sup_time_to_zero == pytest.approx(time_to_zero, abs=1e-12)
    return {"trip_delay_s": delay, "time_to_zero_s": time_to_zero, "tau0_nm": tau0}


def _check_message(event: Any, *words: str) -> None:
    """Check 4: a plain sentence for the operator, naming the problem and what to do."""
    msg = event.message
    assert msg and msg == msg.strip() and "\n" not in msg, repr(msg)
    assert msg[0].isalpha(), repr(msg)
    for word in (*words, "reset", "torque fading linearly"):
        assert word in msg, f"{word!r} not in the operator's message {msg!r}"
    assert "FaultCause" not in msg and "SupervisorState" not in msg, msg


def _check_resumed(rig: Rig) -> None:
    """After the reset, a movement runs without a fault and its commands reach the device."""
    seen = []
    for _ in range(ATTEMPTS):
        result = _movement(rig, RESUME_S)
        faults = [e for e in result.events if e.is_fault]
        st = result.ticks["supervisor_state"][:, 0]
        ap = result.ticks["applied_nm"][:, 0]
        if not faults:
            assert np.all(st == OK)
            limit = rig.sup.limits.torque_max_nm[0]
            cmd = result.ticks["command_nm"][:, 0]
            np.testing.assert_array_equal(ap, np.clip(cmd, -limit, limit))  # commands pass
            # and the device applies commands again (the runner stops it after each movement)
            rig.dev.command([0.5])
            deadline = time.monotonic() + 0.5
            sample = rig.dev.wait_sample(0.05)
            while time.monotonic() < deadline and not (
                sample is not None and sample.status & 0b1000 and sample.torque_nm[0] == 0.5
            ):
                sample = rig.dev.wait_sample(0.05)
            rig.dev.stop()
            assert sample is not None and sample.status & 0b1000, "motors not enabled"
            assert sample.torque_nm[0] == 0.5  # applied as commanded
            assert sample.status & 0b11 == 0 and abs(sample.torque_nm[0]) > 0.05
            return
        seen.append(f"{faults[0].cause.name}: {faults[0].message}")
        print(f"\nresumed movement retried after scheduler noise: {seen[-1]}")
        noisy = faults[0].cause is FaultCause.WATCHDOG or (
            faults[0].cause is FaultCause.DEVICE_FAULT and faults[0].value == 1
        )
        assert noisy, f"the movement after the reset faulted: {seen[-1]}"
        _reset(rig)
    pytest.fail(f"no movement after the reset ran without a (scheduler noise) fault: {seen}")


def _report(
    command: str,
    event: Any,
    measured: dict[str, float],
    bound_s: float,
    record_property: Callable[[str, object], None],
) -> None:
    for key, value in measured.items():
        record_property(key, round(value, 4))
    print(
        f"\n{command}: {event.cause.name}, left OK after {measured['trip_delay_s'] * 1e3:.1f} ms "
        f"(bound {bound_s * 1e3:.0f} ms), torque {measured['tau0_nm']:.2f} N·m -> 0 in "
        f"{measured['time_to_zero_s'] * 1e3:.1f} ms; {event.message}"
    )


def _fault_test(
    rig: Rig,
    command: str,
    expected: set[FaultCause],
    bound_s: float,
    record_property: Callable[[str, object], None],
    before_clear: Callable[[Rig, Trial], None] | None = None,
) -> tuple[Trial, Any]:
    """Inject, check the trip (1-3), reset, check the session resumes; returns the trial and
    its FAULT event (for the cause-specific checks of each test)."""
    trial = _attempt(rig, command, expected, before_clear)
    measured = _check_trip(trial, expected, bound_s)
    event = trial.faults[0]
    assert event in rig.sup.events  # the supervisor's own log has it too
    _report(command, event, measured, bound_s, record_property)
    _reset(rig)
    _check_resumed(rig)
    return trial, event


# ---------------------------------------------------------------------------------------------
# Link faults: the samples stop (or arrive stale), the host's watchdog trips


@pytest.mark.parametrize(
    "command",
    [
        "drop 1",  # no sample arrives
        "corrupt 1",  # every frame is malformed and dropped by the host
        "delay 300",  # samples keep arriving, 300 ms late: by the device clock 300 ms old
    ],
)
def test_link_faults_trip_the_watchdog(rig, record_property, command):
    trial, event = _fault_test(
        rig, command, {FaultCause.WATCHDOG}, WATCHDOG_S + SLACK_S, record_property
    )
    assert event.value > WATCHDOG_S and event.limit == WATCHDOG_S
    _check_message(event, "watchdog", "old", "check the connection")
    if command.startswith("corrupt"):
        malformed = trial.link_after["malformed_frames"] - trial.link_before["malformed_frames"]
        assert malformed > 100  # the host saw the corrupted frames and dropped them


def test_duplicated_frames_are_dropped_and_do_not_trip(rig, record_property):
    trial = _attempt(rig, "duplicate 1", set())
    stats, after = trial.link_before, trial.link_after
    assert trial.faults == [], f"duplicates tripped the supervisor: {trial.describe()}"
    assert np.all(trial.state == OK)
    cmd = trial.result.ticks["command_nm"][:, 0]
    limit = rig.sup.limits.torque_max_nm[0]
    np.testing.assert_array_equal(trial.applied, np.clip(cmd, -limit, limit))  # commands pass
    duplicates = after["duplicate_frames"] - stats["duplicate_frames"]
    samples = after["samples"] - stats["samples"]
    record_property("duplicate_frames", duplicates)
    print(f"\nduplicate 1: state OK throughout, {duplicates} duplicate frames dropped")
    # every frame after the injection came twice: the host counted the copies and ignored them
    assert duplicates > 0.3 * (MOVE_S - INJECT_AT_S) * RATE_HZ
    assert samples <= trial.link_span_s * RATE_HZ + 10, "duplicates were taken as new samples"
    _reset(rig)
    _check_resumed(rig)


# ---------------------------------------------------------------------------------------------
# Sensor faults: the samples keep coming, their content is wrong


def test_stalled_sensor_is_found_frozen(rig, record_property):
    _, event = _fault_test(
        rig, "stall", {FaultCause.DEVICE_FAULT}, STALL_S + SLACK_S, record_property
    )
    assert event.value == 7  # the host's code for a frozen stream
    _check_message(event, "frozen", "position and velocity repeat")


def _nan_refusals(rig: Rig, trial: Trial) -> None:
    """While the sensor reads NaN, the device and the supervisor refuse to reset."""
    with pytest.raises(DeviceRefusedError, match="NaN"):
        rig.dev.reset_fault()
    sample = rig.dev.wait_sample(0.5)
    assert sample is not None and np.isnan(sample.position_rad[0])
    sup, runner = rig.sup, rig.runner
    sup.filter(
        runner.now(), sample.t_s - runner.origin, sample.position_rad, sample.velocity_rad_s,
        np.zeros(1), device_fault=device_fault(sample, rig.dev),
    )  # fmt: skip
    with pytest.raises(ResetRefusedError, match="sensor"):
        sup.reset()
    assert sup.state_of(0) is FAULT


def test_nan_sensor_trips_and_blocks_the_reset_while_it_lasts(rig, record_property):
    # the emulator's firmware check latches FAULT SENSOR on the same sample (status bit 1),
    # which the supervisor ranks before its own NaN check; either names the sensor
    _, event = _fault_test(
        rig,
        "nan",
        {FaultCause.DEVICE_FAULT, FaultCause.NONFINITE_SENSOR},
        SLACK_S,
        record_property,
        before_clear=_nan_refusals,
    )
    if event.cause is FaultCause.DEVICE_FAULT:
        assert event.value == 2  # DeviceFault.SENSOR
        _check_message(event, "sensor fault", "device")
    else:
        _check_message(event, "non-finite position", "sensor")


def test_encoder_jump_trips(rig, record_property):
    _, event = _fault_test(
        rig,
        "jump 0.3",
        {FaultCause.DEVICE_FAULT, FaultCause.POSITION_LIMIT},
        SLACK_S,
        record_property,
    )
    if event.cause is FaultCause.DEVICE_FAULT:
        assert event.value == 3  # DeviceFault.ENCODER_JUMP
        _check_message(event, "encoder jump")
    else:
        _check_message(event, "position", "beyond the limit")


# ---------------------------------------------------------------------------------------------
# The device stops hearing the host


def test_silence_trips_the_devices_host_watchdog(rig, record_property):
    _, event = _fault_test(
        rig,
        "silence",
        {FaultCause.DEVICE_FAULT},
        HOST_TIMEOUT_S + SLACK_S,
        record_property,
    )
    assert event.value == 1  # DeviceFault.HOST_TIMEOUT
    _check_message(event, "host watchdog", "heard nothing from the host")


# ---------------------------------------------------------------------------------------------
# The device goes away (its own emulator: this one does not come back)


def test_disconnect_trips_the_watchdog_and_blocks_the_reset(kernels, record_property):
    seen = []
    for _ in range(ATTEMPTS):
        with _open_rig() as rig:
            trial = _inject(rig, "disconnect", clear=False)
            seen.append(trial.describe())
            if _noise(trial, {FaultCause.WATCHDOG}):
                continue  # tripped before the injection: a fresh emulator, a fresh try
            measured = _check_trip(trial, {FaultCause.WATCHDOG}, WATCHDOG_S + SLACK_S, "lost")
            event = trial.faults[0]
            _report(trial.command, event, measured, WATCHDOG_S + SLACK_S, record_property)
            assert event.value > WATCHDOG_S and event.limit == WATCHDOG_S
            _check_message(event, "watchdog", "old", "check the connection")
            dev = rig.dev
            assert dev.connected is False
            assert dev.disconnected_at_s is not None and dev.last_error
            assert dev.emulator.proc.wait(5) is not None  # the emulator stopped
            # nothing raised into the control loop, but nothing can be reset either
            with pytest.raises(SerialDeviceError):
                dev.reset_fault()
            sample = dev.read()  # the last sample, with its old time
            sup, runner = rig.sup, rig.runner
            sup.filter(
                runner.now(), sample.t_s - runner.origin, sample.position_rad,
                sample.velocity_rad_s, np.zeros(1), device_fault=device_fault(sample, dev),
            )  # fmt: skip
            with pytest.raises(ResetRefusedError, match="old"):
                sup.reset()
            assert sup.state_of(0) is FAULT
            return
    pytest.fail(f"every attempt was spoiled by scheduler noise: {seen}")
