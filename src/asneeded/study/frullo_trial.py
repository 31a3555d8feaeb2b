"""A virtual clinical trial of the Frullo et al. design: AAN vs ST after incomplete SCI.

The trial (sect. 2.2-2.3 of ``../shared/papers/002_*``), step by step, all stored:

1. **Enrolment**: a cohort drawn from a population (:func:`~asneeded.models.population.
   draw_cohort`), each patient stored under a pseudonymous code with its own parameters
   (attributes ``virtual_params``), its clinical profile and the trial's id and group (attribute
   ``trial``), and its baseline clinical visit (:mod:`asneeded.models.clinical`).
2. **Assignment** in enrolment order: the first four to ST, then covariate minimization on age
   and the measured baseline ARAT (:func:`~asneeded.study.assignment.frullo_assignment`), with
   the balance as the paper reports it (group mean differences, and the percentile among all
   assignments of the same sizes).
3. **Therapy**: ``sessions`` sessions, each for all patients still in the trial; the patients
   of a group are one batch of :mod:`asneeded.session.cohort_session` (evaluation before
   training, the group's controller), the two groups simulated side by side in two threads.
4. **Drop-outs, missed visits, late arrivals** at the rates of :class:`TrialDesign` (the
   paper's: 3 of 17 dropped out during therapy "due to logistical reasons"; 4 of the 42
   follow-up visits of the 14 completers were missed; 12 sessions shortened by a late arrival),
   drawn at enrolment from the trial's seed, so they are part of the design (and independent of
   group and of the patient: missing completely at random, as logistical reasons are).
5. **Clinical visits** post-treatment, 2 weeks and 2 months, from each completer's latent state
   after training (:func:`~asneeded.models.clinical.latent_state_after`).

The trial's definition (design, cohort codes, groups, balance, drop-out schedule) is stored
first (:meth:`Store.create_trial`); every later step is idempotent and checks the store for what
is done, so :func:`resume_trial` after a kill at any moment continues where the store says and
ends with exactly one copy of every session (each session is stored in one transaction).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from asneeded._validation import ParameterError
from asneeded.control.pehlivan_aan import AANTuning
from asneeded.control.subject_triggered import STTherapistRules
from asneeded.models.joint_patient import DOFS, JointPatientParams, JointPatientState
from asneeded.models.population import Entry, Population, draw_cohort, get_population
from asneeded.models.recovery import RecoveryModel
from asneeded.session.cohort_session import (
    CohortPatient,
    CohortSessionRecord,
    simulate_cohort_session,
    store_cohort_session,
)
from asneeded.session.errors import StopRequest
from asneeded.session.protocols import MAX_SESSION_MINUTES, ProtocolParams
from asneeded.session.therapy import MAX_SEED, TherapyConfig
from asneeded.store import Store

__all__ = [
    "DESIGNS",
    "TrialDesign",
    "TrialProgress",
    "resume_trial",
    "run_trial",
    "trial_codes",
]

DESIGNS = ("frullo",)
GROUPS = {"AAN": "aan", "ST": "st"}  # assignment label -> controller
#: The largest cohort a trial enrols (each patient is a unit of its group's batch).
MAX_TRIAL_PATIENTS = 200

#: Told the progress after each step: ``on_progress(done, total, what)`` in patient-sessions
#: (a DOF block counts as a share of one), ``what`` a short line (e.g. "session 3 of 10").
TrialProgress = Callable[[float, float, str], None]


@dataclass(frozen=True)
class TrialDesign:
    """What a virtual trial runs (times in minutes as named; rates are probabilities).

    Attributes:
        design: the study design followed ("frullo").
        population: the virtual population the cohort is drawn from.
        patients: enrolled patients (the paper: 17).
        sessions: therapy sessions per patient (the paper: ten).
        minutes: each session's budget, min (the paper: 90, with about 5 of set-up).
        dofs: the DOFs trained, in order (the paper: all four).
        recovery: what drives the virtual patients' recovery (a named hypothesis, recorded with
            every session: docs/recovery.md).
        seed: the trial's seed: the cohort, the assignment's random element, the drop-outs.
        first_st: the first patients assigned to ST before minimization (the paper: four).
        dropout_probability: chance that a patient drops out during therapy (the paper: 3 of
            17, sect. 2.2, "due to logistical reasons"); the last session done is drawn
            uniformly from 1 to sessions - 1.
        missed_visit_probability: chance that a completer misses a follow-up visit, each visit
            on its own (the paper: 4 of 42, sect. 2.5: R11's 2-week, R09's 2-week and 2-month
            and R15's post-treatment visits).
        late_probability: chance that a session starts late (the paper: 12 sessions "had to be
            reduced due to the subject's late arrival", sect. 2.5, of about 140).
        late_share: how late, as a share of the session's minutes, uniform in this range
            (chosen: the paper gives no durations; 0.05-0.25 of 90 min is 4.5 to 22.5 min; the
            lost minutes come off the session's budget).
        aan_tuning: the AAN group's controller relative to Table 2 (r* scale, ΔK_D,max share).
        st_rules: the ST therapist's rules (the F_th policy and its times).
        population_overrides: numbers of the population's table replaced for this trial (its
            scalar entries, e.g. ``arat_mean``; ``asneeded population show`` lists them).
    """

    design: str = "frullo"
    population: str = "frullo-isci"
    patients: int = 17
    sessions: int = 10
    minutes: float = 90.0
    dofs: tuple[str, ...] = DOFS
    recovery: RecoveryModel = field(default_factory=RecoveryModel)
    seed: int = 0
    first_st: int = 4
    dropout_probability: float = 3 / 17
    missed_visit_probability: float = 4 / 42
    late_probability: float = 12 / 140
    late_share: tuple[float, float] = (0.05, 0.25)
    aan_tuning: AANTuning = field(default_factory=AANTuning)
    st_rules: STTherapistRules = field(default_factory=STTherapistRules)
    population_overrides: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.design not in DESIGNS:
            raise ParameterError(f"design must be one of {DESIGNS}, got {self.design!r}")
        get_population(self.population)
        for name, lo, hi in (("patients", 2, MAX_TRIAL_PATIENTS), ("sessions", 1, 100)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ParameterError(f"{name} must be a whole number from {lo} to {hi}, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ParameterError(f"seed must be a whole number, got {self.seed!r}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ParameterError(f"seed must be from 0 to {MAX_SEED}, got {self.seed}")
        if isinstance(self.first_st, bool) or not isinstance(self.first_st, int):
            raise ParameterError(f"first_st must be a whole number, got {self.first_st!r}")
        if not 0 <= self.first_st < self.patients:
            raise ParameterError(
                f"first_st must be from 0 to patients - 1 (both groups need patients), got "
                f"{self.first_st} with {self.patients} patients"
            )
        if not (math.isfinite(self.minutes) and 10.0 <= self.minutes <= MAX_SESSION_MINUTES):
            raise ParameterError(
                f"minutes must be from 10 to {MAX_SESSION_MINUTES:g}, got {self.minutes!r}"
            )
        bad = [d for d in self.dofs if d not in DOFS]
        if bad or not self.dofs or len(set(self.dofs)) != len(self.dofs):
            raise ParameterError(f"dofs must be some of {', '.join(DOFS)}, each once")
        for name in ("dropout_probability", "missed_visit_probability", "late_probability"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ParameterError(f"{name} must be from 0 to 1, got {v!r}")
        lo, hi = self.late_share
        if not (0.0 <= lo <= hi <= 0.5):
            raise ParameterError(
                f"late_share must be 0 <= low <= high <= 0.5, got {self.late_share}"
            )
        if not isinstance(self.recovery, RecoveryModel):
            raise ParameterError("recovery must be a RecoveryModel")
        if not isinstance(self.aan_tuning, AANTuning):
            raise ParameterError("aan_tuning must be an AANTuning")
        if not isinstance(self.st_rules, STTherapistRules):
            raise ParameterError("st_rules must be STTherapistRules")
        table = get_population(self.population).table
        for key, value in dict(self.population_overrides).items():
            entry = table.get(key)
            if entry is None or isinstance(entry.value, dict | tuple | list | str):
                scalars = [k for k, e in table.items() if isinstance(e.value, int | float)]
                raise ParameterError(
                    f"population_overrides: {key!r} is not a number of population "
                    f"{self.population}; its numbers are {', '.join(scalars)}"
                )
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value))
            ):
                raise ParameterError(f"population_overrides: {key} must be a number, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["dofs"] = list(self.dofs)
        out["late_share"] = list(self.late_share)
        out["recovery"] = self.recovery.to_dict()
        out["aan_tuning"] = self.aan_tuning.to_dict()
        out["st_rules"] = self.st_rules.to_dict()
        out["population_overrides"] = {k: float(v) for k, v in self.population_overrides.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialDesign:
        d = dict(data)
        d["dofs"] = tuple(d["dofs"])
        d["late_share"] = tuple(d["late_share"])
        d["recovery"] = RecoveryModel.from_dict(d["recovery"])
        d["aan_tuning"] = AANTuning(**d.get("aan_tuning", {}))  # absent: stored before v0.2
        d["st_rules"] = STTherapistRules(**d.get("st_rules", {}))
        d["population_overrides"] = dict(d.get("population_overrides", {}))
        return cls(**d)

    def cohort_population(self) -> Population:
        """The population the cohort is drawn from, with :attr:`population_overrides`."""
        pop = get_population(self.population)
        if not self.population_overrides:
            return pop
        table = dict(pop.table)
        for key, value in self.population_overrides.items():
            table[key] = Entry(float(value), "overridden for this trial")
        return Population(pop.name, pop.summary + " (overridden: "
                          + ", ".join(sorted(self.population_overrides)) + ")", table)  # fmt: skip

    def protocol(self) -> ProtocolParams:
        return ProtocolParams(session_minutes=self.minutes)

    def therapy(self, controller: str) -> TherapyConfig:
        return TherapyConfig(
            controller=controller, dofs=self.dofs, protocol=self.protocol(),
            record_ticks=False, recovery=self.recovery, st_rules=self.st_rules,
            aan_tuning=self.aan_tuning,
        )  # fmt: skip


def trial_codes(trial_id: int, n: int) -> list[str]:
    """The pseudonymous codes of a trial's patients, in enrolment order (sub-t<id>p<k>)."""
    return [f"sub-t{trial_id}p{k + 1:03d}" for k in range(n)]


def _seed(design: TrialDesign, *parts: int) -> int:
    """A 32-bit seed derived from the trial's seed and ``parts`` (what it is for)."""
    return int(np.random.SeedSequence([design.seed, *parts]).generate_state(1)[0])


# -- enrolment ------------------------------------------------------------------------------


def _plan(design: TrialDesign, trial_id: int) -> dict[str, Any]:
    """The trial's definition: cohort, baseline visit, assignment, drop-outs (deterministic)."""
    from asneeded.models.clinical import latent_state, measure
    from asneeded.study.assignment import frullo_assignment

    cohort = draw_cohort(design.cohort_population(), n=design.patients, seed=design.seed)
    codes = trial_codes(trial_id, cohort.n)
    base = latent_state(cohort)
    arat = []
    for j, p in enumerate(cohort.patients):  # the screening visit's ARAT decides the group
        rec = measure(_one(base, j), "baseline", sex=p.sex, profile_seed=_seed(design, 1, j),
                      visit_seed=0)[0]  # fmt: skip
        arat.append(float(rec.measures()["arat"]))
    groups, balance = frullo_assignment(
        codes, [p.age_y for p in cohort.patients], arat, first_st=design.first_st,
        seed=_seed(design, 2),
    )  # fmt: skip
    rng = np.random.default_rng(_seed(design, 3))
    patients = []
    for j, (code, p) in enumerate(zip(codes, cohort.patients, strict=True)):
        drops = design.sessions > 1 and rng.random() < design.dropout_probability
        last = int(rng.integers(1, design.sessions)) if drops else None
        missed = [
            v for v in ("post", "2wk", "2mo") if rng.random() < design.missed_visit_probability
        ]
        late = [
            round(float(rng.uniform(*design.late_share)) * design.minutes, 2)
            if rng.random() < design.late_probability else 0.0
            for _ in range(design.sessions)
        ]  # fmt: skip
        patients.append(
            {
                "code": code,
                "index": j,
                "group": str(groups[code]).lower(),
                "age_y": round(p.age_y, 2),
                "sex": p.sex,
                "arat_baseline": arat[j],
                "years_since_injury": round(p.years_since_injury, 2),
                "ais": p.ais,
                "lesion_level": p.lesion_level,
                "status": "dropped" if drops else "completed",
                "dropped_after_session": last,
                "missed_visits": [] if drops else missed,
                "late_minutes": late,
            }
        )
    return {
        "id": trial_id,
        "design": design.design,
        "seed": design.seed,
        "population": design.population,
        "recovery": design.recovery.to_dict(),
        "sessions": design.sessions,
        "minutes": design.minutes,
        "dofs": list(design.dofs),
        "config": design.to_dict(),
        "patients": patients,
        "balance": {
            "delta_age_y": float(balance.delta_age_y),
            "delta_arat": float(balance.delta_arat),
            "percentile": float(balance.percentile),
            "n_aan": int(balance.n_aan),
            "n_st": int(balance.n_st),
        },
    }


def _one(state: Any, j: int) -> Any:
    """Patient j of a LatentState (N = 1)."""
    from dataclasses import fields

    return type(state)(**{f.name: np.asarray(getattr(state, f.name))[j : j + 1]
                          for f in fields(state)})  # fmt: skip


def _enrol(store: Store, definition: dict[str, Any], design: TrialDesign) -> None:
    """Store every patient not stored yet, with its baseline visit (idempotent)."""
    from asneeded.analysis.outcomes import load_outcomes, record_outcomes
    from asneeded.models.clinical import latent_state, measure

    cohort = draw_cohort(design.cohort_population(), n=design.patients, seed=design.seed)
    base = latent_state(cohort)
    known = {p.code for p in store.list_patients()}
    for entry, p in zip(definition["patients"], cohort.patients, strict=True):
        code = entry["code"]
        if code not in known:
            store.add_patient(
                code,
                preset=None,
                attributes={
                    "trial": {"id": definition["id"], "group": entry["group"],
                              "index": entry["index"]},
                    "profile": {k: entry[k] for k in ("age_y", "sex", "ais", "lesion_level",
                                                      "years_since_injury")},
                    "virtual_params": {d: p.dof(d).to_dict() for d in design.dofs},
                },
            )  # fmt: skip
        if not any(r.visit == "baseline" for r in load_outcomes(store, code)):
            j = entry["index"]
            rec = measure(_one(base, j), "baseline", sex=p.sex,
                          profile_seed=_seed(design, 1, j), visit_seed=0)[0]  # fmt: skip
            record_outcomes(store, code, rec)


# -- therapy --------------------------------------------------------------------------------


def _sessions_done(store: Store, code: str) -> int:
    return len(store.list_sessions(code))


def _training_stats(
    trials: Sequence[tuple[str, str, Mapping[str, Any]]], dofs: Any
) -> dict[str, tuple[float, float]]:
    """Per DOF, (share of training movements the patient triggered, fatigue at the end) of one
    session's ``(dof, kind, summary)`` trials."""
    out = {}
    for dof in dofs:
        summaries = [sm for d, kind, sm in trials if d == dof and kind == "training"]
        if summaries:
            rate = float(np.mean([bool(sm.get("completed")) for sm in summaries]))
            out[dof] = (rate, float(summaries[-1].get("patient_fatigue") or 0.0))
    return out


def _previous_training(
    store: Store, code: str, dofs: tuple[str, ...]
) -> tuple[dict[str, tuple], dict[str, dict]]:
    """:func:`_training_stats` and the ST plans of the patient's last completed session: what
    the ST therapist's next plan follows."""
    done = [s for s in store.list_sessions(code) if str(s.status) == "completed"]
    if not done:
        return {}, {}
    detail = store.get_session(done[-1].id, kinds=("training",))
    plans = (detail.manifest.get("controller") or {}).get("session_plan") or {}
    return _training_stats([(t.dof, t.kind, t.summary) for t in detail.trials], dofs), plans


def _cohort_patient(
    store: Store, entry: dict[str, Any], design: TrialDesign, number: int, trial_id: int
) -> CohortPatient:
    info = store.get_patient(entry["code"])
    attrs = info.attributes or {}
    params = {d: JointPatientParams.from_dict(attrs["virtual_params"][d]) for d in design.dofs}
    states = dict(attrs.get("virtual_patient", {}))
    ctrl = {d: store.last_controller_state(entry["code"], d) for d in design.dofs}
    group = entry["group"]
    stats, plans = (
        _previous_training(store, entry["code"], design.dofs) if group == "st" else ({}, {})
    )
    return CohortPatient(
        code=entry["code"],
        params=params,
        seed=_seed(design, 4, entry["index"]) % (MAX_SEED // 16),
        number=number,
        states={d: states.get(d) for d in design.dofs},
        controller_states=ctrl,
        previous_training=stats,
        previous_plans=plans,
        manifest={
            "trial": {"id": trial_id, "group": group, "index": entry["index"]},
            "late_minutes": entry["late_minutes"][number - 1],
        },
    )  # fmt: skip


def _simulate_group(
    patients: list[CohortPatient], design: TrialDesign, controller: str,
    ticker: Callable[[int], Callable[[], None]], stop: StopRequest | None, batched: bool,
) -> list[CohortSessionRecord]:  # fmt: skip
    """One session of one group's patients; patients who arrive late form their own batches
    (their budget is shorter: the minutes lost come off the session). ``batched`` False: each
    patient alone, one after the other (the baseline of benchmarks/bench_trial.py)."""
    by_budget: dict[float, list[CohortPatient]] = {}
    for p in patients:
        by_budget.setdefault(float(p.manifest["late_minutes"]), []).append(p)
    parts = sorted(by_budget.items())
    if not batched:
        parts = [(late, [p]) for late, part in parts for p in part]
    records: dict[str, CohortSessionRecord] = {}
    for late, part in parts:
        cfg = design.therapy(controller)
        if late > 0:
            proto = replace(cfg.protocol, session_minutes=design.minutes - late)
            cfg = replace(cfg, protocol=proto)
        for r in simulate_cohort_session(part, cfg, on_dof=ticker(len(part)), stop=stop):
            records[r.code] = r
    return [records[p.code] for p in patients]


def _next_patient(
    prev: CohortPatient, rec: CohortSessionRecord, entry: dict[str, Any], number: int
) -> CohortPatient:
    """The patient of its next session from its last one in memory (what the store would give
    once that session is stored: :func:`_cohort_patient`), so that the next session can run
    while the last is being stored."""
    states = dict(prev.states)
    if rec.states is not None:  # an aborted session's state is not kept
        states = {d: rec.states.get(d) for d in prev.states}
    ctrl = dict(prev.controller_states)
    for t in rec.trials:  # the latest trial of each DOF with a controller state
        if t.controller_state is not None:
            ctrl[t.dof] = t.controller_state
    previous, plans = dict(prev.previous_training), dict(prev.previous_plans)
    if entry["group"] == "st" and rec.status == "completed":
        previous = _training_stats([(t.dof, t.kind, t.summary) for t in rec.trials], prev.states)
        plans = dict((rec.manifest.get("controller") or {}).get("session_plan") or {})
    return replace(
        prev,
        number=number,
        states=states,
        controller_states=ctrl,
        previous_training=previous,
        previous_plans=plans,
        manifest={**prev.manifest, "late_minutes": entry["late_minutes"][number - 1]},
    )


def _therapy(
    store: Store, definition: dict[str, Any], design: TrialDesign,
    on_progress: TrialProgress | None, stop: StopRequest | None, engine: Mapping[str, Any],
) -> None:  # fmt: skip
    """Every planned session of every patient. Each step runs session k of the patients due for
    it, both groups at once (worker processes: :mod:`asneeded.study.group_pool`), and stores
    the step before while it runs; a patient's next session starts from its last one in memory
    (or, after a resume, from the store)."""
    from asneeded.study.group_pool import GroupPool

    entries = definition["patients"]
    by_code = {e["code"]: e for e in entries}
    batched = bool(engine.get("batched", True))
    workers = int(engine.get("workers", 2))
    planned = {
        e["code"]: design.sessions if e["dropped_after_session"] is None
        else e["dropped_after_session"]
        for e in entries
    }  # fmt: skip
    total = float(sum(planned.values()))
    stored = {e["code"]: _sessions_done(store, e["code"]) for e in entries}
    simulated = dict(stored)  # stored, or simulated and waiting to be stored
    base = [float(sum(min(stored[c], planned[c]) for c in planned))]
    what = [""]

    def told(extra: float) -> None:
        if on_progress is not None:
            on_progress(min(base[0] + extra, total), total, what[0])

    last: dict[str, tuple[CohortPatient, CohortSessionRecord]] = {}
    waiting: list[CohortSessionRecord] = []
    with GroupPool(workers, design, batched, stop) as pool:
        while True:
            todo = [c for c in planned if simulated[c] < planned[c]]
            jobs: dict[str, list[CohortPatient]] = {}
            if todo:
                k = min(simulated[c] for c in todo) + 1
                step = [c for c in todo if simulated[c] == k - 1]
                what[0] = f"session {k} of {design.sessions}: {len(step)} patients"
                for controller in GROUPS.values():
                    members = [c for c in step if by_code[c]["group"] == controller]
                    pats = []
                    for c in members:
                        if c in last:
                            prev, rec = last[c]
                            pats.append(_next_patient(prev, rec, by_code[c], k))
                        else:
                            pats.append(_cohort_patient(store, by_code[c], design, k,
                                                        definition["id"]))  # fmt: skip
                    if pats:
                        jobs[controller] = pats
                pool.submit(jobs)
            for r in waiting:  # the step before, stored while this one runs
                store_cohort_session(store, [r])
                stored[r.code] += 1
                base[0] += 1.0 if stored[r.code] <= planned[r.code] else 0.0
                told(pool.progress())
            waiting = []
            if not jobs:
                break
            results = pool.results(told)
            for controller, pats in jobs.items():
                for p, r in zip(pats, results[controller], strict=True):
                    last[p.code] = (p, r)
                    simulated[p.code] += 1
                    waiting.append(r)
        told(0.0)


# -- follow-up visits -------------------------------------------------------------------------


def _visits(store: Store, definition: dict[str, Any], design: TrialDesign) -> None:
    """The completers' post-treatment, 2-week and 2-month visits (those not missed, and not yet
    recorded), from their latent state after their last session (idempotent)."""
    from asneeded.analysis.outcomes import load_outcomes, record_outcomes
    from asneeded.models.clinical import latent_state, latent_state_after, measure

    cohort = draw_cohort(design.cohort_population(), n=design.patients, seed=design.seed)
    base_all = latent_state(cohort)
    for entry in definition["patients"]:
        if entry["status"] != "completed":
            continue
        code, j = entry["code"], entry["index"]
        have = {r.visit for r in load_outcomes(store, code)}
        wanted = [v for v in ("post", "2wk", "2mo")
                  if v not in entry["missed_visits"] and v not in have]  # fmt: skip
        if not wanted:
            continue
        attrs = store.get_patient(code).attributes or {}
        states = attrs.get("virtual_patient", {})
        per_dof = {}
        for d in design.dofs:
            if d in states:
                params = JointPatientParams.from_dict(attrs["virtual_params"][d])
                per_dof[d] = (params, JointPatientState.from_dict(states[d]))
        record = cohort.patients[j]
        base = _one(base_all, j)
        for visit in wanted:
            state = latent_state_after([record], per_dof, base, visit)
            number = ("baseline", "post", "2wk", "2mo").index(visit)
            rec = measure(state, visit, sex=record.sex, profile_seed=_seed(design, 1, j),
                          visit_seed=number)[0]  # fmt: skip
            record_outcomes(store, code, rec)


# -- the trial ------------------------------------------------------------------------------


def run_trial(
    store: Store,
    design: TrialDesign,
    *,
    on_progress: TrialProgress | None = None,
    stop: StopRequest | None = None,
    on_created: Callable[[int], None] | None = None,
    batched: bool = True,
    workers: int = 2,
) -> int:
    """Run a virtual trial of ``design`` to its end in ``store``; return the trial's id.

    ``on_progress``: see :data:`TrialProgress`. ``stop`` (set from a signal or another thread)
    stops it before the next movement with SessionAbortedError; the sessions stored so far are
    whole, and :func:`resume_trial` continues. ``on_created`` is told the new trial's id at once.
    ``batched`` False runs each patient's session alone; ``workers`` is how many worker
    processes simulate the groups side by side (2 by default: one per group; 0: in this
    process, one group after the other): how the work is done, not what (a patient's results
    differ only in the noise samples it skips while it waits for the rest of its batch).
    """
    if not isinstance(design, TrialDesign):
        raise ParameterError("design must be a TrialDesign")
    trial_id = store.create_trial(design.design, {"config": design.to_dict(), "patients": []})
    if on_created is not None:
        on_created(trial_id)
    definition = _plan(design, trial_id)
    store.update_trial(trial_id, definition)
    _continue(store, trial_id, on_progress, stop, {"batched": batched, "workers": workers})
    return trial_id


def resume_trial(
    store: Store,
    trial_id: int,
    *,
    on_progress: TrialProgress | None = None,
    stop: StopRequest | None = None,
) -> None:
    """Continue a virtual trial that was stopped (killed, interrupted) where the store says."""
    _continue(store, trial_id, on_progress, stop, {})


def _continue(
    store: Store, trial_id: int, on_progress: TrialProgress | None, stop: StopRequest | None,
    engine: Mapping[str, Any],
) -> None:  # fmt: skip
    info = store.get_trial(trial_id)
    definition = dict(info.definition)
    design = TrialDesign.from_dict(definition["config"])
    if not definition.get("patients"):  # killed before its plan was stored: plan it now
        definition = _plan(design, trial_id)
        store.update_trial(trial_id, definition)
    codes = [e["code"] for e in definition["patients"]]
    _enrol(store, definition, design)
    with contextlib.ExitStack() as leases:  # every patient of the trial, for the whole run
        for code in codes:
            leases.enter_context(store.lease_patient(code))
        _therapy(store, definition, design, on_progress, stop, engine)
        _visits(store, definition, design)
    store.update_trial(trial_id, status="completed")
