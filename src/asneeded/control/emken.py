"""The optimal assist-as-needed controller of Emken, Bobrow & Reinkensmeyer (eq. 8-13).

Minimizing J = ½ e_{i+1}² + ½ λ_R R_{i+1}² (eq. 1) against the learner model (eq. 6) gives an
error-based robot controller with a forgetting factor and a feedforward term (eq. 9):

    R_i = f_R R_{i-1} - g_R K e_{i-1} + c_R (f_H I_{i-1} - I_i)

with gains (eq. 10) f_R = f_H / (λ_R K² + 1), g_R = (f_H - g_H/K) / (λ_R K² + 1),
c_R = 1 / (λ_R K² + 1). The controller lives on the trial clock only: one force per movement.

Three kinds of gains are offered:
- ``aan``: the optimal gains of eq. 10 (the paper's assist-as-needed controller);
- ``fixed``: f_R = 1 with the other gains of eq. 10 (the paper's fixed-assistance comparison,
  Fig. 4); it is *not* assist-as-needed and is labelled so, never refused;
- ``hand``: f_R and/or g_R set by hand (the paper's trial-and-error tuning, sect. VII), checked
  against Observations 1 and 2 and refused when they fail unless the user insists.

Stability. With the robot in the loop the human-robot pair is a two-state linear system in
(e_i, R_i) (see :func:`coupled_matrix`). For the gains of eq. 10 one of its eigenvalues is 0 and the
other is d0 of eq. 12-13, so the error contracts geometrically with ratio d0 (eq. 11). For hand-set
gains eq. 12 no longer describes the pair (it assumes R_i = -e_i/(λ_R K), eq. 8, which only the
optimal gains keep); d0 is then the eigenvalue of largest modulus of the same matrix, which reduces
to eq. 12 for the optimal gains.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError, batch_array, cohort_size, require
from asneeded.models.trial_learner import TrialLearnerParams

__all__ = [
    "EmkenController",
    "EmkenControllerParams",
    "GainMode",
    "StabilityReport",
    "UnstableGainsError",
    "coupled_matrix",
    "d0_eq12",
    "d0_eq13",
    "d1_eq12",
    "optimal_gains",
    "robot_force",
    "stability",
]


class UnstableGainsError(ParameterError):
    """The gains fail Observation 1 or 2 of the paper; the message says which and why it matters."""


class GainMode(StrEnum):
    """Where the robot gains come from."""

    AAN = "aan"  # eq. 10
    FIXED = "fixed"  # f_R = 1, other gains of eq. 10: fixed assistance, not assist-as-needed
    HAND = "hand"  # f_R and/or g_R set by hand (sect. VII)


def optimal_gains(
    f_h: ArrayLike, g_h: ArrayLike, k: ArrayLike, lambda_r: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The gains (f_R, g_R, c_R) of eq. 10 for a human (f_H, g_H, K) and force weight λ_R."""
    f_h, g_h, k, lambda_r = (np.asarray(v, dtype=np.float64) for v in (f_h, g_h, k, lambda_r))
    denom = lambda_r * k**2 + 1.0
    f_r = f_h / denom  # eq. 10
    g_r = (f_h - g_h / k) / denom  # eq. 10, with ĝ_H = g_H / K
    c_r = 1.0 / denom  # eq. 10
    return f_r, g_r, c_r


def d0_eq12(
    f_h: ArrayLike,
    g_h: ArrayLike,
    k: ArrayLike,
    lambda_r: ArrayLike,
    f_r: ArrayLike,
    g_r: ArrayLike,
) -> NDArray[np.float64]:
    """d0 as printed in eq. 12 (valid for the optimal gains, whose R_i = -e_i/(λ_R K))."""
    f_h, g_h, k, lambda_r, f_r, g_r = (
        np.asarray(v, dtype=np.float64) for v in (f_h, g_h, k, lambda_r, f_r, g_r)
    )
    return f_h - g_h / k - g_r + (f_h - f_r) / (lambda_r * k**2)  # eq. 12


def d0_eq13(
    f_h: ArrayLike, g_h: ArrayLike, k: ArrayLike, lambda_r: ArrayLike
) -> NDArray[np.float64]:
    """d0 of the optimal controller, f_H - λ_R K²/(λ_R K² + 1) · g_H/K (eq. 13)."""
    f_h, g_h, k, lambda_r = (np.asarray(v, dtype=np.float64) for v in (f_h, g_h, k, lambda_r))
    w = lambda_r * k**2
    return f_h - w / (w + 1.0) * (g_h / k)  # eq. 13


def d1_eq12(k: ArrayLike, lambda_r: ArrayLike) -> NDArray[np.float64]:
    """d1 = λ_R K / (λ_R K² + 1), the gain on impairment changes in eq. 11 (eq. 12)."""
    k, lambda_r = np.asarray(k, dtype=np.float64), np.asarray(lambda_r, dtype=np.float64)
    return lambda_r * k / (lambda_r * k**2 + 1.0)  # eq. 12


def coupled_matrix(
    f_h: ArrayLike,
    g_h: ArrayLike,
    k: ArrayLike,
    f_r: ArrayLike,
    g_r: ArrayLike,
    k_model: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Transition matrices A, shape (N, 2, 2), of the pair: [e_i, R_i] = A [e_{i-1}, R_{i-1}].

    From the spring K e = u + R + I, the learner (eq. 3) and the robot (eq. 9) with a constant
    impairment:  e_i = (f_H - g_H/K - g_R K_m/K) e_{i-1} + (f_R - f_H)/K R_{i-1}  and
    R_i = -g_R K_m e_{i-1} + f_R R_{i-1}, where K_m is the stiffness the controller was designed
    for (defaults to K).
    """
    f_h, g_h, k, f_r, g_r = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (f_h, g_h, k, f_r, g_r))
    )
    k_m = k if k_model is None else np.broadcast_to(np.asarray(k_model, dtype=np.float64), k.shape)
    a = np.empty((*f_h.shape, 2, 2))
    a[..., 0, 0] = f_h - g_h / k - g_r * k_m / k
    a[..., 0, 1] = (f_r - f_h) / k
    a[..., 1, 0] = -g_r * k_m
    a[..., 1, 1] = f_r
    return a


@njit(cache=True, inline="always", error_model="numpy")
def robot_force(
    f_r: float,
    g_r: float,
    c_r: float,
    k: float,
    f_h: float,
    r_prev: float,
    e_prev: float,
    i_prev: float,
    i_now: float,
) -> float:
    """Robot force of this step from last step's force and error and the impairment (eq. 9)."""
    return f_r * r_prev - g_r * k * e_prev + c_r * (f_h * i_prev - i_now)  # eq. 9


@dataclass(frozen=True)
class StabilityReport:
    """What the paper's two observations say about a set of gains (arrays over learners).

    Attributes:
        d0: contraction ratio of the coupled error (eq. 11-13; see module docstring); for
            hand-set gains whose pair oscillates (complex eigenvalues) its real part.
        d1: gain on impairment changes (eq. 12).
        spectral_radius: |d0| (the modulus of the dominant eigenvalue): < 1 means stable.
        out_forgets: f_R < f_H (Observation 1).
        human_stable: |f_H - g_H/K| < 1, the human learner alone is stable.
        assist_as_needed: out-forgets and the pair is stable.
        problems: one sentence per failed condition (empty when all hold).
    """

    d0: NDArray[np.float64]
    d1: NDArray[np.float64]
    spectral_radius: NDArray[np.float64]
    out_forgets: NDArray[np.bool_]
    human_stable: NDArray[np.bool_]
    assist_as_needed: NDArray[np.bool_]
    problems: list[str] = field(default_factory=list)


def _where(mask: NDArray[np.bool_]) -> str:
    if mask.size == 1:
        return ""
    return f" for learner(s) {np.flatnonzero(mask)[:5].tolist()}"


def stability(params: EmkenControllerParams) -> StabilityReport:
    """Check gains against Observation 1 (out-forget) and Observation 2 (|d0| < 1)."""
    a = coupled_matrix(params.f_h, params.g_h, params.k, params.f_r, params.g_r)
    eig = np.linalg.eigvals(a)
    order = np.argmax(np.abs(eig), axis=-1)
    dominant = np.take_along_axis(eig, order[:, None], axis=-1)[:, 0]
    d0 = np.real_if_close(dominant).astype(np.complex128)
    radius = np.abs(d0)
    d0_real = d0.real  # complex only for oscillating hand-set gains; its modulus is what matters
    d1 = (1.0 - params.c_r) / params.k  # = eq. 12's d1 for the c_R of eq. 10
    out_forgets = params.f_r < params.f_h
    human_stable = np.abs(params.f_h - params.g_h / params.k) < 1.0
    stable = radius < 1.0
    problems: list[str] = []
    if params.mode is GainMode.FIXED:
        problems.append(
            "fixed assistance (f_R = 1) is not assist-as-needed: the robot never forgets its "
            "force, so the error it removes is error the human no longer learns from"
        )
    elif not np.all(out_forgets):
        bad = ~out_forgets
        problems.append(
            f"the robot does not out-forget the human{_where(bad)}: f_R = "
            f"{params.f_r[bad][0]:g} >= f_H = {params.f_h[bad][0]:g}. Observation 1: an "
            "assist-as-needed robot must drop its force faster than the human forgets (f_R < f_H), "
            "or it keeps doing the work the human should learn to do (like fixed assistance)"
        )
    if not np.all(stable) and params.mode is not GainMode.FIXED:
        bad = ~stable
        j = int(np.flatnonzero(bad)[0])
        text = (
            f"the coupled human-robot system is unstable{_where(bad)}: |d0| = {radius[j]:.4g} >= 1 "
            "(eq. 11-13), so the error does not shrink from step to step"
        )
        if not human_stable[j]:
            text += (
                f". The human learner alone is unstable (|f_H - g_H/K| = "
                f"{abs(params.f_h[j] - params.g_h[j] / params.k[j]):.4g} >= 1); Observation 2 "
                "guarantees a stable pair only when the human alone is stable"
            )
        else:
            text += (
                ". Observation 2: the optimized gains of eq. 10 keep |d0| < 1 whenever the human "
                "alone is stable; hand-set gains (a robot error gain g_R that is too large, or "
                "an f_R that forgets too little) can destabilize the pair even though robot and "
                "human are each stable"
            )
        problems.append(text)
    return StabilityReport(
        d0=d0_real,
        d1=d1,
        spectral_radius=radius,
        out_forgets=out_forgets,
        human_stable=human_stable,
        assist_as_needed=out_forgets & stable,
        problems=problems,
    )


def _require_in_float_range(
    g_h: NDArray[np.float64], k: NDArray[np.float64], lambda_r: NDArray[np.float64]
) -> None:
    """The quantities eq. 10-13 are made of must be finite doubles: ĝ_H = g_H/K and λ_R K².

    A K so small (or g_H, λ_R so large) that one of them overflows has no gains to compute: the
    arithmetic would give inf and NaN, not the limit. The check is the only place that lets the
    overflow happen (silently, to detect it)."""
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        g_hat = g_h / k
        w = lambda_r * k**2
    require(
        "g_H / K",
        g_hat,
        np.isfinite,
        "a finite number",
        "the normalized learning gain ĝ_H of eq. 10 overflows (K too small for g_H)",
    )
    require(
        "lambda_r * K^2",
        w,
        np.isfinite,
        "a finite number",
        "the robot force's weight overflows (λ_R or K too large): eq. 10 has no gains for it",
    )


@dataclass(frozen=True, init=False, eq=False)
class EmkenControllerParams:
    """Validated gains of the trial-level robot controller (each field: one value per learner).

    Build with :meth:`optimal` (eq. 10), :meth:`fixed` (f_R = 1) or :meth:`hand_tuned`.

    Attributes:
        f_h, g_h, k: the controller's model of the human (forgetting factor, learning gain in N per
            length unit, limb stiffness in N per length unit), identified or assumed.
        lambda_r: weight of robot force against error in the cost (eq. 1), length²/N², > 0.
        f_r, g_r, c_r: robot forgetting factor, error gain and feedforward gain (eq. 9).
        mode: where the gains came from (:class:`GainMode`).
    """

    f_h: NDArray[np.float64]
    g_h: NDArray[np.float64]
    k: NDArray[np.float64]
    lambda_r: NDArray[np.float64]
    f_r: NDArray[np.float64]
    g_r: NDArray[np.float64]
    c_r: NDArray[np.float64]
    mode: GainMode

    def __init__(
        self,
        f_h: ArrayLike = 1.0,
        g_h: ArrayLike = 0.3,
        k: ArrayLike = 1.0,
        lambda_r: ArrayLike = 0.01,
        *,
        f_r: ArrayLike | None = None,
        g_r: ArrayLike | None = None,
        fixed: bool = False,
        allow_unstable: bool = False,
    ) -> None:
        if fixed and f_r is not None:
            raise ParameterError("fixed assistance sets f_R = 1; do not also give f_r")
        n = cohort_size(f_h, g_h, k, lambda_r, f_r, g_r)
        model = TrialLearnerParams(f_h=f_h, g_h=g_h, k=k)  # validated like any learner
        f_h, g_h, k = (batch_array(name, getattr(model, name), n) for name in ("f_h", "g_h", "k"))
        lambda_r = batch_array("lambda_r (force weight, length²/N²)", lambda_r, n)
        require(
            "lambda_r",
            lambda_r,
            lambda a: a > 0,
            "> 0",
            "with no cost on force the optimal robot does all the work (eq. 1, 8)",
        )
        _require_in_float_range(g_h, k, lambda_r)
        f_opt, g_opt, c_opt = optimal_gains(f_h, g_h, k, lambda_r)
        if fixed:
            mode = GainMode.FIXED
            f_opt = np.ones(n)
        elif f_r is not None or g_r is not None:
            mode = GainMode.HAND
            if f_r is not None:
                f_opt = batch_array("f_r (robot forgetting factor)", f_r, n)
            if g_r is not None:
                g_opt = batch_array("g_r (robot error gain)", g_r, n)
        else:
            mode = GainMode.AAN
        values = {
            "f_h": f_h,
            "g_h": g_h,
            "k": k,
            "lambda_r": lambda_r,
            "f_r": f_opt,
            "g_r": g_opt,
            "c_r": c_opt,
        }
        for name, arr in values.items():
            arr = np.array(arr, dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "mode", mode)
        if not allow_unstable and mode is not GainMode.FIXED:
            report = stability(self)
            if report.problems:
                raise UnstableGainsError(
                    "refusing these gains: "
                    + "; and ".join(report.problems)
                    + ". Pass allow_unstable=True (CLI: --allow-unstable) to simulate them anyway."
                )

    @classmethod
    def optimal(
        cls,
        f_h: ArrayLike,
        g_h: ArrayLike,
        k: ArrayLike,
        lambda_r: ArrayLike = 0.01,
        *,
        allow_unstable: bool = False,
    ) -> EmkenControllerParams:
        """The assist-as-needed gains of eq. 10."""
        return cls(f_h, g_h, k, lambda_r, allow_unstable=allow_unstable)

    @classmethod
    def fixed_assistance(
        cls, f_h: ArrayLike, g_h: ArrayLike, k: ArrayLike, lambda_r: ArrayLike = 0.01
    ) -> EmkenControllerParams:
        """Fixed assistance: f_R = 1, g_R and c_R of eq. 10 (not assist-as-needed)."""
        return cls(f_h, g_h, k, lambda_r, fixed=True)

    @property
    def n(self) -> int:
        """Number of learners the gains are for."""
        return int(self.f_h.size)

    @property
    def assist_as_needed(self) -> bool:
        """True when every learner's gains out-forget the human and keep the pair stable."""
        return self.mode is not GainMode.FIXED and bool(np.all(stability(self).assist_as_needed))

    def describe(self) -> str:
        """One line for reports: the mode, the gains and d0."""
        rep = stability(self)
        label = {
            GainMode.AAN: "assist-as-needed (optimal gains, eq. 10)",
            GainMode.FIXED: "fixed assistance (f_R = 1): not assist-as-needed",
            GainMode.HAND: "hand-set gains",
        }[self.mode]
        if self.n == 1:
            return (
                f"{label}; f_R = {self.f_r[0]:.6g}, g_R = {self.g_r[0]:.6g}, "
                f"c_R = {self.c_r[0]:.6g}, d0 = {rep.d0[0]:.6g}, d1 = {rep.d1[0]:.6g}"
            )
        return f"{label}; {self.n} learners, max |d0| = {rep.spectral_radius.max():.6g}"


class EmkenController:
    """The trial-clock controller (eq. 9) for N learners at once, with savable learned state.

    Per movement: ``begin_trial(impairment)`` returns the robot force R_i for this trial, then
    ``end_trial(error)`` gives the measured error e_i. A catch trial (no assistance, state held) is
    ``skip_trial()``. ``state_dict()``/``load_state_dict()`` carry the learned force between
    sessions.
    """

    def __init__(self, params: EmkenControllerParams) -> None:
        self.params = params
        n = params.n
        self.r_prev = np.zeros(n)
        self.e_prev = np.zeros(n)
        self.i_prev = np.zeros(n)
        self._pending: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def begin_trial(self, impairment: ArrayLike) -> NDArray[np.float64]:
        """Robot force (N) for this trial the impairment I_i the controller assumes (eq. 9)."""
        if self._pending is not None:
            raise RuntimeError("begin_trial called twice: call end_trial (or skip_trial) first")
        i_now = np.broadcast_to(np.asarray(impairment, dtype=np.float64), self.r_prev.shape)
        p = self.params
        r = np.array(
            [
                robot_force(
                    p.f_r[j],
                    p.g_r[j],
                    p.c_r[j],
                    p.k[j],
                    p.f_h[j],
                    self.r_prev[j],
                    self.e_prev[j],
                    self.i_prev[j],
                    i_now[j],
                )
                for j in range(p.n)
            ]
        )
        self._pending = (r, np.array(i_now))
        return r.copy()

    def end_trial(self, error: ArrayLike) -> None:
        """Record this trial's measured error e_i (length units) and commit the force to memory."""
        if self._pending is None:
            raise RuntimeError("end_trial called without begin_trial")
        force, impairment = self._pending
        self.end_trial_values(force, impairment, error)
        self._pending = None

    def observe(self, error: ArrayLike, impairment: ArrayLike) -> None:
        """A trial without the robot (before its onset): remember e and I, force stays 0.

        The first assisted trial then runs eq. 9 with R_{i-1} = 0 and the last observed error and
        impairment, exactly as the batch simulation does at a late robot onset.
        """
        if self._pending is not None:
            raise RuntimeError("observe called inside a trial: call end_trial or skip_trial first")
        self.end_trial_values(np.zeros_like(self.r_prev), impairment, error)

    def end_trial_values(self, force: ArrayLike, impairment: ArrayLike, error: ArrayLike) -> None:
        """Set the memory (R_{i-1}, I_{i-1}, e_{i-1}) directly, e.g. when resuming a session."""
        shape = self.r_prev.shape
        e = np.broadcast_to(np.asarray(error, dtype=np.float64), shape)
        if not np.all(np.isfinite(e)):
            raise ValueError("error must be finite; a NaN measurement cannot drive the controller")
        self.r_prev = np.array(np.broadcast_to(np.asarray(force, dtype=np.float64), shape))
        self.i_prev = np.array(np.broadcast_to(np.asarray(impairment, dtype=np.float64), shape))
        self.e_prev = np.array(e)

    def skip_trial(self) -> None:
        """A catch trial: the force planned in begin_trial is not applied and nothing is learned."""
        self._pending = None

    def state_dict(self) -> dict[str, list[float]]:
        """The learned state as plain lists (JSON-serializable)."""
        return {
            "r_prev": self.r_prev.tolist(),
            "e_prev": self.e_prev.tolist(),
            "i_prev": self.i_prev.tolist(),
        }

    def load_state_dict(self, state: dict[str, list[float]]) -> None:
        """Restore a state saved by :meth:`state_dict` (lengths must match the cohort)."""
        for name in ("r_prev", "e_prev", "i_prev"):
            arr = batch_array(name, state[name], self.params.n)
            setattr(self, name, np.array(arr))
