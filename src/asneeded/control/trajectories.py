"""Desired trajectories for point-to-point movements: minimum jerk, and quintic re-planning.

A plan is six quintic coefficients in local time τ = t - t0 (s) plus its duration, valid for
0 <= τ <= duration and held at the end point after it. The nominal plan of a movement is the
minimum-jerk profile (Flash & Hogan 1985) from rest to rest; a re-plan (the conditional
trajectory recalculation of Frullo et al. sect. 2.4.1) starts from the current position,
velocity and acceleration and ends at rest on the target. Angles in rad, time in s.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["evaluate_plan", "minimum_jerk", "quintic_coefficients"]


@njit(cache=True, inline="always", error_model="numpy")
def quintic_coefficients(
    x0: float, v0: float, a0: float, x1: float, duration: float
) -> tuple[float, float, float, float, float, float]:
    """Coefficients c0..c5 of x(τ) = Σ c_k τ^k from (x0, v0, a0) to rest at x1 after duration s."""
    t = duration
    d = x1 - x0
    c3 = (20.0 * d - 12.0 * v0 * t - 3.0 * a0 * t * t) / (2.0 * t**3)
    c4 = (-30.0 * d + 16.0 * v0 * t + 3.0 * a0 * t * t) / (2.0 * t**4)
    c5 = (12.0 * d - 6.0 * v0 * t - a0 * t * t) / (2.0 * t**5)
    return x0, v0, 0.5 * a0, c3, c4, c5


@njit(cache=True, inline="always", error_model="numpy")
def evaluate_plan(
    c0: float, c1: float, c2: float, c3: float, c4: float, c5: float, duration: float, tau: float
) -> tuple[float, float, float]:
    """Position, velocity, acceleration of a plan at local time τ (held at the end after it)."""
    s = min(max(tau, 0.0), duration)
    x = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    v = c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
    a = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
    if tau > duration:
        v = 0.0
        a = 0.0
    return x, v, a


def minimum_jerk(
    start: ArrayLike, target: ArrayLike, duration_s: ArrayLike, t_s: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Minimum-jerk position, velocity and acceleration from rest at start to rest at target.

    x(t) = x0 + (x1 - x0)(10 s³ - 15 s⁴ + 6 s⁵), s = t / T, held at x1 for t > T (arrays
    broadcast).
    """
    x0, x1, T, t = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (start, target, duration_s, t_s))
    )
    s = np.clip(t / T, 0.0, 1.0)
    d = x1 - x0
    x = x0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v = d / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
    a = d / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
    after = t > T
    return x, np.where(after, 0.0, v), np.where(after, 0.0, a)
