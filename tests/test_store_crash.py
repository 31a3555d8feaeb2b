"""A recorder killed with SIGKILL in the middle of a trial loses no completed trial."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from typing import IO

import numpy as np
import pytest

from asneeded.store import Store
from cli_inprocess import run

N_DONE = 4

RECORDER = textwrap.dedent(
    """
    import os
    import sys
    import time

    import numpy as np
    from sqlalchemy import event
    from sqlalchemy.orm import Session

    from asneeded.store import Store
    from asneeded.store.schema import TrialRow

    def ticks(k):
        t = np.arange(500) * 0.002
        return {"t_s": t, "angle_rad": np.sin(t + k), "step": np.arange(500) + 1000 * k}

    def hold(point):  # tell the test where we are, then wait for its SIGKILL
        print(f"inside {point}", flush=True)
        while True:
            time.sleep(1)

    store = Store(sys.argv[1])
    n_done, kill_at = int(sys.argv[2]), sys.argv[3]
    armed = False
    real_fsync = os.fsync

    def fsync(fd):  # the tick file's own fsync: written, not yet renamed into place
        real_fsync(fd)
        if armed and kill_at == "tick-file":
            hold("tick-file")

    os.fsync = fsync

    @event.listens_for(Session, "after_flush")
    def inserted(session, context):  # the trial's row sent, its transaction not committed
        new = [o for o in session.new if isinstance(o, TrialRow)]
        if armed and kill_at == "row" and any(o.trial_index == n_done for o in new):
            hold("row")

    code = store.new_patient(preset="virtual")
    sid = store.start_session(code, {"software": "asneeded", "seed": 3})
    print("session", sid, flush=True)

    def record(k):
        store.record_trial(
            sid, k, dof="elbow", kind="training", started_s=2.0 * k, ended_s=2.0 * k + 1.5,
            summary={"k": k, "rmse_rad": 0.1 / (k + 1)}, controller_state={"gain": 5.0 + k},
            ticks=ticks(k),
        )

    for k in range(n_done):
        record(k)
        store.record_event(sid, 2.0 * k + 1.0, "progress", "half way", trial_index=k)
        print(f"trial {k} done", flush=True)
    print(f"trial {n_done} started", flush=True)
    if kill_at == "in-memory":  # the next trial's ticks accumulate in memory, nothing written
        samples = []
        while True:
            samples.append(np.random.default_rng().random(100))
            if len(samples) > 1000:
                samples.clear()
    armed = True
    record(n_done)  # killed inside
    print("trial written: the kill missed it", flush=True)
    """
)


def _expected_ticks(k: int) -> dict[str, np.ndarray]:
    t = np.arange(500) * 0.002
    return {"t_s": t, "angle_rad": np.sin(t + k), "step": np.arange(500) + 1000 * k}


def _wait_for(proc: subprocess.Popen[str], lines: queue.Queue[str], line: str) -> list[str]:
    """Collect the child's stdout lines until ``line`` appears; fail on timeout or exit."""
    seen: list[str] = []
    deadline = time.monotonic() + 60.0
    while True:
        try:
            got = lines.get(timeout=max(deadline - time.monotonic(), 0.0))
        except queue.Empty:
            pytest.fail(f"recorder did not print {line!r} in time; printed {seen}")
        if got == "":  # end of stream: the recorder exited
            err = proc.stderr.read() if proc.stderr else ""
            pytest.fail(f"recorder exited before {line!r}; printed {seen}\n{err}")
        seen.append(got.strip())
        if got.strip() == line:
            return seen


def _pump(stream: IO[str], lines: queue.Queue[str]) -> None:
    for got in stream:
        lines.put(got)
    lines.put("")


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
@pytest.mark.parametrize("kill_at", ["in-memory", "tick-file", "row"])
def test_sigkill_mid_trial_loses_no_completed_trial(tmp_path, kill_at):
    """SIGKILL while trial N_DONE is in memory only, while its tick file is written (fsynced,
    not yet renamed into place), and while its row is inserted but not committed (the
    transaction of ``record_trial``; the child stops there on SQLAlchemy's after_flush event
    and says so on a pipe, so the kill lands inside it every time). Every completed trial is
    on disk whole, the interrupted one is absent, and ``asneeded store check --repair`` leaves
    a store that ``asneeded store check`` passes."""
    script = tmp_path / "recorder.py"
    script.write_text(RECORDER)
    db = tmp_path / "crash.db"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(db), str(N_DONE), kill_at],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()
    assert proc.stdout is not None
    reader = threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True)
    reader.start()
    inside = f"trial {N_DONE} started" if kill_at == "in-memory" else f"inside {kill_at}"
    try:
        seen = _wait_for(proc, lines, inside)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
    assert seen[0] == "session 1"
    assert [f"trial {k} done" for k in range(N_DONE)] == seen[1 : N_DONE + 1]
    assert db.with_name("crash.db-wal").exists()  # killed: SQLite never checkpointed
    with Store(db, create=False) as store:
        session_dir = store.ticks_dir / "session-1"
    final = session_dir / f"trial-{N_DONE}.parquet"
    temps = list(session_dir.glob(f".trial-{N_DONE}.parquet.*.tmp"))
    if kill_at == "tick-file":
        assert temps and not final.exists()  # killed between the write and the rename
    elif kill_at == "row":
        assert final.exists() and not temps  # the file in place, its row never committed

    with Store(db) as store:
        detail = store.get_session(1)
        assert detail.status == "running"  # the kill left it so
        assert [t.index for t in detail.trials] == list(range(N_DONE))  # the interrupted: absent
        assert [e.trial_index for e in detail.events] == list(range(N_DONE))
        for k, trial in enumerate(detail.trials):
            assert trial.summary == {"k": k, "rmse_rad": 0.1 / (k + 1)}
            assert trial.controller_state == {"gain": 5.0 + k}
            loaded = store.load_ticks(1, k)
            for name, arr in _expected_ticks(k).items():
                np.testing.assert_array_equal(loaded[name], arr)
        assert store.last_controller_state(detail.patient_code, "elbow") == {"gain": 8.0}

    found = run(["store", "check", "--store", str(db)])
    assert found.code == 1 and "running" in found.out, found
    if kill_at == "row":
        assert "orphan" in found.out, found
    fixed = run(["store", "check", "--repair", "--store", str(db)])
    assert fixed.code == 0, fixed
    clean = run(["store", "check", "--store", str(db)])
    assert clean.code == 0, clean
    with Store(db) as store:
        assert store.get_session(1).status == "aborted"
        assert [t.index for t in store.get_session(1).trials] == list(range(N_DONE))
    assert not final.exists() and not list(session_dir.glob(".trial-*.tmp"))
