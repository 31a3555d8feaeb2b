"""``asneeded session`` / ``asneeded sessions``: run virtual therapy sessions and look at them."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from asneeded._validation import ParameterError
from asneeded.apps.cli.options import id_argument
from asneeded.apps.cli.paths import output_folder
from asneeded.models.delgado_subjects import subject_names
from asneeded.models.joint_presets import preset_names
from asneeded.models.recovery import RECOVERY_HYPOTHESES, RecoveryModel
from asneeded.models.recovery import parse_recovery as _parse_recovery
from asneeded.session.errors import SessionAbortedError, StopRequest
from asneeded.session.protocols import DOFS, MAX_SESSION_MINUTES, ProtocolParams
from asneeded.session.therapy import MAX_SEED, SessionReport, TherapyConfig, run_programme
from asneeded.store import Store

session_app = typer.Typer(
    help="Run a virtual therapy programme, or show one session.", no_args_is_help=True
)
sessions_app = typer.Typer(help="List recorded sessions.", no_args_is_help=True)
console = Console()
err = Console(stderr=True)

Controller = StrEnum("Controller", {"aan": "aan", "st": "st", "fsr": "fsr"})
_DEVICE_HELP = (
    "mahi-exo-ii (simulated, aan/st), elbow-exo (simulated, fsr), emulator (the MAHI joint "
    "behind a pseudo-terminal, in real time) or serial:PATH (a microcontroller)."
)
Dof = StrEnum("Dof", {d.replace("-", "_"): d for d in (*DOFS, "all")})


def _data_folder(create: bool = True) -> Path:
    """The user's data folder for asneeded (XDG_DATA_HOME); made when ``create``."""
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    folder = base / "asneeded"
    if create:
        folder.mkdir(parents=True, exist_ok=True)
    return folder


def default_store(create: bool = True) -> str:
    """ASNEEDED_STORE, else asneeded.db in the user's data folder (XDG_DATA_HOME; the folder is
    made when ``create``)."""
    return os.environ.get("ASNEEDED_STORE") or str(_data_folder(create) / "asneeded.db")


def open_store(store: str | None, ticks_dir: str | None = None, *, create: bool = True) -> Store:
    """The store of ``--store`` (default: :func:`default_store`). A database that is not a
    SQLite file (a PostgreSQL URL) keeps its tick files in ``--ticks-dir``, else
    ASNEEDED_TICKS_DIR, else ``ticks`` in the user's data folder.

    Commands that only read pass ``create=False``: then nothing is created (no folder, no file,
    no table), and a missing store or a database that is not an asneeded store is a StoreError.
    """
    where = store or default_store(create)
    if ticks_dir is None and "://" in where and not where.startswith("sqlite"):
        ticks_dir = os.environ.get("ASNEEDED_TICKS_DIR") or str(_data_folder(create) / "ticks")
    return Store(where, ticks_dir=ticks_dir, create=create)


_STORE_HELP = "Store path or URL (default: ASNEEDED_STORE or the user data folder)."
_TICKS_HELP = "Tick-file folder of a PostgreSQL store (default: ASNEEDED_TICKS_DIR or data folder)."


def _fmt(v: float, spec: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def session_label(session_id: int, patient: str, number: int | None) -> str:
    """How every command and report names a session: its store id (what `session show` and
    `report session` take) and the patient's own session number, which differ as soon as the
    store holds two patients, e.g. "session id 2: sub-0003's session 1"."""
    return f"session id {session_id}: {patient}'s session {'?' if number is None else number}"


def session_numbers(db: Store, patient: str | None = None) -> dict[int, int]:
    """Each session's number among its patient's sessions (1 for the first), by store id: the
    number the manifest records (a MAHI Exo-II programme's ``session_number``), else the
    session's place among the patient's stored sessions, oldest first."""
    listed = db.list_sessions(patient)
    return _numbers(listed, {s.id: db.get_session(s.id).manifest for s in listed})


def _numbers(listed: list[Any], manifests: dict[int, dict[str, Any]]) -> dict[int, int]:
    numbers: dict[int, int] = {}
    seen: dict[str, int] = {}
    for s in listed:
        seen[s.patient_code] = seen.get(s.patient_code, 0) + 1
        recorded = manifests[s.id].get("session_number")
        numbers[s.id] = recorded if isinstance(recorded, int) else seen[s.patient_code]
    return numbers


def session_number(db: Store, session_id: int, patient: str) -> int | None:
    """The patient's session number of one stored session (see :func:`session_numbers`)."""
    return session_numbers(db, patient).get(session_id)


#: The per-DOF columns of a session summary, in the terminal and in `session show`.
_DOF_COLUMNS = (
    "DOF",
    "reps",
    "completed",
    "mean K_D\n(N·m·s/°)",
    "final T_end\n(s)",
    "final F_th\n(N·m)",
)


def _timing_line(t: dict[str, float]) -> str:
    """The real-time runner's tick timing of one DOF, for the operator."""
    return (
        f"{int(t['ticks'])} ticks, period p50 {_fmt(t['period_p50_ms'])} ms; lateness p50 "
        f"{_fmt(t['lateness_p50_ms'])} ms, p99 {_fmt(t['lateness_p99_ms'])} ms, p99.9 "
        f"{_fmt(t['lateness_p99_9_ms'])} ms; missed deadlines {int(t['missed'])} "
        f"({_fmt(100 * t['missed_rate'] if t['ticks'] else 0.0)} %)"
    )


def _print_report(rep: SessionReport) -> None:
    title = session_label(rep.session_id, rep.patient_code, rep.number)
    table = Table(*_DOF_COLUMNS, "faults", title=title)
    for d in rep.dofs:
        table.add_row(
            d.dof,
            str(d.repetitions),
            str(d.completed),
            _fmt(d.mean_kd),
            _fmt(d.final_t_end_s),
            _fmt(d.final_f_th_nm),
            str(d.faults),
        )
    console.print(table)


#: The MAHI Exo-II's options and their defaults (the elbow exoskeleton's are in
#: ``apps/cli/exo.py``: EXO_DEFAULTS). An option of the other device is refused, not ignored.
_MAHI_DEFAULTS = {
    "dof": "elbow", "minutes": 90.0, "evaluation_round_trips": 2, "calibration_s": 4.0,
    "evaluation_s": 3.0,
}  # fmt: skip
#: The panels of `session run --help`: what every run takes, each device's own options, the
#: real-time link's, and where the results go.
_COMMON = "Common"
_MAHI = "MAHI Exo-II (--device mahi-exo-ii, emulator or serial:PATH)"
_EXO = "Elbow exoskeleton (--device elbow-exo)"
_REAL = "Real-time device (--device emulator or serial:PATH)"
_OUTPUT = "Output"


def _check_patient_fits(device: str, preset: str | None) -> None:
    """A preset of the other device is named as such, with the option that would run it."""
    if preset is None:
        return
    mahi, exo = preset in preset_names(), preset in subject_names()
    if device == "elbow-exo" and mahi:
        raise ParameterError(
            f"{preset} is a MAHI Exo-II patient preset, not an elbow-exoskeleton subject: drop "
            f"--device elbow-exo to run it on the MAHI Exo-II, or choose a subject of the "
            f"elbow exoskeleton ({', '.join(subject_names())})"
        )
    if device != "elbow-exo" and exo:
        raise ParameterError(
            f"{preset} is a virtual subject of the elbow exoskeleton (Delgado & Yihun), not a "
            f"MAHI Exo-II preset: add --device elbow-exo"
        )
    if not (mahi or exo):
        raise ParameterError(
            f"unknown preset {preset!r}: MAHI Exo-II presets are {', '.join(preset_names())}; "
            f"elbow-exoskeleton subjects (with --device elbow-exo) are "
            f"{', '.join(subject_names())}"
        )


#: Exit status of a session that was aborted (its device lost, a fault that did not clear);
#: a signal's is 128 + its number (130 Ctrl-C, 143 SIGTERM).
EXIT_ABORTED = 3


def _refuse_others(device: str, given: dict[str, Any], allowed: set[str]) -> None:
    """Options that do not apply to ``device`` are refused by name, not silently ignored."""
    extra = [
        "--" + k.replace("_", "-")
        for k, v in given.items()
        if v is not None and v is not False and v != [] and k not in allowed
    ]
    if extra:
        raise ParameterError(f"{', '.join(extra)} do not apply to --device {device}")


@contextlib.contextmanager
def _stop_on_signals(stop: StopRequest, got: list[str]) -> Iterator[None]:
    """Ctrl-C and SIGTERM ask the session to stop (an operator stop: the movement in progress
    fades out and is kept as interrupted, the session is stored as aborted); a second one stops
    at once."""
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


@contextlib.contextmanager
def _aborted_exits(db: Store) -> Iterator[None]:
    """An aborted elbow-exoskeleton session: its reason and what was kept; exit status 3."""
    try:
        yield
    except SessionAbortedError as exc:
        raise typer.Exit(_say_aborted(db, exc, [])) from None


def _say_aborted(db: Store, exc: SessionAbortedError, got: list[str]) -> int:
    """Tell the operator why the session stopped and what was kept; the exit status."""
    sessions = db.list_sessions()
    last = sessions[-1] if sessions else None
    kept = ""
    if last is not None:
        detail = db.get_session(last.id)
        done = sum(1 for t in detail.trials if not t.kind.startswith("interrupted-"))
        cut = len(detail.trials) - done
        number = session_number(db, last.id, last.patient_code)
        label = session_label(last.id, last.patient_code, number)
        kept = f"{label} stored as {detail.status}, {done} completed trial(s) kept" + (
            f", {cut} interrupted movement(s) kept as interrupted" if cut else ""
        )
    err.print(f"[bold red]error:[/] session aborted: {exc.reason}", highlight=False)
    if kept:
        err.print(kept, highlight=False)
    if last is not None and any((db.ticks_dir / f"session-{last.id}").glob(".trial-*.journal")):
        err.print("a movement is left in its journal: run `asneeded store check --repair`")
    name = exc.signal or (got[0] if got else None)
    if name is not None:
        return 128 + int(signal.Signals[name])
    return EXIT_ABORTED


def parse_recovery(text: str | None) -> RecoveryModel:
    """``--recovery NAME[:KEY=VALUE,...]`` as a RecoveryModel
    (:func:`asneeded.models.recovery.parse_recovery`)."""
    return _parse_recovery(text)


def mahi_config(
    controller: str,
    dof: str | None = None,
    minutes: float | None = None,
    evaluation_round_trips: int | None = None,
    calibration_s: float | None = None,
    evaluation_s: float | None = None,
    recovery: str | None = None,
    ticks: bool = True,
) -> TherapyConfig:
    """A MAHI Exo-II session's configuration from the options of ``session run`` (None: the
    default), checked with the CLI's messages (the console's form uses it too)."""
    if controller not in ("aan", "st"):
        raise ParameterError(
            f"--controller must be aan or st on the MAHI Exo-II, got {controller!r}"
        )
    minutes = _MAHI_DEFAULTS["minutes"] if minutes is None else minutes
    dof_name = _MAHI_DEFAULTS["dof"] if dof is None else dof
    if dof_name not in (*DOFS, "all"):
        raise ParameterError(f"--dof must be one of {', '.join((*DOFS, 'all'))}, got {dof_name!r}")
    if isinstance(minutes, bool) or not isinstance(minutes, int | float):
        raise ParameterError(f"--minutes must be a number, got {minutes!r}")
    if not (math.isfinite(minutes) and 0 < minutes <= MAX_SESSION_MINUTES):
        raise ParameterError(
            f"--minutes must be more than 0 and at most {MAX_SESSION_MINUTES:g}, got {minutes:g}"
        )
    given = {"evaluation_round_trips": evaluation_round_trips, "calibration_s": calibration_s,
             "evaluation_s": evaluation_s}  # fmt: skip
    m = {k: _MAHI_DEFAULTS[k] if v is None else v for k, v in given.items()}
    trips = m["evaluation_round_trips"]
    if isinstance(trips, bool) or not isinstance(trips, int) or not 0 <= trips <= 20:
        raise ParameterError(
            f"--evaluation-round-trips must be a whole number from 0 to 20, got {trips!r}"
        )
    for name in ("calibration_s", "evaluation_s"):
        if not (math.isfinite(m[name]) and 0.1 <= m[name] <= 60):
            option = "--" + name.replace("_", "-")
            raise ParameterError(f"{option} must be from 0.1 to 60 s, got {m[name]:g}")
    setup = min(5.0, minutes / 10)
    cfg = TherapyConfig(
        controller=controller,
        dofs=DOFS if dof_name == "all" else (dof_name,),
        protocol=ProtocolParams(
            session_minutes=minutes,
            setup_minutes=setup,
            evaluation_round_trips=m["evaluation_round_trips"],
            calibration_s=m["calibration_s"],
        ),
        evaluation_s=m["evaluation_s"],
        record_ticks=ticks,
        recovery=parse_recovery(recovery),
    )
    return cfg


@session_app.command("run")
def run(
    patient_preset: str | None = typer.Option(
        None,
        "--patient-preset",
        help=f"Virtual patient: a MAHI Exo-II preset ({', '.join(preset_names())}) or, with "
        f"--device elbow-exo, an elbow-exoskeleton subject ({', '.join(subject_names())}).",
        rich_help_panel=_COMMON,
    ),
    patient: str | None = typer.Option(
        None, "--patient", help="A stored patient code instead.", rich_help_panel=_COMMON
    ),
    device: str = typer.Option("mahi-exo-ii", help=_DEVICE_HELP, rich_help_panel=_COMMON),
    controller: Controller | None = typer.Option(
        None,
        help="aan or st (MAHI Exo-II; default aan), fsr (elbow-exo; its only one).",
        rich_help_panel=_COMMON,
    ),
    sessions: int = typer.Option(
        1, min=1, max=1000, help="Number of sessions.", rich_help_panel=_COMMON
    ),
    seed: int = typer.Option(
        0,
        min=0,
        max=MAX_SEED,
        help="Random seed of the virtual patient (0 to 2**32 - 1).",
        rich_help_panel=_COMMON,
    ),
    dof: Dof | None = typer.Option(
        None, help="MAHI Exo-II: which DOF to train, or all four.", rich_help_panel=_MAHI
    ),
    minutes: float | None = typer.Option(
        None,
        help=f"MAHI Exo-II: session budget in minutes (default 90; at most "
        f"{MAX_SESSION_MINUTES:g}; with ~5 min set-up).",
        rich_help_panel=_MAHI,
    ),
    recovery: str | None = typer.Option(
        None,
        "--recovery",
        metavar="NAME[:KEY=VALUE,...]",
        help="MAHI Exo-II: what drives the virtual patient's recovery, one of "
        f"{', '.join(RECOVERY_HYPOTHESES)} (default work: positive voluntary work, which "
        "favours AAN by construction; equal: both controllers' patients recover alike), "
        "optionally with parameters, e.g. equal:movements_per_minute=4 (docs/recovery.md).",
        rich_help_panel=_MAHI,
    ),
    evaluation_round_trips: int | None = typer.Option(
        None,
        "--evaluation-round-trips",
        min=0,
        max=20,
        help="MAHI Exo-II: round trips to each periphery target in the evaluation (default 2).",
        rich_help_panel=_MAHI,
    ),
    calibration_s: float | None = typer.Option(
        None,
        "--calibration-s",
        help="MAHI Exo-II: each calibration movement, s (default 4).",
        rich_help_panel=_MAHI,
    ),
    evaluation_s: float | None = typer.Option(
        None,
        "--evaluation-s",
        help="MAHI Exo-II: each evaluation movement, s (default 3).",
        rich_help_panel=_MAHI,
    ),
    rom: float | None = typer.Option(
        None,
        "--rom",
        help="elbow-exo: range of motion, degrees (0 to ROM; default 60).",
        rich_help_panel=_EXO,
    ),
    speed: float | None = typer.Option(
        None,
        "--speed",
        help="elbow-exo: speed, degrees per second (default 20).",
        rich_help_panel=_EXO,
    ),
    trials: int | None = typer.Option(
        None,
        "--trials",
        min=1,
        help="elbow-exo: attempted repetitions (default 10).",
        rich_help_panel=_EXO,
    ),
    emg: bool | None = typer.Option(
        None,
        "--emg/--no-emg",
        help="elbow-exo: record sEMG and effort (default on).",
        rich_help_panel=_EXO,
    ),
    aan: bool | None = typer.Option(
        None,
        "--aan/--no-aan",
        help="elbow-exo: assist as needed, or carry (default AAN).",
        rich_help_panel=_EXO,
    ),
    dwell: float | None = typer.Option(
        None,
        "--dwell",
        help="elbow-exo: take-over dwell time, s (default 2).",
        rich_help_panel=_EXO,
    ),
    lockstep: bool = typer.Option(
        False,
        "--lockstep",
        help="emulator (or serial:PATH to an emulator in lock step): one tick per command, as "
        "fast as the link allows.",
        rich_help_panel=_REAL,
    ),
    inject: list[str] = typer.Option(
        [],
        "--inject",
        help="emulator: a fault to inject, KIND\\[=VALUE]\\[@WHEN]\\[/SECONDS] (repeatable; see "
        "`asneeded emulate --help`).",
        rich_help_panel=_REAL,
    ),
    store: str | None = typer.Option(None, help=_STORE_HELP, rich_help_panel=_OUTPUT),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP, rich_help_panel=_OUTPUT),
    ticks: bool = typer.Option(
        True, "--ticks/--no-ticks", help="Record every tick.", rich_help_panel=_OUTPUT
    ),
    report: Path | None = typer.Option(
        None,
        "--report",
        help="mahi-exo-ii: write the programme's HTML report into this folder.",
        rich_help_panel=_OUTPUT,
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="elbow-exo: folder for the figures and the trial table.",
        rich_help_panel=_OUTPUT,
    ),
) -> None:
    """Run a virtual therapy programme (MAHI Exo-II) or an elbow-exoskeleton session; record it.

    A session that cannot go on (its device lost, a fault that does not clear) is stored as
    aborted and exits with status 3; Ctrl-C or SIGTERM stop it the same way (status 130, 143).
    """
    if (patient_preset is None) == (patient is None):
        raise ParameterError("give exactly one of --patient-preset NAME or --patient CODE")
    if device not in ("mahi-exo-ii", "elbow-exo", "emulator") and not device.startswith("serial:"):
        raise ParameterError(f"unknown --device {device!r}: {_DEVICE_HELP}")
    _check_patient_fits(device, patient_preset)
    if controller is None:  # each device's own default
        controller = Controller.fsr if device == "elbow-exo" else Controller.aan
    if (device == "elbow-exo") != (controller == Controller.fsr):
        raise ParameterError(
            "the fsr controller runs on --device elbow-exo, and the elbow exoskeleton only with "
            "--controller fsr (aan and st are the MAHI Exo-II's)"
        )
    # where it will write, checked before any work (a bad folder is a one-line error)
    if out is not None:
        out = output_folder(out, "--out")
    if report is not None:
        report = output_folder(report, "--report")
    exo_given = {"rom": rom, "speed": speed, "trials": trials, "emg": emg, "aan": aan,
                 "dwell": dwell, "out": out}  # fmt: skip
    mahi_given = {
        "dof": dof, "minutes": minutes, "report": report,
        "evaluation_round_trips": evaluation_round_trips, "calibration_s": calibration_s,
        "evaluation_s": evaluation_s, "recovery": recovery,
    }  # fmt: skip
    link_given = {"lockstep": lockstep, "inject": inject}
    if device == "elbow-exo":
        _refuse_others(device, {**mahi_given, **link_given}, set())
        from asneeded.apps.cli.exo import run_exo

        with open_store(store, ticks_dir) as db, _aborted_exits(db):
            run_exo(
                db,
                patient_preset=patient_preset,
                patient=patient,
                sessions=sessions,
                seed=seed,
                ticks=ticks,
                rom_deg=rom,
                speed_deg_s=speed,
                trials=trials,
                emg=emg,
                aan=aan,
                dwell_s=dwell,
                out=out,
                console=console,
            )
        console.print(f"store: {db.location}")
        return
    real = device == "emulator" or device.startswith("serial:")
    _refuse_others(device, {**exo_given, **(link_given if not real else {})}, set())
    if device.startswith("serial:") and inject:
        raise ParameterError(
            "--inject is the built-in emulator's (--device emulator); an emulator behind "
            "serial:PATH takes its own --inject or stdin commands"
        )
    cfg = mahi_config(
        controller.value, dof.value if dof is not None else None, minutes,
        evaluation_round_trips, calibration_s, evaluation_s, recovery, ticks,
    )  # fmt: skip
    if real and cfg.recovery != RecoveryModel():
        raise ParameterError(
            f"--recovery {cfg.recovery.name} needs the simulated MAHI Exo-II (--device "
            "mahi-exo-ii): a device's virtual patient recovers by its own model (work)"
        )
    factory, realtime = None, None
    if real:
        from asneeded.devices.connect import device_factory
        from asneeded.session.realtime import RealtimeConfig

        factory = device_factory(device, pace="lockstep" if lockstep else "realtime", inject=inject)
        realtime = RealtimeConfig(pace="device" if lockstep else "clock")
    stop, got = StopRequest(), []
    with open_store(store, ticks_dir) as db:
        if patient is not None:
            stored = db.get_patient(patient).preset  # unknown: a clear error before anything runs
            if stored in subject_names():
                raise ParameterError(
                    f"patient {patient} is a virtual subject of the elbow exoskeleton ({stored}), "
                    f"not a MAHI Exo-II patient: add --device elbow-exo"
                )
        try:
            with (
                _stop_on_signals(stop, got),
                Progress(
                    TextColumn("{task.description}"),
                    BarColumn(),
                    TextColumn("{task.fields[done]}"),
                    TimeElapsedColumn(),
                    console=console,
                    transient=True,  # a live display only: the lines printed below stay
                ) as progress,
            ):
                task = progress.add_task("programme", total=sessions, done=f"0/{sessions} sessions")
                within = progress.add_task("this session", total=1.0, done="")

                def moved(done_s: float, total_s: float) -> None:
                    progress.update(
                        within,
                        completed=done_s,
                        total=total_s,
                        done=f"{done_s / 60:.1f}/{total_s / 60:.1f} simulated min",
                    )

                def done(rep: SessionReport) -> None:
                    progress.advance(task)
                    number = int(progress.tasks[task].completed)
                    progress.update(task, done=f"{number}/{sessions} sessions")
                    progress.update(within, completed=0)
                    label = session_label(rep.session_id, rep.patient_code, rep.number)
                    progress.console.print(f"{label} recorded", highlight=False)
                    _print_report(rep)
                    for dof_name, t in rep.timing.items():
                        progress.console.print(f"timing {dof_name}: {_timing_line(t)}")
                    _print_faults(db, rep.session_id, progress.console)

                reports = run_programme(
                    db,
                    patient_preset,
                    cfg,
                    sessions=sessions,
                    seed=seed,
                    patient_code=patient,
                    on_session=done,
                    device=factory,
                    realtime=realtime,
                    stop=stop,
                    on_progress=moved,
                )
        except SessionAbortedError as exc:
            sessions_ = db.list_sessions()
            if sessions_:
                _print_faults(db, sessions_[-1].id, err)
            if got and exc.cause == "OPERATOR_STOP":
                exc.signal = got[0]
            raise typer.Exit(_say_aborted(db, exc, got)) from None
        if report is not None:
            from asneeded.apps.report import patient_report

            code = reports[-1].patient_code
            page = patient_report(db, code, report)
            console.print(f"report of {code}'s programme: {page}")
    console.print(f"store: {db.location}")


def _print_faults(db: Store, session_id: int, out: Console) -> None:
    """The operator is told why the robot stopped: the session's faults (the first five)."""
    faults = [e for e in db.get_session(session_id).events if e.kind == "fault"]
    for e in faults[:5]:
        message = (e.detail or {}).get("message", e.cause)
        out.print(f"[red]fault[/] at {e.time_s:.2f} s: {message}", highlight=False)
    if len(faults) > 5:
        out.print(f"... {len(faults) - 5} more (asneeded session show {session_id})")


def _session_rows(db: Store) -> list[dict[str, Any]]:
    rows = []
    listed = db.list_sessions()
    manifests = {s.id: db.get_session(s.id).manifest for s in listed}
    numbers = _numbers(listed, manifests)
    for s in listed:
        manifest = manifests[s.id]
        rows.append(
            {
                "id": s.id,
                "patient": s.patient_code,
                "status": str(s.status),
                "started_at": s.started_at.isoformat(),
                "trials": s.n_trials,
                "controller": (manifest.get("controller") or {}).get("kind"),
                "session_number": numbers[s.id],
            }
        )
    return rows


@sessions_app.command("list")
def list_sessions(
    store: str | None = typer.Option(None, help=_STORE_HELP),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP),
    as_json: bool = typer.Option(False, "--json", help="One JSON array for scripts."),
) -> None:
    """Every recorded session, oldest first."""
    with open_store(store, ticks_dir, create=False) as db:
        rows = _session_rows(db)
    if as_json:
        typer.echo(json.dumps(rows))
        return
    table = Table(
        "session id", "patient", "patient's\nsession", "controller", "status", "trials",
        "started (UTC)",
    )  # fmt: skip
    for r in rows:
        table.add_row(
            str(r["id"]),
            r["patient"],
            str(r["session_number"]),
            str(r["controller"]),
            r["status"],
            str(r["trials"]),
            r["started_at"][:19],
        )
    console.print(table)


def session_summary(db: Store, session_id: int) -> dict[str, Any]:
    """Per DOF: repetitions, mean K_D, final T_end or F_th, and the trial summaries."""
    detail = db.get_session(session_id)
    per_dof: dict[str, dict[str, Any]] = {}
    for trial in detail.trials:
        d = per_dof.setdefault(
            trial.dof,
            {
                "repetitions": 0,
                "completed": 0,
                "kd": [],
                "final_t_end_s": None,
                "final_f_th_nm": None,
                "trials": [],
            },
        )
        s = trial.summary or {}
        d["trials"].append({"index": trial.index, "kind": trial.kind, **s})
        if trial.kind != "training":
            continue
        d["repetitions"] += 1
        d["completed"] += int(bool(s.get("completed")))
        if s.get("controller_kd") is not None:
            d["kd"].append(s["controller_kd"])
        if s.get("controller_t_end_next") is not None:
            d["final_t_end_s"] = s["controller_t_end_next"]
        if s.get("controller_f_th") is not None:
            d["final_f_th_nm"] = s["controller_f_th"]
    for e in detail.events:
        if e.kind == "threshold" and e.detail and "f_th_nm" in e.detail:
            for d in per_dof.values():
                d["final_f_th_nm"] = e.detail["f_th_nm"]
    out = {}
    for dof, d in per_dof.items():
        kd = d.pop("kd")
        d["mean_kd_nms_per_deg"] = (sum(kd) / len(kd)) * math.pi / 180 if kd else None
        out[dof] = d
    summary = {
        "id": detail.id,
        "patient": detail.patient_code,
        "session_number": session_number(db, detail.id, detail.patient_code),
        "status": str(detail.status),
        "manifest": detail.manifest,
        "dofs": out,
        "events": [{"time_s": e.time_s, "kind": e.kind, "cause": e.cause} for e in detail.events],
        "realtime": realtime_stats(detail),
        # the recovery hypothesis that drove the virtual patient (None: not recorded, a session
        # from before hypotheses were named, or a device whose patient is not simulated here)
        "recovery": detail.manifest.get("recovery"),
    }
    if (detail.manifest.get("controller") or {}).get("kind") == "fsr":
        summary.update(exo_attempts(detail))
    return summary


def realtime_stats(detail: Any) -> dict[str, dict[str, dict[str, Any]]] | None:
    """A real-time session's link and timing, per DOF, as its runner recorded them at its end:
    ``{"timing": {DOF: {ticks, period_p50_ms, lateness_p50_ms, lateness_p99_ms,
    lateness_p99_9_ms, missed, missed_rate, ...}}, "link": {DOF: {frames_sent, lost_frames,
    latency_ms_p50, ...}}}`` (the events of kind "timing" and "link"; the last one of each DOF
    when a session recorded it twice). None for a session that ran on no real-time device (the
    simulated fused loop keeps no wall-clock timing)."""
    out: dict[str, dict[str, dict[str, Any]]] = {"timing": {}, "link": {}}
    for e in detail.events:
        if e.kind in out and e.detail:
            dof = str(e.detail.get("dof", e.cause))
            out[e.kind][dof] = {k: v for k, v in e.detail.items() if k != "dof"}
    return out if out["timing"] or out["link"] else None


def exo_attempts(detail: Any) -> dict[str, Any]:
    """An elbow-exoskeleton session: the model accuracy (eq. 7) and, per attempted trial, who
    completed it, the take-over and the effort (% of the AMC chosen in the manifest)."""
    accuracy = next(
        (e.detail.get("accuracy_pct") for e in detail.events if e.kind == "model" and e.detail),
        None,
    )
    from asneeded.session.exo_session import stored_effort

    attempts = [dict(t.summary) for t in detail.trials if t.kind == "attempt"]
    protocol = detail.manifest.get("protocol") or {}
    amc_kind = protocol.get("effort_amc", "trial-rms")
    # the AMC over the session's trials, the passive training included (sect. 5.4)
    effort = stored_effort([(t.kind, t.summary) for t in detail.trials], protocol)
    rows = []
    for muscle, eff in effort.items():
        for a, pct in zip(attempts, eff.percent[eff.n_training :].tolist(), strict=False):
            a[f"{muscle}_effort_pct"] = pct
    for a in attempts:
        rows.append(
            {
                "attempt": a.get("attempt"),
                "completed_by": a.get("completed_by"),
                "takeover_time_s": a.get("takeover_time_s"),
                "takeover_angle_deg": a.get("takeover_angle_deg"),
                "aim_deg": a.get("aim_deg"),
                "time_flexion_s": a.get("time_flexion_s"),
                "time_rest_s": a.get("time_rest_s"),
                "time_extension_s": a.get("time_extension_s"),
                "biceps_effort_pct": a.get("biceps_effort_pct"),
                "triceps_effort_pct": a.get("triceps_effort_pct"),
            }
        )
    pct = [r["biceps_effort_pct"] for r in rows if r["biceps_effort_pct"] is not None]
    return {
        "model_accuracy_pct": accuracy,
        "attempts": rows,
        "takeovers": sum(1 for r in rows if r["completed_by"] == "exoskeleton"),
        "biceps_effort_mean_pct": sum(pct) / len(pct) if pct else None,
        "biceps_training_effort_pct": (  # None for a session stored without training sEMG
            effort["biceps"].training_mean_percent
            if "biceps" in effort and effort["biceps"].n_training
            else None
        ),
        "effort_amc": amc_kind,
        "effort_amc_over": effort["biceps"].amc_over if "biceps" in effort else None,
    }


@session_app.command("show")
def show(
    session_id: int = id_argument("Session id (see `asneeded sessions list`)."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP),
    as_json: bool = typer.Option(False, "--json", help="One JSON object for scripts."),
) -> None:
    """One session: per DOF the repetitions, mean K_D, final T_end or F_th, trial summaries."""
    with open_store(store, ticks_dir, create=False) as db:
        summary = session_summary(db, session_id)
    if as_json:
        typer.echo(json.dumps(summary))
        return
    label = session_label(summary["id"], summary["patient"], summary["session_number"])
    console.print(f"{label} ({summary['status']})", highlight=False)
    table = Table(*_DOF_COLUMNS, "trials")
    for dof, d in summary["dofs"].items():
        table.add_row(
            dof,
            str(d["repetitions"]),
            str(d["completed"]),
            _fmt(d["mean_kd_nms_per_deg"]),
            _fmt(d["final_t_end_s"]),
            _fmt(d["final_f_th_nm"]),
            str(len(d["trials"])),
        )
    console.print(table)
    if summary.get("recovery"):
        rec = RecoveryModel.from_dict(summary["recovery"])
        console.print(f"recovery: {rec.describe()}: {rec.hypothesis}", highlight=False)
    for dof, t in ((summary["realtime"] or {}).get("timing") or {}).items():
        console.print(f"timing {dof}: {_timing_line(t)}", highlight=False)
