"""Figures in the manner of Delgado & Yihun's Figs. 12, 15-19 and 20-24 (matplotlib, PNG).

- :func:`plot_model`: the trained FSR/angle model with its boundary curves and regions (Fig. 12).
- :func:`plot_attempts`: elbow angle and FSR over the attempted trials, take-overs marked
  (Figs. 15-19).
- :func:`plot_effort`: sEMG effort per trial, training and attempts, with the training mean
  (Figs. 20-24).
- :func:`write_trial_table`: the per-trial numbers behind the figures, as CSV.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError
from asneeded.analysis.effort import Effort
from asneeded.apps.figures.common import plt, save_figure

__all__ = ["plot_attempts", "plot_effort", "plot_model", "write_trial_table"]

_REGION_COLORS = {1: "tab:green", 2: "0.6", 3: "tab:purple"}


def _series(
    name: str, x: ArrayLike, n: int | None = None, allow_empty: bool = False
) -> NDArray[np.float64]:
    """``x`` as a finite 1-D float array (of length ``n`` when given)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be an array of numbers, got {type(x).__name__}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ParameterError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0 and not allow_empty:
        raise ParameterError(f"{name} is empty: nothing to plot")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite; it holds NaN or Inf")
    if n is not None and arr.size != n:
        raise ParameterError(f"{name} has {arr.size} values but should have {n}")
    return arr


def plot_model(
    theta_deg: ArrayLike,
    z: ArrayLike,
    theta_grid_deg: ArrayLike,
    z_lower: ArrayLike,
    z_upper: ArrayLike,
    path: str | Path,
    title: str = "Trained model: regions of intent",
) -> Path:
    """Training points (θ in deg, z) and the lower/upper boundary curves with regions 1-3 (Fig. 12).

    ``z = sqrt(θ² + (w·FSR)²)`` (θ in deg, FSR in V, weight w): region 1 (below the lower curve)
    is flexion intent, region 2 (between) resting, region 3 (above the upper curve) extension.
    """
    theta = _series("theta_deg", theta_deg)
    zz = _series("z", z, theta.size)
    grid = _series("theta_grid_deg", theta_grid_deg)
    lower = _series("z_lower", z_lower, grid.size)
    upper = _series("z_upper", z_upper, grid.size)
    order = np.argsort(grid, kind="stable")
    grid, lower, upper = grid[order], lower[order], upper[order]

    values = np.concatenate((zz, lower, upper))
    span = float(np.ptp(values)) or 1.0
    y_lo = float(np.min(values)) - 0.12 * span
    y_hi = float(np.max(values)) + 0.12 * span

    fig, ax = plt.subplots(figsize=(10, 5.5))
    ax.fill_between(grid, y_lo, lower, color=_REGION_COLORS[1], alpha=0.10, lw=0)
    ax.fill_between(grid, lower, upper, color=_REGION_COLORS[2], alpha=0.12, lw=0)
    ax.fill_between(grid, upper, y_hi, color=_REGION_COLORS[3], alpha=0.10, lw=0)
    ax.plot(theta, zz, ".", color="tab:blue", ms=3, label="training points")
    every = max(1, grid.size // 25)
    ax.plot(
        grid,
        lower,
        "-s",
        color="green",
        ms=4,
        markevery=every,
        lw=1.5,
        label="lower boundary curve",
    )
    ax.plot(
        grid,
        upper,
        "-o",
        color="magenta",
        ms=4,
        markevery=every,
        lw=1.5,
        label="upper boundary curve",
    )

    # the regions are named in the legend (a patch of each fill), outside the axes: a label
    # inside would sit on the training points or on a boundary for some subject
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Patch(fc=_REGION_COLORS[3], alpha=0.25, label="region 3: extension (above)"),
        Patch(fc=_REGION_COLORS[2], alpha=0.3, label="region 2: resting (between)"),
        Patch(fc=_REGION_COLORS[1], alpha=0.25, label="region 1: flexion (below)"),
    ]
    ax.set_xlim(
        min(float(grid[0]), float(np.min(theta))), max(float(grid[-1]), float(np.max(theta)))
    )
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel("elbow angle θ (deg)")
    ax.set_ylabel("weighted norm z = sqrt(θ² + (w·FSR)²)")
    ax.set_title(title, fontsize=11)
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return save_figure(fig, path)


def plot_attempts(
    t_s: ArrayLike,
    theta_deg: ArrayLike,
    fsr_v: ArrayLike,
    takeover_t_s: ArrayLike,
    trial_starts_s: ArrayLike,
    path: str | Path,
    title: str = "Attempted trials: elbow angle and FSR",
) -> Path:
    """Elbow angle (deg) and FSR (V) against time (s), take-overs circled (Figs. 15-19).

    ``takeover_t_s`` (s, may be empty) are the times the exoskeleton took over; they are marked
    with black open circles on the angle curve (interpolated). ``trial_starts_s`` (s, may be
    empty) are drawn as thin vertical lines.
    """
    t = _series("t_s", t_s)
    theta = _series("theta_deg", theta_deg, t.size)
    fsr = _series("fsr_v", fsr_v, t.size)
    takeover = _series("takeover_t_s", takeover_t_s, allow_empty=True)
    starts = _series("trial_starts_s", trial_starts_s, allow_empty=True)
    if np.any(np.diff(t) < 0):
        raise ParameterError("t_s must be non-decreasing (samples in time order)")
    outside = takeover[(takeover < t[0]) | (takeover > t[-1])]
    if outside.size:
        raise ParameterError(
            f"take-over time(s) {outside[:5].tolist()} s lie outside the recording "
            f"[{t[0]:g}, {t[-1]:g}] s"
        )

    fig, (ax_a, ax_f) = plt.subplots(2, 1, figsize=(12, 5.5), sharex=True)
    ax_a.plot(t, theta, color="tab:blue", lw=1.2, label="elbow angle")
    n_take = takeover.size
    ax_a.plot(
        takeover,
        np.interp(takeover, t, theta),
        "o",
        mfc="none",
        mec="black",
        mew=1.5,
        ms=9,
        label=f"exoskeleton took over ({n_take})" if n_take else "exoskeleton took over (none)",
    )
    ax_f.plot(t, fsr, color="tab:orange", lw=1.2, label="FSR")
    for ax in (ax_a, ax_f):
        for s in starts:
            ax.axvline(float(s), color="0.6", lw=0.6, ls="--", zorder=0)
    ax_a.set_ylabel("elbow angle θ (deg)")
    ax_f.set_ylabel("FSR (V)")
    ax_f.set_xlabel("time (s)")
    ax_a.set_title(title, fontsize=11)
    # legends right of the axes: inside they covered the last attempts' take-over markers
    for ax in (ax_a, ax_f):
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return save_figure(fig, path)


def plot_effort(effort: Effort, path: str | Path, title: str | None = None) -> Path:
    """Effort per trial (% of AMC) as bars, training and attempts, with a red line at the mean
    of the training trials (Figs. 20-24; without training trials, at the mean of all)."""
    if not isinstance(effort, Effort):
        raise ParameterError(f"effort must be an Effort, got {type(effort).__name__}")
    percent = np.asarray(effort.percent, dtype=np.float64)
    n_tr = effort.n_training
    trials = np.arange(1, percent.size + 1)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.4 * percent.size + 3.0), 4.2))
    if n_tr:
        ax.bar(trials[:n_tr], percent[:n_tr], color="0.65", width=0.7,
               label=f"training (passive), {n_tr} trials")  # fmt: skip
    ax.bar(trials[n_tr:], percent[n_tr:], color="tab:blue", width=0.7,
           label=f"attempts, {percent.size - n_tr} trials")  # fmt: skip
    line = effort.line_percent
    which = "training mean" if n_tr else "session mean"
    ax.axhline(line, color="red", lw=1.8, label=f"{which} {line:.0f} %")
    step = 1 if percent.size <= 20 else 2
    ax.set_xticks(trials[::step])
    ax.set_xlim(0.3, percent.size + 0.7)
    top = max(100.0, float(np.max(percent)))
    ax.set_ylim(0.0, 1.05 * top)
    ax.set_xlabel("trial (session order)")
    ax.set_ylabel(f"effort (% of AMC, max over {effort.amc_over})")
    if title is None:
        title = f"{effort.muscle}: sEMG RMS per trial (AMC = {effort.amc_v:.3g} V)"
    ax.set_title(title, fontsize=11)
    # the legend below the axes: it covers no bar
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, frameon=False)
    fig.tight_layout()
    return save_figure(fig, path)


def write_trial_table(rows: Sequence[Mapping[str, object]], path: str | Path) -> Path:
    """Write per-trial rows as CSV, the first row's keys as the header; returns the path.

    A later row may leave a column out (empty cell; ``None`` is written empty too) but may not
    add a column the first row does not have.
    """
    rows = list(rows)
    if not rows:
        raise ParameterError("rows is empty: give at least one per-trial row")
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ParameterError(f"row {i + 1} must be a mapping of column to value")
    header = [str(k) for k in rows[0]]
    if not header:
        raise ParameterError("the first row has no keys: the table needs at least one column")
    known = set(header)
    for i, row in enumerate(rows[1:], start=2):
        extra = [str(k) for k in row if str(k) not in known]
        if extra:
            raise ParameterError(
                f"row {i} has column(s) {extra} that the first row (the header) does not have"
            )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=header, restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({str(k): ("" if v is None else v) for k, v in row.items()})
    return path
