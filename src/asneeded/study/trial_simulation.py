"""Trial-by-trial simulation of a cohort of learners, with or without the Emken robot.

One compiled kernel steps every learner through every trial in the order fixed by design.md
("Emken conventions"): within step i, update the strength S (eq. 15), then the muscle force u from
e_{i-1} (eq. 3, clamped by eq. 14), then the robot force R from R_{i-1}, e_{i-1}, I_{i-1}, I_i
(eq. 9), then the error e_i of the spring limb (K e_i = u_i + R_i + I_i). Steps are numbered from 1.

The robot follows a per-step schedule: ``ROBOT_OFF`` (no force; its memory tracks the last error
and impairment and holds R = 0, so that at its onset eq. 9 runs with R_{onset-1} = 0),
``ROBOT_ON`` (eq. 9) and ``ROBOT_CATCH`` (a catch trial: no force this step and its memory is held,
so the catch step's after-effect does not drive the next assisted step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError
from asneeded.control.emken import EmkenControllerParams, robot_force
from asneeded.models.trial_learner import (
    TrialLearnerParams,
    limb_error,
    muscle_force,
    strength_update,
)

__all__ = [
    "CSV_COLUMNS",
    "RECORDABLE",
    "ROBOT_CATCH",
    "ROBOT_OFF",
    "ROBOT_ON",
    "TrialSimulation",
    "simulate_trials",
    "step_impairment",
]

ROBOT_OFF, ROBOT_ON, ROBOT_CATCH = 0, 1, 2  # robot schedule values
CSV_COLUMNS = ("step", "impairment", "robot_force", "muscle_force", "strength", "error")


# Rows of the kernel's packed arrays, one column per learner. Parameters (read only):
F_H, G_H, K, M, S_MAX, INJURY, F_R, G_R, C_R, K_C, F_H_C = range(11)
# State carried from step to step (the robot's memory: last force, observed error, impairment):
U, S, E, R_MEM, E_MEM, I_MEM = range(6)
# This step's inputs (read only):
I_NOW, MODE, NOISE = range(3)


@njit(cache=True, error_model="numpy")
def _simulate_kernel(p, x, impairment, schedule, sensor_noise, out_e, out_u, out_r, out_s, out_obs):
    """Advance every learner (column) through every step (row of the time-major inputs).

    ``p`` holds the parameters and ``x`` the state, one row per quantity (row names above). The
    loop over learners reads three packed arrays, writes one, and has no branches, so the
    compiler vectorizes it (with more written arrays LLVM gives up on its alias checks; with
    Python's error model the division may raise, which stops it too). A per-step input with one
    column is shared by every learner. An output of shape (0, 0) is not recorded. Learners
    without weakness carry S = +inf (never binding) and an injury step past the end.
    """
    n_steps = impairment.shape[0]
    n = p.shape[1]
    inp = np.empty((3, n))
    for t in range(n_steps):
        step = t + 1
        inp[I_NOW] = impairment[t]  # one column is broadcast to every learner
        inp[MODE] = schedule[t]
        inp[NOISE] = sensor_noise[t]
        for j in range(n):
            # this learner's state and inputs, then the step in the order of design.md
            s_j, u_j, e_j = x[S, j], x[U, j], x[E, j]
            r_mem, e_mem, i_mem = x[R_MEM, j], x[E_MEM, j], x[I_MEM, j]
            i_now, mode, inj = inp[I_NOW, j], inp[MODE, j], p[INJURY, j]
            s_next = strength_update(p[M, j], p[S_MAX, j], s_j)  # eq. 15
            s_j = s_j if step < inj else (0.0 if step == inj else s_next)  # S = 0 at the injury
            u_j = muscle_force(p[F_H, j], p[G_H, j], u_j, e_j, s_j)  # eq. 3, 14
            r_eq9 = robot_force(
                p[F_R, j], p[G_R, j], p[C_R, j], p[K_C, j], p[F_H_C, j], r_mem, e_mem, i_mem, i_now
            )  # eq. 9
            r_j = r_eq9 if mode == ROBOT_ON else 0.0
            e_j = limb_error(p[K, j], u_j, r_j, i_now)  # K e = u + R + I
            seen = e_j + inp[NOISE, j]
            held = mode == ROBOT_CATCH  # a catch trial holds the robot's memory
            x[S, j], x[U, j], x[E, j] = s_j, u_j, e_j
            x[R_MEM, j] = r_mem if held else r_j  # robot off: its force memory is 0
            x[E_MEM, j] = e_mem if held else seen
            x[I_MEM, j] = i_mem if held else i_now
        if out_e.shape[0]:
            out_e[t] = x[E]
        if out_u.shape[0]:
            out_u[t] = x[U]
        if out_r.shape[0]:  # the force applied: the robot's memory unless it is off or a catch
            out_r[t] = np.where(inp[MODE] == ROBOT_ON, x[R_MEM], 0.0)
        if out_s.shape[0]:
            out_s[t] = x[S]
        if out_obs.shape[0]:
            out_obs[t] = x[E] + inp[NOISE]


def step_impairment(steps: int, onset: int, magnitude: float = -1.0) -> NDArray[np.float64]:
    """The paper's impairment: I_i = magnitude for i >= onset, 0 before (steps from 1)."""
    if steps < 1:
        raise ParameterError(f"steps must be >= 1, got {steps}")
    if onset < 1:
        raise ParameterError(f"the impairment onset is a step number >= 1, got {onset}")
    i = np.zeros(steps)
    i[onset - 1 :] = magnitude
    return i


RECORDABLE = ("error", "muscle_force", "robot_force", "strength")


@dataclass(frozen=True)
class TrialSimulation:
    """Result of :func:`simulate_trials`: arrays of shape (learners, steps); steps numbered from 1.

    Forces in N (positive upward), error in the learner's length unit. ``strength`` is NaN for
    learners without the weakness model. A series left out of ``record`` is ``None``;
    ``observed_error`` (what the sensor reported, with its noise) is ``None`` for a noise-free
    run. ``final_*`` hold the state after the last step whatever was recorded.
    """

    step: NDArray[np.int64]
    impairment: NDArray[np.float64]
    robot_force: NDArray[np.float64] | None
    muscle_force: NDArray[np.float64] | None
    strength: NDArray[np.float64] | None
    error: NDArray[np.float64] | None
    observed_error: NDArray[np.float64] | None = None

    @property
    def n_learners(self) -> int:
        """Number of simulated learners."""
        return int(self.impairment.shape[0])

    def to_frame(self, learner: int = 0) -> pd.DataFrame:
        """One learner's run as a table with the columns of :data:`CSV_COLUMNS`."""
        missing = [name for name in RECORDABLE if getattr(self, name) is None]
        if missing:
            raise ValueError(f"not recorded in this run: {', '.join(missing)}")
        return pd.DataFrame(
            {
                "step": self.step,
                "impairment": self.impairment[learner],
                "robot_force": self.robot_force[learner],
                "muscle_force": self.muscle_force[learner],
                "strength": self.strength[learner],
                "error": self.error[learner],
            }
        )


def _per_step(name: str, value: ArrayLike, n: int, steps: int, dtype: type) -> NDArray:
    """Validate a per-step input and return it time-major, shape (steps, 1 or n)."""
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != steps or arr.shape[0] not in (1, n):
        raise ParameterError(
            f"{name} must have shape (steps,) or (learners, steps) = ({n}, {steps}); "
            f"got {np.shape(value)}"
        )
    if dtype is np.float64 and not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    return np.ascontiguousarray(arr.T)


def simulate_trials(
    learner: TrialLearnerParams,
    impairment: ArrayLike,
    controller: EmkenControllerParams | None = None,
    robot_schedule: ArrayLike | None = None,
    *,
    injury_step: ArrayLike | None = None,
    sensor_noise: ArrayLike | None = None,
    record: tuple[str, ...] = RECORDABLE,
    allow_unstable: bool = False,
) -> TrialSimulation:
    """Simulate N learners for T steps (eq. 3, 9, 14, 15, spring limb) in one compiled call.

    Args:
        learner: the cohort (N learners; N = 1 for one).
        impairment: I_i in N per step, shape (T,) shared by all or (N, T).
        controller: robot gains for the cohort (N or 1 sets), or None for no robot.
        robot_schedule: per step ROBOT_OFF / ROBOT_ON / ROBOT_CATCH, shape (T,) or (N, T); defaults
            to ROBOT_ON on every step when a controller is given.
        injury_step: step at which a weak learner's strength drops to 0 (default: the first step
            with a non-zero impairment, or step 1).
        sensor_noise: added to the error the robot observes (length units), shape (T,) or (N, T);
            the result's ``observed_error`` holds what was observed.
        record: which series of :data:`RECORDABLE` to keep (large cohorts: keep fewer).
        allow_unstable: simulate a learner that is unstable on its own (|f_H - g_H/K| >= 1).

    Returns:
        a :class:`TrialSimulation`.
    """
    n = learner.n
    unknown = set(record) - set(RECORDABLE)
    if unknown:
        raise ParameterError(f"cannot record {sorted(unknown)}; choose from {RECORDABLE}")
    imp = np.asarray(impairment, dtype=np.float64)
    steps = int(imp.shape[-1]) if imp.ndim else 0
    if steps < 1:
        raise ParameterError("impairment must hold one value per step (at least one step)")
    imp_t = _per_step("impairment", imp, n, steps, np.float64)
    if controller is None:
        if robot_schedule is not None and np.any(np.asarray(robot_schedule) != ROBOT_OFF):
            raise ParameterError("robot_schedule switches the robot on but no controller is given")
        sched_t = np.zeros((steps, 1), dtype=np.int8)
        f_r = g_r = c_r = np.zeros(n)
        k_c, f_h_c = learner.k, learner.f_h
        if not allow_unstable:
            a0 = learner.a0
            if np.any(np.abs(a0) >= 1):
                bad = np.flatnonzero(np.abs(a0) >= 1)[:5].tolist()
                raise ParameterError(
                    f"the learner alone is unstable (|f_H - g_H/K| >= 1 for learner(s) {bad}): "
                    "its error would grow from step to step (eq. 2, 4). Pass allow_unstable=True "
                    "(CLI: --allow-unstable) to simulate it anyway."
                )
    else:
        if controller.n not in (1, n):
            raise ParameterError(
                f"the controller has gains for {controller.n} learners but the cohort has {n}"
            )

        def full(a: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.ascontiguousarray(np.broadcast_to(a, (n,)))

        f_r, g_r, c_r = full(controller.f_r), full(controller.g_r), full(controller.c_r)
        k_c, f_h_c = full(controller.k), full(controller.f_h)
        sched = np.ones(steps) if robot_schedule is None else robot_schedule
        sched_t = _per_step("robot_schedule", sched, n, steps, np.int8)
        if not np.all(np.isin(sched_t, (ROBOT_OFF, ROBOT_ON, ROBOT_CATCH))):
            raise ParameterError(
                "robot_schedule holds values other than ROBOT_OFF/ON/CATCH (0/1/2)"
            )
    if injury_step is None:
        nonzero = imp_t != 0
        first = np.where(nonzero.any(axis=0), nonzero.argmax(axis=0) + 1, 1)
        inj = np.broadcast_to(first, (n,)).astype(np.int64)
    else:
        inj = np.broadcast_to(np.asarray(injury_step, dtype=np.int64), (n,)).copy()
        if np.any(inj < 1):
            raise ParameterError("injury_step is a step number >= 1")
    # Learners without weakness: strength never binds and never drops (see the kernel).
    weak = learner.weak
    s_init = np.where(weak, learner.s_max, np.inf)
    inj = np.where(weak, inj, steps + 2)
    if sensor_noise is None:
        noise_t = np.zeros((steps, 1))
    else:
        noise_t = _per_step("sensor_noise", sensor_noise, n, steps, np.float64)

    def out(wanted: bool) -> NDArray[np.float64]:
        return np.empty((steps, n)) if wanted else np.empty((0, 0))  # (0, 0): not recorded

    e_t, u_t, r_t, s_t = (out(name in record) for name in RECORDABLE)
    obs_t = out(sensor_noise is not None)
    p = np.stack(
        [
            learner.f_h,
            learner.g_h,
            learner.k,
            learner.m,
            learner.s_max,
            inj.astype(np.float64),
            f_r,
            g_r,
            c_r,
            k_c,
            f_h_c,
        ]
    )  # rows F_H ... F_H_C
    x = np.zeros((6, n))  # rows U ... I_MEM
    x[S] = s_init
    _simulate_kernel(p, x, imp_t, sched_t.astype(np.float64), noise_t, e_t, u_t, r_t, s_t, obs_t)

    def result(arr: NDArray[np.float64]) -> NDArray[np.float64] | None:
        return arr.T if arr.shape[0] == steps else None  # (N, T) views of time-major arrays

    strength = result(s_t)
    if strength is not None and not weak.all():
        strength[~weak] = np.nan  # not modelled
    return TrialSimulation(
        step=np.arange(1, steps + 1),
        impairment=np.broadcast_to(imp_t.T, (n, steps)),
        robot_force=result(r_t),
        muscle_force=result(u_t),
        strength=strength,
        error=result(e_t),
        observed_error=result(obs_t),
    )
