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
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from os import PathLike

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError

__all__ = [
    "CSV_COLUMNS",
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

# |1 - a0| below this means a0 == 1, where x_d = c0 / (1 - a0) is undefined (a0 is unitless).
_A0_ONE_TOL = 1e-9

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

    def as_dict(self) -> dict[str, float | int]:
        """Return the fit as a plain ``dict`` of Python floats (and ``n_pairs`` as int)."""
        out: dict[str, float | int] = {}
        for name, value in asdict(self).items():
            out[name] = int(value) if name == "n_pairs" else float(value)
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


def identify_learner(
    field_force: ArrayLike, step_height: ArrayLike, step: ArrayLike | None = None
) -> LearnerFit:
    """Fit eq. 2 by ordinary least squares and recover f_H, g_H, K and x_d through eq. 4.

    Args:
        field_force: force field F_i on each step (N), one value per step.
        step_height: step height x_i on each step (length unit L).
        step: optional integer step numbers, strictly increasing. When given, only rows whose
            step numbers differ by exactly 1 form a pair, so gaps in the record are skipped.
            When omitted, the rows are taken to be consecutive steps.

    Returns:
        A :class:`LearnerFit` (K and g_H in N/L, x_d in L).

    Note:
        Measurement noise on ``step_height`` also enters the regressor x_i, so the OLS
        estimates are biased (errors in variables) and the standard errors understate the
        error; e.g. with noise sd 0.1 L, K = 10 N/L and the paper's baseline protocol, f_H
        comes out about 1 % low and g_H about 8 % high.

    Raises:
        IdentificationError: on malformed input, fewer than ``MIN_PAIRS`` pairs, a
            rank-deficient design (e.g. no catch trials), or a fit that contradicts the
            spring model (b0 <= 0) or leaves x_d undefined (a0 == 1).
    """
    force, height, steps = _validate(field_force, step_height, step)

    if steps is None:
        first = np.arange(max(force.size - 1, 0))
    else:
        first = np.flatnonzero(np.diff(steps) == 1)
    n_pairs = int(first.size)
    if n_pairs < MIN_PAIRS:
        hint = (
            " (only rows whose step numbers differ by exactly 1 form a pair)"
            if steps is not None
            else ""
        )
        raise IdentificationError(
            f"need at least {MIN_PAIRS} pairs of consecutive steps to fit the 4 coefficients "
            f"of eq. 2, but the record has {n_pairs}{hint}; record more steps."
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
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0.0] = 1.0
    scaled = design / norms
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

    coef_scaled, *_ = np.linalg.lstsq(scaled, x_next, rcond=None)
    coef = coef_scaled / norms
    a0, b1, b0, c0 = (float(c) for c in coef)

    residual = x_next - design @ coef
    rss = float(residual @ residual)
    tss = float(np.sum((x_next - x_next.mean()) ** 2))
    if tss == 0.0:
        raise IdentificationError(
            "step_height x_{i+1} is the same on every pair, so R^2 is undefined; "
            "the record shows no response to the field force."
        )
    r2 = 1.0 - rss / tss

    sigma2 = rss / (n_pairs - 4)
    pinv = np.linalg.pinv(scaled)
    cov = sigma2 * (pinv @ pinv.T) / np.outer(norms, norms)  # sigma^2 (X^T X)^-1
    a0_se, b1_se, b0_se, c0_se = (float(s) for s in np.sqrt(np.clip(np.diag(cov), 0.0, None)))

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

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def fit(
        self, field_force: ArrayLike, step_height: ArrayLike, step: ArrayLike | None = None
    ) -> LearnerIdentifier:
        """Identify the learner from field force (N) and step height (L); return ``self``."""
        result = identify_learner(field_force, step_height, step)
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
