"""``asneeded trial run | resume | show | list``: virtual clinical trials (docs/trial.md).

``run`` draws and enrols a cohort, assigns the groups, runs every session of every patient
(the patients of a group as one batch) and the clinical visits, all in the store under a trial
id; ``resume`` continues a trial that was stopped or killed, from what the store holds (each
session is stored whole or not at all, so none is lost or duplicated); ``show`` prints a
trial's flow and balance; ``list`` the trials of a store.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from asneeded.apps.cli.options import id_argument, seed_option
from asneeded.apps.cli.paths import output_folder
from asneeded.apps.cli.session import Dof, open_store, parse_recovery
from asneeded.apps.cli.trial_plan import plan_command
from asneeded.models.population import population_names
from asneeded.session.errors import StopRequest
from asneeded.store import Store

trial_app = typer.Typer(
    help="Virtual clinical trials: a drawn cohort, two groups, every session and visit stored.",
    no_args_is_help=True,
)
console = Console()
err = Console(stderr=True)

_STORE_HELP = "Store: a SQLite file or a database URL (default: the user's data folder)."


@contextmanager
def _stop_on_signals(stop: StopRequest, got: list[str]) -> Iterator[None]:
    """Ctrl-C and SIGTERM ask the trial to stop after the movement in progress: the sessions
    stored so far are kept whole, the one in progress is not stored (resume runs it again)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        got.append(signal.Signals(signum).name)
        stop.request(got[-1])

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_with_progress(db: Store, work: Any, label: str) -> None:
    """Run ``work(on_progress, stop)`` under a progress bar of patient-sessions; a signal stops
    it (exit 128 + signal, with the command that continues)."""
    from asneeded.session.errors import SessionAbortedError

    stop, got = StopRequest(), []
    started = time.monotonic()
    with (
        _stop_on_signals(stop, got),
        Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[done]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=True,
        ) as progress,
    ):
        task = progress.add_task(label, total=1.0, done="")

        def told(done: float, total: float, what: str) -> None:
            progress.update(
                task, completed=done, total=total,
                done=f"{done:.1f}/{total:.0f} patient-sessions ({what})",
            )  # fmt: skip

        try:
            work(told, stop)
        except SessionAbortedError:
            if not got:
                raise
            raise typer.Exit(128 + int(signal.Signals[got[0]])) from None
    console.print(f"done in {time.monotonic() - started:.0f} s of wall time", highlight=False)


def _summary_table(definition: dict[str, Any], db: Store) -> Table:
    pats = definition["patients"]
    t = Table("", "AAN", "ST", title=f"trial {definition['id']}: flow")
    for label, pick in (
        ("enrolled and assigned", lambda e: True),
        ("dropped out during therapy", lambda e: e["status"] == "dropped"),
        ("completed therapy", lambda e: e["status"] == "completed"),
        ("missed a follow-up visit", lambda e: bool(e["missed_visits"])),
    ):
        row = [str(sum(1 for e in pats if e["group"] == g and pick(e))) for g in ("aan", "st")]
        t.add_row(label, *row)
    done = {g: sum(len(db.list_sessions(e["code"])) for e in pats if e["group"] == g)
            for g in ("aan", "st")}  # fmt: skip
    t.add_row("sessions stored", str(done["aan"]), str(done["st"]))
    return t


def _print_trial(db: Store, trial_id: int) -> None:
    info = db.get_trial(trial_id)
    d = info.definition
    console.print(_summary_table(d, db))
    b = d.get("balance", {})
    if b:
        console.print(
            f"balance: ΔARAT {b['delta_arat']:.1f} points, Δage {b['delta_age_y']:.1f} y, "
            f"better balanced than {b['percentile']:.0f} % of all assignments "
            "(paper: 1.8, 1.6 y, 76 %)",
            highlight=False,
        )
    rec = d.get("recovery", {})
    console.print(
        f"status {info.status}; recovery hypothesis {rec.get('hypothesis', '?')}: "
        f"{rec.get('says', '')}",
        highlight=False,
    )


trial_app.command("plan")(plan_command)


@trial_app.command("run")
def run(
    design: str = typer.Option("frullo", help="Study design (frullo: Frullo et al., AAN vs ST)."),
    population: str = typer.Option(
        "frullo-isci", help=f"Virtual population ({', '.join(population_names())})."
    ),
    patients: int = typer.Option(17, min=2, max=200, help="Patients enrolled."),
    sessions: int = typer.Option(10, min=1, max=100, help="Therapy sessions per patient."),
    minutes: float = typer.Option(90.0, help="Each session's budget, minutes (10-240)."),
    dof: Dof = typer.Option(Dof.all, help="Which DOF to train, or all four."),
    recovery: str | None = typer.Option(
        None,
        "--recovery",
        metavar="NAME[:KEY=VALUE,...]",
        help="What drives the virtual patients' recovery (default work: favours AAN by "
        "construction; equal: both groups recover alike; docs/recovery.md).",
    ),
    seed: int = seed_option("Seed of the trial: cohort, assignment, drop-outs (0 to 2**32-1)."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write the trial report into this folder."),
) -> None:
    """Run a virtual clinical trial to its end and store it under a new trial id."""
    from asneeded.models.joint_patient import DOFS
    from asneeded.study.frullo_trial import TrialDesign, run_trial

    if out is not None:
        out = output_folder(out, "--out")
    dofs = DOFS if dof == Dof.all else (dof.value,)
    spec = TrialDesign(
        design=design, population=population, patients=patients, sessions=sessions,
        minutes=minutes, dofs=tuple(dofs), recovery=parse_recovery(recovery), seed=seed,
    )  # fmt: skip
    with open_store(store) as db:
        ids: list[int] = []

        def work(told: Any, stop: StopRequest) -> None:
            run_trial(db, spec, on_progress=told, stop=stop, on_created=ids.append)

        try:
            _run_with_progress(db, work, f"trial ({spec.patients} patients)")
        except typer.Exit:
            if ids:
                err.print(
                    f"trial {ids[0]} stopped; every session stored so far is kept whole. "
                    f"Continue with: asneeded trial resume {ids[0]}"
                    + (f" --store {store}" if store else ""),
                    highlight=False,
                )
            raise
        _print_trial(db, ids[0])
        if out is not None:
            _report(db, ids[0], out)


@trial_app.command("resume")
def resume(
    trial_id: int = id_argument("The trial's id (asneeded trial list)."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write the trial report into this folder."),
) -> None:
    """Continue a stopped or killed trial where the store says; finished ones are left as they
    are."""
    from asneeded.study.frullo_trial import resume_trial

    if out is not None:
        out = output_folder(out, "--out")
    with open_store(store, create=False) as db:
        info = db.get_trial(trial_id)
        if info.status == "completed":
            console.print(f"trial {trial_id} is complete: nothing to do", highlight=False)
        else:

            def work(told: Any, stop: StopRequest) -> None:
                resume_trial(db, trial_id, on_progress=told, stop=stop)

            try:
                _run_with_progress(db, work, f"trial {trial_id}")
            except typer.Exit:
                err.print(
                    f"trial {trial_id} stopped again; continue with: asneeded trial resume "
                    f"{trial_id}" + (f" --store {store}" if store else ""),
                    highlight=False,
                )
                raise
        _print_trial(db, trial_id)
        if out is not None:
            _report(db, trial_id, out)


def _report(db: Store, trial_id: int, out: Path) -> None:
    from asneeded.apps.trial_report import trial_report

    path = trial_report(db, db.get_trial(trial_id).definition, out)
    console.print(f"report: {path}", highlight=False)


@trial_app.command("show")
def show(
    trial_id: int = id_argument("The trial's id (asneeded trial list)."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="The trial's definition as JSON."),
) -> None:
    """Print a trial's flow (enrolled, dropped, completed, sessions stored) and its balance."""
    with open_store(store, create=False) as db:
        if as_json:
            info = db.get_trial(trial_id)
            typer.echo(json.dumps({"id": info.id, "status": info.status, **info.definition}))
            return
        _print_trial(db, trial_id)


@trial_app.command("list")
def list_trials(store: str | None = typer.Option(None, help=_STORE_HELP)) -> None:
    """The virtual trials of a store."""
    with open_store(store, create=False) as db:
        trials = db.list_trials()
        if not trials:
            console.print("no virtual trials in this store")
            return
        t = Table("id", "design", "status", "patients", "sessions", "recovery", "created (UTC)")
        for tr in trials:
            d = tr.definition
            t.add_row(
                str(tr.id), tr.design, tr.status, str(len(d.get("patients", []))),
                str(d.get("sessions", "")), str(d.get("recovery", {}).get("hypothesis", "")),
                tr.created_at.strftime("%Y-%m-%d %H:%M"),
            )  # fmt: skip
        console.print(t)


@trial_app.command("null-check")
def null_check_cmd(
    replications: int = typer.Option(50, min=1, max=10_000, help="Reduced trials to run."),
    seed: int = seed_option("Seed of the first replication (the next ones count up)."),
    as_json: bool = typer.Option(False, "--json", help="The rates and every p as JSON."),
) -> None:
    """The null check: reduced trials (8 patients, 4 sessions of 10 min, elbow) under --recovery
    equal; the share whose group x session interaction is significant (p < 0.05) per metric,
    with its exact binomial 95 % CI (docs/trial.md, "Null check")."""
    from asneeded.study.null_check import NULL_DESIGN, null_check

    started = time.monotonic()
    with Progress(
        TextColumn("null check"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f}"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=err, transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task("", total=replications)
        result = null_check(
            replications, first_seed=seed,
            on_replication=lambda done, total: progress.update(task, completed=done),
        )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
        return
    d = NULL_DESIGN
    t = Table(
        "metric", "significant", "replications", "rate", "95 % CI", "consistent with 5 %",
        title=f"null check: {d.patients} patients x {d.sessions} sessions x {d.minutes:g} min "
        f"({', '.join(d.dofs)}), recovery {d.recovery.name}, "
        f"seeds {seed}-{seed + replications - 1}",
    )  # fmt: skip
    for r in result.rates().to_dict(orient="records"):
        t.add_row(
            r["metric"], str(r["significant"]), str(r["replications"]), f"{r['rate']:.3f}",
            f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]",
            "yes" if r["consistent_with_5pct"] else "NO",
        )  # fmt: skip
    console.print(t)
    console.print(f"{time.monotonic() - started:.0f} s of wall time", highlight=False)


def _sizes(text: str) -> list[int]:
    from asneeded._validation import ParameterError

    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ParameterError(
            f"--patients-per-group takes whole numbers separated by commas (e.g. 8,16,32), got "
            f"{text!r}"
        ) from None
    return sizes


@trial_app.command("power")
def power_cmd(
    patients_per_group: str = typer.Option(
        "8,16,32", "--patients-per-group", metavar="N,N,...",
        help="Cohort sizes: patients enrolled per group (2 to 100 each).",
    ),
    replications: int = typer.Option(100, min=1, max=100_000, help="Trials per cohort size."),
    recovery: str | None = typer.Option(
        None, "--recovery", metavar="NAME[:KEY=VALUE,...]",
        help="Recovery hypothesis (default work; equal: the type-I error rate).",
    ),
    population: str = typer.Option(
        "frullo-isci", help=f"Virtual population ({', '.join(population_names())})."
    ),
    sessions: int = typer.Option(4, min=1, max=100, help="Therapy sessions per patient."),
    minutes: float = typer.Option(10.0, help="Each session's budget, minutes (10-240)."),
    dof: Dof = typer.Option(Dof.elbow, help="Which DOF to train, or all four."),
    seed: int = seed_option("Seed of the first replication (the next ones count up)."),
    keep_sessions: bool = typer.Option(
        False, "--keep-sessions", help="Store every replication's sessions too (about 20 MB each "
        "with the evaluation movements' ticks)."
    ),
    scheduler: str | None = typer.Option(None, "--scheduler", metavar="ADDRESS",
                                         help="Address of an existing Dask scheduler "
                                         "(tcp://HOST:PORT); default: a local cluster."),
    workers: int | None = typer.Option(None, "--workers", min=0, max=512,
                                       help="Worker processes of the local cluster (default: "
                                       "the cores; 0: in this process, no Dask)."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write power.csv, replications.csv and "
                                    "power.png into this folder."),
) -> None:  # fmt: skip
    """Simulated power of the trial for several cohort sizes (under --recovery equal: its type-I
    error rate): replications of a reduced design by default (4 sessions of 10 min, elbow),
    each outcome's share of p < 0.05 with its exact 95 % CI (docs/scale.md)."""
    from asneeded.apps.cli.studies import print_outputs, run_study
    from asneeded.models.joint_patient import DOFS
    from asneeded.study.frullo_trial import TrialDesign
    from asneeded.study.power import power_spec
    from asneeded.study.scale import Executor
    from asneeded.study.studies import start_study

    if out is not None:
        out = output_folder(out, "--out")
    dofs = DOFS if dof == Dof.all else (dof.value,)
    base = TrialDesign(
        population=population, sessions=sessions, minutes=minutes, dofs=tuple(dofs),
        recovery=parse_recovery(recovery), patients=8, first_st=2, seed=seed,
    )  # fmt: skip
    spec = power_spec(base, _sizes(patients_per_group), replications, first_seed=seed,
                      keep_sessions=keep_sessions)  # fmt: skip
    executor = Executor(scheduler=scheduler, workers=workers)
    with open_store(store) as db:
        study_id = start_study(db, "power", spec)
        run_study(db, study_id, executor, store)
        print_outputs(db, study_id, out)
