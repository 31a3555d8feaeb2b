"""The Delgado figures keep their legends and labels off the data (attempts.png's legend once
covered the last take-over markers, model.png's region label sat on the training points), and the
effort figure is the paper's: a bar per trial, training and attempts, the red line at the
training mean (sect. 5.4)."""

from __future__ import annotations

import numpy as np
import pytest

from asneeded.analysis.effort import session_effort
from asneeded.apps.figures import delgado as fig


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions make, drawn, instead of only their files."""
    made = []
    real = fig.save_figure

    def keep(f, path, **kw):
        f.canvas.draw()
        made.append(f)
        return real(f, path, **kw)

    monkeypatch.setattr(fig, "save_figure", keep)
    return made


def _outside(legend, ax) -> bool:
    return not legend.get_window_extent().overlaps(ax.get_window_extent())


def _display(ax, x, y):
    return ax.transData.transform(np.column_stack([x, y]))


def test_attempts_legend_leaves_every_takeover_marker_visible(drawn, tmp_path):
    t = np.linspace(0.0, 100.0, 2001)
    theta = 30 + 30 * np.sin(t / 3)
    takeover = np.array([90.0, 95.0, 99.5])  # the last attempts, at the right end
    fig.plot_attempts(t, theta, 2 + 0 * t, takeover, [0.0, 50.0], tmp_path / "a.png")
    (f,) = drawn
    for ax in f.axes:
        assert _outside(ax.get_legend(), ax)
    ax = f.axes[0]
    marks = _display(ax, takeover, np.interp(takeover, t, theta))
    box = ax.get_legend().get_window_extent()
    assert not any(box.contains(x, y) for x, y in marks)


def test_model_labels_sit_on_no_training_point(drawn, tmp_path):
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 60, 3000)
    z = np.hypot(theta, 45 + rng.normal(0, 1.5, theta.size))
    grid = np.linspace(0, 60, 121)
    lower, upper = np.hypot(grid, 42), np.hypot(grid, 48)
    fig.plot_model(theta, z, grid, lower, upper, tmp_path / "m.png")
    (f,) = drawn
    ax = f.axes[0]
    points = _display(ax, theta, z)
    for text in ax.texts:
        box = text.get_window_extent()
        assert not any(box.contains(x, y) for x, y in points), text.get_text()
    legend = ax.get_legend()
    assert _outside(legend, ax)
    labels = [t.get_text() for t in legend.get_texts()]
    assert any("region 2" in s for s in labels) and any("region 1" in s for s in labels)


def test_effort_figure_has_a_bar_per_trial_and_the_training_mean_line(drawn, tmp_path):
    rng = np.random.default_rng(1)
    training = [0.3 * rng.standard_normal(400) for _ in range(4)]
    attempts = [1.0 * rng.standard_normal(400) for _ in range(3)]
    eff = session_effort(training + attempts, 2000.0, n_training=4)
    fig.plot_effort(eff, tmp_path / "e.png")
    (f,) = drawn
    ax = f.axes[0]
    bars = [p for p in ax.patches if p.get_height() > 0]
    assert len(bars) == 7
    (line,) = [ln for ln in ax.get_lines() if ln.get_color() == "red"]
    assert line.get_ydata()[0] == pytest.approx(eff.training_mean_percent)
    assert eff.training_mean_percent < 40 < eff.attempts_mean_percent
    assert _outside(ax.get_legend(), ax)
