"""Figures in the manner of Emken, Bobrow & Reinkensmeyer's Fig. 1-6 (matplotlib, PNG)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from asneeded.apps.figures.common import plt, save_figure
from asneeded.study.emken_experiment import ExperimentResult
from asneeded.study.emken_scenarios import TOLERABLE_ERROR, ScenarioResult

__all__ = ["plot_experiment", "plot_fig6", "plot_scenario"]


def _tolerance_line(ax: plt.Axes, steps: np.ndarray) -> None:
    """The paper marks the maximum tolerable error (-0.2) with open circles."""
    marks = steps[:: max(1, len(steps) // 40)]
    ax.plot(
        marks,
        np.full(marks.shape, TOLERABLE_ERROR),
        "o",
        mfc="none",
        color="0.35",
        ms=4,
        label=f"max tolerable error ({TOLERABLE_ERROR:g} m)",
    )


def plot_scenario(result: ScenarioResult, path: str | Path) -> Path:
    """Error (top) and forces (bottom) of one learner of a scenario run, as the paper plots them."""
    sim = result.simulation
    steps = sim.step
    fig, (ax_e, ax_f) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    ax_e.plot(steps, sim.error[0], color="tab:blue", lw=1.6, label="step height error e")
    _tolerance_line(ax_e, steps)
    ax_e.axhline(0, color="0.7", lw=0.8)
    # The scenarios are in the paper's units (sect. III-A: K and g_H in N/m, forces in N), so
    # the error is in m; the validation experiment's figures (Fig. 5, 6) are in cm.
    ax_e.set_ylabel("step height error (m,\npaper's units: K in N/m)")
    lo = min(float(np.min(sim.error[0])), TOLERABLE_ERROR) * 1.15
    hi = max(float(np.max(sim.error[0])), 0.0)
    ax_e.set_ylim(lo, hi + 0.1 * (hi - lo) + 0.02)

    ax_f.plot(steps, sim.muscle_force[0], color="tab:red", lw=1.6, label="muscle force u")
    if result.controller is not None:
        ax_f.plot(steps, sim.robot_force[0], color="tab:green", lw=1.6, label="robot force R")
    if np.any(np.isfinite(sim.strength[0])):
        ax_f.plot(steps, sim.strength[0], color="black", ls=":", lw=2.2, label="strength S")
    ax_f.plot(
        steps, -sim.impairment[0], color="0.5", ls="--", lw=1.0, label="impairment to cancel (-I)"
    )
    ax_f.set_ylabel("force (N)")
    ax_f.set_xlabel("step number")

    cfg = result.config
    robot_onset = result.robot_onset
    for ax in (ax_e, ax_f):
        ax.axvline(cfg.onset, color="tab:purple", lw=0.8, ls="-.")
        if robot_onset is not None and robot_onset != cfg.onset:
            ax.axvline(robot_onset, color="tab:green", lw=0.8, ls="-.")
    onset_label = "impairment onset"
    if robot_onset == cfg.onset:
        onset_label += " + robot on"
    ax_e.annotate(
        onset_label,
        (cfg.onset, 1.0),
        xycoords=("data", "axes fraction"),
        xytext=(4, -12),
        textcoords="offset points",
        fontsize=8,
        color="tab:purple",
    )
    if robot_onset is not None and robot_onset != cfg.onset:
        ax_f.annotate(
            "robot on",
            (robot_onset, 0.0),
            xycoords=("data", "axes fraction"),
            xytext=(4, 4),
            textcoords="offset points",
            fontsize=8,
            color="tab:green",
        )
    ax_e.legend(loc="best", fontsize=8)
    ax_f.legend(loc="best", fontsize=8)
    title = f"{result.scenario.name} ({result.scenario.figure})"
    if result.controller is not None and not result.controller.assist_as_needed:
        title += ": NOT assist-as-needed"
    if result.config.tolerable_error_reading != "marker":
        title += f" [tolerable error: {result.config.tolerable_error_reading} reading]"
    fig.suptitle(title, fontsize=12, fontweight="bold", y=0.985)
    fig.text(
        0.5,
        0.945,
        "\n".join(textwrap.wrap(result.scenario.caption, 110)),
        ha="center",
        va="top",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return save_figure(fig, path)


def plot_experiment(
    step: np.ndarray,
    error: np.ndarray,
    field_on: np.ndarray,
    robot_on: np.ndarray,
    path: str | Path,
    title: str,
    catch: np.ndarray | None = None,
) -> Path:
    """Step height error (cm) per step of the validation experiment (paper Fig. 5).

    ``catch`` marks the catch trials of the assisted block (field and robot off for a step).
    """
    fig, ax = plt.subplots(figsize=(9, 4.2))
    catch = np.zeros(step.shape, dtype=bool) if catch is None else np.asarray(catch, dtype=bool)
    assisted = field_on & robot_on
    plain = field_on & ~robot_on
    null = ~field_on & ~catch
    ax.plot(step, error, color="0.6", lw=0.7, zorder=1)
    ax.scatter(step[null], error[null], s=6, color="0.3", label="null field", zorder=2)
    if catch.any():
        ax.scatter(
            step[catch],
            error[catch],
            s=22,
            marker="v",
            color="tab:purple",
            label="catch trial (field and robot off)",
            zorder=3,
        )
    ax.scatter(
        step[plain], error[plain], s=8, color="tab:red", label="field, no assistance", zorder=3
    )
    ax.scatter(
        step[assisted],
        error[assisted],
        s=8,
        color="tab:green",
        label="field + assist-as-needed robot (RA)",
        zorder=3,
    )
    ax.axhline(0, color="0.7", lw=0.8)
    ax.set_xlabel("step number")
    ax.set_ylabel("step height error (cm)")
    ax.set_title(title, fontsize=10, pad=24)
    # above the axes, so that no data point is hidden (the field blocks fill the corners)
    ax.legend(
        fontsize=8,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncol=4,
        frameon=False,
        borderaxespad=0.2,
    )
    fig.tight_layout()
    return save_figure(fig, path)


def plot_fig6(
    result: ExperimentResult, path: str | Path, first: int = 150, last: int = 200
) -> Path:
    """Robot assistance (A) and error (B) of the first assisted steps, data vs theory (Fig. 6)."""
    sl = slice(first - 1, last)
    steps = np.arange(first, last + 1)
    x_d = result.config.subject.x_d
    fig, (ax_r, ax_e) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
    ax_r.plot(
        steps,
        -result.second.robot_force[0, sl],
        "o",
        mfc="none",
        color="tab:green",
        ms=4,
        label="virtual subject (data)",
    )
    ax_r.plot(
        steps,
        -result.predicted.robot_force[0, sl],
        "-",
        color="black",
        lw=1.5,
        label="theory (identified model)",
    )
    ax_r.set_ylabel("robot assistance (N, downward)")
    ax_r.set_title("A: robot assistance (RA)", fontsize=10, loc="left")
    ax_r.legend(fontsize=8, loc="best")
    ax_e.plot(
        steps,
        result.second_height[sl] - x_d,
        "o",
        mfc="none",
        color="tab:blue",
        ms=4,
        label="virtual subject (data)",
    )
    ax_e.plot(
        steps,
        result.predicted.error[0, sl],
        "-",
        color="black",
        lw=1.5,
        label="theory (identified model)",
    )
    ax_e.axhline(0, color="0.7", lw=0.8)
    ax_e.set_ylabel("step height error (cm)")
    ax_e.set_xlabel("step number")
    ax_e.set_title("B: step height error w/ robot assistance", fontsize=10, loc="left")
    ax_e.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 6: first fifty steps in the field with robot assistance", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)
