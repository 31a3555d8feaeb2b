"""Studies of many replications from the command line: ``asneeded trial power``, ``asneeded
sweep`` and ``asneeded study list | show | resume`` (docs/scale.md).

Every long run shows its progress (tasks done of all, the time left, the cluster's workers) and
the Dask dashboard's address when the cluster serves one. Ctrl-C or SIGTERM stops it: the
results stored so far are kept (each task's in one transaction) and the command that continues
is printed; the exit status is 128 + the signal's number. A task that fails ends the run with
status 1 and its message; the study is kept, marked failed, and can be resumed.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from asneeded.apps.cli.options import id_argument
from asneeded.apps.cli.session import open_store
from asneeded.session.errors import SessionAbortedError, StopRequest
from asneeded.store import Store

if TYPE_CHECKING:
    from asneeded.study.scale import Executor

console = Console()
err = Console(stderr=True)

STORE_HELP = "Store: a SQLite file or a database URL (default: the user's data folder)."
SCHEDULER_HELP = (
    "Address of an existing Dask scheduler (tcp://HOST:PORT); default: a local cluster of "
    "--workers processes on this machine."
)
WORKERS_HELP = "Worker processes of the local cluster (default: this machine's cores; 0: no Dask)."


def scheduler_option() -> Any:
    return typer.Option(None, "--scheduler", metavar="ADDRESS", help=SCHEDULER_HELP)


def workers_option() -> Any:
    return typer.Option(None, "--workers", min=0, max=512, help=WORKERS_HELP)


def _resume_hint(study_id: int, store: str | None) -> str:
    return f"asneeded study resume {study_id}" + (f" --store {store}" if store else "")


def run_study(db: Store, study_id: int, executor: Executor, store: str | None) -> None:
    """Run (or continue) a study on ``executor`` (made, and so checked, before the study was
    stored) under a progress bar; signals stop it (exit 128 + signal)."""
    from asneeded.apps.cli.trial import _stop_on_signals
    from asneeded.study.scale import StudyError
    from asneeded.study.studies import continue_study

    stop, got = StopRequest(), []
    started = time.monotonic()
    scheduler = executor.scheduler
    try:
        with _stop_on_signals(stop, got), executor:
            where = scheduler or f"a local cluster of {executor.workers} workers"
            if executor.in_process:
                where = "this process"
            err.print(f"study {study_id}: running on {where}", highlight=False)
            if executor.dashboard_link:
                err.print(f"Dask dashboard: {executor.dashboard_link}", highlight=False)
            with Progress(
                TextColumn(f"study {study_id}"), BarColumn(),
                TextColumn("{task.completed:.0f}/{task.total:.0f} tasks"),
                TextColumn("{task.fields[workers]} workers"), TimeElapsedColumn(),
                TimeRemainingColumn(), console=err, transient=True,
            ) as progress:  # fmt: skip
                task = progress.add_task("", total=1, workers="?")

                def told(done: int, total: int, n_workers: int) -> None:
                    progress.update(task, completed=done, total=total, workers=n_workers)

                continue_study(db, study_id, executor, on_progress=told, stop=stop)
    except (SessionAbortedError, KeyboardInterrupt):
        info = db.get_study(study_id)
        err.print(
            f"study {study_id} stopped with {info.done} tasks stored; continue with: "
            + _resume_hint(study_id, store),
            highlight=False,
        )
        code = int(signal.Signals[got[0]]) if got else int(signal.SIGINT)
        raise typer.Exit(128 + code) from None
    except StudyError as exc:
        if db.get_study(study_id).status == "running":  # the cluster failed before any task
            db.update_study(study_id, "failed")
        err.print(
            f"error: {exc}. The study is kept (status failed); after fixing the cause continue "
            "with: " + _resume_hint(study_id, store),
            highlight=False,
            markup=False,
        )
        raise typer.Exit(1) from None
    info = db.get_study(study_id)
    console.print(
        f"study {study_id}: {info.done} tasks in {time.monotonic() - started:.0f} s of wall time",
        highlight=False,
    )


def print_outputs(db: Store, study_id: int, out: Path | None) -> None:
    """The study's summary table on the terminal, and its files in ``out`` when given."""
    from asneeded.study.studies import write_outputs

    info = db.get_study(study_id)
    results = db.study_results(study_id)
    if not results:
        console.print(f"study {study_id} has no stored result yet", highlight=False)
        return
    if info.kind == "power":
        from asneeded.study.power import power_table

        table = power_table(results)
        rec = info.spec["design"]["recovery"]["hypothesis"]
        what = "type-I error rate" if rec == "equal" else "power"
        t = Table("n/group", "outcome", "p<0.05", "tested", what, "95 % CI", "holds 5 %",
                  title=f"study {study_id}: {what}, recovery {rec}")  # fmt: skip
        for r in table.to_dict(orient="records"):
            t.add_row(
                str(r["patients_per_group"]), r["outcome"], str(r["significant"]),
                str(r["tested"]), f"{r['power']:.3f}", f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]",
                "yes" if r["ci_holds_5pct"] else "no",
            )  # fmt: skip
        console.print(t)
    else:
        from asneeded.study.sweep import sweep_table

        table = sweep_table(info.spec, results)
        names = list(info.spec["parameters"])
        cols = ["arat_change_aan", "arat_change_st", "arat_difference"]
        cols += [c for c in table.columns if str(c).startswith("kd_trend:")]
        means = table.groupby(names)[cols].mean().reset_index()
        t = Table(*names, *cols, title=f"study {study_id}: sweep, means over replications")
        for r in means.to_dict(orient="records"):
            t.add_row(*[f"{r[c]:.4g}" for c in [*names, *cols]])
        console.print(t)
    if out is not None:
        for path in write_outputs(db, study_id, out):
            console.print(f"wrote {path}", highlight=False)


# -- asneeded study list | show | resume ----------------------------------------------------


def study_list(store: str | None = typer.Option(None, help=STORE_HELP)) -> None:
    """The studies of a store (power analyses, sweeps) and how far each got."""
    from asneeded.study.studies import study_tasks

    with open_store(store, create=False) as db:
        studies = db.list_studies()
        if not studies:
            console.print("no studies in this store")
            return
        t = Table("id", "kind", "status", "tasks done", "created (UTC)")
        for s in studies:
            total = len(study_tasks(s.kind, s.spec))
            t.add_row(str(s.id), s.kind, s.status, f"{s.done}/{total}",
                      s.created_at.strftime("%Y-%m-%d %H:%M"))  # fmt: skip
        console.print(t)


def study_show(
    study_id: int = id_argument("The study's id (asneeded study list)."),
    store: str | None = typer.Option(None, help=STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write its tables and figures here."),
) -> None:
    """A study's results so far: the power table or the sweep's means."""
    from asneeded.apps.cli.paths import output_folder

    if out is not None:
        out = output_folder(out, "--out")
    with open_store(store, create=False) as db:
        print_outputs(db, study_id, out)


def study_resume(
    study_id: int = id_argument("The study's id (asneeded study list)."),
    scheduler: str | None = scheduler_option(),
    workers: int | None = workers_option(),
    store: str | None = typer.Option(None, help=STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write its tables and figures here."),
) -> None:
    """Continue a stopped, killed or failed study with the tasks that have no stored result."""
    from asneeded.apps.cli.paths import output_folder

    if out is not None:
        out = output_folder(out, "--out")
    with open_store(store, create=False) as db:
        info = db.get_study(study_id)
        if info.status == "completed":
            console.print(f"study {study_id} is complete: nothing to do", highlight=False)
        else:
            from asneeded.study.scale import Executor

            run_study(db, study_id, Executor(scheduler=scheduler, workers=workers), store)
        print_outputs(db, study_id, out)


# -- asneeded sweep ---------------------------------------------------------------------------


def sweep_command(
    spec_file: Path = typer.Argument(..., metavar="SPEC.toml", help="The sweep (docs/scale.md)."),
    scheduler: str | None = scheduler_option(),
    workers: int | None = workers_option(),
    store: str | None = typer.Option(None, help=STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write sweep.csv and the heatmaps here."),
) -> None:
    """A grid or random search over named controller and population parameters: each point a
    set of replicated trials; a tidy table and heatmaps (docs/scale.md, "Sweeps")."""
    from asneeded.apps.cli.paths import input_file, output_folder
    from asneeded.study.studies import start_study
    from asneeded.study.sweep import load_sweep

    spec_file = input_file(spec_file, "SPEC.toml")
    if out is not None:
        out = output_folder(out, "--out")
    from asneeded.study.scale import Executor

    spec = load_sweep(spec_file)
    executor = Executor(scheduler=scheduler, workers=workers)
    with open_store(store) as db:
        study_id = start_study(db, "sweep", spec)
        run_study(db, study_id, executor, store)
        print_outputs(db, study_id, out)
