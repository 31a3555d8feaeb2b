"""The fault campaign: every injectable fault at every moment of the protocol, through the CLI.

Each run is ``asneeded session run --device emulator`` (real time, and ``--lockstep``) of a short
session (two 1 s calibration movements, four 1 s evaluation movements, then training), with one
fault injected by the emulator at one moment:

- during calibration (``@m1+0.4``: 0.4 s into the first movement),
- during an evaluation movement (``@m4+0.4``),
- during a training movement (``@m7+0.4``),
- between movements (``@end4``: as the host ends the fourth movement, before the fifth begins).

The faults: the emulator's link faults (``drop=1``, ``corrupt=1``, ``delay=200``, ``duplicate``,
``disconnect``, ``silence``), its sensor faults (``stall``, ``nan``, ``jump``) and its process
killed (``crash``: SIGKILL from within, at that exact moment; a kill from outside is
``test_killing_the_emulator_from_outside``). Injected without an end, a fault either cannot be
survived (the device is gone, or its cause never goes away: the session must end "aborted",
exit 3) or is survived as designed (duplicates are dropped by the host and counted in the
session's "link" event; an encoder jump is latched by the device, which resets once the jump is
over). Injected for 0.3 s (``/0.3``), every clearable fault must be survived: a fault event, the
operator's reset once the cause is gone, the session "completed".

What every run must show (``_check``): it ends within RUN_BOUND_S; no traceback; the exit code,
the stored status and the printed outcome agree; an aborted session has an event that says why
and, for a lost device, a DEVICE_LOST fault; a completed one has every fault followed by the
operator's reset; after every fault the torque sent reaches 0 within the fade time (from the
tripping tick, plus a tick) and stays 0 to the movement's end; every stored trial's ticks are
readable and ``asneeded store check`` finds the store consistent.

CI runs a short form (every fault at three of the four moments: two in lock step, one in real
time, in turn; the clearable faults for 0.3 s once each, 36 runs); ``ASNEEDED_FAULT_CAMPAIGN=full``
runs every combination in both paces (128 runs, about 35 minutes on 2 cores). Runs go two at a
time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from asneeded.store import Store, StoreError

FULL = os.environ.get("ASNEEDED_FAULT_CAMPAIGN", "").lower() == "full"

#: The longest a run may take, s (start-up ~5 s, the session ~10 s of movements, three refused
#: resets 1 s apart, the emulator's stop; a loaded CI machine doubles it).
RUN_BOUND_S = 150.0

MOMENTS = {
    "calibration": "m1+0.4",
    "evaluation": "m4+0.4",
    "training": "m7+0.4",
    "between": "end4",
}
#: kind -> (the injection's text without its moment, whether it can be survived when permanent)
FAULTS = {
    "drop": ("drop=1", False),
    "corrupt": ("corrupt=1", False),
    "delay": ("delay=200", False),
    "duplicate": ("duplicate=0.5", True),
    "disconnect": ("disconnect", False),
    "stall": ("stall", False),
    "nan": ("nan", False),
    "jump": ("jump=0.3", None),  # latched by the device; survived unless it leaves the range
    "silence": ("silence", False),
    "crash": ("crash", False),
}
CLEARABLE = ("drop", "corrupt", "delay", "stall", "nan", "silence")
PACES = ("lockstep", "realtime")
SESSION_ARGS = (
    "--patient-preset", "isci-moderate", "--minutes", "0.3", "--evaluation-round-trips", "1",
    "--calibration-s", "1", "--evaluation-s", "1", "--device", "emulator",
)  # fmt: skip


@dataclass(frozen=True)
class Case:
    kind: str
    moment: str
    pace: str
    transient: bool = False

    @property
    def spec(self) -> str:
        text, _ = FAULTS[self.kind]
        return f"{text}@{MOMENTS[self.moment]}" + ("/0.3" if self.transient else "")

    @property
    def survivable(self) -> bool | None:
        return True if self.transient else FAULTS[self.kind][1]

    @property
    def name(self) -> str:
        return f"{self.pace}-{self.kind}-{self.moment}" + ("-0.3s" if self.transient else "")


def _cases() -> list[Case]:
    cases = []
    names = list(MOMENTS)
    for pace in PACES:
        for n, kind in enumerate(FAULTS):
            moments = names
            if not FULL:  # in turn: two moments in lock step, a third in real time
                picks = (n, n + 2) if pace == "lockstep" else (n + 1,)
                moments = [names[i % len(names)] for i in picks]
            cases += [Case(kind, m, pace) for m in moments]
    for n, kind in enumerate(CLEARABLE):
        if FULL:
            cases += [Case(kind, m, p, True) for p in PACES for m in MOMENTS]
        else:
            moment = ("evaluation", "training", "between")[n % 3]
            cases.append(Case(kind, moment, "lockstep", True))
    return cases


CASES = _cases()


@dataclass
class Run:
    case: Case
    folder: Path
    returncode: int
    stdout: str
    stderr: str
    seconds: float


def _cli(args: list[str], env: dict[str, str], cwd: Path, timeout: float):
    exe = Path(sys.executable).with_name("asneeded")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "asneeded"]
    return subprocess.run(
        [*cmd, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout
    )


def _run(case: Case, root: Path) -> Run:
    folder = root / case.name
    folder.mkdir()
    env = {**os.environ, "ASNEEDED_STORE": str(folder / "s.db"), "HOME": str(folder)}
    args = ["session", "run", *SESSION_ARGS, "--inject", case.spec]
    if case.pace == "lockstep":
        args.append("--lockstep")
    t0 = time.monotonic()
    try:
        proc = _cli(args, env, folder, RUN_BOUND_S)
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        err = exc.stderr.decode() if isinstance(exc.stderr, bytes) else exc.stderr or ""
        return Run(case, folder, -999, out, err, time.monotonic() - t0)
    return Run(case, folder, proc.returncode, proc.stdout, proc.stderr, time.monotonic() - t0)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Run]:
    """Every run of the campaign, two at a time (started once for the module)."""
    root = tmp_path_factory.mktemp("campaign")
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda c: _run(c, root), CASES))
    summary = {r.case.name: [r.returncode, round(r.seconds, 1)] for r in runs}
    print("fault campaign (exit, seconds):", json.dumps(summary))
    return {r.case.name: r for r in runs}


def _fade_checks(store: Store, session_id: int, detail, limits: dict) -> list[str]:
    """After every fault the torque sent reaches 0 within the fade (from the tick that tripped,
    plus a tick) and stays 0 until the movement ends."""
    problems = []
    fade = float(np.max(limits["fade_time_s"]))
    trials = {t.index: t for t in detail.trials}
    for e in detail.events:
        if e.kind != "fault" or e.cause == "DEVICE_LOST" or e.trial_index not in trials:
            continue
        trial = trials[e.trial_index]
        if trial.ticks_path is None or not (trial.started_s <= e.time_s <= trial.ended_s):
            continue  # a trip between movements: no torque was being sent
        ticks = store.load_ticks(session_id, trial.index)
        t, sent = ticks["time_s"], ticks["applied_nm"]
        after = t >= e.time_s + fade + 0.002  # the trip's tick + the fade + a tick of rounding
        if np.any(np.abs(sent[after]) > 0):
            worst = float(np.max(np.abs(sent[after])))
            problems.append(f"trial {trial.index}: {worst:g} N·m sent after the fade of {e.cause}")
    return problems


def _check(run: Run) -> list[str]:
    """Everything a run must show; the list of what it did not."""
    case = run.case
    problems = []
    if run.returncode == -999:
        return [f"did not end within {RUN_BOUND_S:g} s"]
    if "Traceback" in run.stderr or "Traceback" in run.stdout:
        problems.append("a traceback reached the user")
    db = run.folder / "s.db"
    if not db.exists():
        return [*problems, f"no store (exit {run.returncode}): {run.stderr[-400:]}"]
    with Store(db) as store:
        sessions = store.list_sessions()
        if len(sessions) != 1:
            return [*problems, f"{len(sessions)} sessions stored: {run.stderr[-400:]}"]
        detail = store.get_session(sessions[0].id)
        status = str(detail.status)
        aborted = [e for e in detail.events if e.kind == "session" and e.cause == "aborted"]
        faults = [e for e in detail.events if e.kind == "fault"]
        resets = [e for e in detail.events if e.cause == "operator reset"]
        # the exit code, the stored status and what the operator was told agree
        if run.returncode == 0:
            if status != "completed" or aborted:
                problems.append(f"exit 0 but the session is {status}")
            for f in faults:  # survived as designed: the operator reset after each fault
                if not any(r.time_s >= f.time_s for r in resets):
                    problems.append(f"fault {f.cause} at {f.time_s:.2f} s never reset")
            if case.survivable is False:
                problems.append(f"a permanent {case.kind} was called survived")
            if case.kind == "duplicate":
                link = [e for e in detail.events if e.kind == "link"]
                if not link or not link[0].detail.get("duplicate_frames"):
                    problems.append("no link event counts the duplicates the host dropped")
            elif not faults:
                problems.append(f"{case.kind} left no fault event")
        elif run.returncode == 3:
            if status != "aborted" or not aborted:
                problems.append(f"exit 3 but the session is {status} with no abort event")
            if "session aborted" not in run.stderr:
                problems.append("the operator was not told the session was aborted")
            if case.survivable is True:
                problems.append(f"{case.name} should have been survived: {run.stderr[-300:]}")
            if not faults:
                problems.append("aborted without a fault event")
            if case.kind in ("disconnect", "crash") and not any(
                f.cause == "DEVICE_LOST" for f in faults
            ):
                problems.append("the lost device is not a DEVICE_LOST fault")
        else:
            problems.append(f"exit {run.returncode}: {run.stderr[-400:]}")
        # every stored trial is readable
        for t in detail.trials:
            if t.ticks_path is not None:
                try:
                    store.load_ticks(detail.id, t.index)
                except Exception as exc:
                    problems.append(f"trial {t.index} unreadable: {exc}")
        limits = detail.manifest["supervisor"]["elbow"]
        problems += _fade_checks(store, detail.id, detail, limits)
        report = store.check()  # what `asneeded store check` runs: nothing unfinished or damaged
        if not report.ok:
            problems.append(f"store check: {str(report)[-300:]}")
    return problems


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_fault_campaign(campaign: dict[str, Run], case: Case, record_property) -> None:
    run = campaign[case.name]
    record_property("seconds", round(run.seconds, 1))
    record_property("exit", run.returncode)
    problems = _check(run)
    assert not problems, f"{case.spec} ({case.pace}): " + "; ".join(problems)


def test_the_campaign_covers_every_fault_moment_and_pace() -> None:
    """Short form: every fault at three of the four moments (two in lock step, one in real
    time), every moment in both paces; full form: every combination."""
    assert {c.kind for c in CASES} == set(FAULTS)
    permanent = [c for c in CASES if not c.transient]
    for kind in FAULTS:
        moments = {c.moment for c in permanent if c.kind == kind}
        assert len(moments) == (4 if FULL else 3), (kind, moments)
        assert {c.pace for c in permanent if c.kind == kind} == set(PACES)
    for pace in PACES:
        assert {c.moment for c in permanent if c.pace == pace} == set(MOMENTS)
    assert {c.kind for c in CASES if c.transient} == set(CLEARABLE)


@pytest.mark.parametrize("where", ["built-in", "serial"])
def test_killing_the_emulator_from_outside(tmp_path: Path, where: str) -> None:
    """SIGKILL of the emulator during training: the one ``--device emulator`` starts (found as
    the CLI's child process), or an ``asneeded emulate`` behind ``--device serial:PORT``. The
    session ends aborted with DEVICE_LOST, exit 3, within the bound; the trials kept are
    readable. (Before, each ended "completed", exit 0, with no fault.)"""
    env = {**os.environ, "ASNEEDED_STORE": str(tmp_path / "s.db"), "HOME": str(tmp_path)}
    exe = Path(sys.executable).with_name("asneeded")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "asneeded"]
    args = [*cmd, "session", "run", *SESSION_ARGS, "--lockstep", "--minutes", "0.5"]
    emulator = None
    if where == "serial":
        emulator = subprocess.Popen(
            [*cmd, "emulate", "--pace", "lockstep", "--no-stdin"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert emulator.stdout is not None
        port = emulator.stdout.readline().removeprefix("port: ").strip()
        args[args.index("emulator")] = f"serial:{port}"
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path
    )
    killed = False
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None and not killed:
            time.sleep(0.05)
            targets = [emulator.pid] if emulator is not None else _children(proc.pid)
            if not targets:
                continue
            try:
                with Store(tmp_path / "s.db", create=False) as store:  # a reader
                    sessions = store.list_sessions()
                    n = len(store.get_session(sessions[0].id).trials) if sessions else 0
            except StoreError:  # not there yet, or not yet a store
                continue
            if n >= 7:  # calibration, evaluation and a training movement kept: training goes on
                for pid in targets:
                    os.kill(pid, 9)
                killed = True
        _, err = proc.communicate(timeout=RUN_BOUND_S)
    finally:
        for p in (proc, emulator):
            if p is not None and p.poll() is None:
                p.kill()
    assert killed, "the session ended before training began"
    assert proc.returncode == 3, err
    assert "Traceback" not in err and "session aborted" in err and "device was lost" in err
    with Store(tmp_path / "s.db") as store:
        detail = store.get_session(store.list_sessions()[0].id)
        assert str(detail.status) == "aborted"
        assert any(e.kind == "fault" and e.cause == "DEVICE_LOST" for e in detail.events)
        for t in detail.trials:
            if t.ticks_path is not None:
                assert len(store.load_ticks(detail.id, t.index)["time_s"]) > 0


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        found += [int(x) for x in text.split()]
    return found
