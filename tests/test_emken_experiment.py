"""The validation experiment (sect. VI) on a virtual walker: identification and assistance."""

from __future__ import annotations

import numpy as np
import pytest

from asneeded._validation import ParameterError
from asneeded.control.emken import optimal_gains
from asneeded.study.emken_experiment import (
    BASELINE_STEPS,
    PAPER_NOISE_CM,
    ExperimentConfig,
    VirtualWalker,
    baseline_protocol,
    run_experiment,
    second_protocol,
)
from asneeded.study.trial_simulation import ROBOT_CATCH, ROBOT_ON


def test_protocols_match_the_paper():
    cfg = ExperimentConfig()
    rng = np.random.default_rng(1)
    force = baseline_protocol(cfg, rng)
    assert force.size == BASELINE_STEPS == 450
    assert np.all(force[:50] == 0) and np.all(force[400:] == 0)
    catches1 = np.flatnonzero(force[50:250] != 0)
    assert catches1.size == 30 and np.all(np.diff(catches1) >= 3)
    assert np.all(force[250:300] == 44.0)
    field4 = force[300:400]
    assert np.sum(field4 != 44.0) == 15
    assert np.all((field4[field4 != 44.0] >= 17) & (field4[field4 != 44.0] <= 71))

    force2, sched = second_protocol(cfg, rng)
    assert force2.size == 500
    on = np.flatnonzero(sched == ROBOT_ON) + 1
    assert on.min() == 151 and on.max() == 350
    catch = np.flatnonzero(sched == ROBOT_CATCH) + 1
    assert catch.size == 10 and catch.min() > 250 and catch.max() <= 350
    assert np.all(force2[catch - 1] == 0)
    assert np.all(force2[50:100] == 44) and np.all(force2[400:450] == 44)
    assert np.all(force2[100:150] == 0) and np.all(force2[450:] == 0)


def test_noise_free_identification_is_exact():
    walker = VirtualWalker(measurement_noise_cm=0.0)
    res = run_experiment(ExperimentConfig(subject=walker, seed=5))
    np.testing.assert_allclose(res.true_vs_identified()["relative_error"], 0, atol=1e-9)
    assert res.fit.r2 == pytest.approx(1.0, abs=1e-12)
    # robot gains are eq. 10 of the identified (here: true) parameters
    f_r, g_r, c_r = optimal_gains(walker.f_h, walker.g_h, walker.k, 0.01)
    assert res.gains.f_r[0] == pytest.approx(f_r)
    assert res.gains.g_r[0] == pytest.approx(g_r)
    assert res.gains.c_r[0] == pytest.approx(c_r)
    # the identified model predicts the virtual subject exactly
    np.testing.assert_allclose(res.predicted.error[0], res.second.error[0], atol=1e-9)


def test_default_noise_gives_the_paper_r2_and_iv_identification():
    # The default measurement noise is the paper's (R^2 = 0.68 of the OLS regression), and the
    # experiment identifies by IV; OLS at that noise is far off (g_H about 2.7x).
    assert VirtualWalker().measurement_noise_cm == PAPER_NOISE_CM
    r2, g_ols, g_iv = [], [], []
    for seed in range(12):
        iv = run_experiment(ExperimentConfig(seed=seed))
        ols = run_experiment(ExperimentConfig(seed=seed, method="ols"))
        assert iv.fit.method == "iv" and ols.fit.method == "ols"
        r2.append(ols.fit.r2)
        g_ols.append(ols.fit.g_h)
        g_iv.append(iv.fit.g_h)
    assert np.mean(r2) == pytest.approx(0.68, abs=0.03)
    assert np.mean(g_ols) > 2.0 * VirtualWalker().g_h
    assert np.mean(g_iv) == pytest.approx(VirtualWalker().g_h, rel=0.25)  # SD/sqrt(12) ~ 6 %


def test_the_walker_adapts_as_the_paper_describes():
    # "a large step height error, but then reduced the error with practice over the next ten
    # to twenty steps": noise-free, the first field step is F/K = 4.4 cm; the excess over the
    # plateau shrinks by a0 = f_H - g_H/K per step and the plateau is the fixed point of eq. 3.
    walker = VirtualWalker(measurement_noise_cm=0.0)
    err = run_experiment(ExperimentConfig(subject=walker)).second_height - walker.x_d
    direct = 44.0 / walker.k
    plateau = 44.0 / (walker.k + walker.g_h / (1 - walker.f_h))  # K e = u + F, u = -g e/(1-f)
    assert err[50] == pytest.approx(direct)
    assert walker.plateau_fraction() == pytest.approx(plateau / direct)
    a0 = walker.f_h - walker.g_h / walker.k
    for n in (1, 10, 20):
        assert err[50 + n] == pytest.approx(plateau + (direct - plateau) * a0**n, rel=1e-9)
    assert err[60] < 0.25 * direct  # "reduced ... over the next ten"
    assert err[70] < 0.12 * direct  # "... to twenty steps": mostly gone
    assert err[99] < 0.11 * direct  # at most the 10 % plateau is kept for good
    assert err[100] < -0.8 * direct  # a clear after-effect when the field is removed


def test_direct_effect_ttest_is_the_pooled_student_test():
    # By hand: samples {e151} and {e51, e401}; pooled variance = variance of the two
    # unassisted values (1 dof); t = (m1 - m2) / (s sqrt(1/1 + 1/2)); p from t with 1 dof,
    # whose distribution is Cauchy: p = 1 - 2 atan(|t|) / pi.
    res = run_experiment(ExperimentConfig(seed=4))
    err = res.second_height - res.config.subject.x_d
    a, b1, b2 = err[150], err[50], err[400]
    s = abs(b1 - b2) / np.sqrt(2)
    t = (a - (b1 + b2) / 2) / (s * np.sqrt(1 + 1 / 2))
    tt = res.ttest
    assert tt["df"] == 1
    assert tt["assisted_steps"] == [151] and tt["unassisted_steps"] == [51, 401]
    assert tt["t"] == pytest.approx(t, rel=1e-9)
    assert tt["p"] == pytest.approx(1 - 2 * np.arctan(abs(t)) / np.pi, rel=1e-9)


def test_assistance_shrinks_the_direct_effect_but_keeps_the_aftereffect():
    # noise-free, so the comparison is of the walker, not of one draw of noise
    walker = VirtualWalker(measurement_noise_cm=0.0)
    res = run_experiment(ExperimentConfig(subject=walker, seed=2))
    eff = res.effects
    unassisted = np.mean(
        [eff["direct_effect_no_assist_step51_cm"], eff["direct_effect_no_assist_step401_cm"]]
    )
    # first assisted step (eq. 9 with R_150 = 0, I_150 = 0, I_151 = F):
    # R = -g_R K e_150 - c_R F, g_R = (f_H - g_H/K) c_R, c_R = 1/(λ K² + 1), and K e = u + F + R
    c_r = 1 / (0.01 * walker.k**2 + 1)
    g_r = (walker.f_h - walker.g_h / walker.k) * c_r
    u = res.second.muscle_force[0, 150]
    e150 = res.second.error[0, 149]
    robot = -g_r * walker.k * e150 - c_r * 44.0
    assisted = eff["direct_effect_assisted_step151_cm"]
    assert assisted == pytest.approx((u + 44.0 + robot) / walker.k, rel=1e-9)
    assert assisted < 0.6 * unassisted
    # after-effects (field removed) exist with and without assistance, and are comparable
    assert eff["aftereffect_step101_cm"] < -1.0
    assert eff["aftereffect_catch_trials_mean_cm"] < -1.0
    assert eff["aftereffect_catch_trials_mean_cm"] > 2.0 * eff["aftereffect_step101_cm"]
    # the robot pushes down against the field, and reduces its help as the subject learns
    r = res.second.robot_force[0]
    assert r[150] < 0
    assert abs(r[349]) < 0.8 * abs(r[150:160]).max()


def test_experiment_config_validation():
    with pytest.raises(ParameterError, match="measurement_noise_cm"):
        VirtualWalker(measurement_noise_cm=-1)
    with pytest.raises(ParameterError, match="catch gains"):
        ExperimentConfig(catch_gain_min=80)
    with pytest.raises(ParameterError, match="swing_velocity_m_s"):
        ExperimentConfig(swing_velocity_m_s=0)
    with pytest.raises(ParameterError, match="method must be one of ols, iv"):
        ExperimentConfig(method="gmm")
    with pytest.raises(ParameterError, match=r"f_h must be in"):
        VirtualWalker(f_h=1.5)
