"""Simulated power of a virtual trial: replications for a list of cohort sizes (docs/scale.md).

For each number of patients per group n and each replication r, one whole trial of the design
with 2n patients enrolled and seed ``first_seed + r`` (the same seeds at every size: the cohort of
size n is the first 2n patients of every larger one, common random numbers that make the curve
smooth) is run and analysed (:mod:`asneeded.study.replication`). The power of an outcome at n is
the share of its replications whose p is below alpha (0.05, two-sided), with its exact
(Clopper-Pearson) 95 % CI; a replication whose p cannot be computed (too few completers) is left
out and counted. Under a hypothesis where both groups recover alike (``--recovery equal``) the
same share is the type-I error rate, and "consistent with 5 %" means its CI holds 0.05.

The first four of the paper's 17 patients went to ST before minimization; a cohort of 2n keeps
that share (``first_st = round(2n · 4/17)``, at least 1). Drop-outs, missed visits and late
arrivals happen at the design's rates, so n counts enrolled patients, as the paper's 24 does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from asneeded._validation import ParameterError
from asneeded.study.frullo_trial import MAX_TRIAL_PATIENTS, TrialDesign
from asneeded.study.null_check import binomial_ci

__all__ = [
    "ALPHA",
    "POWER_DESIGN",
    "power_spec",
    "power_table",
    "power_tasks",
    "replication_table",
]

ALPHA = 0.05
MAX_REPLICATIONS = 100_000
#: The reduced design of a replication by default: 4 sessions of 10 minutes of the elbow (as the
#: null check's); ``--sessions``, ``--minutes`` and ``--dof`` give others (the paper's: 10, 90,
#: all four; about 60 times the work).
POWER_DESIGN = TrialDesign(sessions=4, minutes=10.0, dofs=("elbow",), patients=8, first_st=2)


def _first_st(patients: int) -> int:
    return max(1, round(patients * 4 / 17))


def power_spec(
    design: TrialDesign,
    patients_per_group: Sequence[int],
    replications: int,
    *,
    first_seed: int = 0,
    keep_sessions: bool = False,
) -> dict[str, Any]:
    """The stored specification of a power study (validated: every size and seed usable)."""
    sizes = list(patients_per_group)
    if not sizes:
        raise ParameterError("give at least one number of patients per group")
    for n in sizes:
        if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= MAX_TRIAL_PATIENTS // 2:
            raise ParameterError(
                f"patients per group must be whole numbers from 2 to {MAX_TRIAL_PATIENTS // 2}, "
                f"got {n!r}"
            )
    if len(set(sizes)) != len(sizes):
        raise ParameterError("each number of patients per group once")
    if (
        isinstance(replications, bool)
        or not isinstance(replications, int)
        or not (1 <= replications <= MAX_REPLICATIONS)
    ):
        raise ParameterError(
            f"replications must be a whole number from 1 to {MAX_REPLICATIONS}, got "
            f"{replications!r}"
        )
    for n in sizes:  # every design of the study is valid before anything runs
        replace(design, patients=2 * n, first_st=_first_st(2 * n), seed=first_seed)
        replace(design, seed=first_seed + replications - 1)
    return {
        "design": design.to_dict(),
        "patients_per_group": sorted(sizes),
        "replications": replications,
        "first_seed": first_seed,
        "keep_sessions": bool(keep_sessions),
    }


def power_tasks(spec: Mapping[str, Any]) -> dict[str, tuple[Any, ...]]:
    """Task key -> arguments of :func:`~asneeded.study.replication.run_replication`."""
    base = TrialDesign.from_dict(spec["design"])
    keep = bool(spec.get("keep_sessions", False))
    tasks = {}
    for n in spec["patients_per_group"]:
        for r in range(int(spec["replications"])):
            d = replace(base, patients=2 * n, first_st=_first_st(2 * n),
                        seed=int(spec["first_seed"]) + r)  # fmt: skip
            tasks[f"n{n:03d}-r{r:05d}"] = (d.to_dict(), keep)
    return tasks


def _key_parts(key: str) -> tuple[int, int]:
    n, r = key.split("-")
    return int(n[1:]), int(r[1:])


#: The outcomes reported, as (name in the tables, where in a replication's result).
def _outcomes(result: Mapping[str, Any]) -> dict[str, float | None]:
    out: dict[str, float | None] = {
        "arat_change": result["arat"]["p"],
        "arat_pooled": result["arat"]["p_pooled"],
    }
    out.update(result["interaction_p"])  # "sal:elbow": the group x session interaction
    return out


def replication_table(results: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """One row per replication and outcome: patients_per_group, replication, seed, outcome, p,
    and the replication's ARAT changes (points) and completers per group."""
    rows = []
    for key, res in sorted(results.items()):
        n, r = _key_parts(key)
        arat = res["arat"]
        for outcome, p in _outcomes(res).items():
            rows.append({
                "patients_per_group": n, "replication": r, "seed": res["seed"],
                "outcome": outcome, "p": np.nan if p is None else float(p),
                "arat_change_aan": arat["change_aan"], "arat_change_st": arat["change_st"],
                "completed_aan": res["completed"]["aan"], "completed_st": res["completed"]["st"],
            })  # fmt: skip
    cols = ["patients_per_group", "replication", "seed", "outcome", "p", "arat_change_aan",
            "arat_change_st", "completed_aan", "completed_st"]  # fmt: skip
    return pd.DataFrame(rows, columns=cols)


def power_table(results: Mapping[str, Mapping[str, Any]], alpha: float = ALPHA) -> pd.DataFrame:
    """Per cohort size and outcome: significant, tested, untestable, power and its 95 % CI,
    whether the CI holds 0.05 (the type-I reading under ``equal``), and the mean ARAT changes."""
    reps = replication_table(results)
    rows = []
    for (n, outcome), part in reps.groupby(["patients_per_group", "outcome"], sort=True):
        tested = part["p"].dropna()
        k, m = int((tested < alpha).sum()), int(tested.size)
        lo, hi = binomial_ci(k, m) if m else (np.nan, np.nan)
        rows.append({
            "patients_per_group": int(n), "outcome": outcome, "significant": k, "tested": m,
            "untestable": int(part["p"].isna().sum()), "power": k / m if m else np.nan,
            "ci_low": lo, "ci_high": hi, "ci_holds_5pct": bool(m and lo <= 0.05 <= hi),
            "mean_arat_change_aan": float(part["arat_change_aan"].astype(float).mean()),
            "mean_arat_change_st": float(part["arat_change_st"].astype(float).mean()),
        })  # fmt: skip
    return pd.DataFrame(rows)


def power_figure(table: pd.DataFrame, path: Path, title: str) -> Path:
    """Power (with its 95 % CI) against patients per group, one line per outcome; saved."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8), constrained_layout=True)
    groups = list(table.groupby("outcome", sort=False))
    for i, (outcome, part) in enumerate(groups):
        part = part.sort_values("patients_per_group")
        dodge = 2.0 ** (0.04 * (i - (len(groups) - 1) / 2))  # CI bars side by side, not on top
        x = part["patients_per_group"].to_numpy(float) * dodge
        y = part["power"].to_numpy(float)
        err = np.vstack([y - part["ci_low"].to_numpy(float), part["ci_high"].to_numpy(float) - y])
        primary = str(outcome).startswith("arat")
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, lw=2.2 if primary else 1.0,
                    alpha=1.0 if primary else 0.7, label=str(outcome))  # fmt: skip
    ax.axhline(0.05, color="grey", ls=":", lw=1)
    ax.axhline(0.9, color="grey", ls="--", lw=1)
    for level in (0.9, 0.05):  # labelled at the left edge (x in axes units, y in data)
        ax.text(0.01, level, f"{100 * level:g} %", va="bottom", color="grey", fontsize=8,
                transform=ax.get_yaxis_transform())  # fmt: skip
    ax.set_xscale("log", base=2)
    sizes = sorted(table["patients_per_group"].unique())
    ax.set_xticks(sizes, [str(s) for s in sizes])
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("patients enrolled per group")
    ax.set_ylabel("share of replications with p < 0.05")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
