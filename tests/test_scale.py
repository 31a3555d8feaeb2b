"""Studies on Dask distributed (issue 15): a real scheduler and worker processes on 127.0.0.1,
the same results as a local cluster and as this process, a worker killed mid-study, a study
stopped and resumed, and the store's one copy of every task and session.

The study is small (2 patients per group, 2 sessions of 10 minutes of the elbow, 3
replications: about 2 s a task) so that the whole file takes about a minute and a half."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from asneeded.store import Store
from clitools import run_cli

SMALL = ["--patients-per-group", "2", "--replications", "3", "--sessions", "2", "--minutes", "10"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("ASNEEDED_DEBUG", None)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "distributed.cli.dask_spec"]


def _results(db: Path, study_id: int) -> dict[str, dict]:
    with Store(db, create=False) as store:
        out = {}
        for key, value in store.study_results(study_id).items():
            value = dict(value)
            value.pop("elapsed_s")  # wall time: the one field that differs between runs
            value.pop("trial_id")
            out[key] = value
        return out


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A Dask scheduler and two worker processes (the `dask` command lines), on 127.0.0.1."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path_factory.mktemp("dask-logs")
    files = [open(logs / f"{name}.log", "w") for name in ("scheduler", "worker0", "worker1")]  # noqa: SIM115
    procs = [
        subprocess.Popen(
            [*_dask(), "scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=files[0], env=_env(),
        )
    ]  # fmt: skip
    for i in range(2):
        procs.append(
            subprocess.Popen(
                [*_dask(), "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--name", f"w{i}"],
                stdout=subprocess.DEVNULL, stderr=files[1 + i], env=_env(),
            )
        )  # fmt: skip
    from distributed import Client

    try:
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, procs
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in files:
            f.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, int]:
    """The small study run in this process (no Dask): the reference results."""
    db = tmp_path_factory.mktemp("reference") / "ref.db"
    r = run_cli("trial", "power", *SMALL, "--workers", "0", "--store", str(db), env=_env())
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    return db, 1


def test_an_existing_cluster_and_a_local_cluster_give_the_in_process_results_bit_for_bit(
    cluster, reference, tmp_path
):
    address, _ = cluster
    db = tmp_path / "dask.db"
    r = run_cli("trial", "power", *SMALL, "--scheduler", address, "--store", str(db),
                "--out", str(tmp_path / "out"), env=_env())  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert f"running on {address}" in r.stderr
    r = run_cli("trial", "power", *SMALL, "--workers", "2", "--store", str(db), env=_env())
    assert r.returncode == 0, r.stderr
    assert "local cluster of 2 workers" in r.stderr
    ref = _results(*reference)
    assert len(ref) == 3
    # the same seeds, the same compiled kernels: every p, change and trend equal to the bit
    assert _results(db, 1) == ref
    assert _results(db, 2) == ref
    csv = (tmp_path / "out" / "power.csv").read_text()
    assert csv.startswith("patients_per_group,outcome,significant,tested")
    assert (tmp_path / "out" / "power.png").stat().st_size > 10_000


def test_a_worker_killed_mid_study_has_its_task_rerun_and_every_session_stored_once(
    cluster, tmp_path
):
    from distributed import Client

    address, _ = cluster
    db = tmp_path / "kill.db"
    args = ["--patients-per-group", "2", "--replications", "6", "--sessions", "2"]
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("asneeded")), "trial", "power", *args,
         "--keep-sessions", "--scheduler", address, "--store", str(db)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    )  # fmt: skip
    killed = None
    with Client(address, timeout="30s") as client:

        def busy() -> bool:
            return any(client.processing().values())

        _wait_for(busy, 120, "a task to run on a worker")
        processing = client.processing()
        victim = next(addr for addr, keys in processing.items() if keys)
        running = processing[victim][0]
        pids = client.run(os.getpid)
        killed = pids[victim]
        os.kill(killed, signal.SIGKILL)  # the worker process, mid-task
        _, errs = proc.communicate(timeout=600)
        assert proc.returncode == 0, errs
        client.wait_for_workers(2, timeout=60)  # its nanny starts a new worker process
        assert killed not in client.run(os.getpid).values()
    assert "asneeded" in running
    with Store(db, create=False) as store:
        results = store.study_results(1)
        assert len(results) == 6  # every task, each once
        trial_ids = [v["trial_id"] for v in results.values()]
        assert len(set(trial_ids)) == 6 and len(store.list_trials()) == 6
        for tid in trial_ids:
            d = store.get_trial(tid).definition
            for e in d["patients"]:
                planned = 2 if e["dropped_after_session"] is None else e["dropped_after_session"]
                numbers = [store.get_session(s.id).manifest["session_number"]
                           for s in store.list_sessions(e["code"])]  # fmt: skip
                assert sorted(numbers) == list(range(1, planned + 1)), e["code"]
        assert store.check().ok


def test_a_study_stopped_by_a_signal_resumes_where_it_stopped(reference, tmp_path):
    db = tmp_path / "stop.db"
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("asneeded")), "trial", "power", *SMALL,
         "--workers", "0", "--store", str(db)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    )  # fmt: skip

    def one_stored() -> bool:
        if not db.exists():
            return False
        try:
            with Store(db, create=False) as store:
                return any(s.done >= 1 for s in store.list_studies())
        except Exception:
            return False

    _wait_for(one_stored, 120, "the first stored task")
    proc.send_signal(signal.SIGINT)
    _, errs = proc.communicate(timeout=120)
    assert proc.returncode == 130, errs
    assert "asneeded study resume 1" in errs and "Traceback" not in errs
    with Store(db, create=False) as store:
        info = store.get_study(1)
        assert info.status == "stopped" and 1 <= info.done < 3
        done_before = set(store.study_results(1))
    r = run_cli("study", "resume", "1", "--workers", "0", "--store", str(db), env=_env())
    assert r.returncode == 0, r.stderr
    with Store(db, create=False) as store:
        assert store.get_study(1).status == "completed"
    assert done_before < set(_results(db, 1))
    assert _results(db, 1) == _results(*reference)  # as if it had never stopped
    r = run_cli("study", "resume", "1", "--store", str(db), env=_env())
    assert r.returncode == 0 and "nothing to do" in r.stdout


def test_ctrl_c_at_the_terminal_stops_a_local_cluster_study_without_a_traceback(tmp_path):
    """Ctrl-C reaches every process of the terminal's group, the workers too: they ignore it,
    the client stops the study (exit 130) and says how to continue."""
    db = tmp_path / "ctrl-c.db"
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("asneeded")), "trial", "power",
         "--patients-per-group", "2", "--replications", "12", "--sessions", "2",
         "--workers", "2", "--store", str(db)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
        start_new_session=True,
    )  # fmt: skip

    def one_stored() -> bool:
        try:
            with Store(db, create=False) as store:
                return any(s.done >= 1 for s in store.list_studies())
        except Exception:
            return False

    _wait_for(one_stored, 180, "the first stored task")
    os.killpg(proc.pid, signal.SIGINT)  # as the terminal does
    _, errs = proc.communicate(timeout=120)
    assert proc.returncode == 130, errs
    assert "Traceback" not in errs and "asneeded study resume 1" in errs
    with Store(db, create=False) as store:
        assert store.get_study(1).status == "stopped"
