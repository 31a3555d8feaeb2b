"""A therapy programme of simulated MAHI Exo-II sessions, recorded in the store.

One session (Frullo et al. sect. 2.3) is, per DOF: range-of-motion calibration and the evaluation
block (robot unpowered), then training with the AAN or ST controller until the DOF's share of the
session budget runs out. The virtual patient's state and the controller's learned state carry
from session to session through the store (patient attributes and trial controller states), so a
programme can be continued later. Times are simulated time.

A session's stored status is the truth. Every movement (calibration, evaluation, training) is
recorded with the supervisor's events, so a fault is an event wherever it happens. Before each
movement the simulated operator checks the robot: after a fault it resets once the cause is gone
and gives up after :data:`RESET_TRIES` refused resets, :data:`RESET_RETRY_S` apart; a device
whose link is lost ends the session at once. Either way the session ends "aborted", with an
event (kind "session", cause "aborted") that says why, every completed trial kept, the movement
in progress recorded as ``interrupted-<kind>``, and :class:`SessionAbortedError` raised to the
caller.
An operator stop (``stop`` set, e.g. by Ctrl-C or SIGTERM) ends it the same way.
"""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import asneeded
from asneeded._validation import ParameterError
from asneeded.control.base import Observation, TrialSpec
from asneeded.control.pehlivan_aan import AANController, AANParams, AANTuning
from asneeded.control.subject_triggered import T_ST as ST_T_ST
from asneeded.control.subject_triggered import T_TRIG as ST_TRIG
from asneeded.control.subject_triggered import TAU as ST_TAU
from asneeded.control.subject_triggered import (
    STController,
    STParams,
    STSessionPlan,
    STTherapistRules,
    plan_st_session,
)
from asneeded.devices.base import Device
from asneeded.devices.sim import SimDevice, mahi_info
from asneeded.models.joint_patient import JointPatientParams, JointPatients, JointPatientState
from asneeded.models.joint_presets import get_preset
from asneeded.models.recovery import RecoveryModel
from asneeded.session.errors import DeviceLostError, SessionAbortedError, StopRequest, stopped
from asneeded.session.events import record_supervisor_events
from asneeded.session.live import LiveFeed
from asneeded.session.protocols import (
    DOFS,
    ProtocolParams,
    evaluation_movements,
    training_movements,
)
from asneeded.session.realtime import RealtimeConfig, RealtimeRunner, warm_up_supervisor
from asneeded.session.runner import MovementResult, SimRunner
from asneeded.session.supervisor import SafetySupervisor, SupervisorLimits
from asneeded.store import Store
from asneeded.store.payloads import json_value

__all__ = [
    "DeviceFactory",
    "ProgressCallback",
    "SessionReport",
    "TherapyConfig",
    "run_programme",
    "run_session",
]

#: Opens the device of one DOF for one session: ``factory(dof, preset, seed, state_file)``
#: returns a context manager that yields the Device and closes it (the emulator of a virtual
#: patient of ``preset`` with ``seed``, continuing from the JSON state in ``state_file`` when it
#: exists and writing it back when it closes; or a serial port, which ignores it). None: the
#: simulated MAHI Exo-II, fused loop.
DeviceFactory = Callable[[str, str, int, str], contextlib.AbstractContextManager[Device]]
#: Told the progress within a session after each movement: ``on_progress(done_s, total_s)``,
#: the simulated seconds of the session's blocks done so far and in all (the session budget less
#: set-up, :attr:`ProtocolParams.working_s`). A DOF whose share of the budget has too little left
#: for one more movement counts as done, so the last call of a completed session has ``done_s ==
#: total_s``. A plain callable (a progress bar, a log line); it must not raise.
ProgressCallback = Callable[[float, float], None]

CONTROLLERS = ("aan", "st")
#: The simulated operator's resets after a fault: refused this many times in a row (the cause
#: persists), the session is given up (aborted, FAULT_PERSISTS).
RESET_TRIES = 3
#: Wall-clock time between two resets on a real-time device, s (the simulation does not wait:
#: its causes do not change with wall time).
RESET_RETRY_S = 1.0
#: The largest seed of a programme (session k uses seed + k; the devices seed * 16 + DOF).
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class TherapyConfig:
    """What to run (times in minutes and seconds as named).

    Attributes:
        controller: "aan" or "st".
        dofs: which DOFs to train, of elbow, forearm, wrist-fe, wrist-rud.
        protocol: session budget and blocks.
        hold_s: time after the AAN's allotted time (or the ST's carry) before the next movement.
        st_wait_s: how long the ST controller waits for the patient to trigger before the
            movement counts as not initiated.
        evaluation_s: duration of one unpowered evaluation movement.
        record_ticks: keep every tick of every training movement (a columnar file per trial);
            the calibration and evaluation movements are always kept (they are measurements).
        velocity_limit_rad_s: the supervisor's velocity limit.
        watchdog_timeout_s: the supervisor trips when the device's latest sample is older than
            this (a real-time device; the simulation's samples are never late).
        recovery: what drives the virtual patient's recovery in this session (a named
            hypothesis, :class:`~asneeded.models.recovery.RecoveryModel`; default ``work``).
            It is set here, with the session, and not in the patient's parameters: it is an
            assumption of the simulated experiment that must hold for every patient of a trial
            alike (a population draws patients, not hypotheses), it is recorded in each
            session's manifest, and the patient's own capacity (recovery_rate) stays with the
            patient. Only the simulated MAHI Exo-II applies it: a device's virtual patient (the
            emulator) recovers by its own model, so another hypothesis is refused there.
        st_rules: the ST therapist's session-by-session rules (F_th as a share of the joint's
            maximum, t_ST, the pause between repetitions; :class:`STTherapistRules`). An ST
            session's training rests the plan's pause between repetitions, not
            ``protocol.inter_trial_s`` (which the calibration and evaluation blocks and the AAN
            keep).
        aan_tuning: how the AAN departs from Table 2 in every DOF (r* scale, ΔK_D,max as a
            share of K_D,in; :class:`~asneeded.control.pehlivan_aan.AANTuning`; default the
            paper's).
    """

    controller: str = "aan"
    dofs: tuple[str, ...] = ("elbow",)
    protocol: ProtocolParams = field(default_factory=ProtocolParams)
    hold_s: float = 0.5
    st_wait_s: float = 8.0
    evaluation_s: float = 3.0
    record_ticks: bool = True
    velocity_limit_rad_s: float = 8.0
    watchdog_timeout_s: float = 0.05
    recovery: RecoveryModel = field(default_factory=RecoveryModel)
    st_rules: STTherapistRules = field(default_factory=STTherapistRules)
    aan_tuning: AANTuning = field(default_factory=AANTuning)

    def __post_init__(self) -> None:
        if not isinstance(self.aan_tuning, AANTuning):
            raise ParameterError(
                f"aan_tuning must be AANTuning, got {type(self.aan_tuning).__name__}"
            )
        if not isinstance(self.st_rules, STTherapistRules):
            raise ParameterError(
                f"st_rules must be STTherapistRules, got {type(self.st_rules).__name__}"
            )
        if not isinstance(self.recovery, RecoveryModel):
            raise ParameterError(
                f"recovery must be a RecoveryModel, got {type(self.recovery).__name__}"
            )
        if self.controller not in CONTROLLERS:
            raise ParameterError(
                f"controller must be one of {CONTROLLERS}, got {self.controller!r}"
            )
        bad = [d for d in self.dofs if d not in DOFS]
        if bad or not self.dofs:
            raise ParameterError(f"dofs must be some of {', '.join(DOFS)}; got {list(self.dofs)}")
        for name in (
            "hold_s", "st_wait_s", "evaluation_s", "velocity_limit_rad_s", "watchdog_timeout_s",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be > 0, got {v!r}")


@dataclass
class DofReport:
    """One DOF of one session."""

    dof: str
    rom_deg: tuple[float, float]
    repetitions: int = 0
    completed: int = 0
    mean_kd: float = math.nan  # N·m·s/deg, the paper's unit
    final_t_end_s: float = math.nan
    final_f_th_nm: float = math.nan
    faults: int = 0


@dataclass
class SessionReport:
    """What a session did, per DOF."""

    session_id: int
    number: int
    dofs: list[DofReport]
    timing: dict[str, dict[str, float]] = field(default_factory=dict)  # per DOF, real time
    patient_code: str = ""


def _summary(res: MovementResult, extra: dict[str, Any]) -> dict[str, Any]:
    out = {f"patient_{k}": json_value(v[0]) for k, v in res.patient.items()}
    out.update({f"controller_{k}": json_value(v[0]) for k, v in res.controller.items()})
    out.update({k: json_value(v) for k, v in extra.items()})
    out["faults"] = sum(1 for e in res.events if e.is_fault)
    if res.ended_by != "time":
        out["ended_by"] = res.ended_by
    return out


def _ticks(res: MovementResult) -> dict[str, np.ndarray] | None:
    """Unit 0's tick columns; time in float64, the rest in float32 (sensor-level precision)."""
    if not res.ticks:
        return None
    return {
        k: np.asarray(v[:, 0], dtype=np.float64 if k == "time_s" else np.float32)
        for k, v in res.ticks.items()
    }


#: A human operator's reset of a faulted robot: ``acknowledge(dof, cause, message)`` is called
#: before the reset of a fault between movements and returns once the operator has acknowledged
#: it (the console's banner and its button), or once the session's stop is set (then the session
#: stops). Without it the simulated operator resets as soon as the cause is gone.
Acknowledge = Callable[[str, str, str], None]


class _Dof:
    """Everything one DOF needs in a session."""

    def __init__(
        self,
        dof: str,
        params: JointPatientParams,
        state: dict | None,
        seed: int,
        cfg: TherapyConfig,
        ctrl_state: dict | None,
        device: Device | None = None,
        realtime: RealtimeConfig | None = None,
        stop: StopRequest | None = None,
        live: LiveFeed | None = None,
        acknowledge: Acknowledge | None = None,
    ) -> None:
        self.dof = dof
        self.acknowledge = acknowledge
        self.patients: JointPatients | None = None
        if device is not None:  # a real device (or the emulator): the patient is on its side
            info = device.info
            if info.dofs != (dof,):
                raise ParameterError(f"the device serves {list(info.dofs)}, the session {dof!r}")
            self.device: Device = device
        else:
            rec = cfg.recovery
            if state is None:
                self.patients = JointPatients(params, seed=seed, recovery=rec)
            else:
                state_ = JointPatientState.from_dict(state)
                self.patients = JointPatients(params, state=state_, recovery=rec)
            info = mahi_info(dof)
            self.device = SimDevice(self.patients, info)
        limits = SupervisorLimits(
            info.position_min_rad,
            info.position_max_rad,
            cfg.velocity_limit_rad_s,
            info.torque_limit_nm,
            watchdog_timeout_s=cfg.watchdog_timeout_s,
        )
        self.supervisor = SafetySupervisor(limits)
        self._seen = 0  # supervisor events already recorded (new_events)
        self.rom = (float(params.rom_min_rad[0]), float(params.rom_max_rad[0]))
        if cfg.controller == "aan":
            self.controller: AANController | STController = AANController(
                # the feedforward, a sum of overlapping RBFs (at most about 2.5 amplitudes for
                # the default widths), stays within the actuator's limit
                cfg.aan_tuning.params(dof, theta_max_nm=info.torque_limit_nm / 2.5),
                1,
                *self.rom,
            )
        else:
            self.controller = STController(STParams.for_device(info.torque_limit_nm))
        self.loaded_state = ctrl_state is not None  # the controller continues a stored state
        if isinstance(self.controller, STController) and ctrl_state is not None:
            self.controller.load_state_dict(ctrl_state, dof)
        elif ctrl_state is not None:
            self.controller.load_state_dict(ctrl_state)
        if device is None:
            self.runner: SimRunner | RealtimeRunner = SimRunner(
                self.device, self.controller, self.supervisor
            )
        else:
            self.runner = RealtimeRunner(device, self.controller, self.supervisor, realtime)
            self.runner.live = live
            if stop is not None:
                self.runner.stop_request = stop

    def run(
        self,
        store: Store,
        session_id: int,
        index: int,
        kind: str,
        spec: TrialSpec,
        duration_s: float,
        **kwargs: Any,
    ) -> MovementResult:
        """One movement; on a real-time device with ticks recorded, journaled while it runs.

        The pause between movements is counted in the session budget but not waited for: the
        device holds no torque between movements, and over a real pause the limb would sink
        under gravity, so the next movement would start elsewhere than in the simulation."""
        if not isinstance(self.runner, RealtimeRunner):
            return self.runner.run_movement(spec, duration_s, **kwargs)
        journal = None
        if kwargs.get("record", True):
            journal = store.open_journal(
                session_id, index, dof=self.dof, kind=kind, started_s=self.runner.now()
            )
        try:
            return self.runner.run_movement(spec, duration_s, journal=journal, **kwargs)
        finally:
            if journal is not None:
                journal.close()  # record_trial deletes it once the trial is in the store

    def start_angle(self) -> np.ndarray:
        """Where the joint is before a movement, rad: the simulated limb, or the device's fresh
        sample after an idle supervisor tick (a NaN or stale sample trips the supervisor)."""
        if self.patients is not None:
            return self.patients.angle_rad
        assert isinstance(self.runner, RealtimeRunner)
        return self.runner.start_angle()

    @property
    def faulted(self) -> bool:
        return bool(np.any(self.supervisor.state != 0))

    def new_events(self) -> list[Any]:
        """The supervisor's events since the last call: a movement's, or those of the idle
        ticks and resets between movements (so a fault is an event wherever it happens)."""
        events = self.supervisor.events
        seen, self._seen = self._seen, len(events)
        return events[seen:]

    def operator_reset(self) -> str | None:
        """The simulated operator resets the supervisor (and the device's latch) once the cause
        is gone; None when done, else why not. Between movements the controller is idle: the
        supervisor first sees one sample with no command, so a command left over from the
        stopped movement does not block the reset. Raises DeviceLostError."""
        if not self.faulted:
            return None
        if isinstance(self.runner, RealtimeRunner):
            return self.runner.operator_reset()
        # the operator waits for the torque to have faded out (a fault near a movement's end is
        # still fading when it ends) on the simulated clock, then the supervisor sees one idle
        # sample: a reset is refused only for a cause that persists
        wait = float(np.max(self.supervisor.limits.fade_time_s))
        self.runner.t_s += wait
        self.device.t_s = self.runner.t_s
        sample = self.device.read()
        t, sample_t = self.runner.t_s, sample.t_s
        self.supervisor.filter(t, sample_t, sample.position_rad, sample.velocity_rad_s, np.zeros(1))
        try:
            self.supervisor.reset()
        except RuntimeError as exc:
            return str(exc)
        return None


def _warm_up(cfg: TherapyConfig) -> None:
    """Run every compiled per-tick kernel once (numba compiles, or loads its cache, on the first
    call: seconds during which the host would send no heartbeat)."""
    info = mahi_info(cfg.dofs[0])
    warm_up_supervisor()
    if cfg.controller == "aan":
        ctrl: AANController | STController = AANController(
            AANParams.for_dof(cfg.dofs[0], theta_max_nm=1.0), 1, 0.2, 1.0
        )
    else:
        ctrl = STController(STParams.for_device(info.torque_limit_nm))
    ctrl.begin_trial(TrialSpec(0.2, 1.0, True, 0.8))
    ctrl.step(Observation(0.0, np.array([0.2]), np.array([0.0]), info.dt_s))
    ctrl.end_trial(learn=False)


def _record_events(store: Store, session_id: int, index: int, d: _Dof) -> None:
    """The supervisor's events since the last record (a movement's, powered or not, or those
    between movements), with the trial they belong to (or come before)."""
    record_supervisor_events(store, session_id, d.new_events(), index)


def _record_movement(
    store: Store,
    session_id: int,
    index: int,
    d: _Dof,
    kind: str,
    res: MovementResult,
    extra: dict[str, Any],
    controller_state: dict[str, Any] | None,
    stop: StopRequest | None = None,
) -> None:
    """Record one movement: its events, then its trial. A movement the device's loss or an
    operator stop cut short is kept as ``interrupted-<kind>`` (no controller state: it taught
    the controller nothing), and the session is then given up (SessionAbortedError)."""
    _record_events(store, session_id, index, d)
    cut = res.ended_by in ("lost", "stopped")
    summary = _summary(res, extra)
    if cut:
        summary.update(interrupted=True, completed=False)
    store.record_trial(
        session_id,
        index,
        dof=d.dof,
        kind=f"interrupted-{kind}" if cut else kind,
        started_s=res.started_s,
        ended_s=max(res.ended_s, res.started_s),
        summary=summary,
        controller_state=None if cut else controller_state,
        ticks=_ticks(res),
    )
    if res.ended_by == "lost":
        raise DeviceLostError(res.problem or "the device was lost")
    if res.ended_by == "stopped":
        raise stopped(stop)


def _ready(store: Store, session_id: int, index: int, d: _Dof, stop: StopRequest | None) -> float:
    """Before a movement: the operator's stop honoured, the robot reset if it faulted (only once
    the cause is gone, :data:`RESET_TRIES` refused tries; as many resets that fault again at once
    also give up), the start angle (rad) finite."""
    refused: list[str] = []
    resets = 0
    acknowledged = False  # the operator acknowledged the fault now being reset
    while True:
        if stop is not None and stop.is_set():
            raise stopped(stop)
        angle = d.start_angle()
        if not d.faulted and not np.all(np.isfinite(angle)):
            angle = d.start_angle()  # a NaN angle the supervisor has not judged yet: once more
        _record_events(store, session_id, index, d)  # a trip between movements is an event
        if not d.faulted and np.all(np.isfinite(angle)):
            return float(angle[0])
        if len(refused) >= RESET_TRIES:
            raise SessionAbortedError(
                f"the {d.dof} robot stayed in fault: {RESET_TRIES} resets were refused "
                f"({refused[-1]})",
                "FAULT_PERSISTS",
            )
        if resets >= RESET_TRIES:  # each reset done, and the robot faulted again at once
            raise SessionAbortedError(
                f"the {d.dof} robot faulted again right after each of {RESET_TRIES} resets",
                "FAULT_PERSISTS",
            )
        if d.acknowledge is not None and d.faulted and not acknowledged:
            # a human operator resets, when told; one acknowledgement covers the retries of its
            # reset (refused while the cause clears), a fault after a reset is asked anew
            trips = [e for e in d.supervisor.events if e.is_fault]
            cause = trips[-1].cause.name if trips else "FAULT"
            d.acknowledge(d.dof, cause, trips[-1].message if trips else "the robot is in fault")
            acknowledged = True
            if stop is not None and stop.is_set():
                raise stopped(stop)
        why = d.operator_reset()
        _record_events(store, session_id, index, d)
        t = d.runner.t_s
        if why is None and not d.faulted:
            store.record_event(session_id, t, "supervisor", "operator reset", trial_index=index)
            resets += 1
            acknowledged = False
            continue
        why = why or "a fault is still latched"
        refused.append(why)
        store.record_event(
            session_id, t, "supervisor", "reset refused", {"message": why}, trial_index=index
        )
        if isinstance(d.runner, RealtimeRunner) and len(refused) < RESET_TRIES:
            time.sleep(RESET_RETRY_S)


def _unpowered(
    store: Store,
    session_id: int,
    index: int,
    d: _Dof,
    cfg: TherapyConfig,
    kind: str,
    target: float,
    outward: bool,
    duration_s: float,
    rom: float,
    stop: StopRequest | None = None,
) -> MovementResult:
    """One movement with the robot unpowered (calibration, evaluation), recorded as a trial."""
    spec = TrialSpec(_ready(store, session_id, index, d, stop), target, outward, rom)
    # always recorded: the unpowered movements are the session's measurements (metrics)
    res = d.run(store, session_id, index, kind, spec, duration_s, powered=False, record=True)
    _record_movement(store, session_id, index, d, kind, res, {"target_rad": target}, None, stop)
    return res


def _therapist_sets_thresholds(
    store: Store, patient_code: str | None, dofs: dict[str, _Dof], rules: STTherapistRules
) -> dict[str, STSessionPlan]:
    """ST: the therapist's plan of this session per DOF (:func:`plan_st_session`): F_th as a
    share of the joint's maximum, t_ST and the pause between repetitions, set on each DOF's
    controller and returned (for the manifest).

    Session 1 (no stored controller state): the rules' initial plan. After a completed session:
    that session's plan (its manifest; from an older store, the controller state's F_th and
    t_ST with the initial pause) changed by its success rate (training movements triggered) and
    the patient's fatigue at its end; a DOF it did not train keeps its plan. With only aborted
    sessions before, the plan last in use is kept (no completed session to judge by)."""
    previous = []
    if patient_code is not None:
        previous = [s for s in store.list_sessions(patient_code) if str(s.status) == "completed"]
    detail = store.get_session(previous[-1].id) if previous else None
    stored_plans = {}
    if detail is not None:
        stored_plans = (detail.manifest.get("controller") or {}).get("session_plan") or {}
    plans: dict[str, STSessionPlan] = {}
    for dof, d in dofs.items():
        ctrl = d.controller
        if not isinstance(ctrl, STController):
            continue
        jmax = np.full(ctrl.n, ctrl.params.f_th_max)
        last = _last_plan(dof, ctrl, d.loaded_state, jmax, stored_plans.get(dof), rules)
        trials = []
        if detail is not None:
            trials = [t.summary for t in detail.trials if t.dof == dof and t.kind == "training"]
        if last is None:
            plan = plan_st_session(rules, dof, jmax, None)
        elif not trials:
            plan = last
        else:
            rate = np.mean([bool(t.get("completed")) for t in trials])
            fatigue = np.clip(float(trials[-1].get("patient_fatigue") or 0.0), 0.0, 1.0)
            plan = plan_st_session(rules, dof, jmax, last, rate, fatigue)
        ctrl.set_session(plan)
        plans[dof] = plan
    return plans


def _last_plan(
    dof: str,
    ctrl: STController,
    loaded: bool,
    jmax: np.ndarray,
    stored: dict[str, Any] | None,
    rules: STTherapistRules,
) -> STSessionPlan | None:
    """The plan of the last session: its manifest's, else the stored controller state's, else
    (an older state with only F_th, perhaps t_ST) one rebuilt from them with the rules' initial
    pause; None for a new patient (no stored state)."""
    if stored is not None:
        return STSessionPlan.from_dict(stored)
    if ctrl.plan is not None:
        return ctrl.plan
    if not loaded:
        return None
    share = np.clip(ctrl.f_th / jmax, rules.f_th_share_min, 1.0)
    return STSessionPlan(
        dof, jmax, share, share * jmax, ctrl.t_st.copy(), np.full(ctrl.n, rules.pause_init_s)
    )


def run_session(
    store: Store,
    patient_code: str | None,
    cfg: TherapyConfig,
    *,
    number: int,
    seed: int,
    on_movement: Callable[[str, int], None] | None = None,
    device: DeviceFactory | None = None,
    realtime: RealtimeConfig | None = None,
    preset: str | None = None,
    stop: StopRequest | None = None,
    on_progress: ProgressCallback | None = None,
    live: LiveFeed | None = None,
    acknowledge: Acknowledge | None = None,
) -> SessionReport:
    """Run one session of the programme for a stored (virtual) patient; return its report.

    ``patient_code`` None: a new patient of ``preset``, stored only once its devices are open
    (a run refused before it starts leaves nothing behind). ``device`` opens each DOF's device
    (default: the simulated MAHI Exo-II on the fused loop, simulated time); the movements then
    run on :class:`RealtimeRunner` with ``realtime``, and each DOF's tick timing is recorded
    with the session (an event "timing") and reported. The patient's lease is held throughout:
    a second session of the same patient is refused (PatientBusyError). ``stop``: set it to
    stop the session (an operator stop; SessionAbortedError). ``on_progress``: see
    :data:`ProgressCallback`. ``live``: a watcher's feed (:mod:`asneeded.session.live`) the
    tick loop of a device's session publishes to (the console); it needs ``device``.
    ``acknowledge``: see :data:`Acknowledge` (default: the simulated operator resets a fault
    once its cause is gone).
    """
    if live is not None and device is None:
        raise ParameterError(
            "a live feed needs a session on a device (the simulated session runs faster than "
            "real time): open it with device=..."
        )
    seeded: dict[str, str] = {}  # the state files as written for the devices, per DOF
    created: list[str] = []  # the new patient's code, once stored
    lease = store.lease_patient(patient_code) if patient_code else contextlib.nullcontext()
    with lease, tempfile.TemporaryDirectory(prefix="asneeded-") as states_dir:
        try:
            with contextlib.ExitStack() as stack:
                report = _run_session(
                    stack, store, patient_code, preset, cfg, number, seed, on_movement, device,
                    realtime, Path(states_dir), seeded, stop, created, on_progress, live,
                    acknowledge,
                )  # fmt: skip
        finally:
            # the devices are closed: each emulator has written its virtual patient's state
            # (kept after an aborted session too: the patient did those movements)
            code = patient_code or (created[0] if created else None)
            if code is not None:
                _carry_device_patients(store, code, cfg, Path(states_dir), seeded)
    return report


def _carry_device_patients(
    store: Store, code: str, cfg: TherapyConfig, folder: Path, seeded: dict[str, str]
) -> None:
    """Store the states an emulator's virtual patients ended the session with (after the
    48-hour rest), as the simulated path stores its own."""
    preset = get_preset(store.get_patient(code).preset)
    states = dict((store.get_patient(code).attributes or {}).get("virtual_patient", {}))
    found = False
    for dof in cfg.dofs:
        path = folder / f"{dof}.json"
        text = path.read_text() if path.is_file() else None
        if text is None or text == seeded.get(dof):
            continue  # not rewritten by a device (a real one, or it died): keep the stored one
        patients = JointPatients(preset[dof], state=JointPatientState.from_dict(json.loads(text)))
        patients.end_session(rest_hours=48.0)
        states[dof] = patients.state.to_dict()
        found = True
    if found:
        store.update_attributes(code, {"virtual_patient": states})


def _run_session(
    stack: contextlib.ExitStack,
    store: Store,
    patient_code: str | None,
    new_preset: str | None,
    cfg: TherapyConfig,
    number: int,
    seed: int,
    on_movement: Callable[[str, int], None] | None,
    device: DeviceFactory | None,
    realtime: RealtimeConfig | None,
    states_dir: Path,
    seeded: dict[str, str],
    stop: StopRequest | None,
    created: list[str],
    on_progress: ProgressCallback | None = None,
    live: LiveFeed | None = None,
    acknowledge: Acknowledge | None = None,
) -> SessionReport:
    if patient_code is not None:
        patient = store.get_patient(patient_code)
        if patient.preset is None:
            raise ParameterError(
                f"patient {patient_code} has no virtual-patient preset to simulate"
            )
        preset_name, states = patient.preset, (patient.attributes or {}).get("virtual_patient", {})
    elif new_preset is None:
        raise ParameterError("give a patient preset or a stored patient code")
    else:
        preset_name, states = new_preset, {}
    preset = get_preset(preset_name)
    if device is not None and cfg.recovery != RecoveryModel():
        raise ParameterError(
            f"the recovery hypothesis {cfg.recovery.name!r} needs the simulated MAHI Exo-II: a "
            "device's virtual patient (the emulator) recovers by its own model (work)"
        )
    manifest = {
        "software": {"package": "asneeded", "version": asneeded.__version__},
        "device": {"kind": "sim-mahi-exo-ii", "rate_hz": 1000.0},  # replaced below for a device
        "controller": {"kind": cfg.controller},
        "protocol": asdict(cfg.protocol),
        "patient": {"preset": preset_name},
        "session_number": number,
        "seed": seed,
        "dofs": list(cfg.dofs),
        "recovery": cfg.recovery.to_dict(),  # the hypothesis that drove the patient's recovery
    }
    dofs = {}
    if device is not None:
        _warm_up(cfg)  # compile before a device's watchdog starts counting the host's silence
    for k, dof in enumerate(cfg.dofs):
        dev = None
        if device is not None:
            state_file = states_dir / f"{dof}.json"
            if states.get(dof) is not None:
                seeded[dof] = json.dumps(states[dof])
                state_file.write_text(seeded[dof])
            dev = stack.enter_context(device(dof, preset_name, seed * 16 + k, str(state_file)))
            info = dev.info
            manifest["device"] = {"kind": info.name, "rate_hz": info.rate_hz, "real_time": True}
        dofs[dof] = _Dof(
            dof,
            preset[dof],
            states.get(dof),
            seed * 16 + k,
            cfg,
            store.last_controller_state(patient_code, dof) if patient_code else None,
            dev,
            realtime,
            stop,
            live,
            acknowledge,
        )
    for d in dofs.values():
        if isinstance(d.runner, RealtimeRunner):  # session time 0 on the host's monotonic clock
            manifest["device"].setdefault("monotonic_origin_s", {})[d.dof] = d.runner.origin
    manifest["supervisor"] = {d: x.supervisor.limits.to_dict() for d, x in dofs.items()}
    if cfg.controller == "aan":
        manifest["controller"]["params"] = {d: asdict(x.controller.params) for d, x in dofs.items()}
    else:
        manifest["controller"]["params"] = {d: asdict(x.controller.params) for d, x in dofs.items()}
        # the therapist's settings of this session, per DOF (the next session's starting point)
        plans = _therapist_sets_thresholds(store, patient_code, dofs, cfg.st_rules)
        manifest["controller"]["therapist_rules"] = cfg.st_rules.to_dict()
        manifest["controller"]["session_plan"] = {d: x.to_dict() for d, x in plans.items()}
    if patient_code is None:  # everything is ready: only now is the new patient stored
        patient_code = store.new_patient(preset=preset_name)
        created.append(patient_code)
    session_id = store.start_session(patient_code, manifest)
    index = 0
    reports = []
    p = cfg.protocol
    per_dof_s = p.working_s / len(cfg.dofs)
    try:
        for k, (dof, d) in enumerate(dofs.items()):
            rep = DofReport(dof, (math.degrees(d.rom[0]), math.degrees(d.rom[1])))
            reports.append(rep)
            told = None
            if on_progress is not None:

                def told(used: float, k: int = k) -> None:  # this DOF's share, then the next's
                    on_progress(k * per_dof_s + min(used, per_dof_s), p.working_s)

            index = _run_dof(
                store, session_id, index, d, cfg, per_dof_s, rep, on_movement, stop, told
            )
            if told is not None:
                told(per_dof_s)
        for d in dofs.values():  # completed means: the robot is OK at the end, not left faulted
            _ready(store, session_id, index, d, stop)
    except SessionAbortedError as exc:
        _abort(store, session_id, dofs, exc)
        raise
    except BaseException as exc:
        with contextlib.suppress(Exception):  # the store may be what failed
            why = f"the session stopped on an error: {type(exc).__name__}: {exc}"
            store.record_event(session_id, _now(dofs), "session", "aborted", {"message": why})
        with contextlib.suppress(Exception):
            store.end_session(session_id, status="aborted")
        raise
    # the patient rests until the next session; its model state carries over
    new_states = dict(states)
    timing = _record_timing(store, session_id, dofs)
    for dof, d in dofs.items():
        if d.patients is not None:  # the joint's scheduled minutes: the same for every group
            d.patients.end_session(rest_hours=48.0, therapy_minutes=per_dof_s / 60.0)
            new_states[dof] = d.patients.state.to_dict()
    store.update_attributes(patient_code, {"virtual_patient": new_states})
    store.end_session(session_id)
    return SessionReport(session_id, number, reports, timing, patient_code)


def _now(dofs: dict[str, _Dof]) -> float:
    """The session's clock now (the latest of its DOFs' runners), s."""
    return max((d.runner.t_s for d in dofs.values()), default=0.0)


def _record_timing(store: Store, session_id: int, dofs: dict[str, _Dof]) -> dict[str, Any]:
    """A real-time device's tick timing (event "timing") and link counters (event "link":
    frames lost, duplicated, malformed; faults the device reported), per DOF."""
    timing = {}
    for dof, d in dofs.items():
        if not isinstance(d.runner, RealtimeRunner):
            continue
        if d.runner.timing.ticks:
            timing[dof] = d.runner.timing.summary()
            store.record_event(session_id, d.runner.t_s, "timing", dof, {**timing[dof], "dof": dof})
        stats = getattr(d.device, "link_stats", None)
        if callable(stats):
            link = {k: json_value(v) for k, v in stats().items() if k != "last_protocol_error"}
            store.record_event(session_id, d.runner.t_s, "link", dof, {**link, "dof": dof})
    return timing


def _abort(store: Store, session_id: int, dofs: dict[str, _Dof], exc: SessionAbortedError) -> None:
    """Store an aborted session as it is: the loss of the device as a fault event, the reason
    as a session event, the tick timing so far, the status "aborted"."""
    t = _now(dofs)
    with contextlib.suppress(Exception):  # the store may be what failed: the status matters most
        if exc.cause == "DEVICE_LOST":
            store.record_event(session_id, t, "fault", "DEVICE_LOST", {"message": exc.reason})
        detail = {"message": exc.reason, "cause": exc.cause}
        if exc.signal:
            detail["signal"] = exc.signal
        store.record_event(session_id, t, "session", "aborted", detail)
        _record_timing(store, session_id, dofs)
    store.end_session(session_id, status="aborted")


def _run_dof(
    store: Store,
    session_id: int,
    index: int,
    d: _Dof,
    cfg: TherapyConfig,
    per_dof_s: float,
    rep: DofReport,
    on_movement: Callable[[str, int], None] | None,
    stop: StopRequest | None,
    progress: Callable[[float], None] | None = None,
) -> int:
    """One DOF's blocks: calibration, evaluation, training; returns the next trial index.
    ``progress`` is told the DOF's simulated seconds used after each movement."""
    p = cfg.protocol
    dof = d.dof
    used = 0.0
    lo, hi = d.rom
    # range-of-motion calibration: to each comfortable extreme, robot unpowered
    reached = []
    for target, out in ((hi, True), (lo, False)):
        res = _unpowered(
            store, session_id, index, d, cfg, "calibration", target, out, p.calibration_s,
            hi - lo, stop,
        )  # fmt: skip
        angle = res.ticks["true_angle_rad"][:, 0] if res.ticks else d.start_angle()
        if not np.any(np.isfinite(angle)):  # a real device: the measured angle
            angle = res.ticks["position_rad"][:, 0]
        ok = angle[np.isfinite(angle)]
        if ok.size:
            reached.append(float(np.max(ok) if out else np.min(ok)))
        else:  # the sensor gave nothing (a faulted movement): keep the nominal extreme
            reached.append(target)
        index += 1
        used += p.calibration_s + p.inter_trial_s
        if progress is not None:
            progress(used)
    rep.rom_deg = (math.degrees(reached[1]), math.degrees(reached[0]))
    if reached[0] - reached[1] > 0.25 * (hi - lo):  # targets from the measured range
        lo, hi = reached[1], reached[0]
    for mv in evaluation_movements(dof, lo, hi, p):
        res = _unpowered(
            store, session_id, index, d, cfg, "evaluation", mv.target_rad, mv.outward,
            cfg.evaluation_s, hi - lo, stop,
        )  # fmt: skip
        rep.faults += sum(1 for e in res.events if e.is_fault)
        index += 1
        used += cfg.evaluation_s + p.inter_trial_s
        if progress is not None:
            progress(used)
    kds = []
    pause = p.inter_trial_s  # the rest between repetitions: the ST therapist's, once set
    if isinstance(d.controller, STController) and d.controller.pause_s is not None:
        pause = float(d.controller.pause_s[0])
    for mv in training_movements(dof, lo, hi, p):
        if isinstance(d.controller, AANController):
            duration = float(d.controller.t_end[0]) + cfg.hold_s
        else:  # the wait for the trigger, this session's carry time, the hold
            duration = cfg.st_wait_s + float(d.controller.t_st[0]) + cfg.hold_s
        if used + duration > per_dof_s:
            break
        spec = TrialSpec(
            _ready(store, session_id, index, d, stop), mv.target_rad, mv.outward, hi - lo
        )
        stop_when = None
        if isinstance(d.controller, STController):
            ctrl = d.controller

            def stop_when(ctrl: STController = ctrl) -> bool:  # carried, then held a while
                carried = ctrl.state[ST_TAU] - ctrl.state[ST_TRIG] - ctrl.state[ST_T_ST]
                return bool(np.all(carried >= cfg.hold_s))

        res = d.run(
            store, session_id, index, "training", spec, duration,
            record=cfg.record_ticks, stop_when=stop_when,
        )  # fmt: skip
        duration = res.movement_s  # ticks x period: the budget counts movement time
        extra: dict[str, Any] = {"target_rad": mv.target_rad, "outward": mv.outward}
        if isinstance(d.controller, AANController):
            kds.append(float(res.controller["kd"][0]))
            done = bool(res.patient["reached"][0])
        else:
            done = bool(res.controller["triggered"][0])
        faults = sum(1 for e in res.events if e.is_fault)
        extra["completed"] = done and res.ended_by in ("time", "stop_when")
        rep.faults += faults
        _record_movement(
            store, session_id, index, d, "training", res, extra, d.controller.state_dict(), stop
        )
        index += 1
        used += duration + pause
        rep.repetitions += 1
        rep.completed += int(extra["completed"])
        if on_movement is not None:
            on_movement(dof, rep.repetitions)
        if progress is not None:
            progress(used)
    if isinstance(d.controller, AANController):
        rep.mean_kd = float(np.mean(kds)) * math.pi / 180 if kds else math.nan
        rep.final_t_end_s = float(d.controller.t_end[0])
    else:
        rep.final_f_th_nm = float(d.controller.f_th[0])
    return index


def run_programme(
    store: Store,
    preset: str | None,
    cfg: TherapyConfig,
    *,
    sessions: int,
    seed: int = 0,
    patient_code: str | None = None,
    on_session: Callable[[SessionReport], None] | None = None,
    on_movement: Callable[[str, int], None] | None = None,
    device: DeviceFactory | None = None,
    realtime: RealtimeConfig | None = None,
    stop: StopRequest | None = None,
    on_progress: ProgressCallback | None = None,
    live: LiveFeed | None = None,
    acknowledge: Acknowledge | None = None,
) -> list[SessionReport]:
    """Run ``sessions`` sessions for a new patient of ``preset`` (or a stored patient).

    The new patient is stored with its first session, once the devices are open, so a run
    refused before it starts leaves nothing behind. A session that cannot go on raises
    :class:`SessionAbortedError` (the sessions before it are kept); ``stop`` stops the programme.
    ``on_progress`` is told the progress within each session (:data:`ProgressCallback`), and
    ``on_session`` each session's report once it is stored; ``live``: see :func:`run_session`.
    """
    if isinstance(sessions, bool) or not isinstance(sessions, int) or sessions < 1:
        raise ParameterError(f"sessions must be a whole number >= 1, got {sessions!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ParameterError(f"seed must be a whole number from 0 to {MAX_SEED}, got {seed!r}")
    if patient_code is None:
        if preset is None:
            raise ParameterError("give a patient preset or a stored patient code")
        get_preset(preset)  # a clear error for an unknown preset, before anything is stored
        done = 0
    else:
        done = len(store.list_sessions(patient_code))
    reports: list[SessionReport] = []
    with contextlib.ExitStack() as leases:  # the patient's lease, held for the whole programme
        if patient_code is not None:
            leases.enter_context(store.lease_patient(patient_code))
        for k in range(sessions):
            rep = run_session(
                store,
                patient_code,
                cfg,
                number=done + k + 1,
                seed=seed + done + k,
                on_movement=on_movement,
                device=device,
                realtime=realtime,
                preset=preset,
                stop=stop,
                on_progress=on_progress,
                live=live,
                acknowledge=acknowledge,
            )
            if patient_code is None:  # a new patient: its lease from its first session on
                leases.enter_context(store.lease_patient(rep.patient_code))
            patient_code = rep.patient_code
            reports.append(rep)
            if on_session is not None:
                on_session(rep)
    return reports
