"""Identify a human learner's adaptation parameters from catch-trial data.

Emken, Bobrow & Reinkensmeyer (sect. VI) obtain the parameters of the trial-to-trial
adaptation model by multiple linear regression on a baseline experiment in which a force
field is switched on and off ("catch trials"). The model is eq. 2,

    x_{i+1} = a0 x_i + b1 F_i + b0 F_{i+1} + c0,

which follows from a spring-like limb ``K (x_i - x_d) = u_i + F_i`` driven by the muscle
controller ``u_{i+1} = f_H u_i - g_H (x_i - x_d)`` (eq. 3), with (eq. 4)

    a0 = f_H - g_H / K,   b0 = 1 / K,   b1 = -f_H / K,   c0 = (1 - a0) x_d.

Units: the field force ``F`` is in newtons (N); the step height ``x`` is in whatever length
unit ``L`` the data use (m, cm, ...). Then ``K`` and ``g_H`` are in N/L, ``x_d`` in L and
``f_H`` is dimensionless. Forces are positive upward (they raise the step).

Two estimators (``method``):

- ``"ols"``: ordinary least squares, the paper's multiple linear regression. The measured step
  height y_i = x_i + eps_i is also the regressor of x_{i+1}, so measurement noise enters the
  design (errors in variables): a0 is attenuated and f_H, g_H, K are inconsistent (at the
  paper's R^2 = 0.68, g_H comes out about 3x too large).
- ``"iv"``: instrumental variables, the limited-information maximum-likelihood (LIML) k-class
  estimator with the field forces of the ``lags`` earlier steps, F_{i-1} ... F_{i-lags}, as the
  instruments of y_i (F_i, F_{i+1} and the constant instrument themselves). Why it is consistent:
  the forces are set by the protocol, so they are uncorrelated with every measurement error
  (white or not), and x_i is a linear function of the earlier forces (eq. 2 unrolled: the
  impulse response of F_{i-l} decays as a0^l), so they are correlated with the true regressor.
  Earlier *measured* heights y_{i-1} are not used: they are valid only if the noise is white,
  and the equation error eps_{i+1} - a0 eps_i already holds the noise of two steps (noise
  enters twice), so any serial correlation of the noise would leak into them. LIML rather than
  two-stage least squares: with several instruments 2SLS is biased toward OLS in finite
  samples (at the paper's noise, 5 lags: g_H +7 %), LIML is nearly median-unbiased.
  The field force must not depend on the measured heights (no robot feedback in the record).

Standard errors (both methods) treat the equation error as the moving average the model
implies, eps_{i+1} - a0 eps_i plus any white process noise: lag-0 and lag-1 autocovariances
(1 + a0^2) s_eps^2 + s_eta^2 and -a0 s_eps^2, with s_eps^2 from the residuals' lag-1
autocovariance (the sandwich of that MA(1) covariance; for OLS the textbook sigma^2 (X'X)^-1
is kept in ``*_se`` of the coefficients, as the paper would have). A nonparametric lag-1
estimate is not used: x_d depends on the long-run variance (1 - a0)^2 s_eps^2, a small
difference that the free estimate gets badly wrong (95 % intervals of x_d then cover 88 %).
The 95 % intervals of f_H, g_H, K and x_d, nonlinear functions of the coefficients (eq. 4), are
by the delta method with Student's t quantile (n - 4 degrees of freedom).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from os import PathLike

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from asneeded._validation import ParameterError

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_LAGS",
    "METHODS",
    "MIN_PAIRS",
    "IdentificationError",
    "LearnerFit",
    "LearnerIdentifier",
    "NotFittedError",
    "identify_learner",
    "read_step_csv",
]

#: Columns :func:`read_step_csv` requires (extra columns are ignored).
CSV_COLUMNS: tuple[str, str, str] = ("step", "field_force", "step_height")

#: Fewest pairs of consecutive steps :func:`identify_learner` accepts.
MIN_PAIRS = 10

#: The estimators of :func:`identify_learner`.
METHODS: tuple[str, str] = ("ols", "iv")

#: Earlier steps' field forces used as instruments by ``method="iv"``. Over 300 seeds at the
#: paper's noise, 2 lags give x_d a 1.5x wider spread, 5 and 10 the same bias and spread
#: (LIML does not drift toward OLS with more instruments, 2SLS does).
DEFAULT_LAGS = 5

# |1 - a0| below this means a0 == 1, where x_d = c0 / (1 - a0) is undefined (a0 is unitless).
_A0_ONE_TOL = 1e-9

# OLS residual sum of squares below this fraction of the total (noise below ~1e-8 of the
# heights' spread): the data are noise-free to rounding, and LIML's k is 0/0 (see _liml_root).
_EXACT_FIT = 1e-16

# How many offending rows an error message lists before summarising the rest.
_MAX_LISTED = 10


class IdentificationError(ParameterError):
    """Bad input to the learner identification: the message says what is wrong and how to fix it."""


class NotFittedError(IdentificationError, AttributeError):
    """A :class:`LearnerIdentifier` was used before :meth:`LearnerIdentifier.fit` was called."""


@dataclass(frozen=True)
class LearnerFit:
    """Result of :func:`identify_learner`.

    Units: field force in N, step height in the data's length unit L.

    Attributes:
        f_h: forgetting factor f_H (dimensionless).
        g_h: learning gain g_H (N/L).
        k: limb stiffness K (N/L).
        x_d: desired step height x_d (L).
        r2: coefficient of determination of the eq. 2 regression (dimensionless).
        a0, b1, b0, c0: regression coefficients of eq. 2 (a0 dimensionless, b1 and b0 in L/N,
            c0 in L).
        a0_se, b1_se, b0_se, c0_se: their OLS standard errors (same units as the coefficients).
        n_pairs: number of consecutive-step pairs used in the regression.
        method: "ols" or "iv" (see the module docstring).
        r2_ols: R^2 of the OLS fit on the same pairs (the paper's regression R^2).
        f_h_se, g_h_se, k_se, x_d_se: delta-method standard errors (units of the parameters),
            from the MA(1) sandwich covariance of the coefficients.
        f_h_ci95, g_h_ci95, k_ci95, x_d_ci95: 95 % confidence intervals (low, high).
        lags: earlier steps' forces used as instruments (0 for OLS).
        first_stage_f: F statistic of the excluded instruments in the first stage (regressing
            y_i on all instruments); below 10 the instruments are weak. None for OLS.
    """

    f_h: float
    g_h: float
    k: float
    x_d: float
    r2: float
    a0: float
    b1: float
    b0: float
    c0: float
    a0_se: float
    b1_se: float
    b0_se: float
    c0_se: float
    n_pairs: int
    method: str = "ols"
    r2_ols: float = float("nan")
    f_h_se: float = float("nan")
    g_h_se: float = float("nan")
    k_se: float = float("nan")
    x_d_se: float = float("nan")
    f_h_ci95: tuple[float, float] = (float("nan"), float("nan"))
    g_h_ci95: tuple[float, float] = (float("nan"), float("nan"))
    k_ci95: tuple[float, float] = (float("nan"), float("nan"))
    x_d_ci95: tuple[float, float] = (float("nan"), float("nan"))
    lags: int = 0
    first_stage_f: float | None = None

    def as_dict(self) -> dict[str, float | int | str | list[float]]:
        """The fit as plain Python types: floats, ``n_pairs``/``lags`` int, ``method`` str,
        the intervals as ``[low, high]`` lists."""
        out: dict[str, float | int | str | list[float]] = {}
        for name, value in asdict(self).items():
            if name in ("n_pairs", "lags"):
                out[name] = int(value)
            elif name == "method":
                out[name] = str(value)
            elif value is None:
                out[name] = None  # type: ignore[assignment]
            elif name.endswith("_ci95"):
                out[name] = [float(v) for v in value]
            else:
                out[name] = float(value)
        return out


def _list_rows(rows: NDArray[np.intp], labels: NDArray[np.int64] | None = None) -> str:
    """Format offending row indices (and their step numbers, when known) for a message."""
    shown = [int(r) for r in rows[:_MAX_LISTED]]
    text = ", ".join(str(r) for r in shown)
    if labels is not None:
        text += " (step " + ", ".join(str(int(labels[r])) for r in shown) + ")"
    if rows.size > _MAX_LISTED:
        text += f" and {rows.size - _MAX_LISTED} more"
    return text


def _as_1d_float(values: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(
            f"{name} must be a 1-D sequence of numbers; it could not be converted ({exc})."
        ) from exc
    if arr.ndim != 1:
        raise IdentificationError(
            f"{name} must be 1-D (one value per step), but has shape {arr.shape}; "
            "pass a flat array, e.g. np.ravel(...) of a single column."
        )
    return arr


def _check_finite(arr: NDArray[np.float64], name: str, steps: NDArray[np.int64] | None) -> None:
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise IdentificationError(
            f"{name} contains NaN or Inf at index {_list_rows(bad, steps)}; "
            "remove those rows (pass `step` so the gap is skipped) or fix the values."
        )


def _check_steps(step: ArrayLike, n: int) -> NDArray[np.int64]:
    raw = _as_1d_float(step, "step")
    if raw.size != n:
        raise IdentificationError(
            f"step has {raw.size} values but field_force and step_height have {n}; "
            "give one step number per row."
        )
    _check_finite(raw, "step", None)
    non_int = np.flatnonzero(raw != np.round(raw))
    if non_int.size:
        raise IdentificationError(
            f"step must hold integer step numbers, but index {_list_rows(non_int)} "
            "is not a whole number."
        )
    steps = raw.astype(np.int64)
    not_increasing = np.flatnonzero(np.diff(steps) <= 0) + 1
    if not_increasing.size:
        raise IdentificationError(
            "step must be strictly increasing (sorted, no duplicates), but it does not increase "
            f"at index {_list_rows(not_increasing, steps)}; sort the record by step and drop "
            "duplicate rows."
        )
    return steps


def _validate(
    field_force: ArrayLike, step_height: ArrayLike, step: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64] | None]:
    force = _as_1d_float(field_force, "field_force")
    height = _as_1d_float(step_height, "step_height")
    if force.size != height.size:
        raise IdentificationError(
            f"field_force has {force.size} values but step_height has {height.size}; "
            "they must have one value per step each."
        )
    steps = None if step is None else _check_steps(step, force.size)
    _check_finite(force, "field_force", steps)
    _check_finite(height, "step_height", steps)
    return force, height, steps


def _rows(steps: NDArray[np.int64] | None, n: int, lags: int) -> NDArray[np.intp]:
    """Indices i such that steps i - lags, ..., i, i + 1 are all consecutive."""
    if n < 2:
        return np.empty(0, dtype=np.intp)
    ok = np.ones(n - 1, dtype=bool) if steps is None else np.diff(steps) == 1
    # run[i]: number of consecutive True in ok ending at i (pairs (i-run+1, ...), ..., (i, i+1))
    run = np.zeros(n - 1, dtype=np.int64)
    count = 0
    for i, good in enumerate(ok):
        count = count + 1 if good else 0
        run[i] = count
    return np.flatnonzero(run >= lags + 1)


def _residualize(basis: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """``target`` minus its least-squares projection on the columns of ``basis``."""
    coef, *_ = np.linalg.lstsq(basis, target, rcond=None)
    return target - basis @ coef


def _unit_columns(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0.0] = 1.0
    return a / norms, norms


def _ma1_autocovariance(
    residual: NDArray[np.float64], adjacent: NDArray[np.bool_], a0: float, dof: int
) -> tuple[float, float]:
    """Lag-0 and lag-1 autocovariance of the equation error under the model's MA(1) structure.

    The error of eq. 2 in measured heights is eps_{i+1} - a0 eps_i (+ white process noise
    eta): gamma0 = (1 + a0^2) s_eps^2 + s_eta^2, gamma1 = -a0 s_eps^2. s_eps^2 comes from the
    residuals' lag-1 autocovariance, s_eta^2 from the rest of their variance (clipped at 0).
    For a0 <= 0.05 the structure does not pin s_eps^2 and the sample values are used, with
    |gamma1| <= gamma0 / 2 so that the covariance stays positive semi-definite.
    """
    g0 = float(residual @ residual) / dof
    g1 = float(np.sum(residual[1:][adjacent] * residual[:-1][adjacent])) / dof
    if a0 <= 0.05:
        return g0, float(np.clip(g1, -g0 / 2, g0 / 2))
    s_eps2 = min(max(-g1 / a0, 0.0), g0 / (1.0 + a0**2))
    s_eta2 = max(g0 - (1.0 + a0**2) * s_eps2, 0.0)
    return (1.0 + a0**2) * s_eps2 + s_eta2, -a0 * s_eps2


def _liml_root(s_1: NDArray[np.float64], s_z: NDArray[np.float64]) -> float:
    """Smallest root k of det(S_1 - k S_Z) = 0 for 2 x 2 moment matrices (LIML's k, >= 1).

    The quadratic a k^2 + b k + c (a = det S_Z, c = det S_1) is solved in the form that stays
    accurate when S_Z is nearly singular (then the other root runs off to infinity): k = 2c /
    (-b + sqrt(b^2 - 4ac)). Rounding can put it a hair below 1; it is clipped to 1 (S_1 >= S_Z).
    When both matrices are singular to rounding in the same direction (data that fit eq. 2 to
    within ~1e-8 of their spread), k is 0/0; 1 (2SLS) is returned, which is then as exact.
    """
    a = float(np.linalg.det(s_z))
    c = float(np.linalg.det(s_1))
    b = -float(s_1[0, 0] * s_z[1, 1] + s_1[1, 1] * s_z[0, 0] - 2.0 * s_1[0, 1] * s_z[0, 1])
    disc = max(b * b - 4.0 * a * c, 0.0)
    denom = -b + np.sqrt(disc)
    if not denom > 0.0:
        return 1.0
    return max(2.0 * c / denom, 1.0)


def _params_jacobian(a0: float, b1: float, b0: float, c0: float) -> NDArray[np.float64]:
    """d(f_H, g_H, K, x_d) / d(a0, b1, b0, c0) of the inversion of eq. 4."""
    return np.array(
        [
            [0.0, -1.0 / b0, b1 / b0**2, 0.0],  # f_H = -b1 / b0
            [-1.0 / b0, -1.0 / b0**2, 2.0 * b1 / b0**3 + a0 / b0**2, 0.0],  # g_H = (f_H - a0)/b0
            [0.0, 0.0, -1.0 / b0**2, 0.0],  # K = 1 / b0
            [c0 / (1.0 - a0) ** 2, 0.0, 0.0, 1.0 / (1.0 - a0)],  # x_d = c0 / (1 - a0)
        ]
    )


def identify_learner(
    field_force: ArrayLike,
    step_height: ArrayLike,
    step: ArrayLike | None = None,
    *,
    method: str = "ols",
    lags: int = DEFAULT_LAGS,
) -> LearnerFit:
    """Fit eq. 2 (by OLS or by instrumental variables) and recover f_H, g_H, K, x_d by eq. 4.

    Args:
        field_force: force field F_i on each step (N), one value per step. It must be set by
            the protocol, not fed back from the measured heights.
        step_height: measured step height x_i on each step (length unit L).
        step: optional integer step numbers, strictly increasing. When given, only rows whose
            step numbers differ by exactly 1 form a pair, so gaps in the record are skipped
            (for ``"iv"`` the ``lags`` steps before a pair must be consecutive too).
            When omitted, the rows are taken to be consecutive steps.
        method: ``"ols"`` (the paper's regression; biased when the heights are noisy) or
            ``"iv"`` (LIML with earlier forces as instruments; consistent under measurement
            noise). See the module docstring.
        lags: for ``"iv"``, how many earlier steps' forces are instruments (>= 1).

    Returns:
        A :class:`LearnerFit` (K and g_H in N/L, x_d in L) with 95 % intervals.

    Raises:
        IdentificationError: on malformed input, an unknown method, fewer than ``MIN_PAIRS``
            pairs, a rank-deficient design (e.g. no catch trials) or instrument set, or a fit
            that contradicts the spring model (b0 <= 0) or leaves x_d undefined (a0 == 1).
    """
    if method not in METHODS:
        raise IdentificationError(
            f"unknown identification method {method!r}; choose one of {', '.join(METHODS)} "
            "(ols: the paper's regression, iv: consistent under measurement noise)."
        )
    if method == "iv":
        if isinstance(lags, bool) or not isinstance(lags, int | np.integer) or lags < 1:
            raise IdentificationError(
                f"lags must be a whole number of earlier steps >= 1 for method 'iv', got {lags!r}."
            )
        lags = int(lags)
    else:
        lags = 0
    force, height, steps = _validate(field_force, step_height, step)

    first = _rows(steps, force.size, lags)
    n_pairs = int(first.size)
    n_min = MIN_PAIRS if method == "ols" else max(MIN_PAIRS, 2 * (lags + 3))
    if n_pairs < n_min:
        hint = (
            " (only rows whose step numbers differ by exactly 1 form a pair)"
            if steps is not None
            else ""
        )
        if method == "iv":
            hint += f" (with method 'iv' each pair also needs the {lags} steps before it)"
        raise IdentificationError(
            f"need at least {n_min} pairs of consecutive steps to fit the 4 coefficients "
            f"of eq. 2 by {method}, but the record has {n_pairs}{hint}; record more steps."
        )

    x_now, x_next = height[first], height[first + 1]
    f_now, f_next = force[first], force[first + 1]

    change = f_next - f_now
    force_scale = max(float(np.max(np.abs(force[np.r_[first, first + 1]]))), 1.0)
    if np.ptp(change) <= 1e-12 * force_scale:
        raise IdentificationError(
            "the field force must vary between consecutive steps (catch trials) for f_H and K "
            "to be identifiable: here F_{i+1} - F_i is the same for every pair, so F_i, F_{i+1} "
            "and the constant are collinear. Use a protocol with single-step catch trials."
        )

    design = np.column_stack([x_now, f_now, f_next, np.ones(n_pairs)])
    # Scale columns to unit norm so the rank test and the solve do not depend on units.
    scaled, norms = _unit_columns(design)
    rank = int(np.linalg.matrix_rank(scaled))
    if rank < 4:
        if np.ptp(x_now) == 0.0:
            cause = "step_height does not vary from step to step"
        else:
            cause = "one column is a linear combination of the others"
        raise IdentificationError(
            f"the regression design [x_i, F_i, F_{{i+1}}, 1] is rank deficient (rank {rank} of "
            f"4): {cause}. The data cannot separate the coefficients of eq. 2; record steps "
            "in which both the step height and the field force vary (catch trials)."
        )
    tss = float(np.sum((x_next - x_next.mean()) ** 2))
    if tss == 0.0:
        raise IdentificationError(
            "step_height x_{i+1} is the same on every pair, so R^2 is undefined; "
            "the record shows no response to the field force."
        )

    coef_ols = np.linalg.lstsq(scaled, x_next, rcond=None)[0] / norms
    residual_ols = x_next - design @ coef_ols
    rss_ols = float(residual_ols @ residual_ols)
    r2_ols = 1.0 - rss_ols / tss
    dof = n_pairs - 4

    first_stage_f: float | None = None
    if method == "ols":
        k_class = 0.0
        proj = scaled  # the regressors are their own instruments
    else:
        exog = scaled[:, 1:]  # F_i, F_{i+1}, 1 (scaled)
        earlier = np.column_stack([force[first - lag] for lag in range(1, lags + 1)])
        instruments, _ = _unit_columns(np.column_stack([exog, earlier]))
        n_inst = instruments.shape[1]
        if int(np.linalg.matrix_rank(instruments)) < n_inst or n_pairs <= n_inst + 1:
            raise IdentificationError(
                f"the instruments [F_i, F_{{i+1}}, 1, F_{{i-1}} ... F_{{i-{lags}}}] are "
                "collinear (or too many for the record): the earlier forces do not vary "
                "independently of the current ones. Use a protocol with randomly spaced catch "
                "trials, or fewer lags."
            )
        # First stage: how much the earlier forces explain of y_i beyond F_i, F_{i+1}, 1.
        rss_exog = float(np.sum(_residualize(exog, scaled[:, 0]) ** 2))
        rss_inst = float(np.sum(_residualize(instruments, scaled[:, 0]) ** 2))
        if rss_inst > 0.0:
            first_stage_f = ((rss_exog - rss_inst) / lags) / (rss_inst / (n_pairs - n_inst))
        else:
            first_stage_f = float("inf")
        if rss_ols <= _EXACT_FIT * tss:
            # Noise-free data: the structural direction of W = [y_{i+1}, y_i] lies in the span
            # of the exogenous regressors, so LIML's root for it is 0/0 (rounding noise). Any k
            # recovers the exact coefficients; k = 1 (2SLS) is well conditioned.
            k_class = 1.0
        else:
            # LIML: k is the smallest root of det(W' M_1 W - k W' M_Z W) = 0.
            w = np.column_stack([x_next / norms[0], scaled[:, 0]])
            w_z = _residualize(instruments, w)
            w_1 = _residualize(exog, w)
            s_z, s_1 = w_z.T @ w_z, w_1.T @ w_1
            k_class = _liml_root(s_1, s_z)
        proj = scaled - k_class * _residualize(instruments, scaled)
    # k-class estimator (OLS: k = 0; LIML: k from above): b = [X'(I - k M_Z) X]^-1 X'(I - k M_Z) y
    bread = proj.T @ scaled
    try:
        coef = np.linalg.solve(bread, proj.T @ x_next) / norms
    except np.linalg.LinAlgError as exc:
        raise IdentificationError(
            "the IV normal equations are singular: the instruments do not separate the "
            "coefficients of eq. 2; use a protocol with randomly spaced catch trials."
        ) from exc
    a0, b1, b0, c0 = (float(c) for c in coef)

    residual = x_next - design @ coef
    rss = float(residual @ residual)
    r2 = 1.0 - rss / tss

    if method == "ols":
        # the paper's regression: textbook sigma^2 (X'X)^-1 for the coefficients
        pinv = np.linalg.pinv(scaled)
        cov_classic = (rss / dof) * (pinv @ pinv.T) / np.outer(norms, norms)
        coef_se = np.sqrt(np.clip(np.diag(cov_classic), 0.0, None))
    adjacent = np.diff(first) == 1
    gamma0, gamma1 = _ma1_autocovariance(residual, adjacent, a0, dof)
    lag1 = proj[1:][adjacent].T @ proj[:-1][adjacent]
    meat = gamma0 * (proj.T @ proj) + gamma1 * (lag1 + lag1.T)
    bread_inv = np.linalg.inv(bread)
    cov = (bread_inv @ meat @ bread_inv.T) / np.outer(norms, norms)  # MA(1) sandwich
    if method == "iv":
        coef_se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    a0_se, b1_se, b0_se, c0_se = (float(v) for v in coef_se)

    if b0 <= 0.0:
        raise IdentificationError(
            f"the fitted b0 = {b0:.6g} is not positive, so the stiffness K = 1/b0 would be "
            "non-positive: the data do not follow the spring model (check the sign of "
            "field_force, positive upward, and of step_height, positive up)."
        )
    if abs(1.0 - a0) <= _A0_ONE_TOL:
        raise IdentificationError(
            f"the fitted a0 = {a0:.12g} equals 1, so x_d = c0 / (1 - a0) is undefined: the "
            "step height does not settle back toward a set point between catch trials."
        )

    k = 1.0 / b0  # eq. 4: b0 = 1/K
    f_h = -b1 / b0  # eq. 4: b1 = -f_H/K
    g_h = k * (f_h - a0)  # eq. 4: a0 = f_H - g_H/K
    x_d = c0 / (1.0 - a0)  # eq. 4: c0 = (1 - a0) x_d

    jac = _params_jacobian(a0, b1, b0, c0)
    se = np.sqrt(np.clip(np.diag(jac @ cov @ jac.T), 0.0, None))  # delta method
    quantile = float(stats.t.ppf(0.975, dof))
    ci = [
        (float(v - quantile * s), float(v + quantile * s))
        for v, s in zip((f_h, g_h, k, x_d), se, strict=True)
    ]

    return LearnerFit(
        f_h=f_h,
        g_h=g_h,
        k=k,
        x_d=x_d,
        r2=r2,
        a0=a0,
        b1=b1,
        b0=b0,
        c0=c0,
        a0_se=a0_se,
        b1_se=b1_se,
        b0_se=b0_se,
        c0_se=c0_se,
        n_pairs=n_pairs,
        method=method,
        r2_ols=r2_ols,
        f_h_se=float(se[0]),
        g_h_se=float(se[1]),
        k_se=float(se[2]),
        x_d_se=float(se[3]),
        f_h_ci95=ci[0],
        g_h_ci95=ci[1],
        k_ci95=ci[2],
        x_d_ci95=ci[3],
        lags=lags,
        first_stage_f=first_stage_f,
    )


class LearnerIdentifier:
    """scikit-learn-style estimator wrapping :func:`identify_learner`.

    After :meth:`fit`: ``fit_`` (the :class:`LearnerFit`), ``f_h_`` (dimensionless),
    ``g_h_`` and ``k_`` (N/L), ``x_d_`` (L) and ``r2_``.
    """

    fit_: LearnerFit
    f_h_: float
    g_h_: float
    k_: float
    x_d_: float
    r2_: float

    def __init__(self, method: str = "ols", lags: int = DEFAULT_LAGS) -> None:
        self.method = method
        self.lags = lags

    def __repr__(self) -> str:
        return f"{type(self).__name__}(method={self.method!r}, lags={self.lags!r})"

    def fit(
        self, field_force: ArrayLike, step_height: ArrayLike, step: ArrayLike | None = None
    ) -> LearnerIdentifier:
        """Identify the learner from field force (N) and step height (L); return ``self``."""
        result = identify_learner(
            field_force, step_height, step, method=self.method, lags=self.lags
        )
        self.fit_ = result
        self.f_h_ = result.f_h
        self.g_h_ = result.g_h
        self.k_ = result.k
        self.x_d_ = result.x_d
        self.r2_ = result.r2
        return self

    def predict(self, field_force: ArrayLike, x_first: float) -> NDArray[np.float64]:
        """Step heights (L) the fitted eq. 2 predicts for ``field_force`` (N), noise-free.

        ``field_force[0]`` is the force on the step whose height is ``x_first``; the output
        has one value per force, starting with ``x_first``.
        """
        if not hasattr(self, "fit_"):
            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet. Call 'fit' with "
                "appropriate arguments before using this estimator."
            )
        force = _as_1d_float(field_force, "field_force")
        if force.size == 0:
            raise IdentificationError("field_force is empty; give at least one step.")
        _check_finite(force, "field_force", None)
        try:
            x0 = float(x_first)
        except (TypeError, ValueError) as exc:
            raise IdentificationError(f"x_first must be a number, got {x_first!r}.") from exc
        if not np.isfinite(x0):
            raise IdentificationError(f"x_first must be finite, got {x0}.")

        fit = self.fit_
        heights = np.empty(force.size)
        heights[0] = x0
        for i in range(force.size - 1):
            heights[i + 1] = (  # eq. 2
                fit.a0 * heights[i] + fit.b1 * force[i] + fit.b0 * force[i + 1] + fit.c0
            )
        return heights


def read_step_csv(
    path: str | PathLike[str],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Read ``(step, field_force, step_height)`` from a CSV with those header columns.

    ``field_force`` is in N and ``step_height`` in the data's length unit. Extra columns are
    ignored. Every value of the three columns must be a finite number, and ``step`` a whole
    number; to leave a step out, delete its row (``identify_learner`` skips gaps in ``step``).

    Raises:
        IdentificationError: naming the file and the problem (missing file, empty file,
            missing column, non-numeric or missing values with their rows).
    """
    where = f"step CSV {str(path)!r}"
    try:
        table = pd.read_csv(path, skipinitialspace=True)
    except FileNotFoundError as exc:
        raise IdentificationError(f"{where} does not exist; check the path.") from exc
    except IsADirectoryError as exc:
        raise IdentificationError(f"{where} is a directory, not a CSV file.") from exc
    except pd.errors.EmptyDataError as exc:
        raise IdentificationError(
            f"{where} is empty; it needs the header {','.join(CSV_COLUMNS)} and one row per step."
        ) from exc
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise IdentificationError(f"{where} could not be parsed as CSV ({exc}).") from exc

    table.columns = [str(c).strip() for c in table.columns]
    missing = [c for c in CSV_COLUMNS if c not in table.columns]
    if missing:
        raise IdentificationError(
            f"{where} lacks column(s) {', '.join(missing)}; the header must contain "
            f"{','.join(CSV_COLUMNS)} (found: {', '.join(table.columns)})."
        )
    if len(table) == 0:
        raise IdentificationError(f"{where} has a header but no data rows.")

    columns: dict[str, NDArray[np.float64]] = {}
    for name in CSV_COLUMNS:
        raw = table[name]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        problems = [
            ("is empty or NaN", raw.isna().to_numpy()),
            ("is not a number", raw.notna().to_numpy() & np.isnan(values)),
            ("is infinite", np.isinf(values)),
        ]
        for what, mask in problems:
            rows = np.flatnonzero(mask)
            if rows.size:
                raise IdentificationError(
                    f"{where}: column {name!r} {what} on data row(s) {_list_rows(rows + 1)} "
                    "(counting from 1 after the header); fix those values or delete the rows."
                )
        columns[name] = values

    step = columns["step"]
    non_int = np.flatnonzero(step != np.round(step))
    if non_int.size:
        raise IdentificationError(
            f"{where}: column 'step' must hold whole step numbers, but data row(s) "
            f"{_list_rows(non_int + 1)} do not."
        )
    return step.astype(np.int64), columns["field_force"], columns["step_height"]
