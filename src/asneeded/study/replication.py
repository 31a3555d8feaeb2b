"""One replication of a virtual trial, run and analysed: the task of a study (``study.scale``).

A replication is a whole trial of one design and seed (:func:`~asneeded.study.frullo_trial.
run_trial`), run in a store of its own (a temporary SQLite file in the worker's temporary folder,
removed afterwards), then analysed as the paper analysed its trial:

- **primary outcome**: the change of ARAT from baseline to the post-treatment visit of each
  completer who had both visits; the two groups compared by the two-sample t test (Student's,
  equal variances, two-sided: the test the paper's sample size was computed for, sect. 2.1), and
  the pooled change of all of them by the one-sample t test against 0 (the paper's "overall
  effects of both rehabilitation modes");
- **secondary outcomes**: per robotic metric of the evaluation block (SAL, MAPR, normalized
  speed) and DOF, the p of the group x session interaction of the mixed ANOVA, Greenhouse-Geisser
  corrected when Mauchly's test rejects sphericity (Table 4's analysis,
  :func:`~asneeded.study.null_check.interaction_p`), after the paper's missing-data rule;
- **controller**: per DOF, the AAN group's K_D trend (the mean over its patients of the slope of
  the session's mean K_D against the session number, N·m·s/rad per session) and the ST group's
  F_th trend (N·m per session).

The result is plain JSON (a p that cannot be computed is None). With ``keep_sessions`` the
replication's trial comes back whole as a bundle (:mod:`asneeded.store.bundles`) for the study's
store.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from asneeded._validation import ParameterError
from asneeded.store import Store
from asneeded.study.frullo_trial import TrialDesign, run_trial

__all__ = ["METRICS", "analyse_trial", "run_replication"]

METRICS = ("sal", "mapr", "normalized_speed")
ALPHA = 0.05


def _p(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _arat(store: Store, definition: Mapping[str, Any]) -> dict[str, Any]:
    from asneeded.analysis.outcomes import load_outcomes

    change: dict[str, list[float]] = {"aan": [], "st": []}
    for entry in definition["patients"]:
        visits = {r.visit: r.measures().get("arat") for r in load_outcomes(store, entry["code"])}
        base, post = visits.get("baseline"), visits.get("post")
        if base is not None and post is not None:
            change[entry["group"]].append(float(post) - float(base))
    a, s = np.asarray(change["aan"]), np.asarray(change["st"])
    both = np.concatenate([a, s])
    p_groups = p_pooled = math.nan
    with warnings.catch_warnings():  # scipy warns of precision loss for near-constant scores
        warnings.simplefilter("ignore", RuntimeWarning)
        if a.size >= 2 and s.size >= 2 and np.ptp(both) > 0:
            p_groups = float(stats.ttest_ind(a, s, equal_var=True).pvalue)
        if both.size >= 2 and np.ptp(both) > 0:
            p_pooled = float(stats.ttest_1samp(both, 0.0).pvalue)
    return {
        "n_aan": int(a.size),
        "n_st": int(s.size),
        "change_aan": float(a.mean()) if a.size else None,
        "change_st": float(s.mean()) if s.size else None,
        "difference": float(a.mean() - s.mean()) if a.size and s.size else None,
        "p": _p(p_groups),
        "p_pooled": _p(p_pooled),
    }


def _interactions(store: Store, codes: list[str], dofs: tuple[str, ...]) -> dict[str, float | None]:
    from asneeded.analysis.anova import missing_data, mixed_anova
    from asneeded.analysis.evaluation import evaluation_metrics
    from asneeded.study.null_check import interaction_p

    move = evaluation_metrics(store, codes)
    out: dict[str, float | None] = {}
    for dof in dofs:
        part = move[move["dof"] == dof]
        for metric in METRICS:
            p = math.nan
            if not part.empty:
                data = part[["patient", "controller", "session", metric]]
                try:
                    done, _ = missing_data(data, metric, "session", "patient")
                    p = interaction_p(mixed_anova(done, metric, "session", "controller", "patient"))
                except ParameterError:
                    p = math.nan  # not testable (too few patients or sessions left)
            out[f"{metric}:{dof}"] = _p(p)
    return out


def _slope(sessions: list[float], values: list[float]) -> float:
    x, y = np.asarray(sessions, float), np.asarray(values, float)
    if x.size < 2 or np.ptp(x) == 0:
        return math.nan
    return float(np.polyfit(x, y, 1)[0])


def _controller_trends(
    store: Store, definition: Mapping[str, Any], dofs: tuple[str, ...]
) -> dict[str, float | None]:
    """Per DOF the AAN group's mean K_D slope and the ST group's mean F_th slope per session."""
    per: dict[tuple[str, str], list[float]] = {}
    for entry in definition["patients"]:
        group = entry["group"]
        key = "controller_kd" if group == "aan" else "controller_f_th"
        series: dict[str, tuple[list[float], list[float]]] = {d: ([], []) for d in dofs}
        for info in store.list_sessions(entry["code"]):
            if str(info.status) != "completed":
                continue
            detail = store.get_session(info.id, kinds=("training",))
            number = float(detail.manifest.get("session_number") or 0)
            for dof in dofs:
                vals = [float(t.summary[key]) for t in detail.trials
                        if t.dof == dof and (t.summary or {}).get(key) is not None]  # fmt: skip
                if vals:
                    series[dof][0].append(number)
                    series[dof][1].append(float(np.mean(vals)))
        for dof, (x, y) in series.items():
            slope = _slope(x, y)
            if math.isfinite(slope):
                per.setdefault((group, dof), []).append(slope)
    out: dict[str, float | None] = {}
    for dof in dofs:
        kd = per.get(("aan", dof), [])
        f_th = per.get(("st", dof), [])
        out[f"kd_trend:{dof}"] = float(np.mean(kd)) if kd else None
        out[f"f_th_trend:{dof}"] = float(np.mean(f_th)) if f_th else None
    return out


def analyse_trial(store: Store, trial_id: int) -> dict[str, Any]:
    """The replication's outcomes (see the module's docstring) from its trial in ``store``."""
    info = store.get_trial(trial_id)
    definition = info.definition
    design = TrialDesign.from_dict(definition["config"])
    codes = [e["code"] for e in definition["patients"]]
    pats = definition["patients"]
    return {
        "seed": design.seed,
        "enrolled": {g: sum(1 for e in pats if e["group"] == g) for g in ("aan", "st")},
        "completed": {
            g: sum(1 for e in pats if e["group"] == g and e["status"] == "completed")
            for g in ("aan", "st")
        },
        "arat": _arat(store, definition),
        "interaction_p": _interactions(store, codes, design.dofs),
        "controller": _controller_trends(store, definition, design.dofs),
    }


def run_replication(
    design: Mapping[str, Any], keep_sessions: bool = False, folder: str | None = None
) -> dict[str, Any]:
    """Run and analyse one replication of ``design`` (a :meth:`TrialDesign.to_dict`); return
    ``{"result": ..., "bundle": ... or None}``. Runs in whatever process calls it (a Dask
    worker, or the client for an in-process study); the trial's store is a temporary SQLite
    file under ``folder`` (default: the system's temporary folder), removed afterwards."""
    spec = TrialDesign.from_dict(design)
    started = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix="asneeded-rep-", dir=folder)
    try:
        with Store(Path(tmp) / "replication.db") as store:
            trial_id = run_trial(store, spec, workers=0)
            result = analyse_trial(store, trial_id)
            bundle = store.export_trial(trial_id) if keep_sessions else None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result["elapsed_s"] = round(time.perf_counter() - started, 3)
    return {"result": result, "bundle": bundle}
