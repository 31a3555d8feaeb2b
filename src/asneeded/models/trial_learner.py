"""The trial-to-trial human learner of Emken, Bobrow & Reinkensmeyer (eq. 2-6, 14-15).

One number describes each movement (the paper's example: step height on a treadmill). The limb is a
spring of stiffness K, so the movement error e = x - x_d on step i obeys

    K e_i = u_i + R_i + I_i                 (spring; reproduces eq. 4)

where u is the muscle force the nervous system learns, R the robot force and I the impairment (a
virtual force; forces positive upward, in N, errors in the length unit of K). The muscle force
adapts by error-based learning with forgetting (eq. 3), optionally limited by a strength S that
recovers with practice (eq. 14-15):

    u_i = min(f_H u_{i-1} - g_H e_{i-1}, S_i),     S_i = m S_{i-1} + (1 - m) S_max.

Parameters live in :class:`TrialLearnerParams` (validated, immutable, one row per learner); the
per-step arithmetic lives in the compiled functions below and is shared by every simulation path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import batch_array, cohort_size, require

__all__ = [
    "PAPER_LEARNER",
    "TrialLearnerParams",
    "limb_error",
    "muscle_force",
    "strength_update",
]


@dataclass(frozen=True, init=False, eq=False)
class TrialLearnerParams:
    """Parameters of a cohort of trial-level learners (each field: one value, or one per learner).

    Attributes:
        f_h: human forgetting factor f_H, in (0, 1]; the fraction of last step's muscle force kept.
        g_h: human learning gain g_H in N per length unit (> 0); error-based correction, eq. 3.
        k: limb stiffness K in N per length unit (> 0).
        x_d: desired movement value x_d in length units (step height); errors are x - x_d.
        weak: whether the learner is weak (eq. 14-15 active); without it strength is unlimited.
        m: strength time constant m in [0, 1) (eq. 15); closer to 1 recovers more slowly.
        s_max: full strength S_max in N (> 0).
    """

    f_h: NDArray[np.float64]
    g_h: NDArray[np.float64]
    k: NDArray[np.float64]
    x_d: NDArray[np.float64]
    weak: NDArray[np.bool_]
    m: NDArray[np.float64]
    s_max: NDArray[np.float64]

    def __init__(
        self,
        f_h: ArrayLike = 1.0,
        g_h: ArrayLike = 0.3,
        k: ArrayLike = 1.0,
        x_d: ArrayLike = 0.0,
        weak: ArrayLike = False,
        m: ArrayLike = 0.98,
        s_max: ArrayLike = 1.0,
    ) -> None:
        n = cohort_size(f_h, g_h, k, x_d, weak, m, s_max)
        values = {
            "f_h": batch_array("f_h (human forgetting factor)", f_h, n),
            "g_h": batch_array("g_h (human learning gain, N per length unit)", g_h, n),
            "k": batch_array("k (limb stiffness, N per length unit)", k, n),
            "x_d": batch_array("x_d (desired movement value)", x_d, n),
            "m": batch_array("m (strength time constant)", m, n),
            "s_max": batch_array("s_max (full strength, N)", s_max, n),
        }
        weak_arr = np.broadcast_to(np.asarray(weak, dtype=bool), (n,)).copy()
        weak_arr.setflags(write=False)
        values["weak"] = weak_arr
        for name, arr in values.items():
            object.__setattr__(self, name, arr)
        require(
            "f_h",
            self.f_h,
            lambda a: (a > 0) & (a <= 1),
            "in (0, 1]",
            "it is the fraction of the previous step's muscle force the human retains (eq. 3)",
        )
        require(
            "g_h",
            self.g_h,
            lambda a: a > 0,
            "> 0",
            "a non-positive gain means the human does not correct errors (eq. 3)",
        )
        require("k", self.k, lambda a: a > 0, "> 0", "the limb is a spring of positive stiffness")
        with np.errstate(over="ignore", divide="ignore"):
            ratios = np.stack([self.g_h / self.k, 1.0 / self.k, self.s_max / self.k])
        require(
            "k",
            self.k,
            lambda a: np.all(np.isfinite(ratios), axis=0),
            "large enough that g_h/k, 1/k and s_max/k are finite numbers",
            "the error is the force over the stiffness (eq. 4): a stiffness near 0 overflows it",
        )
        require(
            "m",
            self.m,
            lambda a: (a >= 0) & (a < 1),
            "in [0, 1)",
            "strength approaches S_max geometrically with ratio m (eq. 15)",
        )
        require("s_max", self.s_max, lambda a: a > 0, "> 0", "full strength is a positive force")

    @property
    def n(self) -> int:
        """Number of learners in the cohort."""
        return int(self.f_h.size)

    @property
    def g_h_hat(self) -> NDArray[np.float64]:
        """Normalized learning gain ĝ_H = g_H / K (eq. 10)."""
        return self.g_h / self.k

    @property
    def a0(self) -> NDArray[np.float64]:
        """Trial-to-trial pole of the unassisted human, a0 = f_H - g_H/K (eq. 4)."""
        return self.f_h - self.g_h / self.k  # eq. 4

    def regression_coefficients(self) -> dict[str, NDArray[np.float64]]:
        """The coefficients of eq. 2 implied by these parameters (eq. 4)."""
        a0 = self.a0
        return {
            "a0": a0,
            "b0": 1.0 / self.k,  # eq. 4
            "b1": -self.f_h / self.k,  # eq. 4
            "c0": (1.0 - a0) * self.x_d,  # eq. 4
        }

    def learner(self, index: int) -> TrialLearnerParams:
        """The parameters of one learner of the cohort (N = 1)."""
        return TrialLearnerParams(
            f_h=self.f_h[index],
            g_h=self.g_h[index],
            k=self.k[index],
            x_d=self.x_d[index],
            weak=self.weak[index],
            m=self.m[index],
            s_max=self.s_max[index],
        )


#: The paper's simulation values (sect. III-A, IV): g_H = 0.3 N/m, K = 1 N/m, f_H = 1, m = 0.98,
#: S_max = 1 (weakness off; the weak scenarios switch it on).
PAPER_LEARNER = TrialLearnerParams(f_h=1.0, g_h=0.3, k=1.0, x_d=0.0, m=0.98, s_max=1.0)


@njit(cache=True, inline="always", error_model="numpy")
def strength_update(m: float, s_max: float, s_prev: float) -> float:
    """Strength after one more repetition, S_i = m S_{i-1} + (1 - m) S_max (eq. 15)."""
    return m * s_prev + (1.0 - m) * s_max  # eq. 15


@njit(cache=True, inline="always", error_model="numpy")
def muscle_force(f_h: float, g_h: float, u_prev: float, e_prev: float, strength: float) -> float:
    """Muscle force of this step from last step's force and error (eq. 3), clamped by S (eq. 14).

    A learner without weakness passes strength = +inf. The clamp limits u itself, so nothing
    winds up behind it.
    """
    return min(f_h * u_prev - g_h * e_prev, strength)  # eq. 3, 14


@njit(cache=True, inline="always", error_model="numpy")
def limb_error(k: float, u: float, r: float, i: float) -> float:
    """Movement error of the spring limb, e = (u + R + I) / K (the spring behind eq. 4)."""
    return (u + r + i) / k
