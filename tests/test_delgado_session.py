"""An elbow-exoskeleton session as the paper runs it: sEMG in the training trials too, the AMC over
the whole session (sect. 5.4), the session numbered per patient, and its report's own columns."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from asneeded.analysis.effort import EffortParams
from asneeded.session.exo_session import ExoSessionConfig, run_exo_session, stored_effort
from asneeded.store import Store

SHORT = dict(trials=2, training_reps=2, record_ticks=False)


@pytest.fixture(scope="module")
def two_sessions(tmp_path_factory):
    """Two short sessions of one subject (s3: guarding shows in the training's sEMG)."""
    path = tmp_path_factory.mktemp("exo") / "exo.db"
    with Store(path) as db:
        code = db.new_patient(preset="delgado-s3")
        steps = []
        reps = [
            run_exo_session(
                db, code, ExoSessionConfig(**SHORT), seed=k, on_progress=lambda *a: steps.append(a)
            )
            for k in range(2)
        ]
    return path, code, reps, steps


def test_training_trials_carry_semg_and_the_amc_is_the_sessions_maximum(two_sessions):
    path, _, reps, _ = two_sessions
    rep = reps[0]
    with Store(path) as db:
        detail = db.get_session(rep.session_id)
        training = [t.summary for t in detail.trials if t.kind == "passive-training"]
        attempts = [t.summary for t in detail.trials if t.kind == "attempt"]
    assert len(training) == 2 and all(t["biceps_rms_mv"] > 0 for t in training)
    eff = rep.effort["biceps"]
    assert eff.n_training == 2 and eff.percent.size == 4  # a bar per trial, training first
    every = [t["biceps_rms_mv"] for t in training + attempts]
    assert eff.amc_v == pytest.approx(max(every))  # AMC: the whole session's largest trial RMS
    assert eff.training_mean_percent == pytest.approx(
        100 * np.mean(every[:2]) / max(every), rel=1e-9
    )
    # the store gives the same effort (session show and the report use it)
    with Store(path) as db:
        detail = db.get_session(rep.session_id)
        again = stored_effort(
            [(t.kind, t.summary) for t in detail.trials], detail.manifest["protocol"]
        )
        only = stored_effort(
            [(t.kind, t.summary) for t in detail.trials],
            {},
            EffortParams(amc_over="attempts"),
        )
    assert again["biceps"].percent == pytest.approx(eff.percent)
    assert only["biceps"].amc_v == pytest.approx(max(every[2:]))  # the other reading, an option
    assert detail.manifest["protocol"]["effort_amc_over"] == "session"


def test_exo_sessions_are_numbered_per_patient(two_sessions):
    """The manifest lacked session_number (sessions list showed None)."""
    path, code, reps, _ = two_sessions
    with Store(path) as db:
        numbers = [db.get_session(r.session_id).manifest["session_number"] for r in reps]
    assert numbers == [1, 2]
    assert [r.number for r in reps] == [1, 2] and {r.patient for r in reps} == {code}


def test_the_terminal_names_an_exo_session_as_every_command_does(two_sessions):
    """It printed "session id N" without the patient's own session number."""
    from rich.console import Console

    from asneeded.apps.cli.exo import _print_session, _title

    _, code, reps, _ = two_sessions
    console = Console(record=True, width=200)
    _print_session(reps[1], console)
    assert f"session id {reps[1].session_id}: {code}'s session 2: model accuracy" in (
        console.export_text()
    )
    assert _title(reps[1]) == f"Session id {reps[1].session_id}: {code}'s session 2"  # figures


def test_progress_is_told_per_training_repetition_and_attempt(two_sessions):
    *_, steps = two_sessions
    first = steps[:4]
    assert [s[0] for s in first] == [1, 2, 3, 4] and {s[1] for s in first} == {4}
    assert first[0][2].startswith("training") and first[-1][2].startswith("attempt")


def test_the_session_report_has_exo_columns_not_mahi_ones(two_sessions, tmp_path):
    """It showed repetitions 0 and K_D None for an exo session."""
    from asneeded.apps.report import session_report

    path, _, reps, _ = two_sessions
    with Store(path) as db:
        session_report(db, reps[0].session_id, tmp_path / "rep")
    table = pd.read_csv(tmp_path / "rep" / "session.csv")
    assert {"trials", "takeovers", "model_accuracy_pct", "biceps_training_effort_pct"} <= set(
        table.columns
    )
    assert "mean_kd_nms_per_deg" not in table.columns and "repetitions" not in table.columns
    assert table.loc[0, "trials"] == 2
    assert table.loc[0, "model_accuracy_pct"] == pytest.approx(reps[0].accuracy_pct)


def test_exo_subjects_seeds_are_parsed_and_bounded():
    from asneeded._validation import ParameterError
    from asneeded.apps.cli.exo import MAX_SEEDS, parse_seeds

    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("2,5-6") == [2, 5, 6]
    for bad, match in (("4-2", "like 0-4"), ("x", "like 0-4"), ("-1", "like 0-4"),
                       (f"0-{MAX_SEEDS}", "more than"), ("0-99999999999", "like 0-4")):  # fmt: skip
        with pytest.raises(ParameterError, match=match):
            parse_seeds(bad)
