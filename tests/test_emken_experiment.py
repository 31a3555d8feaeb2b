"""The validation experiment (sect. VI) on a virtual walker: identification and assistance."""

from __future__ import annotations

import numpy as np
import pytest

from asneeded._validation import ParameterError
from asneeded.control.emken import optimal_gains
from asneeded.study.emken_experiment import (
    BASELINE_STEPS,
    ExperimentConfig,
    VirtualWalker,
    baseline_protocol,
    run_experiment,
    second_protocol,
)
from asneeded.study.trial_simulation import ROBOT_CATCH, ROBOT_ON

# Tolerances at 0.1 cm measurement noise (sd), measured over 300 seeds: the largest relative
# errors were f_H 2.2 %, g_H 16.6 %, K 1.8 %, x_d 0.5 %. (OLS on a noisy regressor x_i is
# attenuated, which g_H = K (f_H - a0), a small difference, feels most.)
TOLERANCE_AT_0_1_CM = {"f_H": 0.03, "g_H": 0.20, "K": 0.03, "x_d": 0.01}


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


@pytest.mark.parametrize("seed", range(6))
def test_identification_within_tolerance_at_stated_noise(seed):
    res = run_experiment(
        ExperimentConfig(subject=VirtualWalker(measurement_noise_cm=0.1), seed=seed)
    )
    rel = res.true_vs_identified()["relative_error"].abs()
    for name, tol in TOLERANCE_AT_0_1_CM.items():
        assert rel[name] < tol, (name, rel[name])
    assert 0.98 < res.fit.r2 < 1.0


def test_assistance_shrinks_the_direct_effect_but_keeps_the_aftereffect():
    res = run_experiment(ExperimentConfig(seed=2))
    eff = res.effects
    unassisted = np.mean(
        [eff["direct_effect_no_assist_step51_cm"], eff["direct_effect_no_assist_step401_cm"]]
    )
    assert eff["direct_effect_assisted_step151_cm"] < 0.7 * unassisted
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
    with pytest.raises(ParameterError, match=r"f_h must be in"):
        VirtualWalker(f_h=1.5)
