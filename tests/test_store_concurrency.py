"""One writer discipline: concurrent recorders lose no update, and a patient is recorded by one
process at a time (its lease), which ``store check --repair`` respects.

Through the real command line where it matters (``tests/clitools.py: run_cli``), and through
:func:`asneeded.apps.cli.main.main` in worker processes that start each round together (a file
barrier), so that the race is hit every round rather than by chance.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from asneeded.analysis.outcomes import OutcomeRecord, load_outcomes, record_outcomes
from asneeded.store import PatientBusyError, Store, StoreError
from clitools import run_cli

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX processes and signals")

VISITS = ("baseline", "post", "2wk", "2mo")
ROUNDS = 4
"""Synchronized rounds of four recorders: old main lost visits in 10 of 10 such rounds (2-3 of
the 4 visits each time), so one round catches it; four leave a wide margin."""


def _env(**extra: str) -> dict[str, str]:
    return os.environ | {"ASNEEDED_DEBUG": "1", "COLUMNS": "200"} | extra


def _no_traceback(done: subprocess.CompletedProcess[str]) -> None:
    assert "Traceback" not in done.stderr + done.stdout, done.stderr[-3000:]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``asneeded ARGS`` in this process, through the console script's entry point (fast)."""
    import contextlib
    import io

    from asneeded.apps.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _visits(db: Path, code: str) -> dict[str, dict[str, float]]:
    with Store(db, create=False) as store:
        return {r.visit: r.measures() for r in load_outcomes(store, code)}


# -- outcomes -------------------------------------------------------------------------------


def test_parallel_outcome_records_of_the_console_script_keep_every_measure(tmp_path):
    """Four ``asneeded outcomes record`` processes at once, two visits x two measures: all four
    values are kept (old main lost a measure of each visit: a record replaced its visit)."""
    db = tmp_path / "s.db"
    with Store(db) as store:
        code = store.new_patient()
    jobs = [
        ("baseline", "--arat", "25"),
        ("baseline", "--grip-n", "40"),
        ("post", "--arat", "31"),
        ("post", "--mas", "1+"),
    ]

    def record(job: tuple[str, ...]) -> subprocess.CompletedProcess[str]:
        visit, *measure = job
        args = ["outcomes", "record", code, "--visit", visit, *measure, "--store", str(db)]
        return run_cli(*args, env=_env())

    with ThreadPoolExecutor(len(jobs)) as pool:
        runs = list(pool.map(record, jobs))
    for done in runs:
        _no_traceback(done)
        assert done.returncode == 0, done.stderr
    assert _visits(db, code) == {
        "baseline": {"arat": 25.0, "grip_n": 40.0},
        "post": {"arat": 31.0, "mas": 1.5},
    }


WORKER = textwrap.dedent(
    """
    import os, sys, time
    from asneeded.apps.cli.main import main

    folder, worker, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    args = sys.argv[4:]
    open(os.path.join(folder, f"ready-{worker}"), "w").close()
    for r in range(rounds):
        go = os.path.join(folder, f"go-{r}")
        while not os.path.exists(go):
            time.sleep(0.0002)
        code = main([a.replace("{code}", f"sub-{r + 1:04d}") for a in args])
        done = os.path.join(folder, f"done-{r}-{worker}")
        with open(done + ".tmp", "w") as fh:
            fh.write(str(code))
        os.replace(done + ".tmp", done)
    """
)


def _barrier_rounds(folder: Path, db: Path, jobs: list[list[str]], rounds: int) -> list[int]:
    """Run ``asneeded`` argument lists ``jobs`` in one worker process each, every round started
    at once by a file barrier; return every exit code."""

    def worker(i: int, job: list[str]) -> subprocess.Popen[str]:
        argv = [sys.executable, "-c", WORKER, str(folder), str(i), str(rounds), *job]
        return subprocess.Popen(
            [*argv, "--store", str(db)],
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

    procs = [worker(i, job) for i, job in enumerate(jobs)]
    try:
        codes = []
        deadline = time.monotonic() + 120
        while not all((folder / f"ready-{i}").exists() for i in range(len(jobs))):
            assert time.monotonic() < deadline, "the workers did not start"
            assert all(p.poll() is None for p in procs), [p.stderr.read() for p in procs]
            time.sleep(0.05)
        for r in range(rounds):
            (folder / f"go-{r}").touch()
            done = [folder / f"done-{r}-{i}" for i in range(len(jobs))]
            while not all(d.exists() for d in done):
                assert time.monotonic() < deadline, f"round {r} did not finish"
                assert all(p.poll() is None for p in procs), [p.stderr.read() for p in procs]
                time.sleep(0.005)
            codes += [int(d.read_text()) for d in done]
        for p in procs:
            p.wait(30)
            assert "Traceback" not in p.stderr.read()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return codes


def test_synchronized_recorders_lose_nothing(tmp_path):
    """Four recorders, one per visit, started together each round by a barrier, for ROUNDS
    rounds (a fresh patient each): every visit of every round is kept. On old main this lost
    visits in every round (its read-modify-write spanned two transactions); see the report for
    how many rounds it takes to catch."""
    db = tmp_path / "s.db"
    with Store(db) as store:
        codes = [store.new_patient() for _ in range(ROUNDS)]
    jobs = [
        ["outcomes", "record", "{code}", "--visit", v, "--arat", str(10 + i)]
        for i, v in enumerate(VISITS)
    ]
    exits = _barrier_rounds(tmp_path, db, jobs, ROUNDS)
    assert exits == [0] * (ROUNDS * len(jobs))
    kept = {code: _visits(db, code) for code in codes}
    expected = {v: {"arat": 10.0 + i} for i, v in enumerate(VISITS)}
    lost = {code: sorted(set(VISITS) - set(v)) for code, v in kept.items() if v != expected}
    assert not lost, f"visits lost: {lost}"


def test_outcomes_are_merged_per_measure_and_corrections_say_old_and_new(tmp_path):
    db = tmp_path / "s.db"
    with Store(db) as store:
        code = store.new_patient()

    def record(*args: str) -> subprocess.CompletedProcess[str]:
        done = _cli("outcomes", "record", code, *args, "--store", str(db))
        _no_traceback(done)
        return done

    first = record("--visit", "baseline", "--arat", "25", "--mas", "1+")
    assert first.returncode == 0 and "arat 25 (new)" in first.stdout
    second = record("--visit", "baseline", "--grip-n", "40", "--arat", "27")
    assert second.returncode == 0
    assert "arat 25 -> 27 (corrected)" in second.stdout and "grip_n 40 (new)" in second.stdout
    assert _visits(db, code) == {"baseline": {"arat": 27.0, "mas": 1.5, "grip_n": 40.0}}

    empty = record("--visit", "baseline")
    assert empty.returncode == 2 and "no measure given" in empty.stderr
    assert len(empty.stderr.strip().splitlines()) == 1
    cleared = record("--visit", "baseline", "--clear", "arat")
    assert cleared.returncode == 0 and "arat 27 removed" in cleared.stdout
    assert _visits(db, code) == {"baseline": {"mas": 1.5, "grip_n": 40.0}}
    unknown = record("--visit", "baseline", "--clear", "speed")
    assert unknown.returncode == 2 and "cannot clear 'speed'" in unknown.stderr


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--mas", "2.7", "not a Modified Ashworth grade"),
        ("--mas", "0.3", "not a Modified Ashworth grade"),
        ("--grip-n", "1e308", r"grip_n = 1e\+308 is outside its scale \(0 to 1000 N\)"),
        ("--pinch-n", "1e9", r"pinch_n = .* is outside its scale \(0 to 300 N\)"),
    ],
)
def test_out_of_scale_values_are_refused_at_the_boundary(tmp_path, option, value, message):
    import re

    from asneeded._validation import ParameterError

    field = option.removeprefix("--").replace("-", "_")
    with pytest.raises(ParameterError, match=message):
        OutcomeRecord("baseline", **{field: float(value)})
    db = tmp_path / "s.db"
    with Store(db) as store:
        code = store.new_patient()
    done = _cli(
        "outcomes", "record", code, "--visit", "baseline", option, value, "--store", str(db)
    )
    _no_traceback(done)
    assert done.returncode == 2 and re.search(message, done.stderr), done.stderr
    assert _visits(db, code) == {}


def test_edit_attributes_is_atomic_across_threads(open_store):
    """Eight threads x 10 read-modify-writes of one counter: none is lost (both backends)."""
    with open_store() as store:
        code = store.new_patient(attributes={"counter": 0})

    def bump(_: int) -> None:
        with open_store() as mine:
            for _ in range(10):
                mine.edit_attributes(code, lambda a: a.update(counter=a["counter"] + 1))

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(bump, range(8)))
    with open_store() as store:
        assert store.get_patient(code).attributes["counter"] == 80
        with pytest.raises(RuntimeError):  # an edit that raises writes nothing

            def broken(a):
                a["counter"] = -1
                raise RuntimeError("no")

            store.edit_attributes(code, broken)
        assert store.get_patient(code).attributes["counter"] == 80
        record_outcomes(store, code, OutcomeRecord("post", arat=3))
        assert store.get_patient(code).attributes["counter"] == 80  # other keys kept


# -- leases ---------------------------------------------------------------------------------

HOLDER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from asneeded.store import Store

    store = Store(sys.argv[1], lease_ttl_s=float(sys.argv[2]), lease_renew_s=float(sys.argv[3]))
    sid = store.start_session("sub-0001", {"software": "asneeded"})
    journal = store.open_journal(sid, 1, dof="elbow", kind="training", started_s=1.0)
    journal.append({"time_s": np.arange(10.0)})
    print("started", sid, flush=True)
    for line in sys.stdin:  # each line: record the next trial, say how it went
        try:
            store.record_trial(
                sid, int(line), dof="elbow", kind="training", started_s=0.0, ended_s=1.0,
                summary={}, controller_state=None, ticks={"time_s": np.arange(5.0)},
            )
            print("recorded", flush=True)
        except Exception as exc:
            print("refused:", type(exc).__name__, exc, flush=True)
    """
)


class Holder:
    """A process that starts a session of sub-0001 (taking its lease) and records on request."""

    def __init__(self, db: Path, ttl_s: float = 15.0, renew_s: float = 2.0) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", HOLDER, str(db), str(ttl_s), str(renew_s)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=_env(),
        )  # fmt: skip
        line = self.proc.stdout.readline()
        assert line.startswith("started"), line
        self.session_id = int(line.split()[1])

    def record(self, index: int) -> str:
        self.proc.stdin.write(f"{index}\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


@pytest.fixture
def leased_store(tmp_path):
    db = tmp_path / "s.db"
    with Store(db) as store:
        store.new_patient(preset="isci-moderate")
    return db


def test_a_second_session_of_a_patient_in_session_is_refused(leased_store):
    holder = Holder(leased_store)
    try:
        done = run_cli(
            "session", "run", "--patient", "sub-0001", "--minutes", "1", "--no-ticks",
            "--store", str(leased_store), env=_env(),
        )  # fmt: skip
        _no_traceback(done)
        assert done.returncode != 0
        line = done.stderr.strip().splitlines()[-1]
        assert line.startswith("error: patient sub-0001 is in session 1, live since "), line
        assert "wait until that session ends" in line

        # from Python, in another process (this one): refused the same way, re-entrant or not
        with Store(leased_store) as other:
            with pytest.raises(PatientBusyError, match=r"patient sub-0001 is in session 1"):
                other.start_session("sub-0001", {})
            with (
                pytest.raises(PatientBusyError, match="live since"),
                other.lease_patient("sub-0001"),
            ):
                pass
            assert [s.id for s in other.list_sessions()] == [1]

        # store check --repair leaves the live session, its journal and its files alone
        check = run_cli("store", "check", "--repair", "--store", str(leased_store), env=_env())
        _no_traceback(check)
        assert check.returncode == 0, check.stdout + check.stderr
        assert "session 1: live (recording), left alone" in check.stdout
        assert (leased_store.parent / "s.ticks/session-1/.trial-1.journal").exists()
        assert holder.record(0) == "recorded"  # the run goes on
        with Store(leased_store, create=False) as store:
            assert store.get_session(1).status == "running"
            assert [t.index for t in store.get_session(1).trials] == [0]
    finally:
        holder.close()
    # the holder is gone (killed): its patient is free at once on this host
    with Store(leased_store) as store:
        report = store.check(repair=True)
        assert report.running_sessions == (1,) and report.interrupted_trials == ((1, 1, 10),)
        sid = store.start_session("sub-0001", {})
        store.end_session(sid)


def test_a_paused_holder_keeps_its_lease_while_renewing_and_loses_it_when_it_expires(
    leased_store,
):
    """A holder alive but stopped (SIGSTOP) stops renewing: its lease blocks others until it
    expires (not forever), and the holder, resumed, can no longer record into its session."""
    holder = Holder(leased_store, ttl_s=1.0, renew_s=0.1)
    try:
        time.sleep(1.5)  # > ttl: the renewals keep it
        with Store(leased_store) as other:
            with pytest.raises(PatientBusyError), other.lease_patient("sub-0001"):
                pass
            os.kill(holder.proc.pid, signal.SIGSTOP)
            time.sleep(1.3)  # no renewal for longer than its ttl
            with other.lease_patient("sub-0001"):
                assert other.holds_lease("sub-0001")
                os.kill(holder.proc.pid, signal.SIGCONT)
                answer = holder.record(0)
                assert answer.startswith("refused: PatientBusyError"), answer
                assert "lost its lease" in answer
            assert not other.holds_lease("sub-0001")
    finally:
        os.kill(holder.proc.pid, signal.SIGCONT)
        holder.close()


def test_lease_api_is_reentrant_and_start_session_shares_it(open_store):
    with open_store() as store, open_store() as other:
        code = store.new_patient()
        with store.lease_patient(code):
            with store.lease_patient(code):  # re-entrant
                assert store.holds_lease(code)
            assert store.holds_lease(code)
            with pytest.raises(PatientBusyError, match="no session started yet"):
                other.start_session(code, {})
            sid = store.start_session(code, {})
            with pytest.raises(PatientBusyError, match=f"already in session {sid}"):
                store.start_session(code, {})
            with pytest.raises(PatientBusyError, match=f"is in session {sid}, live since"):
                other.start_session(code, {})
            store.record_trial(
                sid, 0, dof="elbow", kind="training", started_s=0.0, ended_s=1.0,
                summary={}, controller_state=None,
            )  # fmt: skip
            store.end_session(sid)
            assert store.holds_lease(code)  # the outer block still holds it
            sid2 = store.start_session(code, {})  # the next session of the programme
            store.end_session(sid2)
        assert not store.holds_lease(code)
        sid3 = other.start_session(code, {})  # free: taken implicitly, released at the end
        assert other.holds_lease(code)
        other.end_session(sid3, status="aborted")
        assert not other.holds_lease(code)
        with pytest.raises(StoreError, match="unknown patient"), store.lease_patient("sub-0404"):
            pass
        assert store.check().ok


def test_delete_patient_deletes_only_what_a_run_added(open_store):
    with open_store() as store:
        empty = store.new_patient(preset="isci-moderate")
        store.update_attributes(empty, {"virtual_patient": {"elbow": {"x": 1.0}}})
        with store.lease_patient(empty):
            store.delete_patient(empty)  # what a refused run left: gone, lease and all
        assert not store.holds_lease(empty)
        with pytest.raises(StoreError, match="unknown patient"):
            store.get_patient(empty)

        measured = store.new_patient()
        record_outcomes(store, measured, OutcomeRecord("baseline", arat=20))
        with pytest.raises(StoreError, match="has recorded data \\(clinical_outcomes\\)"):
            store.delete_patient(measured)
        treated = store.new_patient(preset="isci-moderate")
        store.end_session(store.start_session(treated, {}))
        with pytest.raises(StoreError, match="has 1 session"):
            store.delete_patient(treated)
        busy = store.new_patient()
        with open_store() as other, other.lease_patient(busy), pytest.raises(PatientBusyError):
            store.delete_patient(busy)
        store.delete_patient(busy)
        assert [p.code for p in store.list_patients()] == [measured, treated]


def test_empty_patients_are_information_in_store_check(open_store):
    with open_store() as store:
        a = store.new_patient()
        b = store.new_patient()
        record_outcomes(store, b, OutcomeRecord("baseline", arat=20))
        report = store.check()
        assert report.ok and report.empty_patients == (a,)
        assert f"patients with no session and no outcomes: {a} (information)" in str(report)


def test_record_trial_checks_the_lease_in_its_own_transaction(tmp_path):
    """A holder that lost its lease to another Store (renewal stopped, lease expired) is refused
    when it records, in-process, without any sleep longer than the lease."""
    db = tmp_path / "s.db"
    with Store(db, lease_ttl_s=0.3, lease_renew_s=0.1) as a, Store(db) as b:
        code = a.new_patient()
        sid = a.start_session(code, {})
        a._stop.set()  # as if the process hung: no more renewals
        deadline = time.monotonic() + 10
        while True:
            try:
                with b.lease_patient(code):
                    with pytest.raises(PatientBusyError, match="lost its lease"):
                        a.record_event(sid, 1.0, "note", "after the lease was lost")
                    with pytest.raises(PatientBusyError):
                        a.record_trial(
                            sid, 0, dof="elbow", kind="training", started_s=0.0, ended_s=1.0,
                            summary={}, controller_state=None, ticks={"t": np.arange(3.0)},
                        )  # fmt: skip
                break
            except PatientBusyError:
                assert time.monotonic() < deadline
                time.sleep(0.05)
        assert not (a.ticks_dir / "session-1" / "trial-0.parquet").exists()


def test_concurrent_leases_from_threads_admit_one_holder(open_store):
    """Eight Store objects race for one patient's lease: exactly one wins (both backends)."""
    with open_store() as store:
        code = store.new_patient()
    stores = [open_store() for _ in range(8)]
    start = threading.Barrier(len(stores))
    won: list[int] = []

    def race(i: int) -> None:
        start.wait()
        try:
            stores[i]._acquire(code)
            won.append(i)
        except PatientBusyError:
            pass

    try:
        with ThreadPoolExecutor(len(stores)) as pool:
            list(pool.map(race, range(len(stores))))
        assert len(won) == 1, won
    finally:
        for s in stores:
            s.close()
