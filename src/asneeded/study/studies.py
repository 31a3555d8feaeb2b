"""Studies of many replications, stored: start one, continue one, write its tables and figures.

A study's kind (``power``, ``sweep``) names what makes its tasks from its stored specification
(:func:`~asneeded.study.power.power_tasks`, :func:`~asneeded.study.sweep.sweep_tasks`) and what
its outputs are; where the tasks run is the :class:`~asneeded.study.scale.Executor`'s business.
Tasks are deterministic functions of the specification, so a stopped study is continued by
running the tasks with no stored result (:func:`continue_study`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from asneeded._validation import ParameterError
from asneeded.session.errors import StopRequest
from asneeded.store import Store
from asneeded.study.replication import run_replication
from asneeded.study.scale import Executor, Progress, run_tasks

__all__ = ["KINDS", "continue_study", "start_study", "study_tasks", "write_outputs"]

KINDS = ("power", "sweep")


def study_tasks(kind: str, spec: Mapping[str, Any]) -> dict[str, tuple[Any, ...]]:
    """The tasks of a study of ``kind``: key -> arguments of ``run_replication``."""
    if kind == "power":
        from asneeded.study.power import power_tasks

        return power_tasks(spec)
    if kind == "sweep":
        from asneeded.study.sweep import sweep_tasks

        return sweep_tasks(spec)
    raise ParameterError(f"unknown study kind {kind!r}; the kinds are {', '.join(KINDS)}")


def start_study(store: Store, kind: str, spec: Mapping[str, Any]) -> int:
    """Store a new study (its tasks are checked to be makeable first); return its id."""
    study_tasks(kind, spec)
    return store.create_study(kind, spec)


def continue_study(
    store: Store,
    study_id: int,
    executor: Executor,
    *,
    on_progress: Progress | None = None,
    stop: StopRequest | None = None,
) -> None:
    """Run the study's tasks that have no stored result (all of them for a new study)."""
    info = store.get_study(study_id)
    tasks = study_tasks(info.kind, info.spec)
    run_tasks(store, study_id, tasks, run_replication, executor, on_progress=on_progress,
              stop=stop)  # fmt: skip


def write_outputs(store: Store, study_id: int, out: Path) -> list[Path]:
    """The study's tables (CSV) and figures (PNG) from its stored results, into ``out``."""
    info = store.get_study(study_id)
    results = store.study_results(study_id)
    if not results:
        raise ParameterError(f"study {study_id} has no stored result yet")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    (out / "study.json").write_text(
        json.dumps({"id": info.id, "kind": info.kind, "status": info.status,
                    "done": info.done, "spec": info.spec}, indent=1),
        encoding="utf-8",
    )  # fmt: skip
    paths.append(out / "study.json")
    if info.kind == "power":
        from asneeded.study.power import power_figure, power_table, replication_table

        table = power_table(results)
        table.to_csv(out / "power.csv", index=False)
        replication_table(results).to_csv(out / "replications.csv", index=False)
        rec = info.spec["design"]["recovery"]["hypothesis"]
        d = info.spec["design"]
        title = (f"study {study_id}: recovery {rec}, {d['sessions']} sessions x "
                 f"{d['minutes']:g} min ({', '.join(d['dofs'])}), "
                 f"{info.spec['replications']} replications per size")  # fmt: skip
        paths += [out / "power.csv", out / "replications.csv",
                  power_figure(table, out / "power.png", title)]  # fmt: skip
    else:
        from asneeded.study.sweep import sweep_heatmaps, sweep_table

        table = sweep_table(info.spec, results)
        table.to_csv(out / "sweep.csv", index=False)
        paths.append(out / "sweep.csv")
        paths += sweep_heatmaps(table, info.spec, out)
    return paths
