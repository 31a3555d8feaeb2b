"""A therapy programme killed with SIGKILL mid-session loses no completed trial, and continues.

End to end through the real command line: ``asneeded session run`` records a three-session
programme (ticks on) while this test watches the store; once the running session holds at least
``N_KILL`` trials the process is killed without warning. Every trial recorded by then must still
be there, readable (summary and tick columns), the killed session must read "running" until
``Store.check(repair=True)`` marks it aborted (the only other finding allowed is a tick file of
the trial that was in progress), and a new ``session run --patient CODE`` on the same store must
complete, starting from the gains of the last trial the crash kept.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from asneeded.store import Store

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")

N_KILL = 20  # trials of the running session recorded before the kill (a session has ~29)
KILL_DEADLINE_S = 120.0  # start to kill; generous: a stale numba cache compiles first
RUN_TIMEOUT_S = 180.0
RATE_HZ = 1000.0
PROGRAMME = ("--controller", "aan", "--dof", "elbow", "--minutes", "2", "--seed", "1")


def _command() -> list[str]:
    exe = Path(sys.executable).with_name("asneeded")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "asneeded"]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "ASNEEDED_STORE"}
    return env | {"COLUMNS": "150"}


def _tail(log: Path) -> str:
    return log.read_text(errors="replace")[-3000:]


def _kill_mid_session(proc: subprocess.Popen[bytes], db: Path, log: Path) -> tuple[int, int]:
    """Poll the store until a running session holds N_KILL trials, then SIGKILL the process.

    Returns (that session's id, trials seen recorded just before the kill). The first session
    is the target; should the poll miss it (it lasts well under a second), a later one is
    killed instead, which tests the same thing.
    """
    deadline = time.monotonic() + KILL_DEADLINE_S
    ticks_dir = db.parent / f"{db.stem}.ticks"

    def alive() -> None:
        if proc.poll() is not None:
            status = proc.returncode
            pytest.fail(f"the programme ended (status {status}) before the kill:\n{_tail(log)}")
        if time.monotonic() > deadline:
            late = f"no session reached {N_KILL} trials in {KILL_DEADLINE_S:.0f} s"
            pytest.fail(f"{late}:\n{_tail(log)}")

    # The ticks folder appears with the first recorded trial, after the CLI created the
    # tables: opening the store earlier could race its schema creation.
    while not ticks_dir.is_dir():
        alive()
        time.sleep(0.005)
    with Store(db) as store:
        while True:
            alive()
            running = [s for s in store.list_sessions() if s.status == "running"]
            if running and running[-1].n_trials >= N_KILL:
                os.kill(proc.pid, signal.SIGKILL)
                return running[-1].id, running[-1].n_trials
            time.sleep(0.001)


def _run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        args, capture_output=True, text=True, env=env, timeout=RUN_TIMEOUT_S, check=False
    )


def _check_trials(store: Store, session_id: int) -> int:
    """Every trial of the session: contiguous indices, a readable summary, its ticks."""
    detail = store.get_session(session_id)
    indices = [t.index for t in detail.trials]
    assert indices == list(range(len(indices))), f"session {session_id}: gaps in {indices}"
    for t in detail.trials:
        where = f"session {session_id} trial {t.index} ({t.kind})"
        assert t.kind in ("calibration", "evaluation", "training"), where
        assert isinstance(t.summary, dict), where
        assert np.isfinite(t.summary["patient_final_angle_rad"]), where
        assert np.isfinite(t.summary["target_rad"]), where
        if t.kind == "training":
            assert t.summary["controller_kd_next"] > 0, where
            assert t.controller_state is not None and "kd" in t.controller_state, where
        assert t.ticks_path is not None, f"{where}: recorded with ticks on, but has none"
        ticks = store.load_ticks(session_id, t.index)
        assert {"time_s", "position_rad", "applied_nm"} <= set(ticks), (where, list(ticks))
        lengths = {name: len(col) for name, col in ticks.items()}
        assert len(set(lengths.values())) == 1, (where, lengths)
        n = lengths["time_s"]
        assert n == round((t.ended_s - t.started_s) * RATE_HZ), (where, n, t.started_s, t.ended_s)
        assert ticks["time_s"][-1] == pytest.approx(t.ended_s, abs=1e-9), where
        assert np.all(np.isfinite(ticks["position_rad"])), where
        assert np.all(np.isfinite(ticks["applied_nm"])), where
    return len(indices)


def test_killed_programme_loses_no_completed_trial_and_continues(tmp_path):
    db = tmp_path / "s.db"
    log = tmp_path / "first-run.log"
    cmd, env = _command(), _env()
    first = [*cmd, "session", "run", "--patient-preset", "isci-moderate", "--sessions", "3"]
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [*first, *PROGRAMME, "--store", str(db)], stdout=out, stderr=subprocess.STDOUT, env=env
        )
        try:
            victim, seen = _kill_mid_session(proc, db, log)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, _tail(log)

    with Store(db) as store:
        sessions = store.list_sessions()
        ids = [s.id for s in sessions]
        assert ids[-1] == victim, f"sessions {ids}: the killed one ({victim}) must be the last"
        code = sessions[0].patient_code
        assert {s.patient_code for s in sessions} == {code}
        statuses = [str(s.status) for s in sessions]
        assert statuses == ["completed"] * (len(ids) - 1) + ["running"], statuses
        counts = {sid: _check_trials(store, sid) for sid in ids}
        assert counts[victim] >= seen, f"trials recorded before the kill were lost: {counts}"

        report = store.check(repair=True)
        assert report.running_sessions == (victim,), str(report)
        assert report.missing_ticks == (), str(report)
        # only the trial in progress may have left its tick file (written before its row)
        in_progress = re.compile(
            rf"session-{victim}/(trial-{counts[victim]}\.parquet"
            rf"|\.trial-{counts[victim]}\.parquet\..*\.tmp)"
        )
        for path in report.orphan_files:
            rel = path.relative_to(store.ticks_dir).as_posix()
            assert in_progress.fullmatch(rel), f"unexpected orphan {rel}: {report}"
            assert not path.exists(), f"check(repair=True) left {path}"
        assert str(store.get_session(victim).status) == "aborted"
        assert store.check().ok, str(store.check())
        assert {sid: _check_trials(store, sid) for sid in ids} == counts  # repair kept them all
        kept = [t for t in store.get_session(victim).trials if t.kind == "training"]
        last_kd = kept[-1].summary["controller_kd_next"] if kept else None

    resume = [*cmd, "session", "run", "--patient", code, "--sessions", "1", *PROGRAMME]
    again = _run([*resume, "--store", str(db)], env)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    listing = _run([*cmd, "sessions", "list", "--json", "--store", str(db)], env)
    assert listing.returncode == 0, listing.stderr
    rows = json.loads(listing.stdout)
    assert [r["id"] for r in rows[:-1]] == ids
    by_id = {r["id"]: r for r in rows}
    assert by_id[victim]["status"] == "aborted"
    assert by_id[victim]["trials"] == counts[victim]
    new = rows[-1]
    assert new["id"] not in ids and new["patient"] == code
    assert new["status"] == "completed"
    assert new["session_number"] == len(ids) + 1  # the aborted session counts in the programme
    assert new["trials"] > N_KILL

    with Store(db) as store:
        assert store.check().ok, str(store.check())
        _check_trials(store, new["id"])
        if last_kd is not None:  # the gains carried over the crash from the last kept trial
            first = next(t for t in store.get_session(new["id"]).trials if t.kind == "training")
            assert first.summary["controller_kd"] == pytest.approx(last_kd, rel=1e-12)
