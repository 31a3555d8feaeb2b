"""What every figure module shares: the non-interactive backend, how a figure is saved, and the
axes every figure draws alike (a count axis with whole-number ticks, a legend beside the data)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from matplotlib.ticker import MaxNLocator

__all__ = ["integer_ticks", "legend_below", "plt", "save_figure"]


def integer_ticks(ax: plt.Axes, axis: str = "x") -> None:
    """Ticks at whole numbers only on ``axis`` ("x" or "y"): sessions, movements and trials are
    counted, so a tick at 1.5 names nothing."""
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_major_locator(MaxNLocator(integer=True))


def legend_below(ax: plt.Axes, handles: list | None = None, ncol: int = 2, **kwargs) -> None:
    """The legend under the axes (outside them), so it never covers the data; ``handles``
    default to the axes' own labelled artists. Save with ``tight_layout`` to make room."""
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=ncol,
            fontsize=8, frameon=False, **kwargs,
        )  # fmt: skip


def save_figure(fig: plt.Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG at ``path`` (folders created), close it, return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
