"""Trial journals: a trial in progress survives a killed process, losing at most 100 ms."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from asneeded.store import Store, StoreError
from asneeded.store.journal import read_journal


def _cols(t0: float, n: int) -> dict[str, np.ndarray]:
    t = t0 + np.arange(n) * 1e-3
    return {"time_s": t, "position_rad": np.sin(t), "supervisor_state": np.zeros(n)}


def _session(db: Store) -> int:
    code = db.new_patient(preset="isci-moderate")
    return db.start_session(code, {"software": "asneeded"})


def test_journal_appends_read_back_and_a_torn_batch_is_dropped(tmp_path):
    with Store(tmp_path / "j.db") as db:
        sid = _session(db)
        j = db.open_journal(sid, 3, dof="elbow", kind="training", started_s=1.5)
        for k in range(5):
            j.append(_cols(k * 0.1, 100))
        meta, cols = read_journal(j.path)
        assert meta == {
            "session_id": sid, "trial_index": 3, "dof": "elbow", "kind": "training",
            "started_s": 1.5,
        }  # fmt: skip
        assert cols["time_s"].size == 500 and j.rows == 500
        np.testing.assert_array_equal(cols["position_rad"][:100], _cols(0.0, 100)["position_rad"])
        size = j.path.stat().st_size
        j.close()
        # a kill in the middle of the last batch: the complete batches survive
        with open(j.path, "r+b") as fh:
            fh.truncate(size - 300)
        _, cols = read_journal(j.path)
        assert cols["time_s"].size == 400
        np.testing.assert_allclose(cols["time_s"][-1], 0.3 + 0.099)


def test_record_trial_removes_the_journal_and_check_recovers_a_left_one(tmp_path):
    with Store(tmp_path / "j.db") as db:
        sid = _session(db)
        done = db.open_journal(sid, 0, dof="elbow", kind="training", started_s=0.0)
        done.append(_cols(0.0, 50))
        done.close()
        db.record_trial(
            sid, 0, dof="elbow", kind="training", started_s=0.0, ended_s=0.05,
            summary={}, controller_state=None, ticks=_cols(0.0, 50),
        )  # fmt: skip
        assert not done.path.exists()  # recorded in full: the journal has served
        left = db.open_journal(sid, 1, dof="elbow", kind="evaluation", started_s=2.0)
        left.append(_cols(2.0, 120))
        left.close()
        with pytest.raises(StoreError, match=r"already has trial|trial 0"):
            db.open_journal(sid, 0, dof="elbow", kind="training", started_s=0.0)
        live = db.check(repair=True)  # the session is live: its journal is a trial in progress
        assert live.live_sessions == (sid,) and live.interrupted_trials == () and live.ok
        assert left.path.exists()
    with Store(tmp_path / "j.db") as db:  # its recorder closed the store: as a crash leaves it
        found = db.check()
        assert found.interrupted_trials == ((sid, 1, 120),) and not found.ok
        assert "interrupted, 120 ticks" in str(found)
        fixed = db.check(repair=True)
        assert fixed.repaired and fixed.running_sessions == (sid,)
        assert not left.path.exists()
        trial = db.get_session(sid).trials[-1]
        assert (trial.index, trial.kind) == (1, "interrupted-evaluation")
        assert trial.summary == {"interrupted": True, "recovered_ticks": 120}
        ticks = db.load_ticks(sid, 1)
        np.testing.assert_allclose(ticks["time_s"], _cols(2.0, 120)["time_s"])
        assert db.check().ok


RECORDER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from asneeded.store import Store

    store = Store(sys.argv[1])
    code = store.new_patient(preset="isci-moderate")
    sid = store.start_session(code, {"software": "asneeded"})
    journal = store.open_journal(sid, 0, dof="elbow", kind="training", started_s=0.0)
    print("started", flush=True)
    rows, t_flush = [], time.monotonic() + 0.05
    while True:  # a 1 kHz trial: one row per ms, appended every 50 ms as the runner does
        t = time.monotonic()
        rows.append(t)
        if t >= t_flush:
            tt = np.array(rows)
            journal.append({"time_s": tt, "position_rad": np.sin(tt)})
            rows, t_flush = [], t_flush + 0.05
        time.sleep(0.001)
    """
)


def test_a_process_killed_mid_trial_loses_at_most_100_ms(tmp_path):
    db_path = tmp_path / "kill.db"
    proc = subprocess.Popen(
        [sys.executable, "-c", RECORDER, str(db_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "started"
        journal = db_path.parent / "kill.ticks" / "session-1" / ".trial-0.journal"
        deadline = time.monotonic() + 30  # a loaded machine runs the recorder slowly
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if journal.exists() and read_journal(journal)[1].get("time_s", []).size > 200:
                break
        killed_at = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    with Store(db_path) as db:
        report = db.check(repair=True)
        ((sid, index, n),) = report.interrupted_trials
        ticks = db.load_ticks(sid, index)
    lost_s = killed_at - float(ticks["time_s"][-1])
    assert n > 100 and 0 <= lost_s <= 0.1, (n, lost_s)
    assert np.all(np.diff(ticks["time_s"]) > 0)  # every recovered row is whole and in order
