"""Closed forms for the paper's Fig. 1-3, derived by hand, against the compiled simulation.

Derivations (constant impairment I from step n0, errors e = x - x_d, ĝ = g_H/K):

Fig. 1, no robot: e_i = 0 before n0, e_n0 = I/K, then e_{i+1} = a0 e_i + (1 - f_H) I/K with
a0 = f_H - ĝ (eq. 6 with R = 0). So e_i = e* + (I/K - e*) a0^(i - n0) with
e* = (1 - f_H) I / (K(1 - a0)).

Fig. 2, optimal robot from n0: R_n0 = -c_R I, so e_n0 = (1 - c_R) I / K = d1 I, and eq. 11 gives
e_{i+1} = d0 e_i + d1 (1 - f_H) I; so e_i = e*c + (d1 I - e*c) d0^(i - n0) with
e*c = d1 (1 - f_H) I / (1 - d0), and R_i = -e_i / (λ_R K) (eq. 8).

Fig. 3, weakness, no robot: S_n0 = 0, S_i = S_max (1 - m^(i - n0)) (eq. 15). If the clamp (14) is
active on every step, u_i = S_i and e_i = (S_i + I)/K. The unclamped force f_H S - ĝ(S + I) exceeds
the next strength m S + (1 - m) S_max for every S in [0, S_max] iff (linear in S, checked at both
ends) ĝ|I| >= (1 - m) S_max and (f_H - 1) S_max + ĝ(|I| - S_max) >= 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from asneeded.control.emken import EmkenControllerParams, d0_eq13, d1_eq12
from asneeded.study.emken_scenarios import EmkenScenarioConfig, run_scenario

STEPS = 300


def fig1_closed_form(f_h, g_h, k, impairment, onset, steps):
    i = np.arange(1, steps + 1)
    a0 = f_h - g_h / k
    e_star = (1 - f_h) * impairment / (k * (1 - a0))
    e = np.where(i >= onset, e_star + (impairment / k - e_star) * a0 ** np.maximum(i - onset, 0), 0)
    u = np.where(i >= onset, k * e - impairment, 0.0)
    return e, u


def fig2_closed_form(f_h, g_h, k, lam, impairment, onset, steps):
    i = np.arange(1, steps + 1)
    d0 = float(d0_eq13(f_h, g_h, k, lam))
    d1 = float(d1_eq12(k, lam))
    e_star = d1 * (1 - f_h) * impairment / (1 - d0)
    e = np.where(
        i >= onset, e_star + (d1 * impairment - e_star) * d0 ** np.maximum(i - onset, 0), 0
    )
    r = -e / (lam * k)  # eq. 8
    return e, r


def fig3_closed_form(k, impairment, m, s_max, onset, steps):
    i = np.arange(1, steps + 1)
    s = np.where(i >= onset, s_max * (1 - m ** np.maximum(i - onset, 0)), s_max)
    e = np.where(i >= onset, (s + impairment) / k, 0.0)
    u = np.where(i >= onset, s, 0.0)
    return e, u, s


def test_fig1_paper_values():
    res = run_scenario("fig1")
    e, u = fig1_closed_form(1.0, 0.3, 1.0, -1.0, 25, 400)
    np.testing.assert_allclose(res.simulation.error[0], e, atol=1e-12)
    np.testing.assert_allclose(res.simulation.muscle_force[0], u, atol=1e-12)
    assert np.all(res.simulation.robot_force == 0)
    # with f_H = 1 the error decays as 0.7^(i-25): -1, -0.7, -0.49 from step 25 on
    np.testing.assert_allclose(res.simulation.error[0, 24:27], [-1.0, -0.7, -0.49])


@settings(max_examples=60, deadline=None)
@given(
    f_h=st.floats(0.3, 1.0),
    g_hat=st.floats(0.02, 1.9),
    k=st.floats(0.2, 20.0),
    impairment=st.floats(-5.0, 5.0).filter(lambda v: abs(v) > 1e-3),
    onset=st.integers(1, 100),
)
def test_fig1_closed_form_random(f_h, g_hat, k, impairment, onset):
    assume(abs(f_h - g_hat) < 0.999)
    cfg = EmkenScenarioConfig(
        impairment=impairment, g_h=g_hat * k, k=k, f_h=f_h, onset=onset, steps=STEPS
    )
    res = run_scenario("fig1", cfg)
    e, u = fig1_closed_form(f_h, g_hat * k, k, impairment, onset, STEPS)
    scale = abs(impairment) / k
    np.testing.assert_allclose(res.simulation.error[0], e, atol=1e-9 * scale + 1e-12)
    np.testing.assert_allclose(res.simulation.muscle_force[0], u, atol=1e-9 * abs(impairment))


def test_fig2_paper_values():
    res = run_scenario("fig2")
    e, r = fig2_closed_form(1.0, 0.3, 1.0, 0.01, -1.0, 25, 400)
    np.testing.assert_allclose(res.simulation.error[0], e, atol=1e-12)
    np.testing.assert_allclose(res.simulation.robot_force[0], r, atol=1e-10)
    # the first assisted step: R = c_R = 1/1.01, e = -d1 = -0.01/1.01
    assert res.simulation.robot_force[0, 24] == pytest.approx(1 / 1.01)
    assert res.simulation.error[0, 24] == pytest.approx(-0.01 / 1.01)


@settings(max_examples=60, deadline=None)
@given(
    f_h=st.floats(0.3, 1.0),
    g_hat=st.floats(0.02, 1.9),
    k=st.floats(0.2, 20.0),
    lam=st.floats(1e-4, 10.0),
    impairment=st.floats(-5.0, 5.0).filter(lambda v: abs(v) > 1e-3),
    onset=st.integers(1, 100),
)
def test_fig2_closed_form_random(f_h, g_hat, k, lam, impairment, onset):
    assume(abs(f_h - g_hat) < 0.999)
    cfg = EmkenScenarioConfig(
        impairment=impairment, g_h=g_hat * k, k=k, f_h=f_h, lambda_r=lam, onset=onset, steps=STEPS
    )
    res = run_scenario("fig2", cfg)
    e, r = fig2_closed_form(f_h, g_hat * k, k, lam, impairment, onset, STEPS)
    np.testing.assert_allclose(res.simulation.error[0], e, atol=1e-9 * abs(impairment) / k)
    np.testing.assert_allclose(
        res.simulation.robot_force[0], r, rtol=1e-7, atol=1e-9 * abs(impairment)
    )


def test_fig3_paper_values():
    res = run_scenario("fig3")
    e, u, s = fig3_closed_form(1.0, -1.0, 0.98, 1.0, 25, 400)
    np.testing.assert_allclose(res.simulation.error[0], e, atol=1e-12)
    np.testing.assert_allclose(res.simulation.muscle_force[0], u, atol=1e-12)
    np.testing.assert_allclose(res.simulation.strength[0], s, atol=1e-12)
    # the paper's caption: muscle force and strength overlap (recovery limited by strength)
    np.testing.assert_array_equal(
        res.simulation.muscle_force[0, 24:], res.simulation.strength[0, 24:]
    )


@settings(max_examples=60, deadline=None)
@given(
    f_h=st.floats(0.5, 1.0),
    g_hat=st.floats(0.02, 1.9),
    k=st.floats(0.2, 20.0),
    impairment=st.floats(-5.0, -0.05),
    m=st.floats(0.5, 0.995),
    s_max=st.floats(0.05, 5.0),
    onset=st.integers(1, 100),
)
def test_fig3_closed_form_random(f_h, g_hat, k, impairment, m, s_max, onset):
    assume(abs(f_h - g_hat) < 0.999)
    assume(g_hat * abs(impairment) >= (1 - m) * s_max)
    assume((f_h - 1) * s_max + g_hat * (abs(impairment) - s_max) >= 0)
    cfg = EmkenScenarioConfig(
        impairment=impairment,
        g_h=g_hat * k,
        k=k,
        f_h=f_h,
        m=m,
        s_max=s_max,
        onset=onset,
        steps=STEPS,
    )
    res = run_scenario("fig3", cfg)
    e, u, s = fig3_closed_form(k, impairment, m, s_max, onset, STEPS)
    np.testing.assert_allclose(res.simulation.strength[0], s, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.simulation.muscle_force[0], u, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.simulation.error[0], e, rtol=1e-9, atol=1e-9 / k)


def test_weakness_clamp_does_not_wind_up():
    """When strength becomes the limit and then stops binding, u resumes from S, not from a
    hidden unclamped value (design.md: the clamp limits u itself)."""
    cfg = EmkenScenarioConfig(g_h=0.3, s_max=2.0, steps=300)  # S_max > |I|: the clamp lets go
    res = run_scenario("fig3", cfg)
    u, s = res.simulation.muscle_force[0], res.simulation.strength[0]
    clamped = np.isclose(u, s)
    assert clamped[30] and not clamped[-1]
    release = np.flatnonzero(clamped[25:] == 0)[0] + 25  # first step no longer clamped
    # the free step continues eq. 3 from the clamped force of the step before
    e = res.simulation.error[0]
    assert u[release] == pytest.approx(u[release - 1] - 0.3 * e[release - 1])
    assert np.all(u[25:] <= s[25:] + 1e-15)


def test_late_robot_onset_uses_zero_previous_force_and_no_feedforward_refire():
    """fig4: the robot starts at step 50 with R_49 = 0; I_49 = I_50, so with f_H = 1 the
    feedforward term is zero and the first force is -g_R K e_49 (design.md conventions)."""
    res = run_scenario("fig4-aan")
    sim = res.simulation
    ctl = EmkenControllerParams.optimal(1.0, 0.3, 1.0, 0.01)
    assert np.all(sim.robot_force[0, :49] == 0)
    assert sim.robot_force[0, 49] == pytest.approx(-ctl.g_r[0] * 1.0 * sim.error[0, 48])
