"""Defects a new user meets early (issue 12, the MAHI Exo-II and session side).

Each test names the defect it pins and fails without its fix: a session named by its store id as
if it were the patient's session number; `session show --json` of a real-time session without
its tick timing; a progress bar that counts whole sessions only; a preset of the other device
called "unknown"; `session run --help` mixing both devices' options (and, found on the way, the
help itself failing on the rich markup of ``--inject``'s help).
"""

from __future__ import annotations

import html
import io
import itertools
import json
import re

import pytest
from rich.console import Console

from asneeded.session.protocols import ProtocolParams
from asneeded.session.realtime import TickTiming
from asneeded.session.therapy import TherapyConfig, run_programme
from asneeded.store import Store
from cli_inprocess import check_clean_end, run


def _ok(argv: list[str]):
    ran = run(argv, timeout_s=120)
    assert ran.code == 0 and not check_clean_end(ran), ran
    return ran


def _error(argv: list[str]) -> str:
    ran = run(argv)
    assert ran.code == 2 and not check_clean_end(ran), ran
    return ran.err


def _short_session(db: str, *extra: str):
    return _ok(["session", "run", "--minutes", "1", "--no-ticks", "--store", db, *extra])


# ------------------------------------------------ the store id and the patient's session number
@pytest.fixture(scope="module")
def two_patients(tmp_path_factory) -> str:
    """Store ids 1 and 3 are sub-0001's sessions 1 and 2; id 2 is sub-0002's session 1."""
    db = str(tmp_path_factory.mktemp("usability") / "s.db")
    _short_session(db, "--patient-preset", "isci-mild")
    _short_session(db, "--patient-preset", "isci-moderate")
    ran = _short_session(db, "--patient", "sub-0001")
    assert "session id 3: sub-0001's session 2 recorded" in ran.out, ran
    assert "session 2 (id 3)" not in ran.out  # the old table title
    return db


def test_session_show_names_the_store_id_and_the_patients_session(two_patients) -> None:
    out = _ok(["session", "show", "2", "--store", two_patients]).out
    assert "session id 2: sub-0002's session 1 (completed)" in out
    assert "session 2 of sub-0002" not in out  # the wording that read as the patient's number
    shown = json.loads(_ok(["session", "show", "3", "--store", two_patients, "--json"]).out)
    assert (shown["id"], shown["patient"], shown["session_number"]) == (3, "sub-0001", 2)


def test_sessions_list_says_which_number_is_which(two_patients) -> None:
    listed = json.loads(_ok(["sessions", "list", "--store", two_patients, "--json"]).out)
    assert [(s["id"], s["patient"], s["session_number"]) for s in listed] == [
        (1, "sub-0001", 1),
        (2, "sub-0002", 1),
        (3, "sub-0001", 2),
    ]
    table = run(["sessions", "list", "--store", two_patients]).out
    header = " ".join(table.splitlines()[1:3])
    assert "session" in header and "id" in header and "patient's" in header, table
    assert re.search(r"│ 3\s+│ sub-0001\s+│ 2\s+│", table), table


def test_reports_name_a_session_the_same_way(two_patients, tmp_path) -> None:
    _ok(["report", "session", "2", "--store", two_patients, "--out", str(tmp_path / "r")])
    page = html.unescape((tmp_path / "r" / "report.html").read_text())
    assert "<title>Session id 2: sub-0002's session 1</title>" in page
    _ok(["report", "patient", "sub-0001", "--store", two_patients, "--out", str(tmp_path / "p")])
    sessions = (tmp_path / "p" / "sessions.csv").read_text().splitlines()
    assert [line.split(",")[:2] for line in sessions] == [
        ["session_id", "session"], ["1", "1"], ["3", "2"]
    ]  # fmt: skip


def test_a_session_without_a_recorded_number_is_numbered_among_its_patients(tmp_path) -> None:
    """An elbow-exoskeleton session's manifest has no session_number: it was listed as None."""
    db = tmp_path / "exo.db"
    with Store(db) as store:
        code = store.new_patient(preset="delgado-s1")
        for _ in range(2):
            sid = store.start_session(code, {"controller": {"kind": "fsr"}})
            store.end_session(sid)
    listed = json.loads(_ok(["sessions", "list", "--store", str(db), "--json"]).out)
    assert [s["session_number"] for s in listed] == [1, 2]
    out = _ok(["session", "show", "2", "--store", str(db)]).out
    assert "session id 2: sub-0001's session 2" in out


# ------------------------------------------------ session show --json of a real-time session
def test_session_show_json_has_the_real_time_timing_and_link_stats(tmp_path) -> None:
    """The runner stores them as events "timing" and "link" (``therapy._record_timing``);
    `session show --json` gave only the events' kinds and causes."""
    timing = TickTiming(0.001)
    for k in range(200):
        deadline = 1.0 + k * 0.001
        timing.tick(deadline, deadline + (0.002 if k == 50 else 0.0001))  # one missed deadline
    summary = timing.summary()
    link = {"frames_sent": 412, "lost_frames": 1, "latency_ms_p50": 0.4, "connected": True}
    db = tmp_path / "rt.db"
    with Store(db) as store:
        sid = store.start_session(store.new_patient(preset="isci-moderate"), {"seed": 0})
        store.record_event(sid, 0.2, "timing", "elbow", {**summary, "dof": "elbow"})
        store.record_event(sid, 0.2, "link", "elbow", {**link, "dof": "elbow"})
        store.end_session(sid)
    shown = json.loads(_ok(["session", "show", "1", "--store", str(db), "--json"]).out)
    rt = shown["realtime"]
    assert rt["timing"]["elbow"] == pytest.approx(summary)
    assert rt["timing"]["elbow"]["ticks"] == 200 and rt["timing"]["elbow"]["missed"] == 1
    assert rt["link"]["elbow"] == link
    text = _ok(["session", "show", "1", "--store", str(db)]).out
    assert "timing elbow: 200 ticks" in text and "missed deadlines 1" in text


def test_a_simulated_session_has_no_real_time_stats(two_patients) -> None:
    shown = json.loads(_ok(["session", "show", "1", "--store", two_patients, "--json"]).out)
    assert shown["realtime"] is None


# ------------------------------------------------ progress within a session
def test_progress_is_reported_within_each_session(tmp_path) -> None:
    """``on_progress(done_s, total_s)`` after every movement, in simulated seconds of the
    session's blocks: it rises, movement by movement, to the whole budget."""
    cfg = TherapyConfig(
        dofs=("elbow", "forearm"),
        protocol=ProtocolParams(session_minutes=2.0, setup_minutes=0.2),
        record_ticks=False,
    )
    calls: list[tuple[float, float]] = []
    with Store(tmp_path / "p.db") as store:
        (rep,) = run_programme(
            store, "isci-mild", cfg, sessions=1, on_progress=lambda d, t: calls.append((d, t))
        )
        n_trials = len(store.get_session(rep.session_id).trials)
    total = cfg.protocol.working_s
    assert {t for _, t in calls} == {total}
    done = [d for d, _ in calls]
    assert len(done) >= n_trials  # at least once per movement: 2 x (2 + 8) unpowered + training
    assert all(b >= a for a, b in itertools.pairwise(done))
    p = cfg.protocol
    assert done[0] == pytest.approx(p.calibration_s + p.inter_trial_s)  # the first movement
    assert done[-1] == pytest.approx(total)
    assert total / 2 in done  # the first DOF's share done, then the second's begins


def test_the_cli_shows_simulated_time_within_the_session(tmp_path, monkeypatch) -> None:
    import asneeded.apps.cli.session as session_cli

    screen = io.StringIO()
    terminal = Console(file=screen, force_terminal=True, width=120)
    monkeypatch.setattr(session_cli, "console", terminal)
    _short_session(str(tmp_path / "t.db"), "--patient-preset", "isci-mild")
    shown = screen.getvalue()
    assert re.search(r"\d+\.\d/0\.9 simulated min", shown), shown[-2000:]
    assert "session id 1: sub-0001's session 1 recorded" in shown


# ------------------------------------------------ a preset of the other device
def test_an_elbow_exoskeleton_subject_on_the_mahi_says_add_device_elbow_exo() -> None:
    err = _error(["session", "run", "--patient-preset", "delgado-s2"])
    assert "elbow exoskeleton" in err and "add --device elbow-exo" in err
    assert "unknown" not in err


def test_a_mahi_preset_on_the_elbow_exoskeleton_says_it_is_the_mahis() -> None:
    err = _error(["session", "run", "--patient-preset", "isci-mild", "--device", "elbow-exo"])
    assert "MAHI Exo-II patient preset" in err and "drop --device elbow-exo" in err


def test_an_unknown_preset_lists_both_devices_names() -> None:
    err = _error(["session", "run", "--patient-preset", "nobody"])
    assert "unknown preset 'nobody'" in err and "isci-mild" in err and "delgado-s2" in err


def test_the_elbow_exoskeleton_needs_no_controller_option() -> None:
    """--device elbow-exo alone takes its controller (fsr); it asked for --controller fsr."""
    err = _error(
        ["session", "run", "--patient-preset", "delgado-s2", "--device", "elbow-exo",
         "--minutes", "5"]
    )  # fmt: skip
    assert "--minutes do not apply to --device elbow-exo" in err


def test_a_stored_exoskeleton_patient_on_the_mahi_says_add_device_elbow_exo(tmp_path) -> None:
    db = tmp_path / "x.db"
    with Store(db) as store:
        store.new_patient(preset="delgado-s4")
    err = _error(["session", "run", "--patient", "sub-0001", "--store", str(db)])
    assert "delgado-s4" in err and "add --device elbow-exo" in err


# ------------------------------------------------ session run --help in panels
PANELS = {
    "Common": ["--patient-preset", "--patient", "--device", "--controller", "--sessions", "--seed"],
    "MAHI Exo-II": ["--dof", "--minutes", "--recovery", "--evaluation-round-trips",
                    "--calibration-s", "--evaluation-s"],
    "Elbow exoskeleton": ["--rom", "--speed", "--trials", "--emg", "--aan", "--dwell"],
    "Real-time device": ["--lockstep", "--inject"],
    "Output": ["--store", "--ticks-dir", "--ticks", "--report", "--out"],
}  # fmt: skip


def _panels(help_text: str) -> dict[str, list[str]]:
    """Each box of rich's help (``╭─ Title ─...╮`` ... ``╰─...╯``) and the options in it."""
    found: dict[str, list[str]] = {}
    title = None
    for line in help_text.splitlines():
        head = re.match(r"\s*╭─ (.+?) ─", line)
        if head:
            title = head.group(1)
            found[title] = []
        elif line.strip().startswith("╰"):
            title = None
        elif title is not None:
            option = re.match(r"\s*│ (--[a-z0-9-]+)", line)
            if option:
                found[title].append(option.group(1))
    return found


def test_session_run_help_groups_the_options_by_device(monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "160")
    ran = run(["session", "run", "--help"])
    assert ran.code == 0 and "Traceback" not in ran.err and "MarkupError" not in ran.err, ran
    panels = _panels(ran.out)
    for prefix, options in PANELS.items():
        (title,) = [t for t in panels if t.startswith(prefix)]
        assert panels[title] == options, (title, panels[title])
    grouped = [o for options in PANELS.values() for o in options]
    assert len(grouped) == 25 and len(set(grouped)) == 25
    assert "KIND[=VALUE][@WHEN][/SECONDS]" in ran.out  # shown as written, not taken as markup


def test_the_help_of_every_command_prints(monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "120")
    commands = [
        ["session", "run"], ["session", "show"], ["sessions", "list"], ["store", "check"],
        ["report", "session"], ["report", "patient"], ["report", "study"], ["study", "assign"],
        ["emulate"],
    ]  # fmt: skip
    for argv in commands:
        ran = run([*argv, "--help"])
        assert ran.code == 0 and "error" not in ran.err, ran
