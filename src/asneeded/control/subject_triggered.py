"""The subject-triggered (ST) controller of the MAHI Exo-II study (Frullo et al. sect. 2.4.2).

A two-state machine per unit (after Lum et al. 2002, Gupta et al. 2008):

1. HOLD: the robot holds the start position behind a virtual wall (a stiff spring-damper). The
   patient's force toward the target is read from the wall, F = K_wall (x - x_start) · direction
   (N·m), since the joint has no force sensor. When F exceeds the threshold F_th, the unit
   switches to MOVE.
2. MOVE: the robot carries the limb to the target along a minimum-jerk trajectory of duration
   t_ST with a PD position controller (the patient is carried, not in control), then holds it.

F_th changes session by session through a threshold policy standing in for the therapist
(:class:`FixedStepPolicy`, :class:`SuccessFatiguePolicy`); it is stored in the controller's state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from asneeded._validation import ParameterError
from asneeded.control.base import Observation, TrialSpec, as_units
from asneeded.control.trajectories import minimum_jerk

__all__ = ["FixedStepPolicy", "STController", "STParams", "SuccessFatiguePolicy"]

HOLD, MOVE = 0, 1


@dataclass(frozen=True)
class STParams:
    """Parameters of the ST controller (N·m/rad, N·m·s/rad, N·m, s).

    Defaults are not printed by the paper: a 200 N·m/rad wall (2 mm-scale penetration at the
    thresholds used), a PD of 100 N·m/rad and 5 N·m·s/rad for carrying the limb, t_ST = 2 s (the
    AAN's initial allotted time), and an initial F_th of 0.5 N·m with a 5 N·m cap.
    """

    k_wall: float = 200.0
    b_wall: float = 5.0
    kp: float = 100.0
    kd: float = 5.0
    t_st: float = 2.0
    f_th_init: float = 0.5
    f_th_max: float = 5.0

    def __post_init__(self) -> None:
        for name in ("k_wall", "kp", "t_st", "f_th_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"ST parameter {name} must be a positive number, got {v!r}")
        for name in ("b_wall", "kd"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ParameterError(f"ST parameter {name} must be >= 0, got {v!r}")
        if not 0 < self.f_th_init <= self.f_th_max:
            raise ParameterError("ST parameters must satisfy 0 < f_th_init <= f_th_max (N·m)")


@dataclass(frozen=True)
class FixedStepPolicy:
    """Raise F_th by a fixed step (N·m) each session, up to the controller's cap."""

    step_nm: float = 0.25

    def next_threshold(
        self,
        f_th: NDArray[np.float64],
        success_rate: NDArray[np.float64],
        fatigue: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """F_th for the next session."""
        return f_th + self.step_nm


@dataclass(frozen=True)
class SuccessFatiguePolicy:
    """Raise F_th when the patient succeeded and is not tired; lower it when they struggled.

    success_rate: fraction of triggered movements in the last session (0-1); fatigue: the
    patient's reported fatigue (0-1). Raise by ``step_nm`` when success >= ``raise_above`` and
    fatigue < ``fatigue_limit``; lower by ``step_nm`` when success < ``lower_below``.
    """

    step_nm: float = 0.25
    raise_above: float = 0.9
    lower_below: float = 0.6
    fatigue_limit: float = 0.5

    def next_threshold(
        self,
        f_th: NDArray[np.float64],
        success_rate: NDArray[np.float64],
        fatigue: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """F_th for the next session."""
        up = (success_rate >= self.raise_above) & (fatigue < self.fatigue_limit)
        down = success_rate < self.lower_below
        return f_th + self.step_nm * (up.astype(float) - down.astype(float))


class STController:
    """The ST controller for N units: hold behind a wall, trigger on F_th, carry to the target."""

    def __init__(self, params: STParams, n: int = 1) -> None:
        self.params = params
        self.n = int(n)
        self.f_th = np.full(self.n, params.f_th_init)
        self.mode = np.full(self.n, HOLD)
        self.trigger_time_s = np.full(self.n, np.nan)
        self.trigger_position_rad = np.zeros(self.n)
        self.patient_force_nm = np.zeros(self.n)
        self.desired_rad = np.zeros(self.n)
        self._spec: TrialSpec | None = None

    def begin_trial(self, spec: TrialSpec) -> None:
        """Hold the start position until the patient pushes toward the target harder than F_th."""
        if spec.n != self.n:
            raise ParameterError(f"the trial is for {spec.n} units, the controller has {self.n}")
        self._spec = spec
        self.mode[:] = HOLD
        self.trigger_time_s[:] = np.nan
        self.desired_rad = spec.start_rad.copy()
        self._t = 0.0

    def step(self, obs: Observation) -> NDArray[np.float64]:
        """Torque (N·m): the wall while holding, the PD along the minimum-jerk path once moving."""
        spec = self._spec
        if spec is None:
            raise RuntimeError("step called outside a trial: call begin_trial first")
        p = self.params
        x = as_units("position_rad", obs.position_rad, self.n)
        v = as_units("velocity_rad_s", obs.velocity_rad_s, self.n)
        self._t += obs.dt_s
        direction = np.sign(spec.target_rad - spec.start_rad)
        hold = self.mode == HOLD
        self.patient_force_nm = np.where(hold, p.k_wall * (x - spec.start_rad) * direction, 0.0)
        trigger = hold & (self.patient_force_nm > self.f_th)
        self.mode[trigger] = MOVE
        self.trigger_time_s[trigger] = self._t
        self.trigger_position_rad[trigger] = spec.start_rad[trigger]
        moving = self.mode == MOVE
        tau_move = np.where(moving, self._t - np.nan_to_num(self.trigger_time_s), 0.0)
        xd, vd, _ = minimum_jerk(spec.start_rad, spec.target_rad, p.t_st, tau_move)
        xd = np.where(moving, xd, spec.start_rad)
        vd = np.where(moving, vd, 0.0)
        self.desired_rad = xd
        wall = p.k_wall * (spec.start_rad - x) - p.b_wall * v
        carry = p.kp * (xd - x) + p.kd * (vd - v)
        return np.where(moving, carry, wall)

    @property
    def reached(self) -> NDArray[np.bool_]:
        """Units whose carried movement has finished (t_ST after the trigger)."""
        return (self.mode == MOVE) & (
            self._t - np.nan_to_num(self.trigger_time_s, nan=np.inf) >= self.params.t_st
        )

    def end_trial(self) -> dict[str, NDArray[Any]]:
        """Per-unit summary: whether the patient triggered, and when (s into the trial)."""
        if self._spec is None:
            raise RuntimeError("end_trial called outside a trial")
        self._spec = None
        return {
            "triggered": self.mode == MOVE,
            "trigger_time_s": self.trigger_time_s.copy(),
            "f_th": self.f_th.copy(),
        }

    def end_session(
        self,
        policy: FixedStepPolicy | SuccessFatiguePolicy,
        success_rate: NDArray[np.float64],
        fatigue: NDArray[np.float64],
    ) -> None:
        """The therapist's session-by-session change of F_th, bounded by (0, f_th_max]."""
        nxt = policy.next_threshold(
            self.f_th, np.asarray(success_rate, float), np.asarray(fatigue, float)
        )
        self.f_th = np.clip(nxt, 0.05 * self.params.f_th_init, self.params.f_th_max)

    def state_dict(self) -> dict[str, Any]:
        """Learned state: the current thresholds F_th (N·m)."""
        return {"f_th": self.f_th.tolist()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore thresholds saved by :meth:`state_dict`."""
        self.f_th = as_units("f_th", state["f_th"], self.n).copy()
