"""The elbow exoskeleton from the command line: a session (``asneeded session run --device
elbow-exo --controller fsr``) with its figures and table, and ``asneeded exo subjects``, the
five virtual subjects against the paper's reported behaviour."""

from __future__ import annotations

import json
import math
import signal
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from asneeded._validation import ParameterError
from asneeded.apps.cli.options import seed_option
from asneeded.control.fsr_aan import FSRAssistParams
from asneeded.models.delgado_subjects import get_subject, subject_names
from asneeded.session.exo_session import (
    DWELL_LIMITS_S,
    MIN_ROM_DEG,
    ExoSessionConfig,
    ExoSessionReport,
    rom_limits_deg,
    run_exo_session,
    speed_limits_deg_s,
)
from asneeded.store import Store

exo_app = typer.Typer(help="The task-based elbow exoskeleton (Delgado & Yihun 2023).")

__all__ = ["exo_app", "run_exo", "subjects_table", "write_session_outputs"]


def _fmt(v: Any, spec: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def write_session_outputs(rep: ExoSessionReport, out: Path) -> list[Path]:
    """The paper's figures of one session (Fig. 12, Figs. 15-19, Figs. 20-24) and its per-trial
    table, into ``out``."""
    from asneeded.apps.figures import delgado as fig

    out.mkdir(parents=True, exist_ok=True)
    written = []
    if rep.model is not None and rep.training is not None:
        th, fsr = rep.training["angle_deg"], rep.training["fsr_v"]
        grid = np.linspace(th.min(), th.max(), 121)
        lower, upper = rep.model.boundaries(grid)
        written.append(
            fig.plot_model(
                th,
                rep.model.feature(th, fsr),
                grid,
                lower,
                upper,
                out / "model.png",
                title=(
                    f"Session {rep.session_id}: trained model (accuracy {rep.accuracy_pct:.1f} %)"
                ),
            )
        )
    if rep.attempts is not None and rep.attempts["t_s"].size:
        a = rep.attempts
        written.append(
            fig.plot_attempts(
                a["t_s"],
                a["angle_deg"],
                a["fsr_v"],
                a["takeover_s"],
                a["starts_s"],
                out / "attempts.png",
                title=f"Session {rep.session_id}: attempted trials (o: the exoskeleton took over)",
            )
        )
    for muscle, eff in rep.effort.items():
        written.append(
            fig.plot_effort(
                eff, out / f"effort-{muscle}.png", title=f"Session {rep.session_id}: {muscle}"
            )
        )
    if rep.trials:
        written.append(fig.write_trial_table(rep.trials, out / "trials.csv"))
    return written


def _print_session(rep: ExoSessionReport, console: Console) -> None:
    table = Table(
        "trial",
        "completed by",
        "take-over\n(s)",
        "take-over\n(deg)",
        "biceps\n(% AMC)",
        "triceps\n(% AMC)",
        title=f"session id {rep.session_id}: model accuracy {rep.accuracy_pct:.1f} % (eq. 7)",
    )
    for t in rep.trials:
        table.add_row(
            str(t["attempt"]),
            t["completed_by"],
            _fmt(t.get("takeover_time_s")),
            _fmt(t.get("takeover_angle_deg")),
            _fmt(t.get("biceps_effort_pct"), ".0f"),
            _fmt(t.get("triceps_effort_pct"), ".0f"),
        )
    console.print(table)
    if "biceps" in rep.effort:
        console.print(f"biceps effort, session mean: {rep.effort['biceps'].mean_percent:.0f} %")


def _in_range(option: str, value: float, lo: float, hi: float, unit: str) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):  # NaN fails the comparison too
        raise ParameterError(f"{option} must be {lo:g} to {hi:g} {unit}, got {value:g}")


def run_exo(
    db: Store,
    *,
    patient_preset: str | None,
    patient: str | None,
    sessions: int,
    seed: int,
    ticks: bool,
    rom_deg: float,
    speed_deg_s: float,
    trials: int,
    emg: bool,
    aan: bool,
    dwell_s: float,
    out: Path | None,
    console: Console,
) -> list[ExoSessionReport]:
    """Sessions on the elbow exoskeleton for a new virtual subject (or a stored patient).

    ``rom_deg`` is the top of the range of motion (degrees, from 0), ``speed_deg_s`` the
    exoskeleton's speed (deg/s), ``dwell_s`` the take-over dwell time (s). Every parameter is
    checked before anything is stored: a refused run leaves no patient and no session behind.
    """
    # the operator's parameters first, each named as the option it comes from
    top = rom_limits_deg()[1]
    _in_range("--rom", rom_deg, MIN_ROM_DEG, top, "degrees (the top of the range of motion)")
    _in_range("--speed", speed_deg_s, *speed_limits_deg_s(), "deg/s")
    _in_range("--dwell", dwell_s, *DWELL_LIMITS_S, "s (the take-over dwell time)")
    strategy = FSRAssistParams(
        rom_max_deg=rom_deg, speed_deg_s=speed_deg_s, dwell_s=dwell_s, aan=aan
    )
    cfg = ExoSessionConfig(strategy=strategy, trials=trials, emg=emg, record_ticks=ticks)
    if patient is None:
        get_subject(patient_preset or "")  # a clear error before anything is stored
        patient = db.new_patient(preset=patient_preset)
    reports = []
    done = len(db.list_sessions(patient))
    pressed = {"stop": False}

    def on_interrupt(signum: int, frame: Any) -> None:  # Ctrl-C is the GUI's Stop button
        pressed["stop"] = True

    previous = signal.signal(signal.SIGINT, on_interrupt)
    try:
        for k in range(sessions):
            rep = run_exo_session(
                db, patient, cfg, seed=seed + done + k, stop_requested=lambda t: pressed["stop"]
            )
            if rep.stopped:
                console.print(
                    f"session {rep.session_id} stopped by the operator (through the safety "
                    "supervisor: speed faded to zero); its finished trials are stored"
                )
                raise typer.Exit(130)  # as an interrupted command
            reports.append(rep)
            _report(rep, sessions, out, console)
    finally:
        signal.signal(signal.SIGINT, previous)
    return reports


def _report(rep: ExoSessionReport, sessions: int, out: Path | None, console: Console) -> None:
    """The session's table on the terminal; its figures and trial table on disk."""
    _print_session(rep, console)
    folder = (out or Path(f"asneeded-session-{rep.session_id}")) / (
        f"session-{rep.session_id}" if sessions > 1 else ""
    )
    files = write_session_outputs(rep, folder)
    console.print(f"figures and table: {folder} ({len(files)} files)")


def subjects_table(seed: int = 0, trials: int = 10) -> list[dict[str, Any]]:
    """Each virtual subject's session on default settings: take-overs, the attempts the
    exoskeleton finished, the model accuracy, beside the paper's values."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "subjects.db") as db:
        for name in subject_names():
            sub = get_subject(name)
            code = db.new_patient(preset=name)
            cfg = ExoSessionConfig(trials=trials, record_ticks=False)
            rep = run_exo_session(db, code, cfg, seed=seed)
            assisted = [t["attempt"] for t in rep.trials if t["completed_by"] == "exoskeleton"]
            rows.append(
                {
                    "subject": name,
                    "takeovers": len(assisted),
                    "assisted_attempts": assisted,
                    "paper_takeovers": sub.paper_takeovers,
                    "accuracy_pct": round(rep.accuracy_pct, 1),
                    "paper_accuracy_pct": sub.paper_accuracy_pct,
                    "biceps_effort_mean_pct": round(rep.effort["biceps"].mean_percent, 1),
                }
            )
    return rows


@exo_app.command("subjects")
def subjects(
    seed: int = seed_option("Random seed of the sessions."),
    trials: int = typer.Option(10, min=1, help="Attempted repetitions per subject."),
    as_json: bool = typer.Option(False, "--json", help="One JSON array for scripts."),
    markdown: bool = typer.Option(False, "--markdown", help="A Markdown table (for the docs)."),
) -> None:
    """The five virtual subjects (delgado-s1 ... s5) against the paper's reported behaviour."""
    if trials < 1:
        raise ParameterError("trials must be >= 1")
    rows = subjects_table(seed, trials)
    if as_json:
        typer.echo(json.dumps(rows))
        return
    header = (
        "subject", "take-overs", "assisted attempts", "paper", "accuracy (%)",
        "paper accuracy (%)", "biceps effort mean (%)",
    )  # fmt: skip
    cells = [
        (
            r["subject"],
            f"{r['takeovers']}/{trials}",
            ", ".join(map(str, r["assisted_attempts"])) or "none",
            r["paper_takeovers"],
            f"{r['accuracy_pct']:.1f}",
            f"{r['paper_accuracy_pct']:.2f}",
            f"{r['biceps_effort_mean_pct']:.0f}",
        )
        for r in rows
    ]
    if markdown:
        typer.echo("| " + " | ".join(header) + " |")
        typer.echo("|" + "---|" * len(header))
        for c in cells:
            typer.echo("| " + " | ".join(c) + " |")
        return
    table = Table(*header, title=f"virtual subjects, seed {seed}")
    for c in cells:
        table.add_row(*c)
    Console().print(table)
