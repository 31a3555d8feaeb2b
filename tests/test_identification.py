"""Tests for asneeded.analysis.identification (Emken et al., sect. VI)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asneeded.analysis import (
    IdentificationError,
    LearnerFit,
    LearnerIdentifier,
    NotFittedError,
    identify_learner,
    read_step_csv,
)

SWING_VELOCITY = 1.0  # m/s; the viscous field force is gain (N s/m) x forward velocity
TYPICAL = {"f_h": 0.92, "g_h": 1.5, "k": 10.0, "x_d": 8.0}
CATCH_MESSAGE = (
    "the field force must vary between consecutive steps (catch trials) for f_H and K "
    "to be identifiable"
)


# --- data generator: eq. 3 + spring, independent of eq. 2 / eq. 4 ---------------------------


def _catch_positions(rng: np.random.Generator, n_steps: int, n_catch: int) -> np.ndarray:
    """n_catch non-adjacent (single-step) positions in range(n_steps), uniformly at random."""
    base = np.sort(rng.choice(n_steps - n_catch + 1, size=n_catch, replace=False))
    return base + np.arange(n_catch)


def baseline_protocol(rng: np.random.Generator) -> np.ndarray:
    """Field force (N) of the paper's baseline experiment, one value per step."""
    null_catch = np.zeros(200)
    null_catch[_catch_positions(rng, 200, 30)] = rng.uniform(17, 71, 30) * SWING_VELOCITY
    field_catch = np.full(100, 44.0 * SWING_VELOCITY)
    field_catch[_catch_positions(rng, 100, 15)] = rng.uniform(17, 71, 15) * SWING_VELOCITY
    return np.concatenate(
        [
            np.zeros(50),
            null_catch,
            np.full(50, 44.0 * SWING_VELOCITY),
            field_catch,
            np.zeros(50),
        ]
    )


def simulate_learner(
    force: np.ndarray, f_h: float, g_h: float, k: float, x_d: float, u_first: float = 0.0
) -> np.ndarray:
    """Step heights of a spring limb K (x_i - x_d) = u_i + F_i driven by eq. 3."""
    heights = np.empty(force.size)
    u = u_first
    for i, f in enumerate(force):
        heights[i] = x_d + (u + f) / k  # spring
        u = f_h * u - g_h * (heights[i] - x_d)  # eq. 3
    return heights


def make_record(seed: int = 0, noise_sd: float = 0.0, **params: float):
    """(step, field_force, step_height) for the baseline protocol; steps numbered from 1."""
    p = {**TYPICAL, **params}
    rng = np.random.default_rng(seed)
    force = baseline_protocol(rng)
    heights = simulate_learner(force, **p)
    if noise_sd:
        heights = heights + rng.normal(0.0, noise_sd, heights.size)
    return np.arange(1, force.size + 1), force, heights


def assert_recovers(fit: LearnerFit, f_h: float, g_h: float, k: float, x_d: float) -> None:
    assert fit.f_h == pytest.approx(f_h, rel=1e-9)
    assert fit.g_h == pytest.approx(g_h, rel=1e-9)
    assert fit.k == pytest.approx(k, rel=1e-9)
    assert fit.x_d == pytest.approx(x_d, rel=1e-9, abs=1e-9)  # abs: x_d may be ~0
    assert abs(fit.r2 - 1.0) <= 1e-12


# --- noise-free recovery ----------------------------------------------------------------------


def test_protocol_matches_paper():
    force = baseline_protocol(np.random.default_rng(1))
    assert force.size == 450
    assert np.all(force[:50] == 0) and np.all(force[-50:] == 0)
    assert np.all(force[250:300] == 44.0)
    assert np.count_nonzero(force[50:250]) == 30
    assert np.count_nonzero(force[300:400] != 44.0) == 15
    catches = np.r_[force[50:250][force[50:250] != 0], force[300:400][force[300:400] != 44.0]]
    assert np.all((catches >= 17) & (catches <= 71))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_recovery_is_exact(seed):
    _, force, heights = make_record(seed)
    fit = identify_learner(force, heights)
    assert_recovers(fit, **TYPICAL)
    assert fit.n_pairs == force.size - 1
    a0 = TYPICAL["f_h"] - TYPICAL["g_h"] / TYPICAL["k"]
    assert fit.a0 == pytest.approx(a0, rel=1e-9)
    assert fit.b0 == pytest.approx(1 / TYPICAL["k"], rel=1e-9)
    assert fit.b1 == pytest.approx(-TYPICAL["f_h"] / TYPICAL["k"], rel=1e-9)
    assert fit.c0 == pytest.approx((1 - a0) * TYPICAL["x_d"], rel=1e-9)
    for se in (fit.a0_se, fit.b1_se, fit.b0_se, fit.c0_se):
        assert 0.0 <= se < 1e-10


def test_learner_not_adapted_at_start_is_still_recovered():
    rng = np.random.default_rng(5)
    force = baseline_protocol(rng)
    heights = simulate_learner(force, **TYPICAL, u_first=-3.0)
    assert_recovers(identify_learner(force, heights), **TYPICAL)


@settings(max_examples=60, deadline=None)
@given(
    f_h=st.floats(0.5, 1.0),
    g_over_k=st.floats(0.05, 0.6),
    k=st.floats(1.0, 50.0),
    x_d=st.floats(-5.0, 20.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_recovery_property(f_h, g_over_k, k, x_d, seed):
    g_h = g_over_k * k
    _, force, heights = make_record(seed, f_h=f_h, g_h=g_h, k=k, x_d=x_d)
    assert_recovers(identify_learner(force, heights), f_h, g_h, k, x_d)
    assert_recovers(identify_learner(force, heights, method="iv"), f_h, g_h, k, x_d)


# --- measurement noise ------------------------------------------------------------------------

# Measured on 2000 seeds (sd 0.1 L, f_H 0.92, g_H 1.5 N/L, K 10 N/L, x_d 8 L): the largest
# relative errors were f_H 2.3 %, g_H 19 %, K 2.3 %, x_d 0.6 %, and R^2 lay in 0.988-0.995.
# OLS is biased here (noise on x_i, a regressor: errors in variables): on average f_H comes out
# 1.1 % low and g_H 8 % high. The tolerances below leave a margin over those maxima.
NOISE_RTOL = {"f_h": 0.03, "g_h": 0.25, "k": 0.03, "x_d": 0.01}


@pytest.mark.parametrize("seed", range(8))
def test_noisy_recovery_within_measured_tolerance(seed):
    _, force, heights = make_record(seed, noise_sd=0.1)
    fit = identify_learner(force, heights)
    for name, rtol in NOISE_RTOL.items():
        assert getattr(fit, name) == pytest.approx(TYPICAL[name], rel=rtol), name
    assert 0.98 < fit.r2 < 1.0
    for se in (fit.a0_se, fit.b1_se, fit.b0_se, fit.c0_se):
        assert se > 0.0


def test_coefficients_r2_and_standard_errors_match_textbook_ols():
    # Independent check by the normal equations (np.linalg.solve / inv, not lstsq/pinv).
    _, force, heights = make_record(11, noise_sd=0.3)
    fit = identify_learner(force, heights)
    X = np.column_stack([heights[:-1], force[:-1], force[1:], np.ones(force.size - 1)])
    y = heights[1:]
    xtx = X.T @ X
    beta = np.linalg.solve(xtx, X.T @ y)
    residual = y - X @ beta
    n, p = X.shape
    se = np.sqrt(residual @ residual / (n - p) * np.diag(np.linalg.inv(xtx)))
    r2 = 1.0 - (residual @ residual) / np.sum((y - y.mean()) ** 2)

    np.testing.assert_allclose([fit.a0, fit.b1, fit.b0, fit.c0], beta, rtol=1e-8)
    np.testing.assert_allclose([fit.a0_se, fit.b1_se, fit.b0_se, fit.c0_se], se, rtol=1e-8)
    assert fit.r2 == pytest.approx(r2, rel=1e-10)
    # With an intercept, R^2 is also the squared correlation of fitted and observed values.
    assert fit.r2 == pytest.approx(np.corrcoef(X @ beta, y)[0, 1] ** 2, rel=1e-10)
    assert fit.n_pairs == n


def test_noisier_data_fit_worse():
    _, force, clean = make_record(3)
    noise = np.random.default_rng(99).normal(0.0, 1.0, clean.size)
    r2 = [identify_learner(force, clean + sd * noise).r2 for sd in (0.05, 0.2, 0.8)]
    assert r2[0] > r2[1] > r2[2]


# --- gaps -------------------------------------------------------------------------------------


def test_gaps_are_skipped_when_step_is_given():
    step, force, heights = make_record(4)
    rng = np.random.default_rng(7)
    drop = rng.choice(np.arange(1, force.size), size=40, replace=False)
    keep = np.setdiff1d(np.arange(force.size), drop)
    step, force, heights = step[keep], force[keep], heights[keep]

    fit = identify_learner(force, heights, step=step)
    assert_recovers(fit, **TYPICAL)
    assert fit.n_pairs == int(np.count_nonzero(np.diff(step) == 1))
    assert fit.n_pairs < step.size - 1

    # Ignoring the step numbers pairs steps across the gaps, and the fit is no longer exact.
    wrong = identify_learner(force, heights)
    assert wrong.r2 < 1.0 - 1e-6
    assert wrong.k != pytest.approx(TYPICAL["k"], rel=1e-6)


def test_step_numbers_need_not_start_at_one():
    step, force, heights = make_record(2)
    assert_recovers(identify_learner(force, heights, step=step + 1000), **TYPICAL)


def test_float_integer_steps_are_accepted():
    step, force, heights = make_record(2)
    assert_recovers(identify_learner(force, heights, step=step.astype(float)), **TYPICAL)


# --- LearnerFit and LearnerIdentifier ---------------------------------------------------------


def test_as_dict_plain_types_and_frozen():
    _, force, heights = make_record(0)
    fit = identify_learner(list(force), list(heights))
    d = fit.as_dict()
    assert set(d) == {f.name for f in dataclasses.fields(LearnerFit)}
    assert type(d["n_pairs"]) is int and type(d["lags"]) is int
    assert d["method"] == "ols"
    for name, v in d.items():
        if name.endswith("_ci95"):
            assert type(v) is list and [type(x) for x in v] == [float, float]
        elif name == "first_stage_f":
            assert v is None  # OLS has no first stage
        elif name not in ("n_pairs", "lags", "method"):
            assert type(v) is float, name
    assert d["k"] == fit.k
    with pytest.raises(dataclasses.FrozenInstanceError):
        fit.k = 1.0  # type: ignore[misc]


def test_identifier_fit_sets_attributes_and_returns_self():
    step, force, heights = make_record(1)
    est = LearnerIdentifier()
    assert est.fit(force, heights, step=step) is est
    assert est.fit_ == identify_learner(force, heights, step=step)
    assert (est.f_h_, est.g_h_, est.k_, est.x_d_, est.r2_) == (
        est.fit_.f_h,
        est.fit_.g_h,
        est.fit_.k,
        est.fit_.x_d,
        est.fit_.r2,
    )
    assert repr(est) == "LearnerIdentifier(method='ols', lags=5)"


def test_predict_reproduces_noise_free_data():
    _, force, heights = make_record(6)
    est = LearnerIdentifier().fit(force, heights)
    predicted = est.predict(force, heights[0])
    assert predicted.shape == heights.shape
    np.testing.assert_allclose(predicted, heights, rtol=1e-9, atol=1e-9)

    # A new force sequence: the prediction matches a fresh simulation of the same learner.
    other = baseline_protocol(np.random.default_rng(60))[::-1].copy()
    truth = simulate_learner(other, **TYPICAL, u_first=2.0)
    np.testing.assert_allclose(est.predict(other, truth[0]), truth, rtol=1e-9, atol=1e-9)


def test_predict_single_step():
    _, force, heights = make_record(0)
    est = LearnerIdentifier().fit(force, heights)
    np.testing.assert_array_equal(est.predict([5.0], 3.0), [3.0])


def test_predict_before_fit_raises():
    est = LearnerIdentifier()
    with pytest.raises(NotFittedError, match=r"not fitted yet\. Call 'fit'") as info:
        est.predict([0.0, 1.0], 8.0)
    assert isinstance(info.value, IdentificationError)
    assert isinstance(info.value, AttributeError)
    assert not hasattr(est, "fit_")


@pytest.mark.parametrize(
    ("force", "x_first", "match"),
    [
        ([[0.0, 1.0]], 8.0, "1-D"),
        ([], 8.0, "empty"),
        ([0.0, np.nan, 1.0], 8.0, "NaN or Inf at index 1"),
        ([0.0, 1.0], np.inf, "x_first must be finite"),
        ([0.0, 1.0], "high", "x_first must be a number"),
    ],
)
def test_predict_bad_input(force, x_first, match):
    _, f, x = make_record(0)
    est = LearnerIdentifier().fit(f, x)
    with pytest.raises(IdentificationError, match=match):
        est.predict(force, x_first)


# --- error paths of identify_learner ----------------------------------------------------------


def test_error_not_1d():
    _, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match=r"field_force must be 1-D .* shape \(2, 225\)"):
        identify_learner(force.reshape(2, -1), heights)
    with pytest.raises(IdentificationError, match="step_height must be 1-D"):
        identify_learner(force, np.float64(3.0))


def test_error_not_numeric():
    with pytest.raises(IdentificationError, match="step_height must be a 1-D sequence of numbers"):
        identify_learner([1.0, 2.0], ["a", "b"])


def test_error_length_mismatch():
    _, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match="field_force has 450 values but step_height"):
        identify_learner(force, heights[:-1])
    with pytest.raises(IdentificationError, match="step has 449 values"):
        identify_learner(force, heights, step=np.arange(449))


def test_error_nan_and_inf_name_the_rows():
    step, force, heights = make_record(0)
    heights = heights.copy()
    heights[[3, 7]] = np.nan
    with pytest.raises(IdentificationError, match=r"step_height contains NaN or Inf at index 3, 7"):
        identify_learner(force, heights)
    with pytest.raises(IdentificationError, match=r"index 3, 7 \(step 4, 8\)"):
        identify_learner(force, heights, step=step)
    force = force.copy()
    force[12] = np.inf
    with pytest.raises(IdentificationError, match=r"field_force contains NaN or Inf at index 12"):
        identify_learner(force, heights)


def test_error_many_bad_rows_are_summarised():
    _, force, heights = make_record(0)
    heights = heights.copy()
    heights[100:130] = np.nan
    with pytest.raises(IdentificationError, match=r"index 100, .*, 109 and 20 more"):
        identify_learner(force, heights)


def test_error_too_few_pairs():
    _, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match=r"at least 10 pairs .* has 9"):
        identify_learner(force[45:55], heights[45:55])
    first_catch = 50 + int(np.flatnonzero(force[50:250])[0])
    window = slice(first_catch - 4, first_catch + 7)  # 11 steps around one catch trial
    fit = identify_learner(force[window], heights[window])  # 10 pairs are enough
    assert fit.n_pairs == 10
    assert fit.k == pytest.approx(TYPICAL["k"], rel=1e-6)


def test_error_too_few_pairs_because_of_gaps():
    step, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match=r"has 0 \(only rows .* differ by exactly 1"):
        identify_learner(force[::2], heights[::2], step=step[::2])


@pytest.mark.parametrize(
    "force",
    [np.zeros(100), np.full(100, 44.0), np.linspace(0.0, 44.0, 100)],
    ids=["null", "constant-field", "ramp"],
)
def test_error_no_catch_trials(force):
    heights = simulate_learner(force, **TYPICAL)
    with pytest.raises(IdentificationError) as info:
        identify_learner(force, heights)
    assert CATCH_MESSAGE in str(info.value)


def test_error_constant_step_height():
    _, force, _ = make_record(0)
    with pytest.raises(IdentificationError, match=r"rank deficient.*step_height does not vary"):
        identify_learner(force, np.full(force.size, 8.0))


def test_error_collinear_design():
    _, force, _ = make_record(0)
    with pytest.raises(IdentificationError, match=r"rank deficient.*linear combination"):
        identify_learner(force, 0.1 * force + 8.0)


def test_error_step_height_never_changes_after_first():
    _, force, _ = make_record(0)
    heights = np.full(force.size, 8.0)
    heights[0] = 3.0
    with pytest.raises(IdentificationError, match="same on every pair"):
        identify_learner(force, heights)


def test_error_non_positive_stiffness():
    # A "spring" with K < 0 (and g_H < 0 so the record stays bounded) gives b0 = 1/K < 0.
    _, force, heights = make_record(0, f_h=0.92, g_h=-1.5, k=-10.0, x_d=8.0)
    with pytest.raises(IdentificationError, match=r"b0 = -0\.1 is not positive.*spring model"):
        identify_learner(force, heights)


def test_error_a0_equal_to_one():
    # g_H = K (f_H - 1) makes a0 = f_H - g_H/K = 1: no set point, x_d undefined.
    _, force, heights = make_record(0, f_h=0.9, g_h=-1.0, k=10.0, x_d=8.0)
    with pytest.raises(IdentificationError, match=r"a0 = .* equals 1, so x_d .* undefined"):
        identify_learner(force, heights)


@pytest.mark.parametrize(
    ("step", "match"),
    [
        (np.r_[1, 2, 3, 3, *range(4, 20)], r"strictly increasing.*index 3 \(step 3\)"),
        (np.r_[1, 2, 5, 4, *range(6, 22)], r"strictly increasing.*index 3 \(step 4\)"),
        (np.r_[1.0, 2.5, *range(3, 21)], "integer step numbers, but index 1"),
        (np.r_[1.0, np.nan, *range(3, 21)], "step contains NaN or Inf at index 1"),
    ],
)
def test_error_bad_step(step, match):
    _, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match=match):
        identify_learner(force[:20], heights[:20], step=step)


# --- read_step_csv ----------------------------------------------------------------------------


def write_csv(tmp_path, text: str, name: str = "steps.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_step_csv_round_trip_with_gaps_and_extra_columns(tmp_path):
    step, force, heights = make_record(3)
    keep = np.setdiff1d(np.arange(step.size), [10, 11, 200, 301])
    lines = ["trial_type,step_height,step,field_force"]
    lines += [f"x,{float(heights[i])!r},{step[i]},{float(force[i])!r}" for i in keep]
    path = write_csv(tmp_path, "\n".join(lines) + "\n")

    s, f, x = read_step_csv(path)
    assert s.dtype == np.int64
    np.testing.assert_array_equal(s, step[keep])
    np.testing.assert_array_equal(f, force[keep])
    np.testing.assert_array_equal(x, heights[keep])
    assert_recovers(identify_learner(f, x, step=s), **TYPICAL)

    s2, _, _ = read_step_csv(str(path))  # str paths work too
    np.testing.assert_array_equal(s2, s)


def test_read_step_csv_tolerates_spaces_in_header(tmp_path):
    path = write_csv(tmp_path, "step, field_force, step_height\n1, 0.0, 8.0\n2, 17.5, 9.7\n")
    s, f, x = read_step_csv(path)
    np.testing.assert_array_equal(s, [1, 2])
    np.testing.assert_array_equal(f, [0.0, 17.5])
    np.testing.assert_array_equal(x, [8.0, 9.7])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "is empty"),
        ("step,field_force,step_height\n", "has a header but no data rows"),
        ("step,force,step_height\n1,0,8\n", "lacks column.*field_force.*found: step, force"),
        ("step,field_force\n1,0\n", "lacks column.*step_height"),
        (
            "step,field_force,step_height\n1,0,8\n2,abc,8\n3,0,8\n",
            "column 'field_force' is not a number on data row.* 2",
        ),
        (
            "step,field_force,step_height\n1,0,8\n2,0,\n3,0,8\n",
            "column 'step_height' is empty or NaN on data row.* 2",
        ),
        ("step,field_force,step_height\n1,0,8\n2,inf,8\n", "'field_force' is infinite"),
        ("step,field_force,step_height\n1,0,8\n2.5,0,8\n", "'step' must hold whole step"),
    ],
)
def test_read_step_csv_errors_name_file_and_problem(tmp_path, text, match):
    path = write_csv(tmp_path, text, name="bad_steps.csv")
    with pytest.raises(IdentificationError, match=match) as info:
        read_step_csv(path)
    assert "bad_steps.csv" in str(info.value)


def test_read_step_csv_missing_file(tmp_path):
    with pytest.raises(IdentificationError, match=r"nowhere\.csv.*does not exist"):
        read_step_csv(tmp_path / "nowhere.csv")


def test_read_step_csv_directory(tmp_path):
    with pytest.raises(IdentificationError, match="is a directory"):
        read_step_csv(tmp_path)


# --- errors in variables: the IV estimator at the paper's noise ---------------------------------

# The default virtual walker (study/emken_experiment.py) and the noise that gives the paper's
# R^2 of 0.68; the data come from this file's own generator (eq. 3 + spring, not the simulator).
WALKER = {"f_h": 0.98, "g_h": 1.8, "k": 10.0, "x_d": 8.0}
PAPER_NOISE = 0.745  # cm


def test_paper_noise_gives_the_paper_r2():
    r2 = [identify_learner(*make_record(s, PAPER_NOISE, **WALKER)[1:]).r2 for s in range(40)]
    assert np.mean(r2) == pytest.approx(0.68, abs=0.02)  # paper: R^2 = 0.68


def test_iv_is_unbiased_and_ols_is_not_at_the_paper_noise():
    # 100 seeds: at the paper's noise the IV spread is (f_H, g_H, K, x_d) ~ (0.008, 0.38, 0.33,
    # 0.06), so two standard errors of the mean are ~ (0.0016, 0.075, 0.067, 0.012), while the
    # OLS biases (-0.12, +3.1, +1.5, -0.2) are 40-80 such errors away: the test can fail. A
    # remaining O(1/n) bias of the nonlinear K = 1/b0 (~ K (SE_K / K)^2 = 0.011 N/cm) is far
    # below 2 SE at this count. 100 fits take ~1 s.
    n = 100
    est = {m: [] for m in ("ols", "iv")}
    for seed in range(n):
        _, force, heights = make_record(1000 + seed, PAPER_NOISE, **WALKER)
        for method in est:
            fit = identify_learner(force, heights, method=method)
            est[method].append([fit.f_h, fit.g_h, fit.k, fit.x_d])
    true = np.array([WALKER[p] for p in ("f_h", "g_h", "k", "x_d")])
    for method, values in est.items():
        values = np.asarray(values)
        bias = values.mean(axis=0) - true
        se = values.std(axis=0, ddof=1) / np.sqrt(n)
        if method == "iv":
            assert np.all(np.abs(bias) < 2 * se), (bias, se)
        else:
            assert np.all(np.abs(bias) > 10 * se), (bias, se)


def test_iv_intervals_cover_the_true_values():
    # 95 % intervals over 200 seeds: a correct interval covers 190 +- 6 (binomial SD 3.1);
    # 176-198 is the 90-98 % target. OLS, biased, covers g_H almost never.
    n = 200
    hits = {m: np.zeros(4, dtype=int) for m in ("ols", "iv")}
    true = [WALKER[p] for p in ("f_h", "g_h", "k", "x_d")]
    for seed in range(n):
        _, force, heights = make_record(5000 + seed, PAPER_NOISE, **WALKER)
        for method in hits:
            fit = identify_learner(force, heights, method=method)
            cis = (fit.f_h_ci95, fit.g_h_ci95, fit.k_ci95, fit.x_d_ci95)
            hits[method] += [lo <= t <= hi for (lo, hi), t in zip(cis, true, strict=True)]
    assert np.all((hits["iv"] >= 0.90 * n) & (hits["iv"] <= 0.98 * n)), hits["iv"]
    assert hits["ols"][1] < 0.1 * n


def test_iv_noise_free_recovery_is_exact():
    _, force, heights = make_record(3, **WALKER)
    fit = identify_learner(force, heights, method="iv")
    assert fit.method == "iv" and fit.lags == 5
    assert_recovers(fit, **WALKER)
    assert fit.n_pairs == force.size - 1 - 5  # each pair needs the 5 steps before it


def test_iv_intervals_are_the_delta_method_of_the_coefficients():
    # Independent check of the Jacobian by finite differences of the eq. 4 inversion.
    _, force, heights = make_record(8, PAPER_NOISE, **WALKER)
    fit = identify_learner(force, heights, method="iv")

    def inverse(a0, b1, b0, c0):
        return np.array([-b1 / b0, (-b1 / b0 - a0) / b0, 1 / b0, c0 / (1 - a0)])

    coef = np.array([fit.a0, fit.b1, fit.b0, fit.c0])
    ses = np.array([fit.f_h_se, fit.g_h_se, fit.k_se, fit.x_d_se])
    for value, se, (lo, hi) in zip(
        inverse(*coef), ses, (fit.f_h_ci95, fit.g_h_ci95, fit.k_ci95, fit.x_d_ci95), strict=True
    ):
        assert lo < value < hi
        assert (hi - lo) / 2 == pytest.approx(se * 1.9654, rel=2e-3)  # t(0.975, ~440 dof)
    # the intervals of g_H and K are wide only as the coefficient spread implies: a +1 SE step
    # in b0 moves K by about K^2 b0_se (chain rule), which the delta SE of K must contain
    assert fit.k_se >= 0.5 * fit.k**2 * fit.b0_se


def test_iv_skips_gaps_and_needs_earlier_steps():
    step, force, heights = make_record(4, **WALKER)
    keep = np.setdiff1d(np.arange(force.size), [100, 260, 330])
    fit = identify_learner(force[keep], heights[keep], step=step[keep], method="iv", lags=3)
    assert_recovers(fit, **WALKER)
    # 449 pairs; each gap removes its pair(s) and the 3 pairs after it
    assert fit.n_pairs == force.size - 1 - 3 - 3 * (2 + 3)


def test_iv_bad_method_and_lags():
    _, force, heights = make_record(0)
    with pytest.raises(IdentificationError, match="unknown identification method 'gmm'"):
        identify_learner(force, heights, method="gmm")
    for lags in (0, -1, 1.5, True):
        with pytest.raises(IdentificationError, match="lags must be a whole number"):
            identify_learner(force, heights, method="iv", lags=lags)


def test_iv_too_few_rows_and_collinear_instruments():
    _, force, heights = make_record(0, 0.5)
    with pytest.raises(IdentificationError, match=r"at least 16 pairs .* by iv"):
        identify_learner(force[240:260], heights[240:260], method="iv")
    # a field that is switched on once and stays: the earlier forces are all equal to the
    # current ones after the onset, and the catch-trial check refuses it first
    flat = np.r_[np.zeros(100), np.full(100, 44.0)]
    with pytest.raises(IdentificationError, match="catch trials"):
        identify_learner(flat, 8 + flat / 10, method="iv")


@pytest.mark.parametrize("sd", [0.0, 1e-12, 1e-10, 1e-8, 1e-6])
def test_iv_is_well_conditioned_from_noise_free_to_tiny_noise(sd):
    # LIML's k is 0/0 for data that fit eq. 2 exactly: the estimate must still be exact, and
    # shrink smoothly with the noise (measured: relative error ~ 2 sd here), not blow up.
    rng = np.random.default_rng(42)
    for seed in range(8):
        k = rng.uniform(1, 50)
        p = {"f_h": rng.uniform(0.5, 1), "g_h": rng.uniform(0.05, 0.6) * k, "k": k, "x_d": 3.0}
        _, force, heights = make_record(seed, sd, **p)
        fit = identify_learner(force, heights, method="iv")
        for name in ("f_h", "g_h", "k"):
            assert getattr(fit, name) == pytest.approx(p[name], rel=100 * sd + 1e-9), name
