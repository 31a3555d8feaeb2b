"""The elbow-exoskeleton session always ends: valid operator ranges, movement time limits, faults.

Issue 11: ``--speed 60`` looped forever (the stepper's top speed is 40 deg/s, the supervisor
latched the clamped command as a fault, and the passive-training loop waited for an angle the
stopped stepper never reached). Every test here bounds the old behaviour twice: the session's
``stop_requested`` presses Stop past the stated bound of simulated time, and a SIGALRM ends a
test that still runs after a wall-clock deadline, so a hang fails instead of hanging.
"""

from __future__ import annotations

import dataclasses
import math
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rich.console import Console

from asneeded._validation import ParameterError
from asneeded.apps.cli.exo import run_exo
from asneeded.control.fsr_aan import DEG, FSRAssistController, FSRAssistParams
from asneeded.devices.elbow_exo import ElbowExo
from asneeded.models.delgado_subjects import subject_names
from asneeded.session.errors import SessionAbortedError
from asneeded.store import Store

WALL_DEADLINE_S = 120  # a hang fails the test after this (the tests need a few seconds each)
STOP_AFTER_S = 600.0  # simulated seconds: the old code's hang is stopped here by "the operator"


class WallDeadlineError(Exception):
    """The test ran past its wall-clock deadline (the code under test hangs)."""


@pytest.fixture
def deadline() -> Iterator[None]:
    def expired(signum, frame):
        raise WallDeadlineError(f"still running after {WALL_DEADLINE_S} s of wall time")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(WALL_DEADLINE_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _run_exo(db: Store, **kw):
    args = dict(
        patient_preset="delgado-s2",
        patient=None,
        sessions=1,
        seed=0,
        ticks=False,
        rom_deg=60.0,
        speed_deg_s=20.0,
        trials=1,
        emg=False,
        aan=True,
        dwell_s=2.0,
        out=None,
        console=Console(quiet=True),
    )
    args.update(kw)
    return run_exo(db, **args)


# ---- the operator's ranges, checked before anything is stored --------------------------------


@pytest.mark.parametrize(
    ("option", "value", "match"),
    [
        ("speed_deg_s", 60.0, "--speed must be 5 to 40 deg/s, got 60"),  # the hang
        ("speed_deg_s", 0.5, "--speed must be 5 to 40 deg/s"),
        ("speed_deg_s", math.nan, "--speed must be 5 to 40 deg/s"),
        ("rom_deg", 95.0, "--rom must be 10 to 92 degrees"),  # the end stop: a pass never ends
        ("rom_deg", 100.0, "--rom must be 10 to 92 degrees"),  # left an empty patient behind
        ("rom_deg", -5.0, "--rom must be 10 to 92 degrees"),
        ("rom_deg", 0.8, "--rom must be 10 to 92 degrees"),
        ("rom_deg", math.inf, "--rom must be 10 to 92 degrees"),
        ("dwell_s", 0.05, "--dwell must be 0.2 to 30 s"),
        ("dwell_s", 1e9, "--dwell must be 0.2 to 30 s"),
    ],
)
def test_a_refused_exo_run_names_the_range_and_stores_nothing(
    tmp_path: Path, deadline, option: str, value: float, match: str
):
    with Store(tmp_path / "refused.db") as db:
        with pytest.raises(ParameterError, match=match) as err:
            _run_exo(db, **{option: value})
        assert "\n" not in str(err.value)  # one line
        assert db.list_patients() == []  # no empty patient left behind
        assert db.list_sessions() == []


def test_the_session_config_refuses_a_speed_beyond_the_stepper(deadline):
    from asneeded.session.exo_session import ExoSessionConfig

    with pytest.raises(ParameterError, match="speed must be 5 to 40 deg/s"):
        ExoSessionConfig(strategy=FSRAssistParams(speed_deg_s=60.0))
    with pytest.raises(ParameterError, match="range of motion must lie within -2 to 92 degrees"):
        ExoSessionConfig(strategy=FSRAssistParams(rom_max_deg=95.0))


# ---- movements that cannot end ----------------------------------------------------------------


def test_a_fault_during_passive_training_aborts_the_session_with_its_reason(
    tmp_path: Path, deadline, monkeypatch
):
    """The stepper's sensor goes NaN in the second training pass: the supervisor latches a
    fault, and the session ends "aborted" with the fault event in that trial, instead of
    waiting forever for the end of the pass."""
    from asneeded.session.exo_session import ExoSessionConfig, run_exo_session

    real_read = ElbowExo.read
    calls = {"n": 0}

    def read(self):
        calls["n"] += 1
        sample = real_read(self)
        if calls["n"] > 1500:  # in the second repetition (600 ticks each, 2 reads a tick)
            return dataclasses.replace(sample, position_rad=np.full(1, np.nan))
        return sample

    monkeypatch.setattr(ElbowExo, "read", read)
    with Store(tmp_path / "fault.db") as db:
        code = db.new_patient(preset="delgado-s3")
        cfg = ExoSessionConfig(trials=1, training_reps=3, emg=False, record_ticks=False)
        with pytest.raises(SessionAbortedError, match="supervisor stopped the exoskeleton"):
            run_exo_session(db, code, cfg, stop_requested=lambda t: t > STOP_AFTER_S)
        detail = db.get_session(1)
        assert detail.status == "aborted"
        faults = [e for e in detail.events if e.kind == "fault"]
        assert [e.cause for e in faults] == ["NONFINITE_SENSOR"]
        assert faults[0].trial_index == 1  # the second training repetition
        assert faults[0].time_s < 60.0  # not after a long wait
        aborted = [e for e in detail.events if (e.kind, e.cause) == ("session", "aborted")]
        assert aborted and "supervisor" in aborted[0].detail["message"]
        assert not any(e.kind == "operator" for e in detail.events)  # not ended by the bound


def test_an_attempt_that_never_finishes_ends_at_its_time_limit(
    tmp_path: Path, deadline, monkeypatch
):
    """A controller that lifts the forearm for 1 s and then waits for ever: the attempt ends at
    its limit (derived from the range and the speed) as "timeout", the exoskeleton brings the
    forearm back, and the session goes on and completes."""
    from asneeded.session import exo_session
    from asneeded.session.exo_session import ExoSessionConfig, run_exo_session

    real_step = FSRAssistController.step

    def step(self, angle_deg, fsr_v, dt_s):
        real_step(self, angle_deg, fsr_v, dt_s)  # keeps the trial's bookkeeping
        self.phase = "attempt"  # never at the top, never done
        return 20.0 * DEG if self._trial["t_s"] <= 1.0 else 0.0

    monkeypatch.setattr(FSRAssistController, "step", step)
    with Store(tmp_path / "timeout.db") as db:
        code = db.new_patient(preset="delgado-s4")
        cfg = ExoSessionConfig(trials=2, training_reps=1, emg=False, record_ticks=False)
        rep = run_exo_session(db, code, cfg, stop_requested=lambda t: t > STOP_AFTER_S)
        assert not rep.stopped
        limit = exo_session.attempt_time_limit_s(cfg.strategy)
        assert limit == pytest.approx(2 * (2.0 + 2 * 60 / 20) + 1)  # 17 s
        detail = db.get_session(rep.session_id)
        assert detail.status == "completed"
        attempts = [t for t in detail.trials if t.kind == "attempt"]
        assert [t.summary["completed_by"] for t in attempts] == ["timeout", "timeout"]
        for t in attempts:
            assert t.ended_s - t.started_s == pytest.approx(limit, abs=0.02)
            assert t.summary["time_limit_s"] == pytest.approx(limit)
        timeouts = [e for e in detail.events if e.kind == "timeout"]
        assert [e.trial_index for e in timeouts] == [t.index for t in attempts]
        assert "time limit of 17 s" in timeouts[0].detail["message"]
        # the second attempt started from the bottom: the forearm was brought back
        assert attempts[1].started_s - attempts[0].ended_s < 2.0 + 20 / 20 + 0.5


# ---- every session ends within its bound -----------------------------------------------------


@settings(
    max_examples=5,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    speed=st.floats(5.0, 40.0),
    rom=st.floats(10.0, 92.0),
    preset=st.sampled_from(subject_names()),
    aan=st.booleans(),
)
def test_every_session_ends_within_its_stated_bound(tmp_path_factory, speed, rom, preset, aan):
    """Over the valid speed (deg/s) and range of motion (degrees) and every virtual subject:
    the session ends by itself (completed, or aborted with a reason) within
    ``session_time_bound_s`` of simulated time, and every attempt within its limit."""
    from asneeded.session.exo_session import (
        ExoSessionConfig,
        ExoSessionReport,
        attempt_time_limit_s,
        run_exo_session,
        session_time_bound_s,
    )

    cfg = ExoSessionConfig(
        strategy=FSRAssistParams(rom_max_deg=rom, speed_deg_s=speed, aan=aan),
        trials=1,
        training_reps=1,
        emg=False,
        record_ticks=False,
    )
    bound = session_time_bound_s(cfg)
    assert bound < 300.0  # the stated bound itself is finite and modest at trials=1
    with Store(tmp_path_factory.mktemp("bound") / "b.db") as db:
        code = db.new_patient(preset=preset)
        try:
            rep = run_exo_session(db, code, cfg, stop_requested=lambda t: t > bound)
        except ParameterError:  # an abort is an ending too, if it says why
            rep = ExoSessionReport(1, math.nan, [], {})
        detail = db.get_session(rep.session_id)
        assert not rep.stopped, f"still running at {bound:.1f} s of simulated time"
        assert detail.status in ("completed", "aborted")
        if detail.status == "aborted":
            assert any((e.kind, e.cause) == ("session", "aborted") for e in detail.events)
        assert detail.trials and max(t.ended_s for t in detail.trials) <= bound
        for t in detail.trials:
            if t.kind == "attempt":
                limit = attempt_time_limit_s(cfg.strategy)
                assert t.ended_s - t.started_s <= limit + 0.011
