"""Tick files: exact round trips, atomic writes that leave nothing half done, and check()."""

from __future__ import annotations

import itertools
import os

import hypothesis.extra.numpy as hnp
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asneeded.store import Store, StoreError
from asneeded.store import ticks as ticks_module


@pytest.fixture
def store(open_store):
    with open_store() as store:
        yield store


def _record(store, sid, index, ticks):
    store.record_trial(
        sid,
        index,
        dof="elbow",
        kind="training",
        started_s=0.0,
        ended_s=1.0,
        summary={"n": index},
        controller_state={"gain": 1.0},
        ticks=ticks,
    )


def _leftovers(folder):
    """Every file in the ticks folder (temporary files included)."""
    return sorted(p.name for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# -- property: random tick dicts round-trip exactly -------------------------------------------

DTYPES = st.sampled_from(
    [np.float64, np.float32, np.int64, np.int32, np.int16, np.int8, np.uint8, np.uint64]
)
NAMES = st.from_regex(r"[a-z][a-z0-9_]{0,11}", fullmatch=True)


@st.composite
def tick_dicts(draw):
    n = draw(st.integers(0, 500))
    names = draw(st.lists(NAMES, min_size=1, max_size=4, unique=True))
    return {name: draw(hnp.arrays(DTYPES, n)) for name in names}


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One store for all hypothesis examples (a fresh trial index per example)."""
    with Store(tmp_path_factory.mktemp("prop") / "prop.db") as store:
        sid = store.start_session(store.new_patient(), {"test": "property"})
        yield store, sid, itertools.count()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ticks=tick_dicts())
def test_random_tick_dicts_round_trip_exactly(shared, ticks):
    store, sid, counter = shared
    index = next(counter)
    _record(store, sid, index, ticks)
    loaded = store.load_ticks(sid, index)
    assert list(loaded) == list(ticks)
    for name, arr in ticks.items():
        out = loaded[name]
        assert out.dtype == arr.dtype and out.shape == arr.shape
        assert out.tobytes() == arr.tobytes()  # bit for bit: NaN, -0.0 and inf included


def test_non_contiguous_and_byte_swapped_columns_keep_their_values(store):
    sid = store.start_session(store.new_patient(), {})
    base = np.linspace(-1.0, 1.0, 20)
    ticks = {"strided": base[::2], "big_endian": np.arange(10, dtype=">i4"), "flag": base[::2] > 0}
    _record(store, sid, 0, ticks)
    loaded = store.load_ticks(sid, 0)
    np.testing.assert_array_equal(loaded["strided"], base[::2])
    np.testing.assert_array_equal(loaded["big_endian"], np.arange(10))
    assert loaded["flag"].dtype == np.bool_
    loaded["strided"][0] = 5.0  # the caller gets writable arrays


# -- atomic writes ----------------------------------------------------------------------------


def test_failed_replace_leaves_no_file_and_no_row(store, monkeypatch):
    sid = store.start_session(store.new_patient(), {})
    final = store.ticks_dir / "session-1" / "trial-0.parquet"

    def broken_replace(src, dst):
        raise OSError("disk pulled out")

    monkeypatch.setattr(ticks_module.os, "replace", broken_replace)
    with pytest.raises(StoreError, match="cannot write the tick file") as info:
        _record(store, sid, 0, {"t": np.arange(100.0)})
    assert str(final) in str(info.value)
    assert not final.exists()
    assert _leftovers(store.ticks_dir) == []  # the temporary file went too
    assert store.get_session(sid).trials == ()

    monkeypatch.undo()
    _record(store, sid, 0, {"t": np.arange(100.0)})  # the same trial can be recorded afterwards
    assert final.is_file()
    assert store.check().live_sessions == (sid,)  # being recorded: not "left running"
    assert store.check().orphan_files == ()


def test_failure_in_the_middle_of_writing_leaves_no_partial_file(store, monkeypatch):
    sid = store.start_session(store.new_patient(), {})
    real_write = pq.write_table

    def half_write(table, where, **kwargs):
        real_write(table.slice(0, 3), where, **kwargs)  # some bytes reach the temporary file
        raise KeyboardInterrupt  # ... and then the process is interrupted

    monkeypatch.setattr(ticks_module.pq, "write_table", half_write)
    with pytest.raises(KeyboardInterrupt):
        _record(store, sid, 0, {"t": np.arange(100.0)})
    assert _leftovers(store.ticks_dir) == []
    assert store.get_session(sid).trials == ()


@pytest.mark.parametrize(
    ("ticks", "message"),
    [
        ({"t": np.arange(3.0), "label": np.array(["a", "b", "c"])}, "'label' has dtype <U1"),
        ({"t": np.arange(3.0), "obj": np.array([1, None, 2], dtype=object)}, "'obj' has dtype"),
        ({"t": np.arange(3.0), "z": np.ones(3, dtype=complex)}, "'z' has dtype complex"),
        ({"t": np.arange(3.0), "x": np.arange(4.0)}, "'x' has 4 values but 't' has 3"),
        ({"t": np.ones((3, 2))}, r"'t' must be 1-D, got shape \(3, 2\)"),
        ({}, "ticks is empty"),
        ([np.arange(3.0)], "ticks must be a dict"),
    ],
)
def test_bad_ticks_are_refused_before_anything_is_written(store, ticks, message):
    sid = store.start_session(store.new_patient(), {})
    with pytest.raises(StoreError, match=message):
        _record(store, sid, 0, ticks)
    assert _leftovers(store.ticks_dir) == []
    assert store.get_session(sid).trials == ()


def test_refused_row_leaves_no_tick_file(store):
    sid = store.start_session(store.new_patient(), {})
    store.end_session(sid)
    with pytest.raises(StoreError, match="is completed"):
        _record(store, sid, 0, {"t": np.arange(3.0)})
    assert _leftovers(store.ticks_dir) == []


# -- check ------------------------------------------------------------------------------------


def test_check_finds_and_repairs_orphans_and_reports_missing_files(store):
    sid = store.start_session(store.new_patient(), {})
    for i in range(3):
        _record(store, sid, i, {"t": np.arange(10.0) + i})
    store.end_session(sid)
    folder = store.ticks_dir / f"session-{sid}"
    assert store.check().ok

    (folder / "trial-1.parquet").unlink()  # a row whose file is gone
    orphan = folder / "trial-7.parquet"  # a file no row points at (crash before the row)
    orphan.write_bytes((folder / "trial-0.parquet").read_bytes())
    leftover = folder / ".trial-8.parquet.k2j4.tmp"  # a crash in the middle of a write
    leftover.write_bytes(b"PAR1 half")
    unrelated = store.ticks_dir / "README.txt"  # not a tick file: never touched
    unrelated.write_text("notes")

    report = store.check()
    assert not report.ok and not report.repaired
    assert report.running_sessions == ()
    assert report.missing_ticks == ((sid, 1),)
    assert set(report.orphan_files) == {orphan, leftover}
    assert orphan.exists() and leftover.exists()  # reporting changes nothing
    assert "tick file missing" in str(report)
    with pytest.raises(StoreError, match=r"trial-1\.parquet is missing"):
        store.load_ticks(sid, 1)

    repaired = store.check(repair=True)
    assert repaired.repaired and set(repaired.orphan_files) == {orphan, leftover}
    assert not orphan.exists() and not leftover.exists()
    assert unrelated.exists()
    np.testing.assert_array_equal(store.load_ticks(sid, 0)["t"], np.arange(10.0))

    after = store.check()
    assert after.ok and after.orphan_files == () and after.missing_ticks == ()
    ((lost_sid, lost_index, note),) = after.lost_ticks  # marked lost: the row keeps its summary
    assert (lost_sid, lost_index) == (sid, 1) and "tick file missing" in note
    trial = store.get_session(sid).trials[1]
    assert trial.summary == {"n": 1} and trial.ticks_path is None and trial.ticks_lost == note
    with pytest.raises(StoreError, match="ticks are lost"):
        store.load_ticks(sid, 1)


def test_check_marks_running_sessions_aborted_only_when_repairing(open_store):
    with open_store() as recorder:  # closed without ending its session: as a crash leaves it
        code = recorder.new_patient()
        done = recorder.start_session(code, {})
        recorder.end_session(done)
        left = recorder.start_session(code, {})
        assert recorder.check().live_sessions == (left,)
        assert recorder.check(repair=True).running_sessions == ()  # live: left alone
    store = open_store()
    assert store.check().running_sessions == (left,)
    assert store.get_session(left).status == "running"
    report = store.check(repair=True)
    assert report.running_sessions == (left,)
    assert store.get_session(left).status == "aborted"
    assert store.get_session(done).status == "completed"
    assert store.check().ok
    store.close()


def test_tick_files_are_durable_names_not_temporary_ones(store):
    sid = store.start_session(store.new_patient(), {})
    _record(store, sid, 4, {"t": np.arange(5.0)})
    assert _leftovers(store.ticks_dir) == ["trial-4.parquet"]
    assert os.path.getsize(store.ticks_dir / "session-1" / "trial-4.parquet") > 0
