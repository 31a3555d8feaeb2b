"""The assist-as-needed controller of the MAHI Exo-II study (Frullo et al. sect. 2.4.1).

After Pehlivan et al. (2015, 2016). Per tick, on the sliding variable r = (ẋ - ẋ_d) + Λ(x - x_d)
(eq. 3), the robot applies F_r = Ĝ - F̂_p - K_D r (eq. 2) with Ĝ - F̂_p = Y(x, ẋ) θ̂ (eq. 4): Y
holds Gaussian radial basis functions of position, doubled so that one set is active for
positive and one for negative velocity (direction-dependent impairment). θ̂ adapts by
θ̂' = -Γ⁻¹ Yᵀ r (eq. 5), with a first-order decay of the amplitudes when the position error is
below r_min. Per trial, the feedback gain changes by ΔK_D = ΔK_D,max (r_avg - r*)/(r* - r_min)
(eq. 6; the formula's direction: more assistance when the error is above r*, see below), and the
allotted time T_end falls 1 % per conditional trajectory recalculation (CTR) and rises 0.2 s after
a movement with none.

Interpretations (documented, each a parameter):
- Eq. 6's direction. The printed formula raises K_D when r_avg > r*; the sentence after it says the
  opposite. The formula is the assist-as-needed direction and is implemented (design.md).
- r_avg, r*, r_min are position errors (rad); r* and r_min are fractions of the range of motion
  (Table 2 gives them in % of it), "the amplitude of the subject range of motion": the range the
  session measured in its calibration (sect. 2.3), passed in each trial's ``TrialSpec.rom_rad``,
  not the range the RBF grid was laid out on (the lead tolerance likewise). r_avg averages the
  *lag* behind x_d, max(-(x - x_d)·direction, 0): a patient ahead of the trajectory needs no
  more assistance (with CTR on the paper notes a lead-type error cannot occur; between two
  recalculations it can here, and counting it as error would raise K_D for the patients who
  lead). The decay of eq. 5 applies while |x - x_d| < r_min.
- Table 2's "K_D,max" column is ambiguous: for wrist FE and RUD it is below the initial gain, so
  it is no upper bound, and read as ΔK_D,max (the scale of eq. 6) it makes the trial-to-trial gain
  loop overshoot between its bounds (measured: the update gain ΔK_D,max/(r* - r_min) times the
  sensitivity of r_avg to K_D exceeds 2). It is kept in :data:`TABLE2` as printed; the defaults
  are ΔK_D,max = 0.2 K_D,in, the ratio of eq. 6 limited to ±``ratio_limit`` (1), and K_D within
  [0.01 K_D,in, 4 K_D,in]. The floor is low on purpose: the gain settles where r_avg = r*, for
  the virtual elbow between 0.08 (healthy) and 0.17 K_D,in (isci-severe) (measured); a floor of
  0.1 K_D,in, the first choice, sat inside that range and hid recovery.
- Where eq. 6 settles. K_D settles where r_avg = r*, so it stays above its floor only where the
  error the feedforward cannot learn out (eq. 5 with its decay drives the error towards r_min)
  exceeds r*. With the virtual patients that holds for the elbow (about 1.5 % of the ROM at the
  floor, isci-moderate, against r* = 0.5 %) but not for the forearm and wrist: 0.1-0.7 % of the
  ROM at the floor with the feedforward, 1-3 % without it, for every preset from healthy to
  isci-severe, against r* = 2.5 % and 10 % (measured; T_end's adaptation keeps each patient at
  its own pace, so a weaker patient gets more time rather than more error). Their ratio in eq. 6
  is then about -1 in every trial and K_D reaches its floor within about five movements. That is
  eq. 6 answering what it measures, not an arithmetic fault (units, the ratio bound, the sign and
  the ROM were checked); Table 2's thresholds describe the paper's robot and patients, whose wrist
  errors must have been near 10 % of the ROM.
- CTR: while enabled, when the joint leads the desired trajectory by more than
  ``lead_tolerance_frac`` of the ROM, a quintic is re-planned from the current position and
  velocity to rest on the target at the reduced T_end, at most once per ``ctr_interval_s``. It is
  enabled for a movement when, in the last center→periphery and the last periphery→center
  movement, the joint was ahead of that movement's nominal (minimum-jerk) trajectory for at least
  ``lead_fraction`` (10 %) of the ticks while that trajectory moved (the hold after it does not
  count: overshooting the target is not leading).
- Ghost cursor: while CTR is off the display shows a cursor on the nominal trajectory (the
  patient is motivated to be ahead of it); while CTR is on, none (:func:`ghost_cursor`).
- Values the paper does not print: Λ, Γ, the RBF count and width, the decay time constant, the
  K_D bounds, the T_end bounds; defaults below with their reasons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError
from asneeded.control.base import Observation, TrialSpec, as_units
from asneeded.control.trajectories import evaluate_plan, quintic_coefficients
from asneeded.models.joint_patient import CURSOR_AHEAD, CURSOR_ROWS

__all__ = ["TABLE2", "AANController", "AANParams", "AANTuning"]

DEG = np.pi / 180.0

#: Frullo et al. Table 2 as printed, per DOF: r_min and r* in % of the ROM, K_D,in and the
#: column headed "K_D,max" (ambiguous, see the module docstring) in N·m·s/deg, T_in in s.
TABLE2: dict[str, dict[str, float]] = {
    "elbow": {"r_min_pct": 0.0, "r_star_pct": 0.5, "kd_in": 0.5, "dkd_max": 2.89, "t_in": 2.0},
    "forearm": {"r_min_pct": 0.3, "r_star_pct": 2.5, "kd_in": 0.5, "dkd_max": 1.0, "t_in": 2.0},
    "wrist-fe": {
        "r_min_pct": 0.06,
        "r_star_pct": 10.0,
        "kd_in": 0.33,
        "dkd_max": 0.25,
        "t_in": 2.0,
    },
    "wrist-rud": {
        "r_min_pct": 0.06,
        "r_star_pct": 10.0,
        "kd_in": 0.3,
        "dkd_max": 0.25,
        "t_in": 2.0,
    },
}


@dataclass(frozen=True)
class AANParams:
    """Parameters of the AAN controller for one DOF (gains in N·m·s/rad, times in s).

    Use :meth:`for_dof` for the paper's Table 2 values; every field can be replaced.

    Attributes:
        r_min_frac, r_star_frac: error thresholds of eq. 5-6 as fractions of the ROM (Table 2).
        kd_init: initial feedback gain K_D (Table 2: K_D,in).
        dkd_max: ΔK_D,max, the scale of the gain update (eq. 6). Default 0.2 K_D,in (see above).
        ratio_limit: bound on |(r_avg - r*)/(r* - r_min)| in eq. 6 (1; inf for the bare formula).
        kd_min, kd_max: bounds on K_D. Table 2 defaults 0.01 and 4 × K_D,in (none printed).
        lambda_s: Λ of the sliding variable (eq. 3), 1/s. Default 10 /s: position errors weigh
            like velocity errors a tenth of a second later, a usual choice for 1 kHz joints.
        gamma: adaptation gain Γ⁻¹ of eq. 5, N·m per (rad/s) per s. Default 5.
        n_rbf: Gaussian RBFs per direction, spread evenly over the ROM. Default 8.
        rbf_width_frac: RBF standard deviation as a fraction of the spacing of centers (1.0).
        decay_time_s: time constant of the amplitude decay below r_min. Default 2 s.
        t_end_init: initial allotted time T_end (2 s in the paper).
        t_end_min, t_end_max: bounds on T_end (0.5 s, 10 s; the paper prints none).
        ctr_reduction: relative T_end reduction per recalculation (1 %).
        t_end_increase_s: T_end increase after a movement without recalculation (0.2 s).
        lead_fraction: fraction of a movement spent ahead of the nominal trajectory, in both
            directions, that enables CTR (10 %).
        lead_tolerance_frac: how far ahead (fraction of ROM) counts as leading (0.5 %).
        ctr_interval_s: shortest time between two recalculations (0.1 s).
        theta_max_nm: bound on each RBF amplitude |θ̂_k| (projection of eq. 5), N·m. Without
            it the estimate winds up where the patient cannot follow at all (an extreme of the
            range): the feedforward then saturated the elbow's actuator (measured). The session
            sets it to the actuator's torque limit / 2.5 (overlapping RBFs add up to about 2.5
            amplitudes); inf leaves eq. 5 unbounded.
    """

    r_min_frac: float = 0.0
    r_star_frac: float = 0.005
    kd_init: float = 0.5 / DEG
    dkd_max: float = 0.1 / DEG
    ratio_limit: float = 1.0
    kd_min: float = 0.0
    kd_max: float = 2.0 / DEG
    lambda_s: float = 10.0
    gamma: float = 5.0
    n_rbf: int = 8
    rbf_width_frac: float = 1.0
    decay_time_s: float = 2.0
    t_end_init: float = 2.0
    t_end_min: float = 0.5
    t_end_max: float = 10.0
    ctr_reduction: float = 0.01
    t_end_increase_s: float = 0.2
    lead_fraction: float = 0.10
    lead_tolerance_frac: float = 0.005
    ctr_interval_s: float = 0.1
    theta_max_nm: float = math.inf

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) and f.name not in ("ratio_limit", "theta_max_nm"):
                raise ParameterError(f"AAN parameter {f.name} must be finite, got {v!r}")
        checks = [
            (
                0 <= self.r_min_frac < self.r_star_frac,
                "0 <= r_min_frac < r_star_frac",
                "eq. 6 divides by r* - r_min",
            ),
            (
                0 <= self.kd_min <= self.kd_init <= self.kd_max,
                "kd_min <= kd_init <= kd_max",
                "the initial gain must lie within its bounds",
            ),
            (
                self.dkd_max >= 0 and self.ratio_limit > 0,
                "dkd_max >= 0 and ratio_limit > 0",
                "they scale and bound the gain update of eq. 6",
            ),
            (
                self.lambda_s > 0 and self.gamma >= 0,
                "lambda_s > 0 and gamma >= 0",
                "eq. 3 and eq. 5",
            ),
            (isinstance(self.n_rbf, int) and self.n_rbf >= 1, "n_rbf a whole number >= 1", ""),
            (self.rbf_width_frac > 0 and self.decay_time_s > 0, "widths and times > 0", ""),
            (
                0 < self.t_end_min <= self.t_end_init <= self.t_end_max,
                "t_end_min <= t_end_init <= t_end_max",
                "allotted times are positive",
            ),
            (
                0 <= self.ctr_reduction < 1 and self.t_end_increase_s >= 0,
                "0 <= ctr_reduction < 1, t_end_increase_s >= 0",
                "",
            ),
            (
                0 < self.lead_fraction <= 1 and self.lead_tolerance_frac >= 0,
                "0 < lead_fraction <= 1, lead_tolerance_frac >= 0",
                "",
            ),
            (self.ctr_interval_s >= 0, "ctr_interval_s >= 0", ""),
            (
                self.theta_max_nm > 0 and not math.isnan(self.theta_max_nm),
                "theta_max_nm > 0",
                "it bounds each RBF amplitude",
            ),
        ]
        for ok, rule, why in checks:
            if not ok:
                raise ParameterError(
                    f"AAN parameters must satisfy {rule}" + (f": {why}" if why else "")
                )

    @classmethod
    def for_dof(cls, dof: str, **overrides: Any) -> AANParams:
        """Table 2's values for ``dof`` (elbow, forearm, wrist-fe, wrist-rud), with overrides."""
        if dof not in TABLE2:
            raise ParameterError(f"unknown DOF {dof!r}; choose one of {', '.join(TABLE2)}")
        row = TABLE2[dof]
        kd = row["kd_in"] / DEG
        base = cls(
            r_min_frac=row["r_min_pct"] / 100,
            r_star_frac=row["r_star_pct"] / 100,
            kd_init=kd,
            dkd_max=0.2 * kd,
            kd_min=0.01 * kd,
            kd_max=4 * kd,
            t_end_init=row["t_in"],
        )
        return replace(base, **overrides)


@dataclass(frozen=True)
class AANTuning:
    """How a session's AAN departs from Table 2, the same in every DOF (a sweep's parameters).

    Attributes:
        r_star_scale: r* as a multiple of Table 2's value for the DOF (1: the paper's).
        dkd_max_ratio: ΔK_D,max as a share of the DOF's K_D,in (0.2: see :class:`AANParams`).
    """

    r_star_scale: float = 1.0
    dkd_max_ratio: float = 0.2

    def __post_init__(self) -> None:
        if not (isinstance(self.r_star_scale, int | float) and 0 < self.r_star_scale <= 100):
            raise ParameterError(f"r_star_scale must be > 0 and <= 100, got {self.r_star_scale!r}")
        if not (isinstance(self.dkd_max_ratio, int | float) and 0 <= self.dkd_max_ratio <= 10):
            raise ParameterError(f"dkd_max_ratio must be from 0 to 10, got {self.dkd_max_ratio!r}")
        for dof in TABLE2:
            self.params(dof)  # r* must stay above r_min in every DOF

    def params(self, dof: str, **overrides: Any) -> AANParams:
        """Table 2's parameters of ``dof`` with this tuning (and ``overrides``)."""
        base = AANParams.for_dof(dof)
        return replace(
            base, r_star_frac=base.r_star_frac * self.r_star_scale,
            dkd_max=self.dkd_max_ratio * base.kd_init, **overrides,
        )  # fmt: skip

    def to_dict(self) -> dict[str, float]:
        return {"r_star_scale": float(self.r_star_scale),
                "dkd_max_ratio": float(self.dkd_max_ratio)}  # fmt: skip


# Rows of the per-unit state array.
(
    TAU,
    X0,
    X1,
    T_NOM,
    C0,
    C1,
    C2,
    C3,
    C4,
    C5,
    T0,
    DUR,
    LAST_CTR,
    N_CTR,
    ERR_SUM,
    N_TICKS,
    N_LEAD,
    KD,
    T_END,
    CTR_ON,
    LEAD_OUT,
    LEAD_IN,
    ROM,
    N_NOM,
) = range(24)
N_STATE = 24
#: |x - center| / width beyond which an RBF is not evaluated: exp(-½ 37²) < 1e-297.
PHI_REACH = 37.0
#: Rows of AANController.rbf_grid, per unit: the first center (rad), 1/width (1/rad), the
#: spacing of centers in widths q, 1/q (0 for one RBF) and exp(-q²).
G_C0, G_INV_W, G_Q, G_INV_Q, G_G = range(5)


@njit(cache=True, error_model="numpy")
def _aan_tick(prm, st, theta, grid, x, v, dt, out_torque, out_desired, out_ff, j0, j1):
    """One tick for units j0 ... j1-1: CTR, eq. 3, eq. 2/4, eq. 5 (in place on st and theta)."""
    lam, gamma, decay, r_min_frac = prm[0], prm[1], prm[2], prm[3]
    lead_tol_frac, ctr_red, ctr_interval, t_end_min = prm[4], prm[5], prm[6], prm[7]
    theta_max = prm[8]
    m2 = theta.shape[1]
    m = m2 // 2
    for j in range(j0, j1):
        tau = st[TAU, j] + dt
        st[TAU, j] = tau
        x0, x1, rom = st[X0, j], st[X1, j], st[ROM, j]
        direction = 1.0 if x1 > x0 else -1.0
        # nominal minimum-jerk trajectory of this movement (for lead detection)
        s = min(max(tau / st[T_NOM, j], 0.0), 1.0)
        x_nom = x0 + (x1 - x0) * s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        if tau <= st[T_NOM, j]:  # lead is judged while the nominal trajectory moves
            st[N_NOM, j] += 1.0
            if (x[j] - x_nom) * direction > lead_tol_frac * rom:
                st[N_LEAD, j] += 1.0
        xd, vd, ad = evaluate_plan(
            st[C0, j],
            st[C1, j],
            st[C2, j],
            st[C3, j],
            st[C4, j],
            st[C5, j],
            st[DUR, j],
            tau - st[T0, j],
        )
        plan_left = st[T0, j] + st[DUR, j] - tau
        if (
            st[CTR_ON, j] > 0.5
            and (x[j] - xd) * direction > lead_tol_frac * rom
            and tau - st[LAST_CTR, j] >= ctr_interval
            and plan_left > dt
        ):
            # conditional trajectory recalculation: T_end -1 %, re-plan from here (sect. 2.4.1)
            st[T_END, j] *= 1.0 - ctr_red
            remaining = max(st[T_END, j] - tau, t_end_min * 0.25)
            c = quintic_coefficients(x[j], v[j], ad, x1, remaining)
            st[C0, j], st[C1, j], st[C2, j], st[C3, j], st[C4, j], st[C5, j] = c
            st[T0, j], st[DUR, j], st[LAST_CTR, j] = tau, remaining, tau
            st[N_CTR, j] += 1.0
            xd, vd = x[j], v[j]
        e = x[j] - xd
        r = (v[j] - vd) + lam * e  # eq. 3
        # Y(x, ẋ) θ̂ with the direction-dependent half of the RBFs (eq. 4)
        off = 0 if v[j] >= 0.0 else m
        ff = 0.0
        # Gaussians on evenly spaced centers by recurrence (two exponentials, not m):
        # with d_k = z0 - k q, φ_k = exp(-½ d_k²), φ_{k+1} = φ_k ρ_k, ρ_k = exp(q d_k - ½ q²),
        # ρ_{k+1} = ρ_k g with g = exp(-q²). Only the centers with |d_k| < PHI_REACH are visited
        # (beyond, φ_k < 1e-297: nothing to add, nothing learned), so the first φ is never
        # denormal and ρ never overflows (q d - ½ q² <= ½ PHI_REACH² < 709)
        z0 = (x[j] - grid[G_C0, j]) * grid[G_INV_W, j]
        if abs(z0) < 1e9:  # (not NaN)
            q, inv_q = grid[G_Q, j], grid[G_INV_Q, j]
            if m > 1:  # the window's ends, clamped as floats (no integer overflow); wide RBFs
                # (q <= 1) near the range of motion take the whole grid without rounding
                k_lo, k_hi = 0, m - 1
                if z0 > PHI_REACH:
                    k_lo = int(min(np.ceil((z0 - PHI_REACH) * inv_q), float(m)))
                if z0 < (m - 1) * q - PHI_REACH:
                    k_hi = int(max(np.floor((z0 + PHI_REACH) * inv_q), -1.0))
            else:
                k_lo, k_hi = 0, 0 if abs(z0) < PHI_REACH else -1
            d = z0 - k_lo * q
            phi = np.exp(-0.5 * d * d)
            rho = np.exp(q * d - 0.5 * q * q)
            g = grid[G_G, j]
            for k in range(k_lo, k_hi + 1):
                ff += phi * theta[j, off + k]
                th = theta[j, off + k] - gamma * phi * r * dt  # eq. 5
                theta[j, off + k] = min(max(th, -theta_max), theta_max)  # projection
                phi *= rho
                rho *= g
        if abs(e) < r_min_frac * rom:
            for k in range(m2):
                theta[j, k] -= theta[j, k] / decay * dt  # first-order decay below r_min
        out_torque[j] = ff - st[KD, j] * r  # eq. 2
        out_desired[0, j] = xd
        out_desired[1, j] = vd
        out_desired[2, j] = ad
        out_ff[j] = ff
        st[ERR_SUM, j] += max(-e * direction, 0.0)  # lag behind x_d (see r_avg above)
        st[N_TICKS, j] += 1.0


@njit(cache=True, inline="always")
def ghost_cursor(st, desired, out, j0, j1):
    """What the display shows (sect. 2.4.1) for units j0 ... j1-1: while CTR is off, a ghost
    cursor on the nominal desired trajectory (position, velocity, acceleration rows of
    ``desired``), which motivates the patient to be ahead of it; while CTR is on, none (NaN):
    the trajectory follows the patient instead."""
    for j in range(j0, j1):
        shown = st[CTR_ON, j] < 0.5
        for i in range(3):
            out[i, j] = desired[i, j] if shown else np.nan
        out[3, j] = CURSOR_AHEAD


class AANController:
    """The AAN controller for N units of one DOF (batch), with learned state across sessions.

    State that carries between trials and sessions: the RBF amplitudes θ̂, K_D, T_end, whether CTR
    is enabled and the last lead fractions. ``estimated_torque`` after a tick is Y θ̂ (N·m), the
    estimate of Ĝ - F̂_p: the torque the robot expects to supply against gravity and impairment.
    """

    def __init__(
        self,
        params: AANParams,
        n: int = 1,
        rom_min_rad: float | NDArray = -1.0,
        rom_max_rad: float | NDArray = 1.0,
    ) -> None:
        self.params = params
        self.n = int(n)
        lo = as_units("rom_min_rad", rom_min_rad, self.n)
        hi = as_units("rom_max_rad", rom_max_rad, self.n)
        if np.any(hi <= lo):
            raise ParameterError("rom_max_rad must exceed rom_min_rad")
        m = params.n_rbf
        frac = (np.arange(m) + 0.5) / m
        self.centers = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
        self.width = (hi - lo) / m * params.rbf_width_frac
        q = (hi - lo) / m / self.width if m > 1 else np.zeros(self.n)
        self.rbf_grid = np.stack(  # what the kernel's recurrence needs (rows G_*), per unit
            [
                self.centers[:, 0],
                1.0 / self.width,
                q,
                np.divide(1.0, q, where=q > 0, out=np.zeros_like(q)),
                np.exp(-q * q),
            ]
        )
        self.theta = np.zeros((self.n, 2 * m))
        self.state = np.zeros((N_STATE, self.n))
        self.state[KD] = params.kd_init
        self.state[T_END] = params.t_end_init
        self.state[ROM] = hi - lo
        self.state[LEAD_OUT] = self.state[LEAD_IN] = 0.0
        self._spec: TrialSpec | None = None
        self.torque = np.zeros(self.n)
        self.desired = np.zeros((3, self.n))  # desired position, velocity, acceleration
        self.estimated_torque = np.zeros(self.n)
        self.cursor = np.full((len(CURSOR_ROWS), self.n), np.nan)  # the ghost cursor shown
        p = params
        self._prm = np.array(
            [
                p.lambda_s,
                p.gamma,
                p.decay_time_s,
                p.r_min_frac,
                p.lead_tolerance_frac,
                p.ctr_reduction,
                p.ctr_interval_s,
                p.t_end_min,
                p.theta_max_nm,
            ]
        )

    @property
    def kd(self) -> NDArray[np.float64]:
        """Feedback gain K_D per unit, N·m·s/rad."""
        return self.state[KD].copy()

    @property
    def t_end(self) -> NDArray[np.float64]:
        """Allotted time T_end per unit, s."""
        return self.state[T_END].copy()

    @property
    def ctr_enabled(self) -> NDArray[np.bool_]:
        """Whether the conditional trajectory recalculation is on for the current movement."""
        return self.state[CTR_ON] > 0.5

    def begin_trial(self, spec: TrialSpec) -> None:
        """Start a movement: the nominal minimum-jerk plan from start to target in T_end."""
        if spec.n != self.n:
            raise ParameterError(f"the trial is for {spec.n} units, the controller has {self.n}")
        st = self.state
        st[TAU] = 0.0
        st[X0], st[X1] = spec.start_rad, spec.target_rad
        st[T_NOM] = st[T_END]
        d = spec.target_rad - spec.start_rad
        st[C0], st[C1], st[C2] = spec.start_rad, 0.0, 0.0
        st[C3] = 10 * d / st[T_END] ** 3
        st[C4] = -15 * d / st[T_END] ** 4
        st[C5] = 6 * d / st[T_END] ** 5
        st[T0], st[DUR] = 0.0, st[T_END]
        st[LAST_CTR] = -np.inf
        st[N_CTR] = st[ERR_SUM] = st[N_TICKS] = st[N_LEAD] = st[N_NOM] = 0.0
        # r*, r_min and the lead tolerance are shares of the subject's range of motion as measured
        # in this session's calibration (sect. 2.4.1 with sect. 2.3; Table 2), not of the range the
        # RBF grid was laid out on
        st[ROM] = spec.rom_rad
        self._spec = spec

    def step(self, obs: Observation) -> NDArray[np.float64]:
        """Assistance torque (N·m) for this tick from the measured position and velocity."""
        if self._spec is None:
            raise RuntimeError("step called outside a trial: call begin_trial first")
        x = as_units("position_rad", obs.position_rad, self.n)
        v = as_units("velocity_rad_s", obs.velocity_rad_s, self.n)
        _aan_tick(
            self._prm,
            self.state,
            self.theta,
            self.rbf_grid,
            x,
            v,
            float(obs.dt_s),
            self.torque,
            self.desired,
            self.estimated_torque,
            0,
            self.n,
        )
        ghost_cursor(self.state, self.desired, self.cursor, 0, self.n)
        return self.torque.copy()

    @property
    def desired_rad(self) -> NDArray[np.float64]:
        """Desired position of the last tick, rad (the trajectory shown to the patient)."""
        return self.desired[0].copy()

    @property
    def displayed_cursor(self) -> NDArray[np.float64]:
        """The ghost cursor of the last tick, rows :data:`CURSOR_ROWS` (position NaN while CTR
        is on: none is shown)."""
        return self.cursor.copy()

    @property
    def trial_time_s(self) -> NDArray[np.float64]:
        """Time since the movement began, s."""
        return self.state[TAU].copy()

    @property
    def plan_end_s(self) -> NDArray[np.float64]:
        """When the current desired trajectory reaches the target (trial time, s)."""
        return self.state[T0] + self.state[DUR]

    def end_trial(self, learn: ArrayLike = True) -> dict[str, NDArray[Any]]:
        """Apply eq. 6 and the T_end/CTR updates; return this trial's per-unit summary.

        ``learn`` False (per unit, or for all) keeps K_D, T_end and the CTR state as they were:
        a movement interrupted by a safety stop is no evidence of the patient's need (the
        runner passes False for the units whose supervisor faulted during the movement)."""
        if self._spec is None:
            raise RuntimeError("end_trial called outside a trial")
        p, st, spec = self.params, self.state, self._spec
        keep = ~np.broadcast_to(np.asarray(learn, dtype=bool), (self.n,))
        before = st[[KD, T_END, CTR_ON, LEAD_OUT, LEAD_IN]].copy()
        ticks = np.maximum(st[N_TICKS], 1.0)
        r_avg = st[ERR_SUM] / ticks
        r_star = p.r_star_frac * st[ROM]
        r_min = p.r_min_frac * st[ROM]
        ratio = np.clip((r_avg - r_star) / (r_star - r_min), -p.ratio_limit, p.ratio_limit)
        dkd = p.dkd_max * ratio  # eq. 6 (the formula's direction; ratio bounded, see above)
        kd_used = st[KD].copy()
        st[KD] = np.clip(st[KD] + dkd, p.kd_min, p.kd_max)
        recalcs = st[N_CTR].copy()
        t_end_used = st[T_END].copy()
        st[T_END] = np.where(recalcs == 0, st[T_END] + p.t_end_increase_s, st[T_END])
        st[T_END] = np.clip(st[T_END], p.t_end_min, p.t_end_max)
        lead = st[N_LEAD] / np.maximum(st[N_NOM], 1.0)
        st[LEAD_OUT] = np.where(spec.outward, lead, st[LEAD_OUT])
        st[LEAD_IN] = np.where(spec.outward, st[LEAD_IN], lead)
        st[CTR_ON] = ((st[LEAD_OUT] >= p.lead_fraction) & (st[LEAD_IN] >= p.lead_fraction)).astype(
            np.float64
        )
        for row, old in zip((KD, T_END, CTR_ON, LEAD_OUT, LEAD_IN), before, strict=True):
            st[row] = np.where(keep, old, st[row])
        dkd = np.where(keep, 0.0, dkd)
        self._spec = None
        return {
            "r_avg_rad": r_avg,
            "kd": kd_used,
            "kd_next": st[KD].copy(),
            "delta_kd": dkd,
            "t_end": t_end_used,
            "t_end_next": st[T_END].copy(),
            "recalculations": recalcs,
            "lead_fraction": lead,
            "rom_rad": st[ROM].copy(),  # the range r* and r_min were shares of (the trial's)
        }

    def state_dict(self) -> dict[str, Any]:
        """Learned state (JSON-serializable): θ̂, K_D, T_end, CTR flag and lead fractions."""
        st = self.state
        return {
            "theta": self.theta.tolist(),
            "kd": st[KD].tolist(),
            "t_end": st[T_END].tolist(),
            "ctr_on": st[CTR_ON].tolist(),
            "lead_out": st[LEAD_OUT].tolist(),
            "lead_in": st[LEAD_IN].tolist(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict`."""
        theta = np.asarray(state["theta"], dtype=np.float64)
        if theta.shape != self.theta.shape:
            raise ParameterError(f"saved θ̂ has shape {theta.shape}, expected {self.theta.shape}")
        self.theta[:] = theta
        for key, row in (
            ("kd", KD),
            ("t_end", T_END),
            ("ctr_on", CTR_ON),
            ("lead_out", LEAD_OUT),
            ("lead_in", LEAD_IN),
        ):
            self.state[row] = as_units(key, state[key], self.n)
