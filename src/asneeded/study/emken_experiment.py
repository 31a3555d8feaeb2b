"""The validation experiment of Emken, Bobrow & Reinkensmeyer (sect. VI) on a virtual subject.

A healthy virtual walker with known parameters adapts to an upward viscous force field on the
shank. The field force on a step is its gain (N·s/m) times the forward swing velocity of the shank
(``swing_velocity_m_s``, default 1.0 m/s: a documented choice, the paper does not print it). Step
heights carry Gaussian measurement noise, by default ``PAPER_NOISE_CM`` = 0.745 cm, which gives the
baseline regression the paper's R² = 0.68 (it was 0.1 cm, R² 0.99, until the consistent IV
estimator existed: OLS is badly biased at the paper's noise).

Baseline experiment: 50 null; 200 null with 30 randomly spaced single-step catch trials of random
gain 17-71 N·s/m; 50 in the 44 N·s/m field; 100 in the field with 15 catch trials of random gain;
50 null. The paper calls this "500 steps in five stages", but its stages add up to 450; we run the
stages as listed (450 steps). Catch trials are at least 3 steps apart. Eq. 2 is fitted by
instrumental variables (``method="iv"``, default; ``"ols"`` is the paper's multiple linear
regression), f_H, g_H, K, x_d recovered through eq. 4 and the robot gains derived by eq. 10.

Second experiment (500 steps): 50 null, 50 field, 50 null; 200 field steps with the assist-as-needed
robot superimposed (designed from the identified parameters), with 10 catch trials (field and robot
off for one step) after its first 100 steps; then 50 null, 50 field, 50 null.

Units: step height in cm and forces in N, so the paper's λ_R = 0.01 (cm²/N²) weighs 1 N of robot
force like 0.1 cm of error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import stats

from asneeded._validation import ParameterError
from asneeded.analysis.identification import DEFAULT_LAGS, METHODS, LearnerFit, identify_learner
from asneeded.control.emken import EmkenControllerParams
from asneeded.models.trial_learner import TrialLearnerParams
from asneeded.study.trial_simulation import (
    ROBOT_CATCH,
    ROBOT_OFF,
    ROBOT_ON,
    TrialSimulation,
    simulate_trials,
)

__all__ = [
    "PAPER_NOISE_CM",
    "ExperimentConfig",
    "ExperimentResult",
    "VirtualWalker",
    "baseline_protocol",
    "direct_effect_ttest",
    "measured_heights",
    "run_experiment",
    "second_protocol",
]


#: Default measurement noise of the step height (SD, cm): the OLS regression of the baseline
#: experiment then has the paper's R² = 0.68 (mean over seeds; see ``docs/emken.md``). It was
#: 0.1 cm (R² 0.99) before identification by instrumental variables was available.
PAPER_NOISE_CM = 0.745


@dataclass(frozen=True)
class VirtualWalker:
    """A virtual subject of the treadmill experiment (step height in cm, forces in N).

    Defaults: a healthy walker who removes most of a field's direct effect (4.4 cm) over ten to
    twenty steps, as the paper's subject did: a0 = f_H - g_H/K = 0.80 sets the pace (the excess
    over the plateau shrinks by 0.8 a step: 11 % of it is left after ten steps, 1 % after
    twenty), and the forgetting 1 - f_H = 0.02 sets the plateau, the fraction
    (1 - f_H) / (1 - f_H + g_H/K) = 10 % of the direct effect that eq. 3 never removes. The
    after-effect is then -4.0 cm. Measurement noise gives the paper's R² (``PAPER_NOISE_CM``).
    """

    f_h: float = 0.98
    g_h: float = 1.8  # N/cm
    k: float = 10.0  # N/cm
    x_d: float = 8.0  # cm
    measurement_noise_cm: float = PAPER_NOISE_CM

    def __post_init__(self) -> None:
        TrialLearnerParams(f_h=self.f_h, g_h=self.g_h, k=self.k, x_d=self.x_d)  # validates
        if not (np.isfinite(self.measurement_noise_cm) and self.measurement_noise_cm >= 0):
            raise ParameterError("measurement_noise_cm must be a finite standard deviation >= 0")

    def params(self) -> TrialLearnerParams:
        """As learner parameters for the simulator."""
        return TrialLearnerParams(f_h=self.f_h, g_h=self.g_h, k=self.k, x_d=self.x_d)

    def plateau_fraction(self) -> float:
        """Fraction of a constant field's direct effect left after full adaptation (eq. 3).

        At the fixed point of eq. 3, u = -g_H e / (1 - f_H), so K e = u + F gives
        e = F / (K + g_H / (1 - f_H)), against the direct effect F / K.
        """
        return (1.0 - self.f_h) / (1.0 - self.f_h + self.g_h / self.k)


@dataclass(frozen=True)
class ExperimentConfig:
    """Protocol settings of both experiments (gains in N·s/m, velocity in m/s)."""

    subject: VirtualWalker = field(default_factory=VirtualWalker)
    field_gain: float = 44.0
    catch_gain_min: float = 17.0
    catch_gain_max: float = 71.0
    swing_velocity_m_s: float = 1.0
    lambda_r: float = 0.01  # cm²/N²
    seed: int = 0
    method: str = "iv"  # identification of the baseline: "iv" (consistent) or "ols" (paper)
    lags: int = DEFAULT_LAGS  # earlier steps' forces used as instruments by "iv"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not 0 < self.catch_gain_min <= self.catch_gain_max:
            raise ParameterError("catch gains must satisfy 0 < catch_gain_min <= catch_gain_max")
        for name in ("field_gain", "swing_velocity_m_s", "lambda_r"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be a positive finite number, got {v!r}")

    @property
    def field_force(self) -> float:
        """Force of the constant field on one step, N."""
        return self.field_gain * self.swing_velocity_m_s


BASELINE_STEPS = 450
SECOND_STEPS = 500


def _spaced_steps(
    rng: np.random.Generator, first: int, count: int, n: int, gap: int = 3
) -> NDArray:
    """``n`` random step numbers in [first, first + count) with at least ``gap`` between them."""
    span = count - gap * (n - 1)
    if span < n:
        raise ParameterError(f"cannot space {n} catch trials {gap} steps apart in {count} steps")
    picks = np.sort(rng.choice(span, size=n, replace=False))
    return first + picks + gap * np.arange(n)


def baseline_protocol(cfg: ExperimentConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    """Field force (N) on each of the 450 baseline steps."""
    v = cfg.swing_velocity_m_s
    force = np.zeros(BASELINE_STEPS)
    force[250:400] = cfg.field_force  # steps 251-400: the 44 N·s/m field
    for first, count, n in ((51, 200, 30), (301, 100, 15)):
        steps = _spaced_steps(rng, first, count, n)
        force[steps - 1] = rng.uniform(cfg.catch_gain_min, cfg.catch_gain_max, n) * v
    return force


def second_protocol(
    cfg: ExperimentConfig, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """Field force (N) and robot schedule of the 500 steps of the second experiment."""
    force = np.zeros(SECOND_STEPS)
    schedule = np.full(SECOND_STEPS, ROBOT_OFF, dtype=np.int8)
    force[50:100] = cfg.field_force  # steps 51-100: field, no assistance
    force[150:350] = cfg.field_force  # steps 151-350: field + robot
    schedule[150:350] = ROBOT_ON
    force[400:450] = cfg.field_force  # steps 401-450: field, no assistance
    catches = _spaced_steps(rng, 251, 100, 10)  # after the robot's first 100 steps
    force[catches - 1] = 0.0
    schedule[catches - 1] = ROBOT_CATCH
    return force, schedule


def measured_heights(
    subject: VirtualWalker, error: NDArray[np.float64], rng: np.random.Generator
) -> NDArray[np.float64]:
    """Measured step heights (cm): x_d + the true error + N(0, measurement noise) per step."""
    return subject.x_d + error + rng.normal(0.0, subject.measurement_noise_cm, error.size)


def direct_effect_ttest(error: NDArray[np.float64]) -> dict[str, object]:
    """The paper's test of Experiment 2: assisted direct effect vs the two unassisted ones.

    "the direct effect (step 150) was significantly smaller than without assistance (p < 0.03,
    ttest comparing direct effect with robot assistance to two direct effects without robot
    assistance)". Read literally: Student's two-sample t-test (pooled variance) of the measured
    error on the first assisted field step (151 here, steps from 1) against the first steps of
    the two unassisted field blocks (51 and 401); one-sided alternative "assisted is smaller"
    is not stated, so the p value is two-sided. Samples of 1 and 2 give 1 degree of freedom;
    the variance comes from the two unassisted values alone.
    """
    assisted = np.array([error[150]])
    unassisted = np.array([error[50], error[400]])
    res = stats.ttest_ind(assisted, unassisted, equal_var=True)
    return {
        "t": float(res.statistic),
        "p": float(res.pvalue),
        "df": int(assisted.size + unassisted.size - 2),
        "test": "Student two-sample t-test, pooled variance, two-sided",
        "assisted_steps": [151],
        "unassisted_steps": [51, 401],
        "assisted_cm": assisted.tolist(),
        "unassisted_cm": unassisted.tolist(),
        "paper": "p < 0.03",
    }


@dataclass(frozen=True)
class ExperimentResult:
    """Both experiments: the data, the identified learner and gains, and the effects measured."""

    config: ExperimentConfig
    baseline_force: NDArray[np.float64]
    baseline_height: NDArray[np.float64]  # measured, cm
    fit: LearnerFit
    gains: EmkenControllerParams
    second_force: NDArray[np.float64]
    second_schedule: NDArray[np.int8]
    second: TrialSimulation  # the virtual subject
    second_height: NDArray[np.float64]  # measured, cm
    predicted: TrialSimulation  # the identified model, noise-free (the theory of Fig. 6)
    effects: dict[str, float]
    ttest: dict[str, object] = field(default_factory=dict)  # direct_effect_ttest

    def true_vs_identified(self) -> pd.DataFrame:
        """The virtual subject's parameters beside the identified ones."""
        s = self.config.subject
        true = {"f_H": s.f_h, "g_H": s.g_h, "K": s.k, "x_d": s.x_d}
        ident = {"f_H": self.fit.f_h, "g_H": self.fit.g_h, "K": self.fit.k, "x_d": self.fit.x_d}
        df = pd.DataFrame({"true": true, "identified": ident})
        df["relative_error"] = (df["identified"] - df["true"]) / df["true"]
        return df


def run_experiment(cfg: ExperimentConfig | None = None) -> ExperimentResult:
    """Run the baseline experiment, identify the learner, then the assisted second experiment."""
    cfg = cfg or ExperimentConfig()
    rng = np.random.default_rng(cfg.seed)
    subject = cfg.subject
    learner = subject.params()
    sd = subject.measurement_noise_cm

    force_b = baseline_protocol(cfg, rng)
    base = simulate_trials(learner, force_b)
    height_b = measured_heights(subject, base.error[0], rng)
    fit = identify_learner(force_b, height_b, method=cfg.method, lags=cfg.lags)

    gains = EmkenControllerParams.optimal(fit.f_h, fit.g_h, fit.k, cfg.lambda_r)
    force_2, schedule = second_protocol(cfg, rng)
    noise = rng.normal(0.0, sd, force_2.size)
    # The robot sees the measured height against the identified x_d (eq. 9 uses e = x - x_d).
    seen = noise + (subject.x_d - fit.x_d)
    second = simulate_trials(learner, force_2, gains, schedule, sensor_noise=seen[None, :])
    height_2 = subject.x_d + second.error[0] + noise
    model = TrialLearnerParams(f_h=fit.f_h, g_h=fit.g_h, k=fit.k, x_d=fit.x_d)
    predicted = simulate_trials(model, force_2, gains, schedule)

    err = height_2 - subject.x_d
    catch_idx = np.flatnonzero(schedule == ROBOT_CATCH)
    effects = {
        "direct_effect_no_assist_step51_cm": float(err[50]),
        "direct_effect_no_assist_step401_cm": float(err[400]),
        "direct_effect_assisted_step151_cm": float(err[150]),
        "aftereffect_step101_cm": float(err[100]),
        "aftereffect_step451_cm": float(err[450]),
        "aftereffect_catch_trials_mean_cm": float(np.mean(err[catch_idx])),
        "peak_robot_force_N": float(np.min(second.robot_force[0])),
        "robot_force_step350_N": float(second.robot_force[0, 349]),
    }
    return ExperimentResult(
        config=cfg,
        baseline_force=force_b,
        baseline_height=height_b,
        fit=fit,
        gains=gains,
        second_force=force_2,
        second_schedule=schedule,
        second=second,
        second_height=height_2,
        predicted=predicted,
        effects=effects,
        ttest=direct_effect_ttest(err),
    )
