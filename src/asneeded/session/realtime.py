"""The real-time session runner: the same movements as the simulated runner, on a real clock.

:class:`RealtimeRunner` drives any :class:`~asneeded.devices.base.Device` (a microcontroller over
the serial link, the emulator behind a pseudo-terminal) one tick at a time, through the one
safety supervisor::

    sample = device.read()  ->  controller.step()  ->  supervisor.filter()  ->  device.command()

Ticks run on a dedicated thread (nothing else of the program runs on it; store writes happen
between movements) and are paced in one of two ways:

- ``pace="clock"`` (default): tick k starts at the deadline ``t0 + k·dt`` of a monotonic clock.
  The thread sleeps until shortly before the deadline and spins the rest (``spin_s``); a tick
  that starts more than one period late is a missed deadline. The sample used is the newest the
  device has; it may be older than one tick, and the supervisor's watchdog judges its age.
- ``pace="device"``: each tick waits for the device's next sample (a device that streams at its
  own rate, or the emulator in lock-step mode, paces the loop). A sample that does not come
  within ``sample_timeout_s`` lets the tick run on the old one, so the watchdog still trips.
  A movement starts with a stop command, so that a device that answers commands (lock step)
  sends the sample its first tick needs: one tick of zero torque more than the simulation.

Clocks: the supervisor's clock is ``time.monotonic()`` minus the runner's origin; the device
stamps its samples on ``time.monotonic()`` when they arrive (SerialDevice does), so the sample
age is measured on the host, where the watchdog lives. The controller's time advances by the
device period per tick (its trajectories are in ticks, as in the simulation).

A movement ends early (``MovementResult.ended_by``) when the device's link is lost ("lost": a
read or write failed, the device's process died; once the watchdog has tripped and faded), when
a powered movement's supervisor has latched a fault on every unit and faded to zero ("fault":
the robot is off; nothing is gained by running on; an unpowered movement goes on measuring),
when the operator asked to stop (``stop_request`` set: an operator stop with its fade,
"stopped"), or, paced by the device, when no sample has come for :data:`SILENT_END_S`, or the
movement has taken twice its duration plus a second of wall time ("silent"). So no movement
takes much longer than its duration, whatever the device does.

Between movements, :meth:`RealtimeRunner.operator_reset` is the simulated operator: it resets
only once the cause is gone (the link within the watchdog's budget for
:data:`RESET_PROBE_TICKS` fresh samples, finite and not frozen; the device's own latch cleared)
and otherwise says why it did not.

Timing statistics (:class:`TickTiming`) collect every tick's lateness (start minus deadline) and
period; :meth:`TickTiming.summary` gives p50/p99/p99.9 and the missed-deadline rate, which the
therapy session records with the session and prints at its end.
"""

from __future__ import annotations

import contextlib
import gc
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from asneeded._priority import TICK_PRIORITY, try_realtime_priority
from asneeded._validation import ParameterError
from asneeded.control.base import Observation, TrialSpec
from asneeded.devices.base import Device
from asneeded.models.joint_patient import CURSOR_AHEAD, CURSOR_ROWS
from asneeded.session.errors import DeviceLostError, StopRequest
from asneeded.session.live import MAHI_FIELDS, LiveFeed
from asneeded.session.runner import MovementResult
from asneeded.session.sim_loop import RECORD_ROWS
from asneeded.session.supervisor import (
    SafetySupervisor,
    SupervisorLimits,
    SupervisorState,
)
from asneeded.store.journal import TrialJournal

__all__ = [
    "RealtimeConfig",
    "RealtimeRunner",
    "TickTiming",
    "device_fault",
    "sleep_until",
    "warm_up_supervisor",
]

PACES = ("clock", "device")
#: How often a trial in progress is appended to its journal, s (half the 100 ms the store may
#: lose, so a late flush still keeps the promise).
JOURNAL_EVERY_S = 0.05
#: Fraction of the range of motion within which a movement counts as having reached its target
#: when the device reports no patient summary of its own (a real patient).
REACHED_FRACTION = 0.05
#: Device pacing: a movement ends ("silent") when no sample has come for this long, s (each tick
#: waits ``sample_timeout_s``; the watchdog has tripped long before).
SILENT_END_S = 1.0
#: Fresh samples, each within the watchdog's budget, finite and not frozen, that show the
#: simulated operator that a fault's cause is gone before it resets (100 ms at 1 kHz).
RESET_PROBE_TICKS = 100


#: During a movement the interpreter's switch interval is at most this, s (see run_movement).
GIL_SWITCH_S = 2e-4


@dataclass(frozen=True)
class RealtimeConfig:
    """How the real-time runner keeps time.

    Attributes:
        pace: "clock" (deadlines of a monotonic clock at the device's rate) or "device" (each
            tick waits for the device's next sample).
        spin_s: how long before a deadline the thread stops sleeping and spins, s (0.1 ms: a
            SCHED_FIFO thread here wakes within 0.08 ms of its timer at p99.9, and each 0.1 ms
            more of spinning is a tenth of a core the browsers watching the session lack).
        sample_timeout_s: device pacing: the longest wait for a new sample, s.
        realtime_priority: ask the OS for a real-time scheduling class for the tick thread
            (SCHED_FIFO on Linux; silently kept normal when not permitted).
    """

    pace: str = "clock"
    spin_s: float = 0.0001
    sample_timeout_s: float = 0.05
    realtime_priority: bool = True

    def __post_init__(self) -> None:
        if self.pace not in PACES:
            raise ParameterError(f"pace must be one of {PACES}, got {self.pace!r}")
        for name in ("spin_s", "sample_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be a finite number of seconds >= 0")
        if self.sample_timeout_s == 0:
            raise ParameterError("sample_timeout_s must be > 0 s")


def sleep_until(deadline: float, spin_s: float, clock: Callable[[], float] = time.perf_counter):
    """Sleep until ``spin_s`` before ``deadline`` (s on ``clock``), then spin to it; return the
    clock reading at the end (>= deadline)."""
    while True:
        now = clock()
        left = deadline - now
        if left <= 0:
            return now
        if left > spin_s:
            time.sleep(left - spin_s)


class TickTiming:
    """Lateness and period of every tick (s), for one session."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._late: list[float] = []
        self._period: list[float] = []
        self._last_start = math.nan

    def tick(self, deadline_s: float, started_s: float) -> None:
        """Record one tick that should have started at ``deadline_s`` and did at ``started_s``."""
        self._late.append(started_s - deadline_s)
        if math.isfinite(self._last_start):
            self._period.append(started_s - self._last_start)
        self._last_start = started_s

    def gap(self) -> None:
        """The loop paused (between movements): the next period is not measured."""
        self._last_start = math.nan

    @property
    def ticks(self) -> int:
        return len(self._late)

    def summary(self) -> dict[str, float]:
        """Ticks, missed deadlines (lateness > one period) and their rate, and the lateness and
        period percentiles in ms (NaN without ticks)."""
        late = np.asarray(self._late) * 1e3
        period = np.asarray(self._period) * 1e3
        out: dict[str, float] = {"ticks": float(late.size), "period_target_ms": self.period_s * 1e3}
        missed = int(np.sum(late > self.period_s * 1e3)) if late.size else 0
        out["missed"] = float(missed)
        out["missed_rate"] = missed / late.size if late.size else math.nan
        for name, values in (("lateness", late), ("period", period)):
            for q, label in ((50, "p50"), (99, "p99"), (99.9, "p99_9")):
                out[f"{name}_{label}_ms"] = (
                    float(np.percentile(values, q)) if values.size else math.nan
                )
            out[f"{name}_max_ms"] = float(values.max()) if values.size else math.nan
        return out

    def describe(self) -> str:
        """One line for the operator."""
        s = self.summary()
        return (
            f"{int(s['ticks'])} ticks at {1e3 / s['period_target_ms']:.0f} Hz: lateness p50 "
            f"{s['lateness_p50_ms']:.3f} ms, p99 {s['lateness_p99_ms']:.3f} ms, p99.9 "
            f"{s['lateness_p99_9_ms']:.3f} ms; {int(s['missed'])} missed deadlines "
            f"({100 * (s['missed_rate'] if s['ticks'] else 0):.3f} %)"
        )


class RealtimeRunner:
    """Runs movements of one device's units on a real clock: device + controller + supervisor.

    The interface is :class:`~asneeded.session.runner.SimRunner`'s (``run_movement``, ``t_s``),
    so a therapy session runs on either. Optional device capabilities are used when present:
    ``begin_trial(target_rad)`` / ``end_trial() -> dict | None`` (the emulator's virtual patient
    sees the target and reports its own summary), ``cursor(rows)`` (what the display shows the
    patient each tick) and ``wait_sample(timeout_s)`` (device pacing).
    """

    def __init__(
        self,
        device: Device,
        controller: Any,
        supervisor: SafetySupervisor,
        config: RealtimeConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or RealtimeConfig()
        n = len(device.info.dofs)
        if supervisor.n != n or (controller is not None and controller.n != n):
            raise ParameterError("device, controller and supervisor must serve the same units")
        if self.config.pace == "device" and not hasattr(device, "wait_sample"):
            raise ParameterError("pace='device' needs a device with wait_sample()")
        self.device = device
        self.controller = controller
        self.supervisor = supervisor
        self.clock = clock
        self.origin = clock()
        self.dt_s = device.info.dt_s
        self.timing = TickTiming(self.dt_s)
        self.stall = StallDetector()
        warm_up_supervisor()
        self.t_s = 0.0  # the supervisor's clock at the last tick, s
        self.error: BaseException | None = None
        #: Set (from any thread, e.g. a signal handler) to stop: the movement in progress ends
        #: with an operator stop and its fade (``ended_by`` "stopped").
        self.stop_request = StopRequest()
        #: A watcher's feed (:data:`~asneeded.session.live.MAHI_FIELDS`), published every tick
        #: of a movement; it drops, never blocks (None: nobody watches).
        self.live: LiveFeed | None = None
        self._target = np.full(n, np.nan)

    def link_lost(self) -> str | None:
        """Why the device's link is gone (a read or write failed), or None while it is up."""
        dev = self.device
        if getattr(dev, "connected", True):
            return None
        why = getattr(dev, "last_error", None) or "the link is down"
        return f"the device was lost: {why}"

    @property
    def n(self) -> int:
        return self.supervisor.n

    def fresh_sample(self, timeout_s: float = 0.5) -> Any:
        """A sample taken now (between movements): on a device paced by commands, after a stop
        command; otherwise the next one streamed. The latest one when none comes in time."""
        dev = self.device
        if hasattr(dev, "wait_sample"):
            if self.config.pace == "device":
                dev.stop()
            got = dev.wait_sample(timeout_s)
            if got is not None:
                return got
        return dev.read()

    def operator_reset(self) -> str | None:
        """Between movements, after a trip: wait out a fade, check that the cause is gone, reset
        the device's own latch (if it has one) and the supervisor. None when every unit is OK
        again, else why the reset was not done (the cause persists). Raises DeviceLostError when the
        link is gone."""
        sup, dev = self.supervisor, self.device
        if not np.any(sup.state != 0):
            return None
        if lost := self.link_lost():
            raise DeviceLostError(lost)
        code = self._idle_tick()
        # a unit still fading cannot be reset: let the fade finish (zero command, fresh samples)
        fading = (int(SupervisorState.FADING_STOP), int(SupervisorState.FAULT_FADING))
        deadline = self.clock() + float(np.max(sup.limits.fade_time_s)) + 0.1
        while np.any(np.isin(sup.state, fading)) and self.clock() < deadline:
            time.sleep(self.dt_s)
            code = self._idle_tick()
        if code and hasattr(dev, "reset_fault"):
            try:
                dev.reset_fault()
            except RuntimeError as exc:  # refused, or no answer: the device's cause persists
                if lost := self.link_lost():
                    raise DeviceLostError(lost) from exc
                return f"the device did not reset its fault: {exc}"
        if why := self.link_problem(RESET_PROBE_TICKS):
            return why
        try:
            sup.reset()
        except RuntimeError as exc:
            return str(exc)
        return None

    def link_problem(self, ticks: int) -> str | None:
        """Run ``ticks`` idle supervisor ticks on fresh samples; why the link or the sensor is
        not fit for powered control, or None. Raises DeviceLostError.

        Fresh means within the watchdog's budget, measured as the round trip where the device
        acknowledges commands: each probe sends a stop and waits for the sample that has applied
        it (``ack_seq``), so a link that is late (a constant delay looks like a clock offset to
        the sample's timestamp) or silent shows. Then: finite, not frozen, no device fault."""
        dev, sup = self.device, self.supervisor
        budget = float(np.min(sup.limits.watchdog_timeout_s))
        waits = hasattr(dev, "wait_sample")
        for _ in range(ticks):
            if not waits:
                time.sleep(self.dt_s)
                sample, late = dev.read(), None
            else:
                sample, late = self._round_trip(budget)
            if lost := self.link_lost():
                raise DeviceLostError(lost)
            if sample is None:
                return (
                    f"no sample came within the watchdog's {budget * 1e3:.0f} ms: the link has "
                    "not recovered"
                )
            code = self._supervise_idle(sample)
            age = self.clock() - sample.t_s
            if late is not None or age > budget:
                ms = (late if late is not None else age) * 1e3
                return (
                    f"the device answers {ms:.0f} ms late, over the watchdog's "
                    f"{budget * 1e3:.0f} ms: the link is still late"
                )
            finite = np.all(np.isfinite(sample.position_rad)) and np.all(
                np.isfinite(sample.velocity_rad_s)
            )
            if not finite:
                return "the sensor still reads NaN: check the encoder and its cable"
            if code == STALLED_SENSOR:
                return "the sensor stream is still frozen: check the encoder"
            if code:
                return f"the device still reports a fault of its own (code {code})"
        return None

    def _round_trip(self, budget: float) -> tuple[Any, float | None]:
        """Send a stop and wait up to ``budget`` for the sample that acknowledges it; (the last
        sample seen or None, the time waited when no acknowledgement came in time or None)."""
        dev = self.device
        t0 = self.clock()
        seq = dev.stop()
        sample = None
        while True:
            left = budget - (self.clock() - t0)
            got = dev.wait_sample(max(left, 0.0)) if left > 0 else None
            if got is None:
                return sample, (None if sample is None or seq is None else self.clock() - t0)
            sample = got
            ack = getattr(got, "ack_seq", None)
            if seq is None or ack is None or ((ack - seq) & 0xFFFF) < 0x8000:
                return sample, None  # applied (ack_seq at or past the stop's number)

    def _idle_tick(self) -> int:
        """One supervisor tick between movements: a fresh sample, no command; the device's
        fault code it reported."""
        return self._supervise_idle(self.fresh_sample())

    def start_angle(self) -> np.ndarray:
        """Where the joint is before a movement: one idle supervisor tick on a fresh sample
        (a NaN sensor or a stale sample trips the supervisor here, between movements), rad."""
        if lost := self.link_lost():
            raise DeviceLostError(lost)
        sample = self.fresh_sample()
        self._supervise_idle(sample)
        return np.asarray(sample.position_rad, dtype=np.float64)

    def _supervise_idle(self, sample: Any) -> int:
        code = device_fault(sample, self.device, self.stall(sample))
        t = max(self.now(), self.t_s)
        self.supervisor.filter(
            t, sample.t_s - self.origin, sample.position_rad, sample.velocity_rad_s,
            np.zeros(self.n), device_fault=code,
        )  # fmt: skip
        self.t_s = t
        return code

    def now(self) -> float:
        """The supervisor's clock now, s."""
        return self.clock() - self.origin

    def run_movement(
        self,
        spec: TrialSpec,
        duration_s: float,
        *,
        powered: bool = True,
        record: bool = True,
        stop_when: Callable[[], bool] | None = None,
        check_every_s: float = 0.1,
        journal: TrialJournal | None = None,
        journal_every_s: float = JOURNAL_EVERY_S,
    ) -> MovementResult:
        """Show the target, run up to ``duration_s`` on the clock, end the trial (see SimRunner).

        The ticks run on their own thread; this call waits for it. An exception on the tick
        thread stops the device (torque off) and is raised here. With ``journal`` (and
        ``record``) the ticks so far are appended to it every ``journal_every_s`` while the
        movement runs, so a crash loses at most that much.
        """
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ParameterError(f"duration_s must be > 0, got {duration_s!r}")
        dev = self.device
        ctrl = self.controller if powered else None
        if hasattr(dev, "begin_trial"):
            dev.begin_trial(spec.target_rad)
        if ctrl is not None:
            ctrl.begin_trial(spec)
        self._target = np.broadcast_to(np.asarray(spec.target_rad, dtype=np.float64), (self.n,))
        n_ticks = round(duration_s / self.dt_s)
        rec = np.full((len(RECORD_ROWS), n_ticks, self.n), np.nan) if record else None
        events_before = len(self.supervisor.events)
        off_at_start = self.supervisor.state != 0
        started = self.now()
        box: dict[str, Any] = {}
        worker = threading.Thread(
            target=self._tick_loop,
            args=(ctrl, n_ticks, rec, stop_when, check_every_s, box),
            name="asneeded-ticks",
            daemon=True,
        )
        gc_enabled = gc.isenabled()
        gc.disable()  # no cycle collection pauses mid-movement (reference counting still frees)
        # the tick waits for the interpreter lock at most this long when another thread of the
        # process (the journal, a link's reader) holds it: Python's default is 5 ms, five ticks
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, GIL_SWITCH_S))
        try:
            worker.start()
            if journal is not None and rec is not None:
                self._journal_while(worker, journal, journal_every_s, rec, box)
            worker.join()
        finally:
            sys.setswitchinterval(switch)
            if gc_enabled:
                gc.enable()
        if "error" not in box:
            dev.stop()  # between movements the motor holds no torque (the next one commands)
        self.timing.gap()
        if "error" in box:
            self.error = box["error"]
            raise box["error"]
        done = box["done"]
        result = MovementResult(started_s=started, ended_s=self.t_s, movement_s=done * self.dt_s)
        result.ended_by = box.get("ended_by", "time")
        result.problem = box.get("problem")
        if rec is not None:
            result.ticks = {"time_s": np.repeat(box["times"][:done, None], self.n, axis=1)}
            result.ticks.update({name: rec[i, :done] for i, name in enumerate(RECORD_ROWS)})
        patient = dev.end_trial() if hasattr(dev, "end_trial") else None
        last = box["last_position"]
        reached = np.abs(last - spec.target_rad) <= REACHED_FRACTION * spec.rom_rad
        result.patient = {"reached": reached} if not patient else _as_arrays(patient)
        result.patient.setdefault("measured_reached", reached)
        result.events = self.supervisor.events[events_before:]
        if ctrl is not None:
            faulted = off_at_start.copy()
            faulted[[e.unit for e in result.events if e.is_fault]] = True
            result.controller = ctrl.end_trial(learn=~faulted)
        return result

    def _journal_while(self, worker, journal, every_s, rec, box) -> None:
        """Append the ticks recorded so far to ``journal`` every ``every_s`` until the tick
        thread ends, then the rest."""
        written = 0
        while True:
            worker.join(every_s)
            alive = worker.is_alive()
            upto = box.get("progress", 0)
            if upto > written:
                cols = {"time_s": box["times"][written:upto]}
                cols.update({name: rec[i, written:upto, 0] for i, name in enumerate(RECORD_ROWS)})
                journal.append(cols)
                written = upto
            if not alive:
                return

    # ------------------------------------------------------------------ the tick thread

    def _tick_loop(self, ctrl, n_ticks, rec, stop_when, check_every_s, box) -> None:
        try:
            if self.config.realtime_priority:
                try_realtime_priority(TICK_PRIORITY)
            self._ticks(ctrl, n_ticks, rec, stop_when, check_every_s, box)
        except BaseException as exc:  # the robot goes safe first, then the caller is told
            box["error"] = exc
            with contextlib.suppress(Exception):  # already failing: the first error is reported
                self.device.stop()

    def _ticks(self, ctrl, n_ticks, rec, stop_when, check_every_s, box) -> None:
        dev, sup, cfg, dt = self.device, self.supervisor, self.config, self.dt_s
        n = self.n
        zeros = np.zeros(n)
        sent = np.zeros(n)
        times = np.empty(n_ticks)
        box["times"] = times
        has_cursor = hasattr(dev, "cursor")
        no_cursor = np.full((len(CURSOR_ROWS), n), np.nan)
        check_every = max(1, round(check_every_s / dt))
        perf = time.perf_counter
        live, nan = self.live, np.nan
        live_row = np.full((len(MAHI_FIELDS), n), np.nan)
        kind = (
            "aan" if hasattr(ctrl, "kd") else "st" if hasattr(ctrl, "f_th") else None
        )  # what the watcher is shown of the controller's state
        t0 = perf() + dt
        done = 0
        sample = dev.read()
        primed = False
        if cfg.pace == "device":
            # a device paced by the host's commands (the lock-step emulator) sends its next
            # sample only after a command: ask with a stop (zero torque for one tick)
            dev.stop()
            got = dev.wait_sample(cfg.sample_timeout_s)
            sample, primed = (got, True) if got is not None else (sample, False)
        stopping = False
        silent, silent_limit = 0, math.ceil(SILENT_END_S / cfg.sample_timeout_s)
        # paced by the device, a movement may take twice its duration (plus a second) of wall
        # time: a lock-step link runs faster than real time unless the device is failing
        paced = cfg.pace == "device"
        wall_limit = t0 + max(2.0 * n_ticks * dt, n_ticks * dt + SILENT_END_S)
        lost: str | None = None
        for k in range(n_ticks):
            if stop_when is not None and k and k % check_every == 0 and stop_when():
                box["ended_by"] = "stop_when"
                break
            if k and lost is None and not getattr(dev, "connected", True):
                lost = self.link_lost()  # unplugged, or its process died: fade out, then end
                box["problem"] = lost
            state = sup.state
            if k and state.any() and (ctrl is not None or stopping or lost):
                off = (state == _STOPPED) | (state == _FAULT)
                if off.all():  # every unit has faded to zero and latched: the robot is off
                    box["ended_by"] = "lost" if lost else "stopped" if stopping else "fault"
                    break
            if silent >= silent_limit:  # lock step with a device that no longer answers
                box["ended_by"] = "silent"
                box["problem"] = f"no sample from the device for {SILENT_END_S:g} s"
                break
            if paced and k % 100 == 0 and perf() > wall_limit:  # answers, but far too slowly
                box["ended_by"] = "silent"
                box["problem"] = f"the device answered {k} ticks in {perf() - t0:.1f} s"
                break
            if not stopping and self.stop_request.is_set():
                sup.stop(self.stop_request.reason)  # an operator stop, with its fade (no e-stop)
                self.stop_request.applied_at = perf()
                stopping = True
            deadline = t0 + k * dt
            if cfg.pace == "clock":
                started = sleep_until(deadline, cfg.spin_s, perf)
                sample = dev.read()
            else:
                fresh = None if primed else dev.wait_sample(cfg.sample_timeout_s)
                if lost is not None:  # no more samples: the watchdog counts wall time
                    time.sleep(dt)
                elif not primed and fresh is None:
                    silent += 1
                else:
                    silent = 0
                primed = False
                started = perf()
                if fresh is not None:
                    sample = fresh
                deadline = started  # paced by the device: lateness is not the runner's
            self.timing.tick(deadline, started)
            t = self.now()
            if t < self.t_s:
                t = self.t_s
            pos, vel = sample.position_rad, sample.velocity_rad_s
            if ctrl is not None:
                ok = np.isfinite(pos) & np.isfinite(vel)
                # a NaN sample reaches the supervisor (a sensor fault) but not the controller
                obs = Observation(t, np.where(ok, pos, 0.0), np.where(ok, vel, 0.0), dt)
                cmd = ctrl.step(obs)
                cursor = ctrl.cursor
            else:
                cmd, cursor = zeros, no_cursor
            sup.filter(
                t, sample.t_s - self.origin, pos, vel, cmd, out=sent,
                device_fault=device_fault(sample, dev, self.stall(sample)),
            )  # fmt: skip
            if has_cursor:  # the display's rows and the command: one write on a serial link
                dev.command(sent, cursor=cursor)
            else:
                dev.command(sent)
            if live is not None:
                row = live_row
                row[0], row[1], row[3] = pos, nan, self._target
                row[2] = np.where(cursor[3] == CURSOR_AHEAD, cursor[0], nan)  # the ghost
                row[4], row[5], row[6], row[7] = cmd, sent, sup.state, sup.cause
                if ctrl is not None:
                    row[1] = ctrl.desired_rad
                    if kind == "aan":
                        row[8], row[9] = ctrl.kd, ctrl.t_end
                        row[12] = ctrl.ctr_enabled
                    elif kind == "st":
                        row[10], row[11] = ctrl.f_th, ctrl.patient_force_nm
                live.publish(t, row)
            self.t_s = t
            times[k] = t
            if rec is not None:
                rec[0, k], rec[1, k] = pos, vel
                if ctrl is not None:
                    rec[2, k] = ctrl.desired_rad
                    rec[3, k] = cmd
                    est = getattr(ctrl, "estimated_torque", None)  # AAN: Y θ̂
                    rec[5, k] = est if est is not None else ctrl.patient_force_nm  # ST: the wall
                rec[4, k] = sent
                rec[6, k] = sup.state
            done = k + 1
            box["progress"] = done  # rows below are complete (the journal reads them)
        if lost is not None:
            box["ended_by"] = "lost"
        box["done"] = done
        box["times"] = times
        box["last_position"] = np.asarray(sample.position_rad, dtype=np.float64)


_STOPPED, _FAULT = int(SupervisorState.STOPPED), int(SupervisorState.FAULT)

#: Code of a stalled sensor stream (found by the host; after the protocol's DeviceFault codes).
STALLED_SENSOR = 7
#: New samples with bit-identical position and (non-zero) velocity that make a stalled sensor.
STALL_SAMPLES = 20


class StallDetector:
    """Finds a sensor stream that has frozen: new samples (by sequence number or timestamp)
    whose position and velocity repeat exactly while the velocity is not zero. A live encoder
    cannot do that (a joint that moves changes its angle; a noisy velocity never repeats)."""

    def __init__(self, samples: int = STALL_SAMPLES) -> None:
        self.samples = samples
        self._key: Any = None
        self._values: Any = None
        self.repeats = 0

    def __call__(self, sample: Any) -> bool:
        key = getattr(sample, "seq", None), sample.t_s
        if key == self._key:
            return self.repeats >= self.samples  # the same sample again: nothing new
        self._key = key
        values = (sample.position_rad.tobytes(), sample.velocity_rad_s.tobytes())
        moving = bool(np.any(np.asarray(sample.velocity_rad_s) != 0))
        self.repeats = self.repeats + 1 if values == self._values and moving else 0
        self._values = values
        return self.repeats >= self.samples


def warm_up_supervisor() -> None:
    """Run the supervisor's compiled kernels once on a throw-away supervisor (a tick, an event,
    a reset): the first call in a process loads (or compiles) each, a pause of up to seconds that
    no device watchdog should see (measured on a fresh clone: a kernel compiled at the first
    reset starved the heartbeat and the device's host watchdog tripped). Call it before opening
    a device whose watchdog counts the host's silence."""
    sup = SafetySupervisor(SupervisorLimits(-1.0, 1.0, 1.0, 1.0))
    sup.filter(0.0, 0.0, 0.0, 0.0, 0.0)
    sup.filter(0.001, 0.001, 0.0, 0.0, 5.0)  # a clamp: the kernel that logs an event, too
    sup.reset()  # and the reset's check (an operator's reset between movements)


def device_fault(sample: Any, device: Any, stalled: bool = False) -> int:
    """The fault the device reports having latched (a DeviceFault code; 0: none), from the
    sample's status bits (bit 0: host timeout, bit 1: a device fault) and its fault reports;
    :data:`STALLED_SENSOR` when the host found the stream frozen (``stalled``)."""
    status = int(getattr(sample, "status", 0) or 0)
    if stalled and not status & 0b11:
        return STALLED_SENSOR
    if not status & 0b11:
        return 0
    if status & 0b01:
        return 1  # DeviceFault.HOST_TIMEOUT
    faults = getattr(device, "faults", None)
    return int(faults[-1].code) if faults else 6  # the last one reported, else INTERNAL


def _as_arrays(summary: dict[str, Any]) -> dict[str, NDArray[Any]]:
    """A device's JSON patient summary as per-unit arrays (as JointPatients.end_trial gives)."""
    out = {}
    for key, value in summary.items():
        arr = np.atleast_1d(np.asarray(value))
        out[key] = arr
    return out
