"""The robot controller (eq. 9-10), the paper's Observations 1 and 2, and refusal of bad gains."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.control.emken import (
    EmkenController,
    EmkenControllerParams,
    GainMode,
    UnstableGainsError,
    coupled_matrix,
    d0_eq12,
    d0_eq13,
    d1_eq12,
    optimal_gains,
    stability,
)
from asneeded.models.trial_learner import TrialLearnerParams
from asneeded.study.trial_simulation import (
    ROBOT_CATCH,
    ROBOT_OFF,
    ROBOT_ON,
    simulate_trials,
    step_impairment,
)

f_h_st = st.floats(0.05, 1.0)
g_hat_st = st.floats(0.01, 1.95)
k_st = st.floats(0.05, 50.0)
lam_st = st.floats(1e-6, 1e3)


def test_paper_gains():
    f_r, g_r, c_r = optimal_gains(1.0, 0.3, 1.0, 0.01)
    assert f_r == pytest.approx(1 / 1.01)
    assert g_r == pytest.approx(0.7 / 1.01)
    assert c_r == pytest.approx(1 / 1.01)
    assert d0_eq13(1.0, 0.3, 1.0, 0.01) == pytest.approx(1 - 0.01 / 1.01 * 0.3)
    assert d1_eq12(1.0, 0.01) == pytest.approx(0.01 / 1.01)


@settings(max_examples=300, deadline=None)
@given(f_h=f_h_st, g_hat=g_hat_st, k=k_st, lam=lam_st)
def test_observation1_robot_out_forgets_for_every_lambda(f_h, g_hat, k, lam):
    """Observation 1: f_R < f_H for every λ_R > 0 (eq. 10)."""
    f_r, _, _ = optimal_gains(f_h, g_hat * k, k, lam)
    assume(lam * k**2 > 1e-12)  # below this f_R == f_H in floating point
    assert f_r < f_h
    ctl = EmkenControllerParams(f_h, g_hat * k, k, lam, allow_unstable=True)
    assert stability(ctl).out_forgets.all()


@settings(max_examples=300, deadline=None)
@given(f_h=f_h_st, g_hat=g_hat_st, k=k_st, lam=lam_st)
def test_d0_is_eq12_eq13_and_the_coupled_eigenvalue(f_h, g_hat, k, lam):
    """For the gains of eq. 10, eq. 12 equals eq. 13 and is the non-zero eigenvalue of the pair."""
    g_h = g_hat * k
    f_r, g_r, _ = optimal_gains(f_h, g_h, k, lam)
    d12 = d0_eq12(f_h, g_h, k, lam, f_r, g_r)
    d13 = d0_eq13(f_h, g_h, k, lam)
    assert d12 == pytest.approx(d13, rel=1e-6, abs=1e-6 * (1 + abs(f_h - f_r) / (lam * k**2)))
    eig = np.sort_complex(np.linalg.eigvals(coupled_matrix(f_h, g_h, k, f_r, g_r)[0]))
    mags = np.sort(np.abs(eig))
    assert mags[0] == pytest.approx(0.0, abs=1e-8 * max(1.0, k))
    assert mags[1] == pytest.approx(abs(d13), rel=1e-7, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(f_h=st.floats(0.01, 0.999), g_hat=g_hat_st, k=k_st, lam=lam_st)
def test_observation2_stable_human_gives_stable_pair(f_h, g_hat, k, lam):
    """Observation 2: |f_H - ĝ_H| < 1 and 0 < f_H < 1 imply |d0| < 1 for every λ_R > 0."""
    assume(abs(f_h - g_hat) < 1)
    assert abs(d0_eq13(f_h, g_hat * k, k, lam)) < 1


@settings(max_examples=150, deadline=None)
@given(
    f_h=st.floats(0.3, 1.0),
    g_hat=st.floats(0.02, 1.9),
    k=st.floats(0.2, 20.0),
    lam=st.floats(1e-3, 10.0),
    impairment=st.floats(-3.0, 3.0).filter(lambda v: abs(v) > 0.01),
    onset=st.integers(1, 40),
    delay=st.integers(0, 30),
)
def test_observation2_error_contracts_geometrically_with_ratio_d0(
    f_h, g_hat, k, lam, impairment, onset, delay
):
    """Once the optimal robot runs, e_{i+1} - e* = d0 (e_i - e*) (eq. 11) with |d0| < 1."""
    g_h = g_hat * k
    d0 = float(d0_eq13(f_h, g_h, k, lam))
    assume(abs(d0) < 0.999)
    steps = 120
    robot_onset = onset + delay
    learner = TrialLearnerParams(f_h=f_h, g_h=g_h, k=k)
    ctl = EmkenControllerParams.optimal(f_h, g_h, k, lam)
    sched = np.where(np.arange(1, steps + 1) >= robot_onset, ROBOT_ON, ROBOT_OFF)
    sim = simulate_trials(learner, step_impairment(steps, onset, impairment), ctl, sched)
    e = sim.error[0]
    d1 = float(d1_eq12(k, lam))
    e_star = d1 * (1 - f_h) * impairment / (1 - d0)
    dev = e[robot_onset - 1 :] - e_star
    scale = abs(impairment) / k
    np.testing.assert_allclose(dev[1:], d0 * dev[:-1], atol=1e-10 * scale)
    # and eq. 8 holds on every assisted step: R_i = -e_i / (λ_R K)
    np.testing.assert_allclose(
        sim.robot_force[0, robot_onset - 1 :],
        -e[robot_onset - 1 :] / (lam * k),
        rtol=1e-6,
        atol=1e-9 * abs(impairment),
    )


def test_refuses_hand_gains_that_do_not_out_forget():
    with pytest.raises(UnstableGainsError, match=r"does not out-forget.*Observation 1") as info:
        EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=1.0, g_r=0.5)
    assert "f_R = 1 >= f_H = 1" in str(info.value)
    assert "--allow-unstable" in str(info.value)


def test_refuses_hand_gains_that_destabilize_the_pair():
    with pytest.raises(UnstableGainsError, match=r"unstable.*\|d0\| = .*Observation 2") as info:
        EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=0.9, g_r=3.0)
    assert "g_R" in str(info.value)
    a = coupled_matrix(1.0, 0.3, 1.0, 0.9, 3.0)[0]
    assert np.max(np.abs(np.linalg.eigvals(a))) >= 1  # the refusal is right: it does diverge


def test_refuses_an_unstable_human_even_with_optimal_gains():
    with pytest.raises(UnstableGainsError, match=r"human learner alone is unstable"):
        EmkenControllerParams.optimal(1.0, 300.0, 1.0, 0.01)


def test_allow_unstable_simulates_and_the_error_really_grows():
    ctl = EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=0.9, g_r=3.0, allow_unstable=True)
    sim = simulate_trials(TrialLearnerParams(), step_impairment(80, 5), ctl)
    assert abs(sim.error[0, -1]) > 1e3 * abs(sim.error[0, 5])


def test_hand_gains_that_pass_are_accepted_and_labelled():
    ctl = EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=0.95)
    assert ctl.mode is GainMode.HAND
    assert ctl.g_r[0] == pytest.approx(0.7 / 1.01)  # unset gain comes from eq. 10
    assert ctl.assist_as_needed


def test_fixed_assistance_is_labelled_not_refused():
    ctl = EmkenControllerParams.fixed_assistance(1.0, 0.3, 1.0, 0.01)
    assert ctl.mode is GainMode.FIXED and ctl.f_r[0] == 1.0
    assert not ctl.assist_as_needed
    assert "not assist-as-needed" in ctl.describe()
    with pytest.raises(ParameterError, match="fixed"):
        EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=0.5, fixed=True)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"f_h": 0.0}, r"f_h must be in \(0, 1\]"),
        ({"f_h": 1.2}, r"f_h must be in \(0, 1\]"),
        ({"k": -1.0}, r"k must be > 0"),
        ({"lambda_r": 0.0}, r"lambda_r must be > 0"),
        ({"lambda_r": float("nan")}, r"finite"),
    ],
)
def test_parameter_validation(kwargs, match):
    base = {"f_h": 1.0, "g_h": 0.3, "k": 1.0, "lambda_r": 0.01}
    with pytest.raises(ParameterError, match=match):
        EmkenControllerParams(**(base | kwargs))


def test_batch_refusal_names_the_learner():
    with pytest.raises(UnstableGainsError, match=r"learner\(s\) \[2\]"):
        EmkenControllerParams(1.0, 0.3, 1.0, 0.01, f_r=[0.9, 0.95, 1.0])


def test_controller_class_matches_the_batch_kernel_with_catch_trials():
    """The trial-clock class and the compiled kernel run the same eq. 9 with the same memory."""
    rng = np.random.default_rng(3)
    n, steps = 4, 90
    learner = TrialLearnerParams(
        f_h=rng.uniform(0.8, 1, n), g_h=rng.uniform(0.1, 0.5, n), k=rng.uniform(0.5, 2, n)
    )
    ctl = EmkenControllerParams.optimal(learner.f_h, learner.g_h, learner.k, 0.05)
    imp = step_impairment(steps, 10, -1.0) + rng.normal(0, 0.05, steps)
    sched = np.full(steps, ROBOT_OFF, np.int8)
    sched[20:80] = ROBOT_ON
    sched[[40, 55, 70]] = ROBOT_CATCH
    sim = simulate_trials(learner, imp, ctl, sched)

    robot = EmkenController(ctl)
    for t in range(steps):
        e = sim.error[:, t]
        if sched[t] == ROBOT_ON:
            r = robot.begin_trial(imp[t])
            np.testing.assert_allclose(r, sim.robot_force[:, t], rtol=1e-12, atol=1e-14)
            robot.end_trial(e)
        elif sched[t] == ROBOT_CATCH:
            robot.begin_trial(imp[t])
            robot.skip_trial()
        else:
            robot.observe(e, imp[t])


def test_controller_state_round_trip_and_errors():
    ctl = EmkenControllerParams.optimal([1.0, 0.9], [0.3, 0.2], [1.0, 1.0], 0.01)
    a = EmkenController(ctl)
    a.begin_trial(-1.0)
    a.end_trial([-0.01, -0.02])
    b = EmkenController(ctl)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.begin_trial(-1.0), b.begin_trial(-1.0))
    with pytest.raises(RuntimeError, match="twice"):
        a.begin_trial(-1.0)
    with pytest.raises(ValueError, match="finite"):
        a.end_trial([np.nan, 0.0])
    with pytest.raises(ParameterError, match="3 values"):
        b.load_state_dict({"r_prev": [0, 0, 0], "e_prev": [0, 0], "i_prev": [0, 0]})
