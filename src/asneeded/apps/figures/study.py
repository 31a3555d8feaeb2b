"""Figures of a programme or study in the manner of Frullo et al. Figs. 5, 6 and 9 (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from asneeded.apps.figures.common import integer_ticks, legend_below, plt, save_figure

__all__ = ["plot_change_per_session", "plot_group_change", "plot_outcome_change"]

_GROUP_COLORS = {"aan": "tab:red", "st": "tab:blue"}


def _trend_line(
    ax: plt.Axes, x: np.ndarray, y: np.ndarray, color: str, what: str, unit: str = ""
) -> float | None:
    """The least-squares line of ``y`` on session, dashed, labelled in the legend with what it
    fits and its slope per session; returns the slope (None with fewer than two points)."""
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return None
    slope, intercept = np.polyfit(x[ok], y[ok], 1)
    if abs(slope) * np.ptp(x[ok]) <= 1e-9 * max(np.abs(y[ok]).max(), 1e-300):
        slope = 0.0  # flat: rounding noise of the fit is not a trend (no "+6.6e-18")
    xs = np.array([x[ok].min(), x[ok].max()])
    per = f" {unit}" if unit else ""
    rate = f"{slope:+.3g}" if slope else "0"
    ax.plot(xs, intercept + slope * xs, "--", color=color, lw=1, alpha=0.8,
            label=f"{what} regression: {rate}{per} per session")  # fmt: skip
    return float(slope)


def _data_first(handles: list) -> list:
    """The legend's entries: the data, then the regression lines (each in its drawing order)."""
    return sorted(handles, key=lambda h: "regression" in str(h.get_label()))


def plot_change_per_session(
    kd_change: pd.DataFrame, t_change: pd.DataFrame, path: str | Path, title: str = ""
) -> Path:
    """Fig. 5: per DOF, the change in mean K_D (blue, left axis) and in the allotted time of the
    last task (red, right axis) relative to session 1, mean ± SE over subjects, with regression
    lines (labelled with their slopes per session in the legend under each panel); sessions on
    whole-number ticks. Inputs: :func:`asneeded.analysis.trends.change_from_first` tables with
    a ``dof`` column."""
    dofs = sorted(set(kd_change["dof"]) | set(t_change["dof"]))
    cols = min(2, len(dofs)) or 1
    rows = int(np.ceil(len(dofs) / cols)) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 4.4 * rows), squeeze=False)
    for ax, dof in zip(axes.flat, dofs, strict=False):
        k = kd_change[kd_change["dof"] == dof]
        t = t_change[t_change["dof"] == dof]
        ax.errorbar(k["session"], k["mean"], yerr=k["se"], color="tab:blue", marker="o", ms=4,
                    capsize=2, label="ΔK_D")  # fmt: skip
        _trend_line(ax, k["session"].to_numpy(float), k["mean"].to_numpy(float), "tab:blue",
                    "ΔK_D", "N·m·s/deg")  # fmt: skip
        ax.set_ylabel("ΔK_D (N·m·s/deg)", color="tab:blue")
        ax2 = ax.twinx()
        ax2.errorbar(t["session"], t["mean"], yerr=t["se"], color="tab:red", marker="s", ms=4,
                     capsize=2, label="ΔT")  # fmt: skip
        _trend_line(ax2, t["session"].to_numpy(float), t["mean"].to_numpy(float), "tab:red",
                    "ΔT", "s")  # fmt: skip
        ax2.set_ylabel("ΔT (s)", color="tab:red")
        ax.axhline(0, color="0.8", lw=0.8)
        n = int(k["n"].max()) if len(k) else 0
        ax.set_title(f"{dof} (subjects: {n})", fontsize=10)
        ax.set_xlabel("session")
        integer_ticks(ax)
        handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
        legend_below(ax, _data_first(handles))
    for ax in list(axes.flat)[len(dofs) :]:
        ax.set_visible(False)
    fig.suptitle(title or "Change in feedback gain and allotted time relative to session 1")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_group_change(
    change: pd.DataFrame, ylabel: str, path: str | Path, title: str = "", by: str = "controller"
) -> Path:
    """Figs. 6 and 9: the change relative to session 1 per session for each group (mean ± SE),
    with each group's regression line (labelled with its slope per session); sessions on
    whole-number ticks, the legend under each panel. ``change`` has columns ``by``, session,
    mean, se, n, and optionally ``dof`` (one panel per DOF)."""
    panels = sorted(change["dof"].unique()) if "dof" in change.columns else [None]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.1), squeeze=False)
    for ax, dof in zip(axes.flat, panels, strict=True):
        part = change if dof is None else change[change["dof"] == dof]
        for group, g in part.groupby(by, sort=True):
            color = _GROUP_COLORS.get(str(group))
            ax.errorbar(g["session"], g["mean"], yerr=g["se"], marker="o", ms=4, capsize=2,
                        color=color, label=f"{str(group).upper()}")  # fmt: skip
            _trend_line(ax, g["session"].to_numpy(float), g["mean"].to_numpy(float),
                        color or "k", str(group).upper())  # fmt: skip
        ax.axhline(0, color="0.8", lw=0.8)
        ax.set_xlabel("session")
        integer_ticks(ax)
        ax.set_ylabel(ylabel)
        if dof is not None:
            ax.set_title(dof, fontsize=10)
        legend_below(ax, _data_first(ax.get_legend_handles_labels()[0]), ncol=1)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_outcome_change(change: pd.DataFrame, path: str | Path) -> Path:
    """Fig. 8: per clinical measure, the change from baseline at each follow-up (post, 2 weeks,
    2 months) for each group, mean ± SE over patients. ``change`` has columns controller,
    measure, visit, mean, se, n."""
    measures = list(dict.fromkeys(change["measure"]))
    cols = min(3, len(measures))
    rows = int(np.ceil(len(measures) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.0 * rows), squeeze=False)
    for ax, m in zip(axes.flat, measures, strict=False):
        part = change[change["measure"] == m]
        for group, g in part.groupby("controller", sort=True):
            x = [str(v) for v in g["visit"]]
            ax.errorbar(x, g["mean"], yerr=g["se"].fillna(0.0), marker="o", ms=4, capsize=2,
                        color=_GROUP_COLORS.get(str(group)), label=str(group).upper())  # fmt: skip
        ax.axhline(0, color="0.8", lw=0.8)
        ax.set_title(m, fontsize=10)
        ax.set_ylabel("change from baseline")
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(measures) :]:
        ax.set_visible(False)
    fig.suptitle("Clinical measures relative to baseline (PT, 2 weeks, 2 months)")
    fig.tight_layout()
    return save_figure(fig, path)
