"""The scenarios show what the paper's captions say, and the cohort simulation is batch-native."""

from __future__ import annotations

import numpy as np
import pytest

from asneeded._validation import ParameterError
from asneeded.control.emken import EmkenControllerParams
from asneeded.models.trial_learner import TrialLearnerParams
from asneeded.study.emken_scenarios import (
    SCENARIOS,
    TOLERABLE_ERROR,
    EmkenScenarioConfig,
    run_scenario,
)
from asneeded.study.trial_simulation import (
    ROBOT_OFF,
    ROBOT_ON,
    simulate_trials,
    step_impairment,
)


def test_fig1_error_drops_below_tolerance_then_learned():
    sim = run_scenario("fig1").simulation
    assert np.all(sim.error[0, :24] == 0)
    assert sim.error[0, 24] < TOLERABLE_ERROR  # the impairment lowers the step height
    assert abs(sim.error[0, -1]) < 1e-6 and sim.muscle_force[0, -1] == pytest.approx(1.0)


def test_fig2_robot_bounds_error_and_learning_is_slower_than_fig1():
    fig1 = run_scenario("fig1").simulation
    fig2 = run_scenario("fig2").simulation
    assert np.all(fig2.error[0] > TOLERABLE_ERROR)  # bounded: never below -0.2
    assert np.max(np.abs(fig2.error[0])) < 0.011
    # learning the muscle force takes longer with the robot's help
    half = 0.5
    assert np.argmax(fig2.muscle_force[0] > half) > 3 * np.argmax(fig1.muscle_force[0] > half)
    # the robot withdraws as the human learns
    r = fig2.robot_force[0, 24:]
    assert np.all(np.diff(r) < 0) and r[-1] < 0.4 * r[0]


def test_fig3_strength_limits_recovery_below_tolerance():
    sim = run_scenario("fig3").simulation
    below = np.sum(sim.error[0] < TOLERABLE_ERROR)
    assert below > 50  # long below the tolerable error: why subjects enter therapy
    assert np.all(np.isnan(sim.robot_force[0]) | (sim.robot_force[0] == 0))


def test_fig4_aan_bounds_error_strengthens_and_withdraws():
    sim = run_scenario("fig4-aan").simulation
    e, r, u = sim.error[0], sim.robot_force[0], sim.muscle_force[0]
    assert np.sum(e[:49] < TOLERABLE_ERROR) == 25  # large errors before therapy
    assert np.all(e[49:] > TOLERABLE_ERROR)  # the robot bounds the error from step 50
    assert np.all(r[:49] == 0) and r[49] > 0
    assert r[-1] < 0.5 * r.max()  # it withdraws
    assert u[-1] > r[-1] and u[-1] > 0.75  # the subject models the impairment


def test_fig4_fixed_keeps_error_small_but_the_human_never_learns():
    aan = run_scenario("fig4-aan")
    fixed = run_scenario("fig4-fixed")
    e, r, u = (
        fixed.simulation.error[0],
        fixed.simulation.robot_force[0],
        fixed.simulation.muscle_force[0],
    )
    assert np.all(np.abs(e[55:]) < 1e-3)  # error small
    assert np.ptp(u[100:]) < 1e-6 and u[-1] < 0.5  # muscle force frozen well below |I|
    assert r[-1] > 0.5  # the robot keeps doing the work
    assert u[-1] < aan.simulation.muscle_force[0, -1] - 0.3
    assert not fixed.controller.assist_as_needed and aan.controller.assist_as_needed
    assert "not assist-as-needed" in fixed.label


def test_every_scenario_has_its_caption_and_runs():
    for name in SCENARIOS:
        res = run_scenario(name, EmkenScenarioConfig(steps=60))
        assert res.simulation.error.shape == (1, 60)
        frame = res.simulation.to_frame()
        assert list(frame.columns) == [
            "step",
            "impairment",
            "robot_force",
            "muscle_force",
            "strength",
            "error",
        ]
        assert frame["step"].tolist() == list(range(1, 61))
        assert frame["strength"].notna().all() == SCENARIOS[name].weak


def test_scenario_config_errors():
    with pytest.raises(ParameterError, match="unknown scenario"):
        run_scenario("fig9")
    with pytest.raises(ParameterError, match="onset must be a step number"):
        EmkenScenarioConfig(onset=0)
    with pytest.raises(ParameterError, match="onset must be a step number from 1 to steps = 10"):
        EmkenScenarioConfig(onset=25, steps=10)
    with pytest.raises(ParameterError, match="fixed assistance"):
        run_scenario("fig4-fixed", EmkenScenarioConfig(f_r=0.9))
    res = run_scenario("fig1", EmkenScenarioConfig.with_overrides(lambda_r=0.5, m=0.9))
    assert any("no robot" in n for n in res.notes) and any("no weakness" in n for n in res.notes)


def test_unstable_learner_alone_is_refused_unless_asked():
    with pytest.raises(ParameterError, match=r"learner alone is unstable"):
        run_scenario("fig1", EmkenScenarioConfig(g_h=2.5))
    res = run_scenario("fig1", EmkenScenarioConfig(g_h=2.5, allow_unstable=True, steps=60))
    assert abs(res.simulation.error[0, -1]) > 1e3  # a0 = -1.5: it diverges


def test_cohort_in_one_call_equals_learners_one_by_one():
    rng = np.random.default_rng(7)
    n, steps = 16, 150
    learner = TrialLearnerParams(
        f_h=rng.uniform(0.7, 1, n),
        g_h=rng.uniform(0.05, 0.6, n),
        k=rng.uniform(0.5, 3, n),
        weak=rng.random(n) < 0.5,
        m=rng.uniform(0.9, 0.99, n),
        s_max=rng.uniform(0.5, 2, n),
    )
    ctl = EmkenControllerParams.optimal(
        learner.f_h, learner.g_h, learner.k, rng.uniform(0.005, 0.1, n)
    )
    onsets = rng.integers(1, 40, n)
    imp = np.stack([step_impairment(steps, int(o), -1.0) for o in onsets])
    sched = np.where(
        np.arange(1, steps + 1)[None, :] >= (onsets + 10)[:, None], ROBOT_ON, ROBOT_OFF
    )
    batch = simulate_trials(learner, imp, ctl, sched)
    for j in range(n):
        one_ctl = EmkenControllerParams.optimal(
            learner.f_h[j], learner.g_h[j], learner.k[j], ctl.lambda_r[j]
        )
        one = simulate_trials(learner.learner(j), imp[j], one_ctl, sched[j])
        for name in ("error", "muscle_force", "robot_force", "strength"):
            np.testing.assert_array_equal(getattr(batch, name)[j], getattr(one, name)[0])


def test_learner_validation_messages():
    with pytest.raises(ParameterError, match=r"g_h must be > 0.*learner\(s\) \[1\]"):
        TrialLearnerParams(g_h=[0.3, -0.1])
    with pytest.raises(ParameterError, match="different lengths"):
        TrialLearnerParams(g_h=[0.3, 0.2], k=[1.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match=r"m must be in \[0, 1\)"):
        TrialLearnerParams(m=1.0)
    with pytest.raises(ParameterError, match="impairment must have shape"):
        simulate_trials(TrialLearnerParams(g_h=[0.3, 0.2]), np.zeros((3, 10)))
    with pytest.raises(ParameterError, match="no controller"):
        simulate_trials(TrialLearnerParams(), np.zeros(10), robot_schedule=np.ones(10))
    with pytest.raises(ParameterError, match="finite"):
        simulate_trials(TrialLearnerParams(), np.array([0.0, np.nan]))
    p = TrialLearnerParams(g_h=[0.3, 0.2])
    with pytest.raises(ValueError, match="read-only"):
        p.g_h[0] = 1.0


def test_regression_coefficients_are_eq4():
    p = TrialLearnerParams(f_h=0.9, g_h=2.0, k=10.0, x_d=8.0)
    c = p.regression_coefficients()
    assert c["a0"][0] == pytest.approx(0.7)
    assert c["b0"][0] == pytest.approx(0.1)
    assert c["b1"][0] == pytest.approx(-0.09)
    assert c["c0"][0] == pytest.approx(0.3 * 8.0)


# --- the maximum tolerable error: two readings (sect. III-A, V) --------------------------------


def test_marker_reading_keeps_practising_below_the_line_as_the_paper_fig3_shows():
    # default: the line is drawn only; eq. 15 runs on every step from the injury (S = 0 at 25)
    fig4 = run_scenario("fig4-aan").simulation
    assert run_scenario("fig4-aan").config.tolerable_error_reading == "marker"
    s = fig4.strength[0]
    assert np.all(fig4.error[0, 24:49] < TOLERABLE_ERROR)  # steps 25-49 below the line
    assert s[48] == pytest.approx(1 - 0.98**24)  # eq. 15 from S_25 = 0: 0.384 at step 49


def test_no_practice_reading_holds_strength_and_learning_below_the_line():
    cfg = EmkenScenarioConfig(tolerable_error_reading="no-practice")
    fig4 = run_scenario("fig4-aan", cfg).simulation
    e, s, u = fig4.error[0], fig4.strength[0], fig4.muscle_force[0]
    assert np.all(s[24:50] == 0) and np.all(u[24:50] == 0)  # no practice: nothing changes
    np.testing.assert_allclose(e[24:49], -1.0)  # I/K, the weak learner cannot compensate
    # the robot bounds the error from step 50; practice (eq. 15) resumes once it is above -0.2
    first = int(np.flatnonzero(e[49:] >= TOLERABLE_ERROR)[0]) + 49
    assert s[first + 1] == pytest.approx(1 - 0.98)  # one repetition of eq. 15 from S = 0
    assert np.all(e[first:] > TOLERABLE_ERROR)
    # unassisted (fig3), the weak learner never recovers: the rationale for therapy (sect. IV)
    fig3 = run_scenario("fig3", cfg).simulation
    np.testing.assert_allclose(fig3.error[0, 24:], -1.0)
    assert np.all(fig3.strength[0, 24:] == 0)
    # above the line nothing differs: fig2's robot keeps every step above it
    np.testing.assert_array_equal(
        run_scenario("fig2", cfg).simulation.error, run_scenario("fig2").simulation.error
    )


def test_stepwise_loop_without_a_gate_is_the_batch_kernel():
    # the no-practice loop repeats the kernel's step order; with no gate it must agree exactly
    from asneeded.study.emken_scenarios import _simulate_no_practice

    for name in SCENARIOS:
        res = run_scenario(name)
        sim = res.simulation
        schedule = None
        if res.robot_onset is not None:
            schedule = np.where(sim.step >= res.robot_onset, 1, 0)
        loop = _simulate_no_practice(
            TrialLearnerParams(f_h=1.0, g_h=0.3, k=1.0, weak=SCENARIOS[name].weak),
            sim.impairment[0],
            res.controller,
            schedule,
            25,
            tolerable=None,
        )
        for series in ("error", "muscle_force", "robot_force", "strength"):
            np.testing.assert_allclose(getattr(loop, series), getattr(sim, series), atol=1e-12)


def test_tolerable_error_reading_is_validated():
    with pytest.raises(ParameterError, match="tolerable_error_reading must be one of"):
        EmkenScenarioConfig(tolerable_error_reading="gate")
