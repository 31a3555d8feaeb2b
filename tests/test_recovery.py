"""Recovery as a named hypothesis (issue 13, item 3): the increment of each hypothesis against its
closed form, ``work`` as the model always was, ``equal`` switching the controllers' difference
off, the manifest, and clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.models.joint_patient import JointPatients
from asneeded.models.joint_presets import get_preset
from asneeded.models.recovery import RECOVERY_HYPOTHESES, RecoveryModel, recovery_increment
from asneeded.session.protocols import ProtocolParams
from asneeded.session.therapy import TherapyConfig, run_programme
from asneeded.store import Store
from cli_inprocess import check_clean_end, run


def old_recovery_update(rate: float, w_ref: float, rho: float, work: float) -> float:
    """The model before hypotheses were named (joint_patient.recovery_update, verbatim)."""
    dose = min(max(work, 0.0) / w_ref, 2.0)
    return rho + rate * dose * (1.0 - rho)


def inc(model: RecoveryModel, rho=0.3, work=0.1, reached=1.0, load=0.2, error=0.02, minutes=0.0,
        session=False, rate=1e-3, w_ref=0.2):  # fmt: skip
    return recovery_increment(
        model.packed(), rate, w_ref, rho, work, reached, load, error, minutes, session
    )


def test_names_are_the_documented_hypotheses() -> None:
    assert set(RECOVERY_HYPOTHESES) == {"work", "repetitions", "effort", "error", "equal"}
    assert RecoveryModel().name == "work"  # the default: no existing result changes


@pytest.mark.parametrize(
    ("model", "dose"),
    [
        (RecoveryModel("work"), 0.1 / 0.2),
        (RecoveryModel("repetitions"), 1.0),
        (RecoveryModel("repetitions", completed_only=True), 1.0),  # reached = 1
        (RecoveryModel("effort", load_ref_s=0.4), 0.2 / 0.4),
        (RecoveryModel("error", error_ref=0.01), 0.02 / 0.01),
        (RecoveryModel("equal"), 0.0),  # nothing per movement
    ],
)
def test_movement_increment_is_the_closed_form(model: RecoveryModel, dose: float) -> None:
    rho, rate = 0.3, 1e-3
    assert inc(model) == pytest.approx(rho + rate * dose * (1 - rho), rel=1e-15)
    assert inc(model, session=True) == rho  # and nothing at a session's end


def test_repetitions_completed_only_counts_reached_movements() -> None:
    m = RecoveryModel("repetitions", completed_only=True)
    assert inc(m, reached=0.0) == 0.3
    assert inc(RecoveryModel("repetitions"), reached=0.0) > 0.3  # attempted counts


def test_doses_are_capped_per_movement() -> None:
    big = dict(work=50.0, load=50.0, error=5.0)
    for name in ("work", "effort", "error"):
        assert inc(RecoveryModel(name, cap=1.5), **big) == pytest.approx(0.3 + 1e-3 * 1.5 * 0.7)


def test_equal_is_a_dose_per_minute_of_therapy_at_the_session_end() -> None:
    m = RecoveryModel("equal", movements_per_minute=6.0)
    assert inc(m, minutes=20.0, session=True) == pytest.approx(0.3 + 1e-3 * 120 * 0.7)
    # not capped per movement, but ρ never passes 1 however long the session
    assert inc(m, minutes=1e6, session=True, rate=1.0) == 1.0


@given(
    rate=st.floats(0.0, 1.0),
    rho=st.floats(0.0, 1.0),
    work=st.floats(-10.0, 10.0),
    w_ref=st.floats(1e-3, 10.0),
)
@settings(max_examples=300, deadline=None)
def test_work_reproduces_the_old_update_exactly(rate, rho, work, w_ref) -> None:
    if rate * min(max(work, 0.0) / w_ref, 2.0) > 1.0:
        return  # the old update left [0, 1] here; the new one stops at 1 (no preset comes near)
    new = inc(RecoveryModel("work"), rho=rho, work=work, rate=rate, w_ref=w_ref)
    assert new == old_recovery_update(rate, w_ref, rho, work)  # bit for bit


@given(
    name=st.sampled_from(sorted(RECOVERY_HYPOTHESES)),
    rate=st.floats(0.0, 1.0),
    rho=st.floats(0.0, 1.0),
    a=st.floats(0.0, 100.0),
    b=st.floats(0.0, 100.0),
    session=st.booleans(),
)
@settings(max_examples=500, deadline=None)
def test_rho_stays_in_0_1_grows_monotonically_with_diminishing_returns(
    name, rate, rho, a, b, session
) -> None:
    m = RecoveryModel(name)
    lo, hi = min(a, b), max(a, b)

    def at(r, x):
        return inc(m, rho=r, work=x, load=x, error=x / 100, minutes=x, session=session, rate=rate)

    new = at(rho, hi)
    assert 0.0 <= rho <= new <= 1.0  # in [0, 1], never falls
    assert at(rho, lo) <= new  # more dose, no less recovery
    if rho < 0.9:  # diminishing returns: the same dose gains less from a higher level
        assert at(rho + 0.1, hi) - (rho + 0.1) <= new - rho + 1e-12


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"name": "walking"}, "work, repetitions, effort, error, equal"),
        ({"name": "effort", "load_ref_s": 0.0}, "load_ref_s must be a finite number > 0 (s)"),
        ({"name": "error", "error_ref": math.nan}, "error_ref must be a finite number > 0"),
        ({"name": "equal", "movements_per_minute": -1.0}, "movements_per_minute must be"),
        ({"name": "repetitions", "completed_only": "yes"}, "completed_only must be True or"),
        ({"cap": 0.0}, "cap must be a finite number > 0"),
    ],
)
def test_bad_models_are_clear_errors(kwargs, says) -> None:
    with pytest.raises(ParameterError, match=says.replace("(", r"\(").replace(")", r"\)")):
        RecoveryModel(**kwargs)


def test_manifest_form_round_trips() -> None:
    m = RecoveryModel("effort", load_ref_s=0.25)
    d = m.to_dict()
    assert d == {"hypothesis": "effort", "says": m.hypothesis,
                 "params": {"cap": 2.0, "load_ref_s": 0.25}}  # fmt: skip
    assert RecoveryModel.from_dict(json.loads(json.dumps(d))) == m


def test_patients_apply_their_hypothesis_and_equal_needs_the_therapy_minutes() -> None:
    params = get_preset("isci-moderate")["elbow"]
    for name in RECOVERY_HYPOTHESES:
        p = JointPatients(params, seed=3, recovery=RecoveryModel(name))
        p.begin_trial(float(params.rom_max_rad[0]))
        p.step_many(np.zeros(800), record=False)
        rho = float(p.end_trial()["recovery"][0])
        assert (rho == 0.0) == (name == "equal"), name
    p = JointPatients(params, seed=3, recovery=RecoveryModel("equal"))
    with pytest.raises(ParameterError, match="therapy_minutes"):
        p.end_session()
    p.end_session(therapy_minutes=10.0)
    expected = min(float(params.recovery_rate[0]) * 60.0, 1.0)
    assert float(p.state.recovery[0]) == pytest.approx(expected)
    assert JointPatients.from_dict(p.to_dict()).recovery == RecoveryModel("equal")


def _programme(tmp_path, controller: str, recovery: RecoveryModel, sessions: int = 3):
    cfg = TherapyConfig(
        controller=controller,
        protocol=ProtocolParams(session_minutes=2.0, setup_minutes=0.2),
        record_ticks=False,
        recovery=recovery,
    )
    with Store(tmp_path / f"{controller}-{recovery.name}.db") as db:
        reports = run_programme(db, "isci-moderate", cfg, sessions=sessions, seed=5)
        code = reports[-1].patient_code
        rho = db.get_patient(code).attributes["virtual_patient"]["elbow"]["rows"]["recovery"][0]
        manifests = [db.get_session(r.session_id).manifest for r in reports]
    return rho, manifests


def test_equal_makes_aan_and_st_patients_recover_alike_and_work_does_not(tmp_path) -> None:
    rho = {}
    for name in ("work", "equal"):
        for ctrl in ("aan", "st"):
            rho[name, ctrl], manifests = _programme(tmp_path, ctrl, RecoveryModel(name))
            assert all(m["recovery"] == RecoveryModel(name).to_dict() for m in manifests)
    assert rho["equal", "aan"] == rho["equal", "st"] > 0.0  # exactly: the controller is out
    assert rho["work", "aan"] > rho["work", "st"] * 1.2  # work: AAN ahead by construction


def _cli(*args: str):
    ran = run(list(args))
    assert not check_clean_end(ran), ran  # success, or one error line: never a traceback
    return ran


def test_cli_records_the_hypothesis_and_shows_it(tmp_path) -> None:
    db = str(tmp_path / "s.db")
    r = _cli("session", "run", "--patient-preset", "isci-moderate", "--minutes", "1",
             "--no-ticks", "--recovery", "equal:movements_per_minute=4", "--store", db)  # fmt: skip
    assert r.code == 0, r.out + r.err
    shown = _cli("session", "show", "1", "--store", db)
    assert "recovery: equal (movements_per_minute=4)" in shown.out
    data = json.loads(_cli("session", "show", "1", "--json", "--store", db).out)
    assert data["recovery"] == RecoveryModel("equal", movements_per_minute=4.0).to_dict()
    assert data["manifest"]["recovery"]["hypothesis"] == "equal"
    from asneeded.apps.report import patient_report

    with Store(db) as s:
        page = patient_report(s, data["patient"], tmp_path / "report").read_text()
    assert "Recovery hypothesis: equal (movements_per_minute=4.0): a fixed dose per minute" in page


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ("walking", "work, repetitions, effort, error, equal"),
        ("equal:speed=3", "KEY one of movements_per_minute"),
        ("effort:load_ref_s=fast", "load_ref_s must be a number"),
        ("effort:load_ref_s=-1", "load_ref_s must be a finite number > 0"),
    ],
)
def test_cli_bad_recovery_is_exit_2_without_traceback(tmp_path, value, says) -> None:
    r = _cli("session", "run", "--patient-preset", "isci-moderate", "--minutes", "1",
             "--no-ticks", "--recovery", value, "--store", str(tmp_path / "s.db"))  # fmt: skip
    assert r.code == 2, r.out + r.err
    assert says in (r.out + r.err) and "Traceback" not in (r.out + r.err)


def test_cli_refuses_recovery_where_it_cannot_apply(tmp_path) -> None:
    r = _cli("session", "run", "--patient-preset", "isci-moderate", "--device", "emulator",
             "--recovery", "equal", "--store", str(tmp_path / "s.db"))  # fmt: skip
    assert r.code == 2 and "needs the simulated MAHI Exo-II" in (r.out + r.err), r.out + r.err
