"""The elbow exoskeleton of Delgado & Yihun: device, take-over strategy, session, subjects, CLI."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.control.fsr_aan import FSRAssistController, FSRAssistParams
from asneeded.control.fsr_intent import REST, FSRFilter, FSRIntentModel
from asneeded.devices.elbow_exo import ElbowExo, ElbowExoParams, fsr_voltage
from asneeded.models.delgado_subjects import get_subject
from asneeded.models.joint_patient import JointPatients
from asneeded.session.exo_session import ExoSessionConfig, run_exo_session
from asneeded.store import Store
from clitools import run_cli as _cli

DEG = math.pi / 180


def exo(name: str = "delgado-s3", seed: int = 0, **params) -> ElbowExo:
    pts = JointPatients(get_subject(name).params, seed=seed)
    return ElbowExo(pts, ElbowExoParams(**params), seed=seed)


# ---- the device ------------------------------------------------------------------------------


def test_fsr_chain_divider_adc_and_curve():
    p = ElbowExoParams()
    # the divider at 1 N: R = R_1N = 30 kΩ, V = 5 V · 10 kΩ / 40 kΩ
    assert fsr_voltage(np.array([1.0]), p)[0] == pytest.approx(1.25)
    f = np.linspace(0.0, 40.0, 400)
    v = fsr_voltage(f, p)
    assert np.all(v[f < p.fsr_min_force_n] == 0.0)  # open below the threshold
    assert np.all(np.diff(v[f >= p.fsr_min_force_n]) > 0)  # more force, more volts
    assert np.all((v >= 0) & (v < p.supply_v))
    dev = exo()
    dev.advance()
    s = dev.read()
    lsb = p.supply_v / (2**p.adc_bits - 1)
    assert s.fsr_v[0] == pytest.approx(s.fsr_counts[0] * lsb)  # a 10-bit reading
    assert 0 <= s.fsr_counts[0] <= 1023
    assert np.isnan(s.torque_nm[0])  # no torque sensor
    assert dev.info.command_kind == "velocity"


def test_stepper_counts_steps_follows_the_speed_and_stops_at_the_end():
    dev = exo()
    step = dev.params.step_deg
    dev.command(np.array([20.0 * DEG]))
    for _ in range(100):  # one second at 20 deg/s
        dev.advance()
    assert dev.angle_deg[0] == pytest.approx(20.0, abs=2 * step)
    assert dev.angle_deg[0] / step == pytest.approx(round(dev.angle_deg[0] / step))  # whole steps
    # the forearm follows the holder through the straps
    assert dev.patients.angle_rad[0] / DEG == pytest.approx(dev.angle_deg[0], abs=1.0)
    dev.command(np.array([40.0 * DEG]))
    for _ in range(400):
        dev.advance()
    assert dev.angle_deg[0] <= dev.params.range_max_deg + 1e-9  # the end stop
    with pytest.raises(ParameterError, match="finite"):
        dev.command(np.array([np.nan]))


def test_relaxed_arm_loads_the_fsr_and_lifting_unloads_it():
    dev = exo("delgado-s3")
    for _ in range(50):
        dev.advance()
    resting = dev.read().fsr_v[0]
    assert 1.0 < resting < 4.5  # the forearm's weight on the holder, mid-range
    dev.patients.state.effort[:] = 1.0
    dev.patients.begin_trial(np.array([60 * DEG]))  # the subject tries to flex; the exo holds
    volts = []
    for _ in range(100):
        dev.advance()
        volts.append(dev.read().fsr_v[0])
    assert np.mean(volts[50:]) < 0.5 * resting


def test_semg_amplitude_follows_activation():
    dev = exo("delgado-s3")
    rest = []
    for _ in range(100):
        dev.advance()
        rest.append(dev.read().emg_mv["biceps"][:, 0])
    rest_rms = float(np.sqrt(np.mean(np.concatenate(rest) ** 2)))
    assert rest_rms == pytest.approx(dev.params.emg_baseline_mv, rel=0.2)
    dev.patients.state.effort[:] = 1.0
    dev.patients.begin_trial(np.array([60 * DEG]))
    act = []
    for _ in range(100):
        dev.advance()
        act.append(dev.read().emg_mv["biceps"][:, 0])
    assert np.sqrt(np.mean(np.concatenate(act[50:]) ** 2)) > 10 * rest_rms
    # band-limited: little power below the 20 Hz corner
    x = np.concatenate(act[50:])
    spec = np.abs(np.fft.rfft(x)) ** 2
    freq = np.fft.rfftfreq(x.size, 1 / dev.params.emg_hz)
    assert spec[freq < 10].sum() < 0.02 * spec.sum()


# ---- the strategy ------------------------------------------------------------------------------


def trained_model() -> FSRIntentModel:
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 60, 4000)
    fsr = 3.0 + 0.1 * rng.standard_normal(theta.size)
    return FSRIntentModel().fit(theta, fsr)


def run_strategy(ctrl: FSRAssistController, fsr_of_t, seconds: float = 12.0, dt: float = 0.01):
    """Integrate the commanded speed into an angle; return the angle series."""
    ctrl.begin_trial(3.0)
    angle, out = 0.0, []
    for k in range(round(seconds / dt)):
        v = ctrl.step(angle, fsr_of_t(k * dt), dt)
        angle += v / DEG * dt
        out.append(angle)
        if ctrl.done:
            break
    return np.asarray(out), ctrl.end_trial()


def test_takeover_after_the_dwell_time_and_never_before():
    model = trained_model()
    ctrl = FSRAssistController(model, FSRAssistParams(dwell_s=2.0))
    angles, s = run_strategy(ctrl, lambda t: 3.0)  # resting throughout
    assert s["completed_by"] == "exoskeleton"
    assert s["takeover_time_s"] == pytest.approx(2.0 + 0.01, abs=1e-6)  # the first tick after 2 s
    assert np.all(angles[: int(2.0 / 0.01)] == 0.0)  # it waited
    assert s["time_rest_s"] == pytest.approx(2.01, abs=1e-6)
    # a wearer who lifts (FSR unloaded) is followed up without a take-over
    ctrl = FSRAssistController(model, FSRAssistParams(dwell_s=2.0))
    angles, s = run_strategy(ctrl, lambda t: 0.5)
    assert s["completed_by"] == "patient" and s["takeover_time_s"] is None
    assert s["top_time_s"] == pytest.approx(0.1 + 59.5 / 20.0, abs=0.05)  # confirm, then 20°/s
    # AAN off: the exoskeleton carries every repetition
    ctrl = FSRAssistController(model, FSRAssistParams(aan=False))
    _, s = run_strategy(ctrl, lambda t: 0.5)
    assert s["completed_by"] == "exoskeleton"


@settings(max_examples=40, deadline=None)
@given(
    dwell=st.floats(0.3, 3.0),
    pattern=st.lists(st.tuples(st.booleans(), st.floats(0.05, 1.0)), min_size=1, max_size=12),
)
def test_takeover_never_before_the_wearer_rested_for_the_dwell_time(dwell, pattern):
    """Random alternations of lifting and resting: when the exoskeleton takes over, the attempt
    has spent at least the dwell time resting; if it has not, it never took over."""
    model = trained_model()
    bounds = np.cumsum([d for _, d in pattern])

    def fsr(t: float) -> float:
        k = int(np.searchsorted(bounds, t, side="right"))
        lifting = pattern[k][0] if k < len(pattern) else False
        return 0.5 if lifting else 3.0

    ctrl = FSRAssistController(model, FSRAssistParams(dwell_s=dwell))
    _, s = run_strategy(ctrl, fsr, seconds=20.0)
    if s["takeover_time_s"] is not None:
        assert s["time_rest_s"] > dwell - 1e-9
        assert s["takeover_time_s"] > dwell
    else:
        assert s["time_rest_s"] <= dwell + 1e-9


def test_strategy_parameters_are_validated():
    with pytest.raises(ParameterError, match="rom_min_deg < rom_max_deg"):
        FSRAssistParams(rom_min_deg=60, rom_max_deg=0)
    with pytest.raises(ParameterError, match="speed_deg_s"):
        FSRAssistParams(speed_deg_s=0)
    with pytest.raises(ParameterError, match="dwell_s"):
        FSRAssistParams(dwell_s=-1)
    ctrl = FSRAssistController(trained_model())
    ctrl.begin_trial(3.0)
    assert math.isnan(ctrl.step(10.0, float("nan"), 0.01))  # a NaN FSR: no command
    assert ctrl.region == REST  # and nothing is followed


# ---- the session ------------------------------------------------------------------------------


def test_session_protocol_accuracy_by_eq7_and_stored_trials(tmp_path):
    with Store(tmp_path / "exo.db") as db:
        code = db.new_patient(preset="delgado-s3")
        cfg = ExoSessionConfig(trials=3, training_reps=4)
        rep = run_exo_session(db, code, cfg, seed=1)
        detail = db.get_session(rep.session_id)
        kinds = [t.kind for t in detail.trials]
        assert kinds.count("passive-training") == 4 and kinds.count("attempt") == 3
        assert detail.status == "completed"
        # eq. 7, recomputed from the stored raw FSR of the training repetitions
        filt = FSRFilter()
        train = [t for t in detail.trials if t.kind == "passive-training"]
        ticks = [db.load_ticks(rep.session_id, t.index) for t in train]
        first = ticks[0]["fsr_v"][0]
        raw = np.concatenate([tk["fsr_v"] for tk in ticks])
        theta = np.concatenate([tk["angle_deg"] for tk in ticks])
        exo_start = ElbowExo(JointPatients(get_subject("delgado-s3").params, seed=1), seed=1)
        filt.reset(float(exo_start.read().fsr_v[0]))
        fsr = filt.filter(raw)
        model = FSRIntentModel().fit(theta, fsr)
        in_band = np.mean(model.predict(theta, fsr) == REST) * 100
        assert 0 <= rep.accuracy_pct <= 100
        assert rep.accuracy_pct == pytest.approx(in_band, abs=1e-9)
        assert first > 0
        # attempts carry who completed them and the effort inputs
        att = [t.summary for t in detail.trials if t.kind == "attempt"]
        assert {a["completed_by"] for a in att} <= {"patient", "exoskeleton"}
        assert all(a["biceps_rms_mv"] > 0 for a in att)
        assert rep.effort["biceps"].percent.max() == pytest.approx(100.0)
        saved = db.get_patient(code).attributes["fsr_intent_model"]
        assert FSRIntentModel.from_dict(saved).upper_ == pytest.approx(rep.model.upper_)


def test_operator_stop_goes_through_the_supervisor_and_keeps_finished_trials(tmp_path):
    with Store(tmp_path / "stop.db") as db:
        code = db.new_patient(preset="delgado-s4")
        cfg = ExoSessionConfig(trials=5, training_reps=2)
        stop_at = {"t": None}

        def stop(t: float) -> bool:  # Stop in the middle of the second attempt
            n = len([x for x in db.get_session(1).trials if x.kind == "attempt"])
            if n == 1 and stop_at["t"] is None:
                stop_at["t"] = t + 1.0
            return stop_at["t"] is not None and t >= stop_at["t"]

        rep = run_exo_session(db, code, cfg, seed=0, stop_requested=stop)
        assert rep.stopped
        detail = db.get_session(rep.session_id)
        assert detail.status == "aborted"
        assert [t.kind for t in detail.trials].count("attempt") == 1  # the finished one is kept
        assert any(e.kind == "operator" for e in detail.events)


@pytest.fixture(scope="module")
def subjects_seed0():
    """The five subjects' sessions with seed 0 (``asneeded exo subjects``; about 45 s)."""
    from asneeded.apps.cli.exo import subjects_table

    return {r["subject"]: r for r in subjects_table(seed=0)}


#: How far one seed's model accuracy may lie from Table 1, percentage points. Over seeds 0-4 the
#: subjects' means lie within 0.3 points of Table 1, one seed's accuracy scatters with a standard
#: deviation of 0.4-1.1 points (s2 the widest) and the worst single seed is 1.5 points off (s2,
#: seed 3; docs/delgado.md): 3 points is the issue's band for the mean, twice that worst case.
ACCURACY_BAND_PP = 3.0


def test_subjects_models_reproduce_table_1(subjects_seed0):
    """Each subject's model accuracy (eq. 7) near the paper's Table 1; the mean near 91.2 %; and
    five different models (four were bit-identical: 95.8028 % each)."""
    rows = subjects_seed0
    for name, r in rows.items():
        paper = get_subject(name).paper_accuracy_pct
        assert r["accuracy_pct"] == pytest.approx(paper, abs=ACCURACY_BAND_PP), name
    mean = np.mean([r["accuracy_pct"] for r in rows.values()])
    assert mean == pytest.approx(91.225, abs=2.0)
    assert (
        rows["delgado-s2"]["accuracy_pct"]
        < min(r["accuracy_pct"] for n, r in rows.items() if n != "delgado-s2") - 10
    )  # subject 2's poor fit
    uppers = {tuple(np.round(r["model_upper"], 9)) for r in rows.values()}
    assert len(uppers) == 5
    assert len({round(r["accuracy_pct"], 4) for r in rows.values()}) == 5


def test_subjects_reproduce_the_reported_takeover_patterns(subjects_seed0):
    """sect. 5.3: s4 assisted in all ten; s2 in most (8 of 10); s1 completes the early attempts
    and is assisted in later ones; s3 and s5 only in the first one or two."""
    rows = subjects_seed0
    assert rows["delgado-s4"]["takeovers"] == 10
    assert rows["delgado-s2"]["takeovers"] >= 7
    for name in ("delgado-s3", "delgado-s5"):
        assisted = rows[name]["assisted_attempts"]
        assert 1 <= len(assisted) <= 2 and max(assisted) <= 2, name
    s1 = rows["delgado-s1"]["assisted_attempts"]
    assert len(s1) >= 3 and min(s1) >= 3 and s1 == list(range(min(s1), 11))


def test_subjects_effort_as_sect_5_4(subjects_seed0):
    """Subject 1's training trials near the paper's "around 34 %" of the session's AMC (a chosen
    sEMG gain, by construction: the tolerance is the spread over seeds); every subject's biceps
    works more in the attempts than in the passive training, s4 included."""
    rows = subjects_seed0
    assert rows["delgado-s1"]["biceps_training_effort_pct"] == pytest.approx(34.0, abs=8.0)
    for name, r in rows.items():
        assert r["biceps_attempts_effort_pct"] > r["biceps_training_effort_pct"] + 20, name


# ---- the command line ---------------------------------------------------------------------------


def test_cli_session_writes_figures_table_and_show_json(tmp_path):
    env = os.environ | {"ASNEEDED_STORE": str(tmp_path / "cli.db"), "COLUMNS": "120"}
    run = [
        "session", "run", "--device", "elbow-exo", "--controller", "fsr",
        "--patient-preset", "delgado-s4", "--trials", "3", "--rom", "50", "--speed", "25",
        "--out", str(tmp_path / "out"),
    ]  # fmt: skip
    proc = _cli(*run, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("model.png", "attempts.png", "effort-biceps.png", "effort-triceps.png"):
        data = (tmp_path / "out" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    table = (tmp_path / "out" / "trials.csv").read_text().splitlines()
    assert len(table) == 4 and "completed_by" in table[0]
    shown = json.loads(_cli("session", "show", "1", "--json", env=env, cwd=tmp_path).stdout)
    assert shown["takeovers"] == 3 and len(shown["attempts"]) == 3
    first = shown["attempts"][0]
    assert first["completed_by"] == "exoskeleton" and first["takeover_time_s"] > 2.0
    assert 0 < first["biceps_effort_pct"] <= 100
    assert 0 <= shown["model_accuracy_pct"] <= 100
    assert shown["manifest"]["controller"]["params"]["rom_max_deg"] == 50.0
    # without sEMG there is no effort figure
    proc = _cli(*run[:-2], "--no-emg", "--out", str(tmp_path / "quiet"), env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (tmp_path / "quiet" / "effort-biceps.png").exists()
