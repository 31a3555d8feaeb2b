"""One session for a batch of simulated patients of one group, stepped together (Frullo et al.
sect. 2.3): the form of :mod:`asneeded.session.therapy` that a virtual trial runs.

Each patient does what :func:`~asneeded.session.therapy.run_session` does for one patient:
per DOF, range-of-motion calibration and the evaluation block (robot unpowered), then training
with the group's controller until the DOF's share of the session budget runs out; the same
protocol, controllers, supervisor, recovery hypothesis and rest. The patients of the batch are
the units of one :class:`~asneeded.session.runner.SimRunner`: movement k of every patient runs
in the same compiled calls, and a patient whose movement is over stands still (its state as it
was, :meth:`SimRunner.run_movement`) until the last one is done, so that each does the movement
it would do alone. Only the noise differs from a run alone: a patient that stands still skips
the noise samples of those ticks. A patient's budget counts its own movements and pauses, as
in the single-patient session (pauses are counted, not simulated).

The session is kept in memory and stored per patient at its end with
:meth:`~asneeded.store.Store.record_session` (session, trials, events and the virtual patient's
state in one transaction): a run killed at any moment leaves each patient's session in the store
in full or not at all. Training trials keep the controller's state only on the last movement of
each DOF (what the next session starts from); their ticks are not kept (``record_ticks`` is
ignored: the evaluation and calibration movements, the session's measurements, always are).
A unit whose robot stays in fault (:data:`~asneeded.session.therapy.RESET_TRIES` refused resets)
ends its session "aborted" with an event that says why; the others go on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import asneeded
from asneeded._validation import ParameterError
from asneeded.control.base import TrialSpec
from asneeded.control.pehlivan_aan import AANController
from asneeded.control.subject_triggered import T_ST as ST_T_ST
from asneeded.control.subject_triggered import T_TRIG as ST_TRIG
from asneeded.control.subject_triggered import TAU as ST_TAU
from asneeded.control.subject_triggered import (
    STController,
    STParams,
    STSessionPlan,
    plan_st_session,
)
from asneeded.devices.sim import SimDevice, mahi_info
from asneeded.models.joint_patient import JointPatientParams, JointPatients, JointPatientState
from asneeded.session.errors import StopRequest, stopped
from asneeded.session.protocols import evaluation_movements, training_movements
from asneeded.session.runner import MovementResult, SimRunner
from asneeded.session.supervisor import ResetRefusedError, SafetySupervisor, SupervisorLimits
from asneeded.session.therapy import (
    RESET_TRIES,
    DofReport,
    SessionReport,
    TherapyConfig,
    _last_plan,
)
from asneeded.store import NewEvent, NewTrial, Store
from asneeded.store.payloads import json_value

__all__ = [
    "CohortPatient",
    "CohortSessionRecord",
    "run_cohort_session",
    "simulate_cohort_session",
    "store_cohort_session",
]


@dataclass
class CohortPatient:
    """One patient of a batch: its code, its own parameters and what carries between sessions.

    Attributes:
        code: the stored patient's pseudonymous code.
        params: per DOF, the patient's :class:`JointPatientParams` (N = 1).
        seed: the patient's noise seed for DOF k is ``seed * 16 + k`` (used at its first
            session only; later sessions continue the stored state's noise).
        number: the number of the session this is for the patient (1 = first).
        states: per DOF, the virtual patient's state after its last session (None: first).
        controller_states: per DOF, the controller's state after its last session (None: new).
        previous_training: per DOF, (share of movements the patient triggered, fatigue at the
            end) in its last completed session: what the ST therapist's next plan follows.
        previous_plans: per DOF, the ST plan of that session (its manifest's ``session_plan``,
            one unit), the therapist's starting point.
        manifest: extra keys for this patient's session manifest (e.g. the trial and group).
    """

    code: str
    params: dict[str, JointPatientParams]
    seed: int
    number: int
    states: dict[str, dict | None] = field(default_factory=dict)
    controller_states: dict[str, dict | None] = field(default_factory=dict)
    previous_training: dict[str, tuple[float, float]] = field(default_factory=dict)
    previous_plans: dict[str, dict[str, Any]] = field(default_factory=dict)
    manifest: dict[str, Any] = field(default_factory=dict)


class _Unit:
    """What one patient's session collects while the batch runs."""

    def __init__(self, dofs: Sequence[str]) -> None:
        self.trials: list[NewTrial] = []
        self.events: list[NewEvent] = []
        self.index = 0  # next trial index
        self.clock = 0.0  # the patient's own session time, s
        self.aborted: str | None = None  # why its session was given up
        self.reports = [DofReport(d, (math.nan, math.nan)) for d in dofs]


def _finite(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def _columns(res: MovementResult) -> dict[str, list[Any]]:
    """The movement's per-unit summaries as plain lists (JSON values, as ``json_value`` gives
    them), built once for all units."""
    cols = {f"patient_{k}": [_finite(x) for x in np.asarray(v).tolist()]
            for k, v in res.patient.items()}  # fmt: skip
    cols.update({f"controller_{k}": [_finite(x) for x in np.asarray(v).tolist()]
                 for k, v in res.controller.items()})  # fmt: skip
    return cols


def _faults(res: MovementResult, n: int) -> list[int]:
    """The number of supervisor trips of each of the n units in the movement."""
    counts = [0] * n
    for e in res.events:
        if e.is_fault:
            counts[e.unit] += 1
    return counts


def _unit_summary(
    res: MovementResult,
    j: int,
    extra: dict[str, Any],
    cols: dict[str, list[Any]] | None = None,
    faults: list[int] | None = None,
) -> dict[str, Any]:
    """Unit j's trial summary, as the single-patient session writes it (``_summary``)."""
    cols = _columns(res) if cols is None else cols
    out = {k: v[j] for k, v in cols.items()}
    out.update({k: json_value(v) for k, v in extra.items()})
    if faults is None:
        out["faults"] = sum(1 for e in res.events if e.is_fault and e.unit == j)
    else:
        out["faults"] = faults[j]
    return out


def _unit_ticks(res: MovementResult, j: int, dt_s: float) -> dict[str, np.ndarray] | None:
    """Unit j's own ticks of a recorded movement (time in float64, the rest float32)."""
    if not res.ticks:
        return None
    n = round(float(res.unit_movement_s[j]) / dt_s)
    return {
        k: np.asarray(v[:n, j], dtype=np.float64 if k == "time_s" else np.float32)
        for k, v in res.ticks.items()
    }


def _stack_states(
    params: JointPatientParams, states: list[dict | None], seeds: list[int]
) -> JointPatientState:
    """One batch state from each patient's stored state (or a new one at rest)."""
    parts = []
    for j, (st, seed) in enumerate(zip(states, seeds, strict=True)):
        if st is None:
            angle = params.patient(j).relaxed_angle_rad()
            parts.append(JointPatientState.initial(1, [seed], angle))
        else:
            parts.append(JointPatientState.from_dict(st))
    x = np.concatenate([p.x for p in parts], axis=1)
    return JointPatientState(
        x, [s for p in parts for s in p.seed], np.concatenate([p.tick for p in parts])
    )


def _unit_dict(state: dict[str, Any], j: int) -> dict[str, Any]:
    """Unit j's part of a controller's ``state_dict`` (every entry is a list over units)."""
    return {k: [v[j]] for k, v in state.items()}


class _Batch:
    """One DOF of the batch: patients, simulated device, supervisor and controller."""

    def __init__(self, dof: str, patients: list[CohortPatient], k: int, cfg: TherapyConfig) -> None:
        n = len(patients)
        self.dof = dof
        params = JointPatientParams.stack([p.params[dof] for p in patients])
        state = _stack_states(
            params, [p.states.get(dof) for p in patients], [p.seed * 16 + k for p in patients]
        )
        self.patients = JointPatients(params, state=state, recovery=cfg.recovery)
        info = mahi_info(dof)
        self.info = info
        limits = SupervisorLimits(
            info.position_min_rad,
            info.position_max_rad,
            cfg.velocity_limit_rad_s,
            info.torque_limit_nm,
            watchdog_timeout_s=cfg.watchdog_timeout_s,
        )
        self.supervisor = SafetySupervisor(  # the same limits for every unit
            SupervisorLimits(**{f: np.full(n, v[0]) for f, v in limits.to_dict().items()})
        )
        self.rom = (params.rom_min_rad.copy(), params.rom_max_rad.copy())
        if cfg.controller == "aan":
            ctrl: AANController | STController = AANController(
                cfg.aan_tuning.params(dof, theta_max_nm=info.torque_limit_nm / 2.5), n, *self.rom
            )
        else:
            ctrl = STController(STParams.for_device(info.torque_limit_nm), n)
        stored = [p.controller_states.get(dof) for p in patients]
        self.plans: list[dict[str, Any]] = []
        if isinstance(ctrl, STController):
            self.plans = self._therapist(ctrl, patients, stored, cfg)
        elif any(s is not None for s in stored):
            merged = ctrl.state_dict()
            for key in merged:
                merged[key] = [
                    (s[key][0] if s is not None else merged[key][j]) for j, s in enumerate(stored)
                ]
            ctrl.load_state_dict(merged)
        self.controller = ctrl
        self.runner = SimRunner(SimDevice(self.patients, info), ctrl, self.supervisor)
        self.seen = 0

    def _therapist(
        self, ctrl: STController, patients: list[CohortPatient], stored: list[dict | None],
        cfg: TherapyConfig,
    ) -> list[dict[str, Any]]:  # fmt: skip
        """ST: each patient's plan of this session, as the single-patient session's therapist
        sets it (:func:`~asneeded.session.therapy._last_plan`, :func:`plan_st_session`), set on
        the batch's controller; returns each unit's plan (for its manifest)."""
        dof, rules = self.dof, cfg.st_rules
        jmax = np.array([ctrl.params.f_th_max])
        plans = []
        for p, state in zip(patients, stored, strict=True):
            one = STController(ctrl.params, 1)
            if state is not None:
                one.load_state_dict(state, dof)
            last = _last_plan(dof, one, state is not None, jmax, p.previous_plans.get(dof), rules)
            stats = p.previous_training.get(dof)
            if last is None:
                plan = plan_st_session(rules, dof, jmax, None)
            elif stats is None:
                plan = last
            else:
                rate, fatigue = stats
                plan = plan_st_session(
                    rules, dof, jmax, last, rate, float(np.clip(fatigue, 0.0, 1.0))
                )
            plans.append(plan)
        keys = ("joint_max_nm", "f_th_share", "f_th_nm", "t_st_s", "pause_s")
        batch = STSessionPlan(dof, *(np.concatenate([getattr(q, k) for q in plans]) for k in keys))
        ctrl.set_session(batch)
        return [q.to_dict() for q in plans]

    def new_events(self) -> list[Any]:
        events = self.supervisor.events
        seen, self.seen = self.seen, len(events)
        return events[seen:]


def _keep_events(
    b: _Batch, units: list[_Unit], index_of: Callable[[int], int], started: float | None = None
) -> None:
    """The supervisor's new events, each into its unit's session at the unit's own time (the
    movement that began at runner time ``started`` began at the unit's clock; between
    movements, at the unit's clock)."""
    for e in b.new_events():
        u = units[e.unit]
        late = e.time_s - started if started is not None and math.isfinite(e.time_s) else 0.0
        u.events.append(
            NewEvent(
                time_s=u.clock + max(late, 0.0),
                kind=e.kind.name.lower(),
                cause=e.cause.name,
                detail={"message": e.message},
                trial_index=index_of(e.unit),
            )
        )


def _ready(b: _Batch, units: list[_Unit], taking: np.ndarray) -> np.ndarray:
    """Before a movement: each faulted unit that takes part is reset once its cause is gone
    (the simulated operator, as in the single-patient session); a unit refused
    :data:`RESET_TRIES` times ends its session (aborted). Returns who takes part."""
    taking = taking.copy()
    for _ in range(RESET_TRIES + 1):
        faulted = taking & (b.supervisor.state != 0)
        if not faulted.any():
            return taking
        # as the single-patient session's operator: wait for the fade, then one idle sample
        b.runner.t_s += float(np.max(b.supervisor.limits.fade_time_s))
        b.runner.device.t_s = b.runner.t_s
        sample = b.runner.device.read()
        sample_t = np.full(len(units), sample.t_s)
        b.supervisor.filter(
            b.runner.t_s, sample_t, sample.position_rad, sample.velocity_rad_s,
            np.zeros(len(units)),
        )  # fmt: skip
        for j in np.flatnonzero(faulted):
            try:
                b.supervisor.reset(units=[j])
                units[j].events.append(
                    NewEvent(units[j].clock, "supervisor", "operator reset", None, units[j].index)
                )
            except (ResetRefusedError, RuntimeError) as exc:
                units[j].events.append(
                    NewEvent(
                        units[j].clock, "supervisor", "reset refused", {"message": str(exc)},
                        units[j].index,
                    )
                )  # fmt: skip
        _keep_events(b, units, lambda j: units[j].index)
    for j in np.flatnonzero(taking & (b.supervisor.state != 0)):
        units[j].aborted = f"the {b.dof} robot stayed in fault: {RESET_TRIES} resets were refused"
        taking[j] = False
    return taking


def _unpowered(
    b: _Batch, units: list[_Unit], kind: str, targets: np.ndarray, outward: bool,
    duration_s: float, rom: np.ndarray, taking: np.ndarray,
) -> MovementResult | None:  # fmt: skip
    """One unpowered movement (calibration, evaluation) of the units taking part, recorded."""
    taking = _ready(b, units, taking)
    if not taking.any():
        return None
    spec = TrialSpec(b.patients.angle_rad, targets, outward, rom)
    res = b.runner.run_movement(spec, np.where(taking, duration_s, 0.0), powered=False, record=True)
    _keep_events(b, units, lambda j: units[j].index, res.started_s)
    cols = _columns(res)
    for j in np.flatnonzero(taking):
        u = units[j]
        t = float(res.unit_movement_s[j])
        u.trials.append(
            NewTrial(
                u.index, b.dof, kind, u.clock, u.clock + t,
                _unit_summary(res, j, {"target_rad": float(targets[j])}, cols), None,
                _unit_ticks(res, j, b.info.dt_s),
            )
        )  # fmt: skip
        u.index += 1
        u.clock += t
    return res


def _run_dof(
    b: _Batch, units: list[_Unit], k: int, cfg: TherapyConfig, per_dof_s: float,
    progress: Callable[[], None] | None, stop: StopRequest | None,
) -> None:  # fmt: skip
    """One DOF's blocks for every unit: calibration, evaluation, training. ``stop`` is honoured
    before each movement (SessionAbortedError: nothing of the session is kept)."""

    def check() -> None:
        if stop is not None and stop.is_set():
            raise stopped(stop)

    p = cfg.protocol
    n = len(units)
    lo, hi = b.rom
    used = np.zeros(n)
    live = np.array([u.aborted is None for u in units])
    reached = []
    for target, out in ((hi, True), (lo, False)):
        check()
        res = _unpowered(b, units, "calibration", target, out, p.calibration_s, hi - lo, live)
        live = np.array([u.aborted is None for u in units])
        ext = np.array(target, dtype=float)
        if res is not None and res.ticks:
            angle = res.ticks["true_angle_rad"]
            with np.errstate(all="ignore"):
                seen = np.nanmax(angle, axis=0) if out else np.nanmin(angle, axis=0)
            ext = np.where(np.isfinite(seen), seen, target)
        reached.append(ext)
        used += p.calibration_s + p.inter_trial_s
    for j, u in enumerate(units):
        u.reports[k].rom_deg = (math.degrees(reached[1][j]), math.degrees(reached[0][j]))
    wide = reached[0] - reached[1] > 0.25 * (hi - lo)  # targets from the measured range
    lo = np.where(wide, reached[1], lo)
    hi = np.where(wide, reached[0], hi)
    plans = [evaluation_movements(b.dof, float(lo[j]), float(hi[j]), p) for j in range(n)]
    for m in range(len(plans[0])):
        check()
        targets = np.array([plans[j][m].target_rad for j in range(n)])
        res = _unpowered(
            b, units, "evaluation", targets, plans[0][m].outward, cfg.evaluation_s, hi - lo, live
        )
        if res is not None:
            for j, f in enumerate(_faults(res, n)):
                units[j].reports[k].faults += f
        live = np.array([u.aborted is None for u in units])
        used += cfg.evaluation_s + p.inter_trial_s
    if progress is not None:
        progress()
    moves = [training_movements(b.dof, float(lo[j]), float(hi[j]), p) for j in range(n)]
    ctrl = b.controller
    pause = np.full(n, p.inter_trial_s)  # the rest between repetitions: the ST therapist's
    if isinstance(ctrl, STController) and ctrl.pause_s is not None:
        pause = ctrl.pause_s
    kds: list[list[float]] = [[] for _ in range(n)]
    last_trial: list[int | None] = [None] * n
    while True:
        check()
        mv = [next(g) for g in moves]
        if isinstance(ctrl, AANController):
            duration = ctrl.t_end + cfg.hold_s
        else:
            duration = cfg.st_wait_s + ctrl.t_st + cfg.hold_s  # this session's t_ST per unit
        taking = live & (used + duration <= per_dof_s)
        taking = _ready(b, units, taking)
        live = np.array([u.aborted is None for u in units])
        if not taking.any():
            break
        targets = np.array([m.target_rad for m in mv])
        spec = TrialSpec(b.patients.angle_rad, targets, mv[0].outward, hi - lo)
        stop_when = None
        if isinstance(ctrl, STController):
            st = ctrl

            def stop_when(st: STController = st) -> np.ndarray:  # carried, then held a while
                carried = st.state[ST_TAU] - st.state[ST_TRIG] - st.state[ST_T_ST]
                return carried >= cfg.hold_s  # False before the trigger (NaN)

        res = b.runner.run_movement(
            spec, np.where(taking, duration, 0.0), record=False, stop_when=stop_when
        )
        _keep_events(b, units, lambda j: units[j].index, res.started_s)
        cols, trips = _columns(res), _faults(res, n)
        for j in np.flatnonzero(taking):
            u = units[j]
            t = float(res.unit_movement_s[j])
            extra: dict[str, Any] = {"target_rad": float(targets[j]), "outward": mv[0].outward}
            if isinstance(ctrl, AANController):
                kds[j].append(float(res.controller["kd"][j]))
                done = bool(res.patient["reached"][j])
            else:
                done = bool(res.controller["triggered"][j])
            faults = trips[j]
            extra["completed"] = done
            u.trials.append(
                NewTrial(
                    u.index, b.dof, "training", u.clock, u.clock + t,
                    _unit_summary(res, j, extra, cols, trips), None, None,
                )
            )  # fmt: skip
            last_trial[j] = len(u.trials) - 1
            rep = u.reports[k]
            rep.faults += faults
            rep.repetitions += 1
            rep.completed += int(done)
            u.index += 1
            u.clock += t
            used[j] += t + pause[j]
    # the controller's state after each unit's last movement: a unit that takes no part in a
    # movement keeps its learned state (run_movement), so the state now is that state
    state = ctrl.state_dict()
    for j, u in enumerate(units):
        if last_trial[j] is not None:
            tr = u.trials[last_trial[j]]
            u.trials[last_trial[j]] = NewTrial(
                tr.index, tr.dof, tr.kind, tr.started_s, tr.ended_s, tr.summary,
                _unit_dict(state, j), tr.ticks,
            )  # fmt: skip
        rep = u.reports[k]
        if isinstance(ctrl, AANController):
            rep.mean_kd = float(np.mean(kds[j])) * math.pi / 180 if kds[j] else math.nan
            rep.final_t_end_s = float(ctrl.t_end[j])
        else:
            rep.final_f_th_nm = float(ctrl.f_th[j])
    if progress is not None:
        progress()


@dataclass
class CohortSessionRecord:
    """One patient's simulated session, ready to store (:func:`store_cohort_session`)."""

    code: str
    manifest: dict[str, Any]
    trials: list[NewTrial]
    events: list[NewEvent]
    states: dict[str, dict] | None  # the virtual patient's state after it (None: aborted)
    status: str
    report: SessionReport


def simulate_cohort_session(
    patients: Sequence[CohortPatient],
    cfg: TherapyConfig,
    *,
    on_dof: Callable[[], None] | None = None,
    stop: StopRequest | None = None,
) -> list[CohortSessionRecord]:
    """Simulate one session of every patient of ``patients`` (one group: ``cfg.controller``) as
    one batch, in memory (see the module's docstring); the records in the same order. Touches no
    store, so groups can be simulated side by side in threads (the tick loop releases the GIL).
    ``on_dof`` is called twice per DOF block (evaluation done, training done). ``stop`` (set
    from another thread or a signal) ends it before the next movement with
    SessionAbortedError: a session is stored whole or not at all."""
    if not patients:
        raise ParameterError("a cohort session needs at least one patient")
    codes = [p.code for p in patients]
    if len(set(codes)) != len(codes):
        raise ParameterError("a patient can be in a cohort session only once")
    for p in patients:
        missing = [d for d in cfg.dofs if d not in p.params]
        if missing:
            raise ParameterError(f"patient {p.code} has no parameters for {missing}")
    units = [_Unit(cfg.dofs) for _ in patients]
    per_dof_s = cfg.protocol.working_s / len(cfg.dofs)
    batches: dict[str, _Batch] = {}
    for k, dof in enumerate(cfg.dofs):
        b = _Batch(dof, list(patients), k, cfg)
        batches[dof] = b
        _run_dof(b, units, k, cfg, per_dof_s, on_dof, stop)
    out = []
    for j, (p, u) in enumerate(zip(patients, units, strict=True)):
        states: dict[str, dict] | None = {d: s for d, s in p.states.items() if s is not None}
        if u.aborted is None:
            for dof, b in batches.items():
                one = JointPatients(
                    b.patients.params.patient(j), state=b.patients.state.patient(j),
                    recovery=cfg.recovery,
                )  # fmt: skip
                one.end_session(rest_hours=48.0, therapy_minutes=per_dof_s / 60.0)
                states[dof] = one.state.to_dict()
        else:
            states = None  # as the single-patient session: an aborted session's state is not kept
            u.events.append(
                NewEvent(u.clock, "session", "aborted", {"message": u.aborted,
                                                          "cause": "FAULT_PERSISTS"})
            )  # fmt: skip
        controller: dict[str, Any] = {
            "kind": cfg.controller,
            "params": {d: asdict(b.controller.params) for d, b in batches.items()},
        }
        if cfg.controller == "st":  # the therapist's settings (the next session's start)
            controller["therapist_rules"] = cfg.st_rules.to_dict()
            controller["session_plan"] = {d: b.plans[j] for d, b in batches.items()}
        manifest = {
            "software": {"package": "asneeded", "version": asneeded.__version__},
            "device": {"kind": "sim-mahi-exo-ii", "rate_hz": 1000.0, "batch": len(patients)},
            "controller": controller,
            "protocol": asdict(cfg.protocol),
            "patient": {"preset": None, "own_parameters": True},
            "session_number": p.number,
            "seed": p.seed,
            "dofs": list(cfg.dofs),
            "recovery": cfg.recovery.to_dict(),
            "supervisor": {
                d: {k: v[j] for k, v in b.supervisor.limits.to_dict().items()}
                for d, b in batches.items()
            },
            **p.manifest,
        }
        status = "completed" if u.aborted is None else "aborted"
        report = SessionReport(-1, p.number, u.reports, {}, p.code)
        out.append(
            CohortSessionRecord(p.code, manifest, u.trials, u.events, states, status, report)
        )
    return out


def store_cohort_session(
    store: Store, records: Sequence[CohortSessionRecord]
) -> list[SessionReport]:
    """Store each record as one session (:meth:`Store.record_session`: in full or not at all);
    return the reports with their session ids. The caller holds the patients' leases."""
    reports = []
    for r in records:
        sid = store.record_session(
            r.code,
            r.manifest,
            r.trials,
            r.events,
            attributes={"virtual_patient": r.states} if r.states is not None else None,
            status="completed" if r.status == "completed" else "aborted",
        )
        r.report.session_id = sid
        reports.append(r.report)
    return reports


def run_cohort_session(
    store: Store,
    patients: Sequence[CohortPatient],
    cfg: TherapyConfig,
    *,
    on_dof: Callable[[], None] | None = None,
) -> list[SessionReport]:
    """Simulate one session of every patient of ``patients`` as one batch and store it
    (:func:`simulate_cohort_session`, then :func:`store_cohort_session`)."""
    return store_cohort_session(store, simulate_cohort_session(patients, cfg, on_dof=on_dof))
