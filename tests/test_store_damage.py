"""Damaged stores: every damaged database page and tick file is found by ``store check``, no
command ends in a traceback, ``--repair`` repairs what it can and says what it cannot; opening
never creates anything in a foreign or missing store; schema versions and their migration.

The store is a real one: ``asneeded session run`` (ticks on) through the console script, copied
for each case. The page sweep runs the commands in this process through the console script's
entry point (:func:`asneeded.apps.cli.main.main`), one case also through the script itself.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sqlite3
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from asneeded.store import (
    SCHEMA_VERSION,
    Store,
    StoreDamagedError,
    StoreError,
    StoreReadOnlyError,
)
from clitools import run_cli

PAGE = 4096
SEED = 20240611
KNOWN_PAGES = (0, 3, 4, 6, 9, 10, 11, 12)  # dd seek= of issue 11 (header, tables, indexes)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``asneeded ARGS`` in this process, through the console script's entry point."""
    from asneeded.apps.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _clean_end(done: subprocess.CompletedProcess[str]) -> None:
    """Success, or a non-zero exit with one ``error:`` line on stderr; never a traceback."""
    assert "Traceback" not in done.stdout + done.stderr, done.stderr[-2000:]
    if done.returncode != 0 and done.stderr.strip():
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A store with one recorded session of sub-0001 (every tick kept)."""
    folder = tmp_path_factory.mktemp("recorded")
    db = folder / "s.db"
    env = os.environ | {"ASNEEDED_DEBUG": "1"}
    done = run_cli(
        "session", "run", "--patient-preset", "isci-moderate", "--minutes", "1",
        "--store", str(db), env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    with sqlite3.connect(db) as raw:  # everything in the main file (no -wal left)
        raw.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return db


@pytest.fixture
def copy(recorded, tmp_path) -> Path:
    db = tmp_path / "s.db"
    shutil.copy(recorded, db)
    shutil.copytree(recorded.parent / "s.ticks", tmp_path / "s.ticks")
    return db


def _pages(db: Path) -> list[int]:
    n = db.stat().st_size // PAGE
    rng = np.random.default_rng(SEED)
    drawn = rng.choice(np.arange(1, n), size=min(4, n - 1), replace=False)
    return sorted({p for p in KNOWN_PAGES if p < n} | {int(p) for p in drawn})


def _damage_page(db: Path, page: int) -> None:
    noise = np.random.default_rng([SEED, page]).integers(0, 256, PAGE, dtype=np.uint8)
    with open(db, "r+b") as fh:
        fh.seek(page * PAGE)
        fh.write(noise.tobytes())


def test_every_damaged_page_is_found_and_no_command_ends_in_a_traceback(copy):
    pristine = copy.read_bytes()
    pages = _pages(copy)
    assert len(pages) >= 8
    ok = _cli("store", "check", "--store", str(copy))
    assert ok.returncode == 0 and "store is consistent" in ok.stdout
    for page in pages:
        copy.write_bytes(pristine)
        _damage_page(copy, page)
        check = _cli("store", "check", "--store", str(copy))
        _clean_end(check)
        assert check.returncode == 1, f"page {page}: {check.stdout}"
        assert "database damaged" in check.stdout, f"page {page}: {check.stdout}"
        repair = _cli("store", "check", "--repair", "--store", str(copy))
        _clean_end(repair)
        assert repair.returncode == 1 and "restore the store from a backup" in repair.stdout
        for args in (
            ("sessions", "list"),
            ("session", "show", "1"),
            ("outcomes", "show", "sub-0001"),
            ("report", "session", "1", "--out", str(copy.parent / f"report-{page}")),
        ):
            done = _cli(*args, "--store", str(copy))
            _clean_end(done)
            if done.returncode:
                assert "damaged or unreadable" in done.stderr, (page, args, done.stderr)


def test_the_console_script_reports_a_damaged_page_in_one_line(copy):
    _damage_page(copy, 12)
    env = os.environ | {"ASNEEDED_DEBUG": "1"}
    commands = [
        ("store", "check"),
        ("sessions", "list"),
        ("session", "show", "1"),
        ("report", "session", "1", "--out", str(copy.parent / "report")),
        ("outcomes", "show", "sub-0001"),
        ("session", "run", "--patient", "sub-0001", "--minutes", "1", "--no-ticks"),
    ]
    with ThreadPoolExecutor(3) as pool:
        runs = list(pool.map(lambda a: run_cli(*a, "--store", str(copy), env=env), commands))
    for args, done in zip(commands, runs, strict=True):
        _clean_end(done)
        assert done.returncode != 0 or args[0] != "store", done.stdout
    assert "database damaged" in runs[0].stdout


def _trials(db: Path) -> dict[str, list[int]]:
    with Store(db, create=False) as store:
        by_kind: dict[str, list[int]] = {}
        for t in store.get_session(1).trials:
            if t.ticks_path is not None:
                by_kind.setdefault(t.kind, []).append(t.index)
        return by_kind


def test_damaged_tick_files_are_found_repaired_and_reports_work_again(copy):
    trials = _trials(copy)
    ev = trials["evaluation"]
    folder = copy.parent / "s.ticks" / "session-1"
    deleted, truncated, garbage, swapped = ev[0], ev[1], trials["training"][0], ev[2]
    (folder / f"trial-{deleted}.parquet").unlink()
    with open(folder / f"trial-{truncated}.parquet", "r+b") as fh:
        fh.truncate(fh.seek(0, 2) // 2)
    (folder / f"trial-{garbage}.parquet").write_bytes(os.urandom(3000))
    other = next(i for i in trials["training"][1:] if pq.read_metadata(
        folder / f"trial-{i}.parquet").num_rows != pq.read_metadata(
        folder / f"trial-{swapped}.parquet").num_rows)  # fmt: skip
    shutil.copy(folder / f"trial-{other}.parquet", folder / f"trial-{swapped}.parquet")
    (folder / ".trial-90.journal").write_bytes(b"not an arrow stream" * 10)

    check = _cli("store", "check", "--store", str(copy))
    _clean_end(check)
    assert check.returncode == 1
    out = check.stdout
    assert f"session 1 trial {deleted}: tick file missing" in out
    assert f"session 1 trial {truncated}: tick file damaged (unreadable" in out
    assert f"session 1 trial {garbage}: tick file damaged (unreadable" in out
    assert f"session 1 trial {swapped}: tick file damaged (" in out and "the trial recorded" in out
    assert "journal damaged (unreadable)" in out and ".trial-90.journal" in out

    before = _cli("report", "session", "1", "--store", str(copy), "--out", str(copy.parent / "r0"))
    _clean_end(before)
    assert (
        before.returncode == 2 and "tick file" in before.stderr and "store check" in before.stderr
    )

    repair = _cli("store", "check", "--repair", "--store", str(copy))
    _clean_end(repair)
    assert repair.returncode == 0, repair.stdout
    damaged = copy.parent / "s.ticks" / "damaged" / "session-1"
    moved = {p.name for p in damaged.iterdir()}
    assert moved == {f"trial-{i}.parquet" for i in (truncated, garbage, swapped)} | {
        ".trial-90.journal"
    }
    after = _cli("store", "check", "--store", str(copy))
    assert after.returncode == 0 and "store is consistent" in after.stdout, after.stdout
    assert f"session 1 trial {deleted}: ticks lost (tick file missing" in after.stdout

    page = copy.parent / "r1"
    report = _cli("report", "session", "1", "--store", str(copy), "--out", str(page))
    _clean_end(report)
    assert report.returncode == 0, report.stderr
    html = (page / "report.html").read_text()
    assert "Trials whose ticks are lost" in html and "tick file damaged" in html
    for args in (("session", "show", "1"), ("report", "patient", "sub-0001", "--out", str(page))):
        done = _cli(*args, "--store", str(copy))
        assert done.returncode == 0, (args, done.stderr)
    with Store(copy, create=False) as store:
        lost = {t.index: t for t in store.get_session(1).trials if t.ticks_lost}
        assert set(lost) == {deleted, truncated, garbage, swapped}
        assert all(t.ticks_path is None and t.summary for t in lost.values())
        with pytest.raises(StoreError, match="ticks are lost"):
            store.load_ticks(1, garbage)


# -- opening ---------------------------------------------------------------------------------


def test_read_only_commands_create_nothing_in_a_foreign_or_missing_store(tmp_path, monkeypatch):
    foreign = tmp_path / "notes.db"
    with sqlite3.connect(foreign) as raw:
        raw.execute("CREATE TABLE notes (text TEXT)")
        raw.execute("INSERT INTO notes VALUES ('a lab notebook')")
    raw.close()
    before = foreign.read_bytes()
    missing = tmp_path / "nowhere" / "s.db"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("ASNEEDED_STORE", raising=False)
    commands = [
        ("sessions", "list"),
        ("session", "show", "1"),
        ("outcomes", "show", "sub-0001"),
        ("report", "session", "1", "--out", str(tmp_path / "r")),
        ("store", "check"),
    ]
    for args in commands:
        for where, message in ((foreign, "is not an asneeded store"), (missing, "no store at")):
            done = _cli(*args, "--store", str(where))
            _clean_end(done)
            assert done.returncode == 2 and message in done.stderr, (args, done.stderr)
        done = _cli(*args)  # the default store, in a data folder that does not exist
        assert done.returncode == 2 and "no store at" in done.stderr, (args, done.stderr)
    assert foreign.read_bytes() == before  # no table, no journal mode changed
    assert not missing.parent.exists() and not (tmp_path / "xdg").exists()
    assert not (tmp_path / "notes.ticks").exists()
    with pytest.raises(StoreError, match="not an asneeded store"):
        Store(foreign)  # a writer does not take a foreign database over either
    (tmp_path / "empty.db").touch()
    with pytest.raises(StoreError, match="holds no tables"):
        Store(tmp_path / "empty.db", create=False)


@pytest.mark.parametrize("version", ["0", "-1", "abc", " 1", "1.0", ""])
def test_a_schema_version_that_is_not_a_positive_integer_is_refused(tmp_path, version):
    db = tmp_path / "s.db"
    with Store(db):
        pass
    with sqlite3.connect(db) as raw:
        raw.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (version,))
    raw.close()
    with pytest.raises(StoreError, match="unreadable schema version"):
        Store(db)


def _downgrade_to_v1(conn) -> None:
    """Turn a version-4 store into what version 1 was (no lease table, no tick counts, no
    virtual trials, no studies)."""
    conn.exec_driver_sql("DROP TABLE study_results")
    conn.exec_driver_sql("DROP TABLE studies")
    conn.exec_driver_sql("DROP TABLE virtual_trials")
    conn.exec_driver_sql("DROP TABLE leases")
    conn.exec_driver_sql("ALTER TABLE trials DROP COLUMN n_ticks")
    conn.exec_driver_sql("ALTER TABLE trials DROP COLUMN ticks_lost")
    conn.exec_driver_sql("UPDATE meta SET value = '1' WHERE key = 'schema_version'")


def test_a_version_1_store_is_migrated_on_open(open_store):
    assert SCHEMA_VERSION == 4
    with open_store() as store:
        code = store.new_patient()
        sid = store.start_session(code, {})
        store.record_trial(
            sid, 0, dof="elbow", kind="training", started_s=0.0, ended_s=1.0, summary={"k": 1},
            controller_state=None, ticks={"t": np.arange(7.0)},
        )  # fmt: skip
        store.end_session(sid)
        with store.engine.begin() as conn:
            _downgrade_to_v1(conn)
    with open_store() as store:  # migrated: the old trial has no tick count, only readability
        trial = store.get_session(sid).trials[0]
        assert trial.n_ticks is None and trial.summary == {"k": 1}
        assert store.check().ok
        with store.engine.connect() as conn:
            value = conn.exec_driver_sql(
                "SELECT value FROM meta WHERE key = 'schema_version'"
            ).scalar()
        assert value == str(SCHEMA_VERSION)
        (store.ticks_dir / trial.ticks_path).write_bytes(b"garbage")
        ((d_sid, d_index, what),) = store.check().damaged_ticks
        assert (d_sid, d_index) == (sid, 0) and what.startswith("unreadable")
        sid2 = store.start_session(code, {})  # the new table serves leases
        store.record_trial(
            sid2, 0, dof="elbow", kind="training", started_s=0.0, ended_s=1.0, summary={},
            controller_state=None, ticks={"t": np.arange(4.0)},
        )  # fmt: skip
        assert store.get_session(sid2).trials[0].n_ticks == 4
        assert store.list_trials() == []  # and the version-3 table exists
        assert store.list_studies() == []  # and the version-4 ones
        tid = store.create_trial("frullo", {"patients": [code]})
        assert store.get_trial(tid).definition == {"patients": [code]}


def test_writes_on_a_read_only_store_are_one_line_errors(tmp_path):
    db = tmp_path / "s.db"
    with Store(db) as store:
        code = store.new_patient()
    url = f"sqlite:///file:{db}?mode=ro&uri=true"
    with Store(url, ticks_dir=tmp_path / "s.ticks", create=False) as store:
        assert [p.code for p in store.list_patients()] == [code]  # reading works
        with pytest.raises(StoreReadOnlyError, match=r"is read-only \(attempt to write a readonly"):
            store.update_attributes(code, {"x": 1})
        with pytest.raises(StoreReadOnlyError):
            store.start_session(code, {})
        assert not store.holds_lease(code)


def test_a_damaged_database_is_a_store_error_from_the_api(copy):
    _damage_page(copy, 0)
    with pytest.raises(
        StoreDamagedError, match=r"is damaged or unreadable \(file is not a database"
    ):
        Store(copy)
