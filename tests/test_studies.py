"""Studies of many replications (issue 15): the store's one copy of every task and session on both
backends, the power table's arithmetic, sweep specifications and their parameters, and the
commands end to end in this process (tests/test_scale.py runs them on Dask)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.control.pehlivan_aan import TABLE2, AANParams, AANTuning
from asneeded.store import Store, StoreError
from asneeded.study.frullo_trial import TrialDesign
from asneeded.study.power import POWER_DESIGN, power_spec, power_table, power_tasks
from asneeded.study.replication import run_replication
from asneeded.study.sweep import apply_point, sweep_spec, sweep_tasks
from clitools import run_cli

TINY = TrialDesign(patients=2, sessions=1, minutes=10.0, dofs=("elbow",), first_st=1, seed=3)


@pytest.fixture(scope="module")
def tiny_run():
    """One replication of a tiny trial with its sessions kept (a bundle with tick tables)."""
    return run_replication(TINY.to_dict(), keep_sessions=True)


def test_a_task_is_stored_once_with_its_trial_renamed_into_the_store(open_store, tiny_run):
    result, bundle = tiny_run["result"], tiny_run["bundle"]
    assert bundle["sessions"] and any(s["ticks"] for s in bundle["sessions"])
    with open_store() as store:
        study = store.create_study("power", {"design": "x"})
        assert store.record_study_result(study, "n001-r00000", result, bundle)
        assert not store.record_study_result(study, "n001-r00000", result, bundle)  # once
        assert store.record_study_result(study, "n001-r00001", result, bundle)
        stored = store.study_results(study)
        assert set(stored) == {"n001-r00000", "n001-r00001"}
        assert stored["n001-r00000"]["arat"] == result["arat"]
        ids = [stored[k]["trial_id"] for k in sorted(stored)]
        assert len(set(ids)) == 2 and [t.id for t in store.list_trials()] == ids
        n_sessions = len(bundle["sessions"])
        assert len(store.list_sessions()) == 2 * n_sessions
        for tid in ids:  # codes and references renamed to the new trial's id
            d = store.get_trial(tid).definition
            assert d["id"] == tid
            for e in d["patients"]:
                assert e["code"].startswith(f"sub-t{tid}p")
                assert store.get_patient(e["code"]).attributes["trial"]["id"] == tid
                for s in store.list_sessions(e["code"]):
                    detail = store.get_session(s.id)
                    assert detail.manifest["trial"]["id"] == tid
                    for t in detail.trials:
                        if t.ticks_path is not None:
                            assert store.load_ticks(s.id, t.index)["time_s"].size > 10
        info = store.get_study(study)
        assert info.done == 2 and info.status == "running"
        store.update_study(study, "completed")
        assert [s.status for s in store.list_studies()] == ["completed"]
        if store.url.startswith("sqlite"):
            assert store.check().ok


def test_a_result_with_a_personal_identifier_is_refused(open_store, tiny_run):
    with open_store() as store:
        study = store.create_study("power", {})
        with pytest.raises(StoreError):
            store.record_study_result(study, "k", {"name": "Jane Doe"})
        with pytest.raises(StoreError, match="no study"):
            store.record_study_result(study + 1, "k", {"x": 1})
        with pytest.raises(StoreError):
            store.create_study("power", {"email": "jane@example.com"})
        assert store.study_results(study) == {}


def test_a_failed_import_leaves_neither_rows_nor_tick_files(tmp_path, tiny_run):
    bundle = json.loads(json.dumps({k: v for k, v in tiny_run["bundle"].items()
                                    if k != "sessions"}))  # fmt: skip
    sessions = tiny_run["bundle"]["sessions"]
    broken = [dict(sessions[0]), {**sessions[0], "patient_code": "sub-unknown"}]
    with Store(tmp_path / "s.db") as store:
        study = store.create_study("power", {})
        with pytest.raises(KeyError):
            store.record_study_result(study, "k", {"x": 1}, {**bundle, "sessions": broken})
        assert store.study_results(study) == {} and store.list_trials() == []
        assert store.list_sessions() == []
        assert not any(p.is_file() for p in store.ticks_dir.rglob("*.parquet"))


def test_the_default_aan_tuning_is_table_2(tmp_path):
    for dof in TABLE2:
        assert AANTuning().params(dof) == AANParams.for_dof(dof)
    tuned = AANTuning(r_star_scale=2.0, dkd_max_ratio=0.5).params("elbow")
    base = AANParams.for_dof("elbow")
    assert tuned.r_star_frac == 2 * base.r_star_frac
    assert tuned.dkd_max == 0.5 * base.kd_init
    with pytest.raises(ParameterError, match="r_star_frac"):
        AANTuning(r_star_scale=0.01)  # r* below the forearm's r_min


def test_a_trial_design_with_sweep_parameters_round_trips():
    d = apply_point(TINY, {"aan.r_star_scale": 1.5, "st.f_th_share_step": 0.1,
                           "population.arat_mean": 30.0, "recovery.cap": 3.0})  # fmt: skip
    again = TrialDesign.from_dict(json.loads(json.dumps(d.to_dict())))
    assert again == d
    assert again.aan_tuning.r_star_scale == 1.5 and again.st_rules.f_th_share_step == 0.1
    assert again.cohort_population().value("arat_mean") == 30.0
    assert again.recovery.cap == 3.0
    old = d.to_dict()
    for key in ("aan_tuning", "st_rules", "population_overrides"):
        old.pop(key)  # a trial stored before these existed
    assert TrialDesign.from_dict(old) == replace(d, aan_tuning=AANTuning(),
                                                 st_rules=type(d.st_rules)(),
                                                 population_overrides={})  # fmt: skip


@pytest.mark.parametrize(
    "point, match",
    [
        ({"aan.nope": 1.0}, "unknown sweep parameter"),
        ({"st.nope": 1.0}, "unknown sweep parameter"),
        ({"population.lesion_weights": 1.0}, "not a number of population"),
        ({"population.nope": 1.0}, "not a number of population"),
        ({"aan.r_star_scale": -1.0}, "r_star_scale"),
        ({"aan.r_star_scale": True}, "a number"),
    ],
)
def test_a_bad_sweep_parameter_is_refused_by_name(point, match):
    with pytest.raises(ParameterError, match=match):
        apply_point(TINY, point)


def test_a_population_override_changes_the_drawn_cohort():
    from asneeded.models.population import draw_cohort

    d = apply_point(TINY, {"population.arat_mean": 50.0, "population.arat_sd": 1.0})
    base = draw_cohort(TINY.cohort_population(), n=20, seed=1)
    high = draw_cohort(d.cohort_population(), n=20, seed=1)
    assert (
        np.mean([p.arat_true for p in high.patients])
        > np.mean([p.arat_true for p in base.patients]) + 10
    )


def test_a_grid_sweep_has_every_combination_and_shared_seeds():
    grid = {"aan.r_star_scale": [0.5, 1, 2], "aan.dkd_max_ratio": [0.1, 0.4]}
    spec = sweep_spec({"replications": 2, "parameters": grid})
    assert len(spec["points"]) == 6
    tasks = sweep_tasks(spec)
    assert len(tasks) == 12
    seeds = {k: TrialDesign.from_dict(v[0]).seed for k, v in tasks.items()}
    assert {seeds[f"p{i:04d}-r00001"] for i in range(6)} == {1}
    tunings = {TrialDesign.from_dict(v[0]).aan_tuning for v in tasks.values()}
    assert len(tunings) == 6


def test_a_random_sweep_draws_within_its_ranges_reproducibly():
    data = {"search": "random", "points": 50, "seed": 4,
            "parameters": {"aan.r_star_scale": {"low": 0.5, "high": 4, "log": True}}}  # fmt: skip
    a, b = sweep_spec(data), sweep_spec(data)
    assert a == b
    values = [p["aan.r_star_scale"] for p in a["points"]]
    assert all(0.5 <= v <= 4 for v in values) and len(set(values)) == 50
    assert np.median(np.log(values)) == pytest.approx(np.log(np.sqrt(2)), abs=0.35)


@pytest.mark.parametrize(
    "data, match",
    [
        ({}, r"\[parameters\]"),
        ({"parameters": {"aan.r_star_scale": 1.0}}, "list of values"),
        ({"parameters": {"aan.r_star_scale": [1]}, "search": "x"}, "grid"),
        ({"parameters": {"aan.r_star_scale": [1]}, "surprise": 1}, "unknown key"),
        ({"parameters": {"aan.r_star_scale": [1]}, "design": {"colour": 1}}, "unknown key"),
        ({"parameters": {"aan.r_star_scale": [1]}, "replications": 0}, "replications"),
        ({"search": "random", "points": 3, "parameters": {"aan.r_star_scale": [1]}}, "low"),
        ({"search": "random", "parameters": {"aan.r_star_scale": {"low": 1, "high": 2}}},
         "points"),
    ],
)  # fmt: skip
def test_a_bad_sweep_file_is_refused_with_its_problem(data, match):
    with pytest.raises(ParameterError, match=match):
        sweep_spec(data)


def test_power_tasks_nest_the_cohorts_and_keep_the_st_share():
    spec = power_spec(POWER_DESIGN, [4, 8, 32], 3, first_seed=10)
    tasks = power_tasks(spec)
    assert len(tasks) == 9
    d = TrialDesign.from_dict(tasks["n032-r00002"][0])
    assert d.patients == 64 and d.seed == 12 and d.first_st == 15  # round(64 * 4/17)
    assert TrialDesign.from_dict(tasks["n004-r00000"][0]).first_st == 2
    for bad in ([], [1], [4, 4], [101]):
        with pytest.raises(ParameterError):
            power_spec(POWER_DESIGN, bad, 3)


def _result(p: float | None, seed: int = 0) -> dict:
    return {"seed": seed, "completed": {"aan": 2, "st": 2}, "controller": {},
            "arat": {"p": p, "p_pooled": None, "change_aan": 1.0, "change_st": 0.5,
                     "difference": 0.5}, "interaction_p": {"sal:elbow": 0.5}}  # fmt: skip


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.none(), st.floats(0, 1)), min_size=1, max_size=60))
def test_power_is_the_share_of_p_below_alpha_with_its_exact_ci(ps):
    from scipy import stats

    results = {f"n004-r{r:05d}": _result(p, r) for r, p in enumerate(ps)}
    row = power_table(results).query("outcome == 'arat_change'").iloc[0]
    tested = [p for p in ps if p is not None]
    k = sum(p < 0.05 for p in tested)
    assert row["tested"] == len(tested) and row["untestable"] == len(ps) - len(tested)
    if tested:
        assert row["power"] == k / len(tested)
        lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, len(tested) - k + 1)
        assert row["ci_low"] == pytest.approx(lo) and row["ci_low"] <= row["power"]
        assert row["ci_high"] >= row["power"]
    else:
        assert math.isnan(row["power"])


def test_a_sweep_runs_end_to_end_with_its_table_and_heatmaps(tmp_path):
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'replications = 1\nseed = 5\n[design]\npatients = 4\nsessions = 2\ndofs = ["elbow"]\n'
        '[parameters]\n"aan.r_star_scale" = [1.0, 4.0]\n"aan.dkd_max_ratio" = [0.2]\n'
    )
    out = tmp_path / "out"
    r = run_cli("sweep", str(spec), "--workers", "0", "--store", str(tmp_path / "s.db"),
                "--out", str(out), env=_env())  # fmt: skip
    assert r.returncode == 0, r.stderr
    import pandas as pd

    table = pd.read_csv(out / "sweep.csv")
    assert len(table) == 2 and set(table["aan.r_star_scale"]) == {1.0, 4.0}
    assert {"arat_change_aan", "kd_trend:elbow", "p_sal:elbow"} <= set(table.columns)
    # a 4x larger r* tolerates 4x the error before K_D rises: the AAN lowers its gain faster
    hi, lo = (table.set_index("aan.r_star_scale").loc[v, "kd_trend:elbow"] for v in (4.0, 1.0))
    assert hi < lo
    assert (out / "sweep-kd_trend-elbow.png").stat().st_size > 5_000
    with Store(tmp_path / "s.db", create=False) as store:
        manifests = [store.get_session(s.id).manifest for s in store.list_sessions()]
        assert manifests == []  # sessions are not kept unless asked
    bad = tmp_path / "bad.toml"
    bad.write_text("[parameters]\n'aan.r_star_scale' = [1.0, ")
    r = run_cli("sweep", str(bad), "--workers", "0", "--store", str(tmp_path / "s.db"), env=_env())
    assert r.returncode == 2 and r.stderr.startswith("error:") and "TOML" in r.stderr
    assert "Traceback" not in r.stderr


def test_trial_plan_simulates_the_admitted_cohort_on_request(tmp_path):
    r = run_cli("trial", "plan", "--simulate", "--replications", "1", "--workers", "0",
                "--store", str(tmp_path / "s.db"), env=_env())  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "12 enrolled per group" in r.stdout and "power of the ARAT comparison" in r.stdout
    assert "24" in r.stdout  # the analytic plan beside it


def _env() -> dict[str, str]:
    import os

    env = dict(os.environ)
    env.pop("ASNEEDED_DEBUG", None)
    return env


def test_a_scheduler_that_is_not_there_is_reported_and_the_study_kept_as_failed(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    db = tmp_path / "s.db"
    base = ["trial", "power", "--patients-per-group", "2", "--replications", "1", "--store",
            str(db)]  # fmt: skip
    r = run_cli(*base, "--scheduler", "nonsense", env=_env())
    assert r.returncode == 2 and "tcp://" in r.stderr and "Traceback" not in r.stderr
    assert not db.exists()  # refused before anything was stored
    r = run_cli(*base, "--scheduler", f"tcp://127.0.0.1:{port}", env=_env())
    assert r.returncode == 1, r.stderr
    assert "cannot reach the Dask scheduler" in r.stderr and "Traceback" not in r.stderr
    assert "asneeded study resume 1" in r.stderr
    with Store(db, create=False) as store:
        assert store.get_study(1).status == "failed"
