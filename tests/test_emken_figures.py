"""The Emken figures: no legend over data, and error axes in the units of their data."""

from __future__ import annotations

import numpy as np
import pytest

import asneeded.apps.figures.emken as emken_figures
from asneeded.study.emken_experiment import ExperimentConfig, run_experiment
from asneeded.study.emken_scenarios import run_scenario


@pytest.fixture
def captured(monkeypatch):
    """The figures the plotting functions would save (drawn, not written)."""
    figs = []

    def keep(fig, path, dpi=120):
        fig.canvas.draw()
        figs.append(fig)
        return path

    monkeypatch.setattr(emken_figures, "save_figure", keep)
    return figs


def _points_under_legends(fig) -> int:
    """Data points (markers and line vertices) whose display position is inside a legend box."""
    hidden = 0
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        boxes = [leg.get_window_extent(renderer) for leg in [ax.get_legend()] if leg]
        boxes += [leg.get_window_extent(renderer) for leg in fig.legends]
        if not boxes:
            continue
        points = [c.get_offsets() for c in ax.collections if len(c.get_offsets())]
        points += [
            line.get_xydata()
            for line in ax.get_lines()
            if line.get_marker() not in ("", "None", None)
        ]
        for xy in points:
            disp = ax.transData.transform(np.asarray(xy, dtype=float))
            for box in boxes:
                x, y = disp[:, 0], disp[:, 1]
                inside = (box.x0 <= x) & (x <= box.x1) & (box.y0 <= y) & (y <= box.y1)
                hidden += int(np.sum(inside))
    return hidden


def test_experiment_figure_legend_hides_no_data(captured):
    # Before issue 12 the legend sat in the upper right, over the unassisted field block at
    # steps 400-410 (the largest errors of the second block).
    res = run_experiment(ExperimentConfig(seed=0))
    steps = np.arange(1, res.second_force.size + 1)
    err = res.second_height - res.config.subject.x_d
    field_on = res.second_force != 0
    emken_figures.plot_experiment(steps, err, field_on, res.second_schedule == 1, "x.png", "t")
    emken_figures.plot_fig6(res, "y.png")
    for fig in captured:
        assert _points_under_legends(fig) == 0


def test_error_axes_name_their_units(captured):
    # The validation experiment is in cm (fig. 5, 6); the paper's scenarios are in its units
    # (K in N/m, so m), and say so rather than a bare "error (m)".
    res = run_experiment(ExperimentConfig(seed=1))
    steps = np.arange(1, res.second_force.size + 1)
    emken_figures.plot_experiment(
        steps, res.second_height - 8.0, res.second_force != 0, res.second_schedule == 1, "x", "t"
    )
    emken_figures.plot_fig6(res, "y")
    emken_figures.plot_scenario(run_scenario("fig1"), "z")
    labels = [ax.get_ylabel() for fig in captured for ax in fig.axes]
    error_labels = [lab for lab in labels if "error" in lab]
    assert len(error_labels) == 3
    assert error_labels[0] == error_labels[1] == "step height error (cm)"
    assert "(m," in error_labels[2] and "paper's units" in error_labels[2]
    assert not any(lab == "error (m)" for lab in labels)
