"""The four simulations of Emken, Bobrow & Reinkensmeyer (Fig. 1-4) as named scenarios.

| name        | paper   | weakness | robot                                   |
|-------------|---------|----------|-----------------------------------------|
| fig1        | Fig. 1  | no       | none                                    |
| fig2        | Fig. 2  | no       | assist-as-needed from the impairment onset |
| fig3        | Fig. 3  | yes      | none                                    |
| fig4-aan    | Fig. 4  | yes      | assist-as-needed from step 50           |
| fig4-fixed  | Fig. 4  | yes      | fixed assistance (f_R = 1) from step 50 |

Defaults are the paper's values (sect. III-A, IV): I = -1 N from step 25, g_H = 0.3 N/m,
K = 1 N/m, f_H = 1, λ_R = 0.01, m = 0.98, S_max = 1, 400 steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from asneeded._validation import ParameterError
from asneeded.control.emken import EmkenControllerParams, robot_force
from asneeded.models.trial_learner import (
    TrialLearnerParams,
    limb_error,
    muscle_force,
    strength_update,
)
from asneeded.study.trial_simulation import (
    ROBOT_OFF,
    ROBOT_ON,
    TrialSimulation,
    simulate_trials,
    step_impairment,
)

__all__ = [
    "SCENARIOS",
    "TOLERABLE_ERROR",
    "TOLERABLE_ERROR_READINGS",
    "EmkenScenarioConfig",
    "Scenario",
    "ScenarioResult",
    "run_scenario",
]

#: The paper's maximum tolerable error (sect. III-A), drawn on every figure (m, the paper's units).
TOLERABLE_ERROR = -0.2

#: How the maximum tolerable error acts (``EmkenScenarioConfig.tolerable_error_reading``).
#:
#: - ``"marker"`` (default): a line on the plots only; eq. 3, 14 and 15 run on every step, as
#:   they are printed. This is what the paper's own Fig. 3 shows: "Strength is assumed to
#:   increase slowly according to (15)" while "error is below the maximum tolerable error of
#:   -0.2 and thus, hypothetically at least, the subject would be incapable of movement".
#: - ``"no-practice"``: the hypothesis taken literally (sect. III-A: "if the step height error
#:   were to go below this line, the subject's movement would be prohibited and thus he could
#:   not practice walking, and the motor system would not learn"; sect. V: "The reduced leg
#:   strength prevents walking, and thus the person never strengthens the leg or learns").
#:   A step after one whose error was below the line is not practice: strength keeps its value
#:   (no eq. 15) and the muscle force keeps its value (no eq. 3: neither learning nor
#:   forgetting); the robot still acts (eq. 9). Then the unassisted weak learner (fig3) never
#:   recovers, and in fig4 strength stays 0 until the robot bounds the error at step 50.
TOLERABLE_ERROR_READINGS: tuple[str, str] = ("marker", "no-practice")


@dataclass(frozen=True)
class Scenario:
    """A named simulation of the paper: which models are on and what its figure shows."""

    name: str
    figure: str
    weak: bool
    robot: str | None  # None, "aan" or "fixed"
    robot_onset: int | None  # default robot onset step; None = the impairment onset
    caption: str


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "fig1",
            "Fig. 1",
            weak=False,
            robot=None,
            robot_onset=None,
            caption="Human adaptive system with an imposed impairment (no robot): the "
            "impairment at step 25 lowers the step height, and the learner forms an "
            "internal model, raising muscle force and shrinking the error.",
        ),
        Scenario(
            "fig2",
            "Fig. 2",
            weak=False,
            robot="aan",
            robot_onset=None,
            caption="Coupled robot and human adaptive system: impairment and assist-as-needed "
            "robot start at step 25. The robot bounds the error while still allowing "
            "learning; learning takes longer than without assistance.",
        ),
        Scenario(
            "fig3",
            "Fig. 3",
            weak=True,
            robot=None,
            robot_onset=None,
            caption="Unassisted, weakened human: strength grows slowly by eq. 15 from the "
            "impairment at step 25; muscle force and strength overlap, so recovery is "
            "limited by strength and the error stays below the tolerable -0.2 for long.",
        ),
        Scenario(
            "fig4-aan",
            "Fig. 4",
            weak=True,
            robot="aan",
            robot_onset=50,
            caption="Weakness dominates recovery; assist-as-needed robot from step 50. The "
            "robot bounds the error, the subject strengthens and models the impairment, "
            "and the robot withdraws.",
        ),
        Scenario(
            "fig4-fixed",
            "Fig. 4 (comparison)",
            weak=True,
            robot="fixed",
            robot_onset=50,
            caption="Weakness with fixed assistance (f_R = 1) from step 50: not "
            "assist-as-needed. The error is small but the motor system never learns to "
            "model the force; the robot keeps doing the work.",
        ),
    )
}


@dataclass(frozen=True)
class EmkenScenarioConfig:
    """Parameters of a scenario run (paper defaults; forces in N, lengths in m as in the paper).

    Attributes:
        impairment: impairment force I in N (negative pulls the limb down).
        g_h, k, f_h: human learning gain (N/m), limb stiffness (N/m), forgetting factor.
        lambda_r: force weight λ_R of the robot's cost (eq. 1), m²/N².
        onset: step at which the impairment (and weakness) begins.
        robot_onset: step at which the robot starts; None = the scenario's default.
        m, s_max: strength time constant and full strength (N) of the weakness model.
        f_r, g_r: hand-set robot gains (None = eq. 10).
        steps: number of steps to simulate.
        allow_unstable: simulate gains that fail Observation 1 or 2 instead of refusing them.
        tolerable_error_reading: ``"marker"`` (default) or ``"no-practice"``, see
            :data:`TOLERABLE_ERROR_READINGS`.
    """

    impairment: float = -1.0
    g_h: float = 0.3
    k: float = 1.0
    f_h: float = 1.0
    lambda_r: float = 0.01
    onset: int = 25
    robot_onset: int | None = None
    m: float = 0.98
    s_max: float = 1.0
    f_r: float | None = None
    g_r: float | None = None
    steps: int = 400
    allow_unstable: bool = False
    tolerable_error_reading: str = "marker"
    _set: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.steps, int | np.integer) or self.steps < 1:
            raise ParameterError(f"steps must be a whole number >= 1, got {self.steps!r}")
        if not isinstance(self.onset, int | np.integer) or not 1 <= self.onset <= self.steps:
            raise ParameterError(
                f"onset must be a step number from 1 to steps = {self.steps}, got {self.onset!r}"
            )
        ro = self.robot_onset
        if ro is not None and (not isinstance(ro, int | np.integer) or not 1 <= ro <= self.steps):
            raise ParameterError(
                f"robot_onset must be a step number from 1 to steps = {self.steps}, got {ro!r}"
            )
        if not np.isfinite(self.impairment):
            raise ParameterError("impairment must be a finite force in N")
        if self.tolerable_error_reading not in TOLERABLE_ERROR_READINGS:
            raise ParameterError(
                f"tolerable_error_reading must be one of {', '.join(TOLERABLE_ERROR_READINGS)}, "
                f"got {self.tolerable_error_reading!r}"
            )

    @classmethod
    def with_overrides(cls, **overrides: object) -> EmkenScenarioConfig:
        """Paper defaults with the given fields replaced (None values are ignored)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        names = {f.name for f in fields(cls)}
        unknown = set(given) - names
        if unknown:
            raise ParameterError(f"unknown scenario parameter(s): {sorted(unknown)}")
        return replace(cls(), **given, _set=frozenset(given))


@dataclass(frozen=True)
class ScenarioResult:
    """A scenario run: what ran, with which gains, and its trial-by-trial record."""

    scenario: Scenario
    config: EmkenScenarioConfig
    controller: EmkenControllerParams | None
    robot_onset: int | None
    simulation: TrialSimulation
    notes: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """A one-line description for the terminal and the figure."""
        if self.controller is None:
            return f"{self.scenario.figure}: no robot"
        return f"{self.scenario.figure}: {self.controller.describe()}"


_ROBOT_FIELDS = ("lambda_r", "f_r", "g_r", "robot_onset")
_WEAK_FIELDS = ("m", "s_max")


def run_scenario(name: str, config: EmkenScenarioConfig | None = None) -> ScenarioResult:
    """Run one of :data:`SCENARIOS` with the given (or the paper's) parameters."""
    if name not in SCENARIOS:
        raise ParameterError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    sc = SCENARIOS[name]
    cfg = config or EmkenScenarioConfig()
    notes: list[str] = []
    if sc.robot is None:
        ignored = [f for f in _ROBOT_FIELDS if f in cfg._set]
        if ignored:
            notes.append(f"{name} has no robot: {', '.join(ignored)} ignored")
    if not sc.weak:
        ignored = [f for f in _WEAK_FIELDS if f in cfg._set]
        if ignored:
            notes.append(f"{name} has no weakness model: {', '.join(ignored)} ignored")
    if sc.robot == "fixed" and cfg.f_r is not None:
        raise ParameterError(f"{name} is fixed assistance, which sets f_R = 1; do not give f_r")
    learner = TrialLearnerParams(
        f_h=cfg.f_h, g_h=cfg.g_h, k=cfg.k, weak=sc.weak, m=cfg.m, s_max=cfg.s_max
    )
    impairment = step_impairment(cfg.steps, cfg.onset, cfg.impairment)
    controller = None
    schedule = None
    robot_onset = None
    if sc.robot is not None:
        if sc.robot == "fixed":
            controller = EmkenControllerParams.fixed_assistance(
                cfg.f_h, cfg.g_h, cfg.k, cfg.lambda_r
            )
        else:
            controller = EmkenControllerParams(
                cfg.f_h,
                cfg.g_h,
                cfg.k,
                cfg.lambda_r,
                f_r=cfg.f_r,
                g_r=cfg.g_r,
                allow_unstable=cfg.allow_unstable,
            )
        robot_onset = cfg.robot_onset or sc.robot_onset or cfg.onset
        if robot_onset > cfg.steps:
            raise ParameterError(f"robot onset {robot_onset} is after the last step {cfg.steps}")
        schedule = np.full(cfg.steps, ROBOT_OFF, dtype=np.int8)
        schedule[robot_onset - 1 :] = ROBOT_ON
    sim = simulate_trials(
        learner,
        impairment,
        controller,
        schedule,
        injury_step=cfg.onset,
        allow_unstable=cfg.allow_unstable,
    )
    if cfg.tolerable_error_reading == "no-practice":
        sim = _simulate_no_practice(learner, impairment, controller, schedule, cfg.onset)
    return ScenarioResult(sc, cfg, controller, robot_onset, sim, tuple(notes))


def _simulate_no_practice(
    learner: TrialLearnerParams,
    impairment: np.ndarray,
    controller: EmkenControllerParams | None,
    schedule: np.ndarray | None,
    injury_step: int,
    tolerable: float | None = TOLERABLE_ERROR,
) -> TrialSimulation:
    """One learner, step by step in the order of ``trial_simulation`` (design.md), with the
    ``"no-practice"`` reading: after a step below ``tolerable`` (m), S and u are held.

    ``tolerable=None`` gates nothing and must reproduce ``simulate_trials`` (tested).
    (``simulate_trials`` has no such gate; this runs after it, so its validation has been done.)
    """
    f_h, g_h, k = float(learner.f_h[0]), float(learner.g_h[0]), float(learner.k[0])
    weak, m, s_max = bool(learner.weak[0]), float(learner.m[0]), float(learner.s_max[0])
    n = impairment.size
    out = {name: np.zeros(n) for name in ("e", "u", "r", "s")}
    s, u, e = (s_max if weak else np.inf), 0.0, 0.0
    r_mem, e_mem, i_mem = 0.0, 0.0, 0.0
    for t in range(n):
        step = t + 1
        practised = tolerable is None or step == 1 or e >= tolerable  # was the last step walked?
        if weak and step == injury_step:
            s = 0.0
        elif weak and step > injury_step and practised:
            s = strength_update(m, s_max, s)  # eq. 15
        if practised:
            u = muscle_force(f_h, g_h, u, e, s)  # eq. 3, 14
        on = controller is not None and schedule is not None and schedule[t] == ROBOT_ON
        r = 0.0
        if on and controller is not None:
            r = robot_force(
                float(controller.f_r[0]),
                float(controller.g_r[0]),
                float(controller.c_r[0]),
                float(controller.k[0]),
                float(controller.f_h[0]),
                r_mem,
                e_mem,
                i_mem,
                float(impairment[t]),
            )  # eq. 9
        e = limb_error(k, u, r, float(impairment[t]))  # K e = u + R + I
        r_mem, e_mem, i_mem = r, e, float(impairment[t])
        out["e"][t], out["u"][t], out["r"][t] = e, u, r
        out["s"][t] = s if weak else np.nan
    return TrialSimulation(
        step=np.arange(1, n + 1),
        impairment=impairment[None, :].copy(),
        robot_force=out["r"][None, :],
        muscle_force=out["u"][None, :],
        strength=out["s"][None, :],
        error=out["e"][None, :],
    )
