"""Clinical outcome scores of virtual patients: a measurement model from the latent state.

Frullo et al. measured the ARAT (primary), the Modified Ashworth Scale, the GRASSP (strength,
sensation, prehension) and grip/pinch strength at baseline, post-treatment, 2 weeks and 2 months
(sect. 2.5.2). A virtual patient has no score, only a latent state (:class:`LatentState`, one value
per patient): the arm's function (the ARAT-relevant arm and hand function, 0-1), its voluntary
strength as a fraction of healthy, its tone (a continuous MAS-equivalent per graded joint), its
coordination (the submovement gain: 1 is one smooth movement) and its light-touch sensation (0-1).
:func:`measure` turns a latent state into one visit's :class:`~asneeded.analysis.outcomes.
OutcomeRecord` through the documented model below: each score is the scale's items, each item a
deterministic function of the latent state plus the patient's fixed item profile plus the test's
measurement error at that visit, rounded to the item's steps and clipped to its range (so the floor
and the ceiling of every scale are where the items pile up). Every number is an entry of
:data:`MEASUREMENT` with its source or the reason it was chosen.

:func:`latent_state` gives the baseline state of drawn patients (the population's ARAT true score
is the function); the state at a later visit is the trial's to derive from the patient's trained
state (its strength and submovement gain after recovery), which this module does not model.

Scales (as :mod:`asneeded.analysis.outcomes` validates them): ARAT 0-57 (19 items 0-3; we score the
sum, the item structure of the ARAT's hierarchy being out of scope); MAS grades 0, 1, 1+, 2, 3, 4
(the most spastic graded joint is recorded); GRASSP strength 0-50 (10 muscles, 0-5), sensation
0-24 (6 locations, 0-4), prehension ability 0-12 (3 grasps, 0-4), prehension performance 0-30
(6 tasks, 0-5); grip and pinch in N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from asneeded._validation import ParameterError, batch_array, cohort_size, require
from asneeded.analysis.outcomes import MAS_GRADES, MEASURES, VISITS, OutcomeRecord
from asneeded.models.joint_patient import DOFS
from asneeded.models.joint_presets import get_preset

__all__ = ["MEASUREMENT", "LatentState", "latent_state", "measure", "measure_visits"]


@dataclass(frozen=True)
class _Entry:
    value: float
    source: str


#: The measurement model's numbers, each with its source or reason.
MEASUREMENT: dict[str, _Entry] = {
    "arat_error_sd": _Entry(
        1.1,
        "van der Lee et al. 2001 (cited by Frullo sect. 4.2): ARAT limits of agreement -2.35 to "
        "3.85 between raters, -1.66 to 2.26 within a rater, in chronic stroke; the wider pair "
        "(SD of a difference 1.58, of one test 1.58/sqrt 2 = 1.1) since a visit is a new test",
    ),
    "mas_error_sd": _Entry(
        0.36,
        "Shaw et al. 2010 (cited by Frullo sect. 4.2): minimal detectable change of the MAS 1 "
        "point; MDC95 = 1.96 sqrt(2) SEM gives SEM = 0.36 grade",
    ),
    "grassp_item_error_sd": _Entry(
        0.45,
        "chosen: with it the GRASSP subtests' test-retest ICC over the frullo-isci population is "
        "0.89-0.98 (measured, 400 patients, seeds 5 and 6; tests/test_clinical.py checks it), "
        "inside the published 0.86-0.98 (Kalsi-Ryan et al. 2012, cited by Frullo sect. 2.5.2)",
    ),
    "grassp_item_profile_sd": _Entry(
        0.6,
        "chosen: muscles and skin areas of one arm are spared unequally by a cervical lesion "
        "(fixed per patient and item, in item steps)",
    ),
    "mmt_exponent": _Entry(
        0.35,
        "chosen: manual muscle grade = 5 x (fraction of healthy torque)^0.35: grade 3 (against "
        "gravity) at about 23 % of healthy torque, grade 4 at 53 %; muscle grades are far from "
        "linear in torque",
    ),
    "grip_healthy_male_n": _Entry(
        440.0,
        "chosen at the order of published adult norms (Jamar dynamometer, men about 45 kgf in "
        "their fifties)",
    ),
    "grip_healthy_female_n": _Entry(270.0, "chosen likewise (women about 27 kgf)"),
    "pinch_healthy_male_n": _Entry(100.0, "chosen likewise (lateral pinch, men about 10 kgf)"),
    "pinch_healthy_female_n": _Entry(70.0, "chosen likewise (women about 7 kgf)"),
    "grip_exponent": _Entry(
        1.5,
        "chosen: grip and pinch need the hand (C8-T1), spared less than the arm's function: "
        "force = healthy x function^1.5",
    ),
    "grip_error_cv": _Entry(
        0.1, "chosen: about 10 % trial-to-trial variation of dynamometer forces"
    ),
}


def _v(key: str) -> float:
    return MEASUREMENT[key].value


@dataclass(frozen=True, init=False)
class LatentState:
    """The latent state of N patients at one visit (one value per patient; tone per graded
    joint: elbow, forearm, wrist). Fractions in [0, 1]; tone in [0, 4]."""

    function: NDArray[np.float64]
    strength: NDArray[np.float64]
    coordination: NDArray[np.float64]
    sensation: NDArray[np.float64]
    tone_elbow: NDArray[np.float64]
    tone_forearm: NDArray[np.float64]
    tone_wrist: NDArray[np.float64]

    def __init__(
        self,
        *,
        function: ArrayLike,
        strength: ArrayLike,
        coordination: ArrayLike,
        sensation: ArrayLike,
        tone_elbow: ArrayLike,
        tone_forearm: ArrayLike,
        tone_wrist: ArrayLike,
    ) -> None:
        given = dict(locals())
        del given["self"]
        n = cohort_size(*given.values())
        for name, value in given.items():
            arr = batch_array(name, value, n)
            if name.startswith("tone"):
                require(name, arr, lambda a: (a >= 0) & (a <= 4), "in [0, 4]", "a MAS-like tone")
            else:
                require(name, arr, lambda a: (a >= 0) & (a <= 1), "in [0, 1]", "a fraction")
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        return int(self.function.size)


def latent_state(patients: Any) -> LatentState:
    """The baseline latent state of drawn patients (a :class:`~asneeded.models.population.
    Cohort` or a sequence of its records): function = the ARAT true score / 57, strength = the
    mean over DOFs and directions of today's strength / the healthy preset's, coordination = the
    mean submovement gain, sensation = 1 - severity quantile x 0.8 (no joint-model counterpart:
    sensation falls with the lesion's severity), tone = the MAS grades."""
    records = list(getattr(patients, "patients", patients))
    if not records:
        raise ParameterError("latent_state needs at least one patient")
    healthy = get_preset("healthy")
    strength, coord = [], []
    for r in records:
        fr = []
        for k, d in enumerate(DOFS):
            p, h = r.params, healthy[d]
            fr += [p.strength_pos_nm[k] / h.strength_pos_nm[0],
                   p.strength_neg_nm[k] / h.strength_neg_nm[0]]  # fmt: skip
        strength.append(min(float(np.mean(fr)), 1.0))
        coord.append(float(np.mean(r.params.submovement_gain)))
    sev = np.array([r.severity for r in records])
    return LatentState(
        function=np.array([r.arat_true for r in records]) / 57.0,
        strength=strength,
        coordination=coord,
        sensation=1.0 - 0.8 * special.ndtr(sev),
        tone_elbow=[r.mas["elbow"] for r in records],
        tone_forearm=[r.mas["forearm"] for r in records],
        tone_wrist=[r.mas["wrist"] for r in records],
    )


def _profile(rng: np.random.Generator, n: int, items: int) -> NDArray[np.float64]:
    return rng.normal(0.0, _v("grassp_item_profile_sd"), size=(n, items))


def _items(true: NDArray[np.float64], profile: NDArray[np.float64], top: int,
           rng: np.random.Generator) -> NDArray[np.float64]:  # fmt: skip
    noisy = true[:, None] + profile + rng.normal(0.0, _v("grassp_item_error_sd"), profile.shape)
    return np.clip(np.rint(noisy), 0, top).sum(axis=1)


def _mas_grade(tone: NDArray[np.float64]) -> NDArray[np.float64]:
    grades = np.array(MAS_GRADES)
    cuts = 0.5 * (grades[1:] + grades[:-1])
    return grades[np.searchsorted(cuts, np.clip(tone, 0.0, 4.0))]


def measure(
    state: LatentState,
    visit: str,
    *,
    sex: ArrayLike,
    profile_seed: int,
    visit_seed: int,
) -> list[OutcomeRecord]:
    """One visit's scores of every patient of ``state`` (an OutcomeRecord each, validated to
    its scales). ``profile_seed`` fixes each patient's item profile (keep it for all the visits
    of a trial); ``visit_seed`` draws this visit's measurement errors. ``sex``: "M" or "F" per
    patient (the dynamometer norms)."""
    if visit not in VISITS:
        raise ParameterError(f"visit must be one of {', '.join(VISITS)}, got {visit!r}")
    n = state.n
    sexes = [sex] * n if isinstance(sex, str) else list(sex)
    if len(sexes) != n or any(s not in ("M", "F") for s in sexes):
        raise ParameterError(f"sex must be 'M' or 'F' for each of the {n} patients")
    prof = np.random.default_rng([profile_seed, 0])
    err = np.random.default_rng([profile_seed, 1, visit_seed])
    p_strength, p_sens = _profile(prof, n, 10), _profile(prof, n, 6)
    p_abil, p_perf = _profile(prof, n, 3), _profile(prof, n, 6)
    arat = np.clip(np.rint(57.0 * state.function + err.normal(0, _v("arat_error_sd"), n)), 0, 57)
    tone = np.maximum.reduce([state.tone_elbow, state.tone_forearm, state.tone_wrist])
    mas = _mas_grade(tone + err.normal(0.0, _v("mas_error_sd"), n))
    mmt = 5.0 * state.strength ** _v("mmt_exponent")
    g_strength = _items(mmt, p_strength, 5, err)
    g_sens = _items(4.0 * state.sensation, p_sens, 4, err)
    hand = state.function * (0.5 + 0.5 * state.coordination)
    g_abil = _items(4.0 * hand, p_abil, 4, err)
    g_perf = _items(5.0 * hand, p_perf, 5, err)
    male = np.array([s == "M" for s in sexes])
    k = _v("grip_exponent")
    cv = _v("grip_error_cv")
    grip_h = np.where(male, _v("grip_healthy_male_n"), _v("grip_healthy_female_n"))
    pinch_h = np.where(male, _v("pinch_healthy_male_n"), _v("pinch_healthy_female_n"))
    grip = grip_h * state.function**k * np.exp(err.normal(0.0, cv, n))
    pinch = pinch_h * state.function**k * np.exp(err.normal(0.0, cv, n))
    hi_grip, hi_pinch = MEASURES["grip_n"][1], MEASURES["pinch_n"][1]
    out = []
    for i in range(n):
        out.append(
            OutcomeRecord(
                visit=visit,
                arat=int(arat[i]),
                mas=float(mas[i]),
                grassp_strength=int(g_strength[i]),
                grassp_sensation=int(g_sens[i]),
                grassp_prehension_ability=int(g_abil[i]),
                grassp_prehension_performance=int(g_perf[i]),
                grip_n=round(float(min(grip[i], hi_grip)), 1),
                pinch_n=round(float(min(pinch[i], hi_pinch)), 1),
            )
        )
    return out


def measure_visits(
    states: dict[str, LatentState], *, sex: ArrayLike, seed: int
) -> dict[str, list[OutcomeRecord]]:
    """The visits of a trial: ``states`` maps a visit (of VISITS) to the latent state then;
    one item profile per patient for all of them (``seed``), fresh errors per visit."""
    if not states:
        raise ParameterError("give the latent state of at least one visit")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**32 - 1:
        raise ParameterError(f"seed must be a whole number from 0 to {2**32 - 1}, got {seed!r}")
    return {
        v: measure(s, v, sex=sex, profile_seed=seed, visit_seed=VISITS.index(v))
        for v, s in states.items()
    }
