"""Parameter sweeps: a grid or a random search over named controller and population parameters.

A sweep is a small TOML file (docs/scale.md, "Sweeps")::

    replications = 10        # trials per point
    seed = 0                 # the first replication's seed (the next ones count up)
    search = "grid"          # every combination; or "random": `points` draws
    # points = 20            # random search only
    # keep_sessions = false  # store every replication's sessions too

    [design]                 # the trial of each replication (TrialDesign's fields)
    patients = 8
    sessions = 4
    minutes = 10
    dofs = ["elbow"]
    recovery = "work"        # NAME[:KEY=VALUE,...] as --recovery

    [parameters]             # grid: a list of values; random: {low, high, log}
    "aan.r_star_scale" = [0.5, 1.0, 2.0]
    "aan.dkd_max_ratio" = [0.1, 0.2, 0.4]

The parameter names (:data:`PARAMETERS` lists the fixed ones):

- ``aan.r_star_scale`` (r* as a multiple of Table 2's), ``aan.dkd_max_ratio`` (ΔK_D,max as a
  share of K_D,in; Table 2 / design.md: 0.2);
- ``st.<rule>``: a number of the ST therapist's rules (the F_th policy: ``st.f_th_share_step``,
  ``st.f_th_init_nm``, ``st.raise_success_min`` ...);
- ``population.<entry>``: a number of the population's table (``population.arat_mean`` ...);
- ``recovery.<parameter>``: a parameter of the recovery hypothesis (``recovery.cap`` ...).

Every replication of every point uses the same seeds (common random numbers: the points differ
in their parameters, not in their patients). A point's task key is ``p<point>-r<replication>``.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from asneeded._validation import ParameterError
from asneeded.control.subject_triggered import STTherapistRules
from asneeded.models.recovery import RecoveryModel
from asneeded.study.frullo_trial import TrialDesign
from asneeded.study.power import MAX_REPLICATIONS, POWER_DESIGN

__all__ = ["PARAMETERS", "apply_point", "load_sweep", "sweep_spec", "sweep_table", "sweep_tasks"]

#: The fixed parameter names and what they are (``st.``, ``population.`` and ``recovery.`` take
#: the names of their tables; see the module's docstring).
PARAMETERS = {
    "aan.r_star_scale": "r* as a multiple of Table 2's value, every DOF",
    "aan.dkd_max_ratio": "ΔK_D,max as a share of the DOF's K_D,in (paper default 0.2)",
}
MAX_POINTS = 10_000
_TOP = {"replications", "seed", "search", "points", "keep_sessions", "design", "parameters"}
_DESIGN_KEYS = {"population", "patients", "sessions", "minutes", "dofs", "recovery", "first_st",
                "dropout_probability", "missed_visit_probability", "late_probability"}  # fmt: skip


def _st_fields() -> set[str]:
    return {f.name for f in fields(STTherapistRules)}


def _recovery_fields() -> set[str]:
    return {f.name for f in fields(RecoveryModel)} - {"name", "completed_only"}


def apply_point(design: TrialDesign, point: Mapping[str, float]) -> TrialDesign:
    """``design`` with the parameters of one sweep point (ParameterError naming a bad one)."""
    aan, st, pop, rec = {}, {}, dict(design.population_overrides), {}
    for name, value in point.items():
        space, _, field = name.partition(".")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"sweep parameter {name}: a number, got {value!r}")
        if name in PARAMETERS:
            aan[field] = float(value)
        elif space == "st" and field in _st_fields():
            st[field] = float(value)
        elif space == "population":
            pop[field] = float(value)  # checked by TrialDesign against the population's table
        elif space == "recovery" and field in _recovery_fields():
            rec[field] = float(value)
        else:
            raise ParameterError(
                f"unknown sweep parameter {name!r}: the parameters are "
                f"{', '.join(PARAMETERS)}, st.<one of {', '.join(sorted(_st_fields()))}>, "
                "population.<a number of the population's table>, recovery.<one of "
                f"{', '.join(sorted(_recovery_fields()))}>"
            )
    return replace(
        design,
        aan_tuning=replace(design.aan_tuning, **aan),
        st_rules=replace(design.st_rules, **st),
        population_overrides=pop,
        recovery=replace(design.recovery, **rec),
    )


def _whole(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ParameterError(
            f"sweep: {name} must be a whole number from {lo} to {hi}, got {value!r}"
        )
    return value


def _design(table: Mapping[str, Any]) -> TrialDesign:
    from asneeded.models.recovery import parse_recovery

    unknown = set(table) - _DESIGN_KEYS
    if unknown:
        raise ParameterError(
            f"sweep [design]: unknown key(s) {', '.join(sorted(unknown))}; the keys are "
            f"{', '.join(sorted(_DESIGN_KEYS))}"
        )
    d = dict(table)
    if "dofs" in d:
        d["dofs"] = tuple(d["dofs"])
    if "minutes" in d:
        d["minutes"] = float(d["minutes"])
    if "recovery" in d:
        d["recovery"] = parse_recovery(str(d["recovery"]))
    base = replace(POWER_DESIGN, **d)
    if "first_st" not in d:
        base = replace(base, first_st=max(1, round(base.patients * 4 / 17)))
    return base


def _points(search: str, params: Mapping[str, Any], n_points: int | None, seed: int) -> list[dict]:
    names = list(params)
    if search == "grid":
        values = []
        for name in names:
            v = params[name]
            if not isinstance(v, list) or not v:
                raise ParameterError(
                    f"sweep parameter {name}: a grid takes a list of values, e.g. [0.5, 1, 2]"
                )
            values.append(v)
        grid = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values)]
        if len(grid) > MAX_POINTS:
            raise ParameterError(f"the grid has {len(grid)} points, more than {MAX_POINTS}")
        return grid
    if search != "random":
        raise ParameterError(f'sweep: search is "grid" or "random", got {search!r}')
    if n_points is None:
        raise ParameterError("sweep: a random search needs points = N")
    n_points = _whole("points", n_points, 1, MAX_POINTS)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    ranges = {}
    for name in names:
        v = params[name]
        if not (
            isinstance(v, dict) and set(v) <= {"low", "high", "log"} and {"low", "high"} <= set(v)
        ):
            raise ParameterError(
                f"sweep parameter {name}: a random search takes {{low = ..., high = ..., "
                "log = true|false}}"
            )
        lo, hi, log = float(v["low"]), float(v["high"]), bool(v.get("log", False))
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or (log and lo <= 0):
            raise ParameterError(f"sweep parameter {name}: need low < high (and low > 0 for log)")
        ranges[name] = (lo, hi, log)
    out = []
    for _ in range(n_points):
        point = {}
        for name, (lo, hi, log) in ranges.items():
            u = float(rng.random())
            point[name] = math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if log \
                else lo + u * (hi - lo)  # fmt: skip
        out.append(point)
    return out


def sweep_spec(data: Mapping[str, Any]) -> dict[str, Any]:
    """A sweep's stored specification from its parsed TOML (validated: every point's design)."""
    unknown = set(data) - _TOP
    if unknown:
        raise ParameterError(
            f"sweep: unknown key(s) {', '.join(sorted(unknown))}; the keys are "
            f"{', '.join(sorted(_TOP))}"
        )
    params = data.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ParameterError("sweep: a [parameters] table with at least one parameter is needed")
    replications = _whole("replications", data.get("replications", 10), 1, MAX_REPLICATIONS)
    seed = _whole("seed", data.get("seed", 0), 0, 2**32 - 1 - replications)
    base = _design(data.get("design", {}))
    points = _points(str(data.get("search", "grid")), params, data.get("points"), seed)
    for point in points:
        apply_point(base, point)  # refused here, not in a worker
    return {
        "design": base.to_dict(),
        "points": points,
        "parameters": list(params),
        "replications": replications,
        "first_seed": seed,
        "keep_sessions": bool(data.get("keep_sessions", False)),
    }


def load_sweep(path: Path) -> dict[str, Any]:
    """Read and validate a sweep file (ParameterError with the file's problem)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path} is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"cannot read the sweep file {path}: {exc}") from None
    return sweep_spec(data)


def sweep_tasks(spec: Mapping[str, Any]) -> dict[str, tuple[Any, ...]]:
    """Task key -> arguments of :func:`~asneeded.study.replication.run_replication`."""
    base = TrialDesign.from_dict(spec["design"])
    keep = bool(spec.get("keep_sessions", False))
    tasks = {}
    for i, point in enumerate(spec["points"]):
        design = apply_point(base, point)
        for r in range(int(spec["replications"])):
            tasks[f"p{i:04d}-r{r:05d}"] = (
                replace(design, seed=int(spec["first_seed"]) + r).to_dict(), keep,
            )  # fmt: skip
    return tasks


def sweep_table(spec: Mapping[str, Any], results: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """The tidy table: one row per replication with its point's parameters and its outcomes
    (ARAT changes in points, the AAN group's K_D trend in N·m·s/rad per session, the ST
    group's F_th trend in N·m per session, the interaction p per metric and DOF)."""
    rows = []
    for key, res in sorted(results.items()):
        p, r = key.split("-")
        point = spec["points"][int(p[1:])]
        arat = res["arat"]
        row = {"point": int(p[1:]), "replication": int(r[1:]), "seed": res["seed"], **point,
               "arat_change_aan": arat["change_aan"], "arat_change_st": arat["change_st"],
               "arat_difference": arat["difference"], "arat_p": arat["p"]}  # fmt: skip
        row.update(res["controller"])
        row.update({f"p_{k}": v for k, v in res["interaction_p"].items()})
        rows.append(row)
    return pd.DataFrame(rows).astype({"point": int, "replication": int})


def sweep_heatmaps(table: pd.DataFrame, spec: Mapping[str, Any], out: Path) -> list[Path]:
    """Per response (ARAT change of each group and their difference, the AAN's K_D trend per
    DOF), the mean over replications against the first two parameters; saved as PNGs. A
    one-parameter sweep gets line plots instead."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    names = list(spec["parameters"])
    responses = ["arat_change_aan", "arat_change_st", "arat_difference"]
    responses += [c for c in table.columns if str(c).startswith("kd_trend:")]
    paths = []
    means = table.groupby(names)[responses].mean(numeric_only=False).reset_index()
    for resp in responses:
        fig, ax = plt.subplots(figsize=(5.6, 4.4), constrained_layout=True)
        values = means[resp].astype(float)
        if len(names) >= 2 and spec.get("points") and _is_grid(spec):
            grid = means.pivot_table(index=names[1], columns=names[0], values=resp,
                                     aggfunc="mean")  # fmt: skip
            im = ax.imshow(grid.to_numpy(float), origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(grid.shape[1]), [f"{v:g}" for v in grid.columns])
            ax.set_yticks(range(grid.shape[0]), [f"{v:g}" for v in grid.index])
            for (i, j), v in np.ndenumerate(grid.to_numpy(float)):
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", color="w", fontsize=8)
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
            fig.colorbar(im, ax=ax, label=resp)
        elif len(names) >= 2:
            sc = ax.scatter(means[names[0]], means[names[1]], c=values, cmap="viridis", s=60)
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
            fig.colorbar(sc, ax=ax, label=resp)
        else:
            part = means.sort_values(names[0])
            ax.plot(part[names[0]], part[resp].astype(float), marker="o")
            ax.set_xlabel(names[0])
            ax.set_ylabel(resp)
        ax.set_title(f"{resp}: mean of {spec['replications']} replications", fontsize=9)
        path = out / f"sweep-{resp.replace(':', '-')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _is_grid(spec: Mapping[str, Any]) -> bool:
    names = list(spec["parameters"])
    combos = {tuple(p[n] for n in names) for p in spec["points"]}
    sizes = [len({p[n] for p in spec["points"]}) for n in names]
    return len(combos) == int(np.prod(sizes))
