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

N_DONE = 4

RECORDER = textwrap.dedent(
    """
    import sys

    import numpy as np

    from asneeded.store import Store

    def ticks(k):
        t = np.arange(500) * 0.002
        return {"t_s": t, "angle_rad": np.sin(t + k), "step": np.arange(500) + 1000 * k}

    store = Store(sys.argv[1])
    n_done = int(sys.argv[2])
    code = store.new_patient(preset="virtual")
    sid = store.start_session(code, {"software": "asneeded", "seed": 3})
    print("session", sid, flush=True)
    for k in range(n_done):
        store.record_trial(
            sid, k, dof="elbow", kind="training", started_s=2.0 * k, ended_s=2.0 * k + 1.5,
            summary={"k": k, "rmse_rad": 0.1 / (k + 1)}, controller_state={"gain": 5.0 + k},
            ticks=ticks(k),
        )
        store.record_event(sid, 2.0 * k + 1.0, "progress", "half way", trial_index=k)
        print(f"trial {k} done", flush=True)
    # the next trial is in progress: ticks accumulate in memory, nothing recorded yet
    print(f"trial {n_done} started", flush=True)
    samples = []
    while True:
        samples.append(np.random.default_rng().random(100))
        if len(samples) > 1000:
            samples.clear()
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
def test_sigkill_mid_trial_loses_no_completed_trial(tmp_path):
    script = tmp_path / "recorder.py"
    script.write_text(RECORDER)
    db = tmp_path / "crash.db"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(db), str(N_DONE)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()
    assert proc.stdout is not None
    reader = threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True)
    reader.start()
    try:
        seen = _wait_for(proc, lines, f"trial {N_DONE} started")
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
    assert [f"trial {k} done" for k in range(N_DONE)] == seen[1:-1]
    assert db.with_name("crash.db-wal").exists()  # killed: SQLite never checkpointed

    with Store(db) as store:
        detail = store.get_session(1)
        assert detail.status == "running"  # the kill left it so
        assert [t.index for t in detail.trials] == list(range(N_DONE))
        assert [e.trial_index for e in detail.events] == list(range(N_DONE))
        for k, trial in enumerate(detail.trials):
            assert trial.summary == {"k": k, "rmse_rad": 0.1 / (k + 1)}
            assert trial.controller_state == {"gain": 5.0 + k}
            loaded = store.load_ticks(1, k)
            for name, arr in _expected_ticks(k).items():
                np.testing.assert_array_equal(loaded[name], arr)
        assert store.last_controller_state(detail.patient_code, "elbow") == {"gain": 8.0}

        report = store.check(repair=True)
        assert report.running_sessions == (1,)
        assert report.missing_ticks == ()
        assert report.orphan_files == ()
        assert store.get_session(1).status == "aborted"
        assert store.check().ok
