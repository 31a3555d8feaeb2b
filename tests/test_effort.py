"""sEMG effort (Delgado & Yihun sect. 5.4) and the paper's figures (Figs. 12, 15-24)."""

from __future__ import annotations

import csv
import math

import matplotlib.image as mpimg
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from asneeded._validation import ParameterError
from asneeded.analysis.effort import Effort, EffortParams, moving_rms, rms, session_effort
from asneeded.apps.figures.delgado import (
    plot_attempts,
    plot_effort,
    plot_model,
    write_trial_table,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# --- rms and moving_rms on signals whose RMS is known --------------------------------------------


def test_rms_of_sine_over_whole_periods_is_amplitude_over_root_two():
    a = 2.7
    k = np.arange(5 * 400)  # five periods of 400 samples
    x = a * np.sin(2 * np.pi * k / 400 + 0.3)
    assert rms(x) == pytest.approx(a / math.sqrt(2), rel=1e-12)


def test_rms_of_square_wave_is_its_amplitude():
    a = 0.8
    x = a * np.sign(np.sin(2 * np.pi * (np.arange(1000) + 0.5) / 50))
    assert set(np.unique(x)) == {-a, a}
    assert rms(x) == pytest.approx(a, rel=1e-14)


def test_rms_of_white_noise_is_sigma():
    sigma, n = 0.3, 200_000
    x = np.random.default_rng(7).normal(0.0, sigma, n)
    # The sample RMS of Gaussian noise has a standard error of about sigma / sqrt(2 n).
    assert abs(rms(x) - sigma) < 5 * sigma / math.sqrt(2 * n)


def test_rms_neither_overflows_nor_underflows():
    assert rms([1e200, -1e200]) == pytest.approx(1e200, rel=1e-14)
    assert rms([1e-200, -1e-200]) == pytest.approx(1e-200, rel=1e-14)
    assert rms(np.zeros(4)) == 0.0


@pytest.mark.parametrize(
    ("bad", "match"),
    [([], "empty"), ([1.0, np.nan], "NaN or Inf"), ([np.inf], "NaN or Inf"), ([[1.0]], "1-D")],
)
def test_rms_refuses_bad_signals(bad, match):
    with pytest.raises(ParameterError, match=match):
        rms(bad)


def test_moving_rms_of_sine_is_amplitude_over_root_two_away_from_edges():
    a, period = 1.5, 100
    x = a * np.sin(2 * np.pi * np.arange(20 * period) / period)
    env = moving_rms(x, period)
    assert env.shape == x.shape
    inner = env[period:-period]
    np.testing.assert_allclose(inner, a / math.sqrt(2), rtol=1e-9)
    # A window that is not a whole number of periods ripples, but only a little.
    env_odd = moving_rms(x, 137)[period:-period]
    np.testing.assert_allclose(env_odd, a / math.sqrt(2), rtol=0.05)


def test_moving_rms_matches_a_direct_window_loop():
    rng = np.random.default_rng(3)
    x = rng.normal(size=57)
    for window in (1, 2, 5, 6, 57, 80):
        got = moving_rms(x, window)
        want = np.array(
            [
                math.sqrt(np.mean(x[max(0, i - window // 2) : i + (window - 1) // 2 + 1] ** 2))
                for i in range(x.size)
            ]
        )
        # The cumulative sum's rounding is absolute (about n·eps of the peak's square), so quiet
        # stretches after loud ones are compared with an absolute tolerance.
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("window", [0, -3, 2.5, True, "10"])
def test_moving_rms_refuses_bad_windows(window):
    with pytest.raises(ParameterError, match="window must be a positive whole number"):
        moving_rms(np.ones(10), window)


# --- session_effort -----------------------------------------------------------------------------

# Three trials at 4 Hz; the 0.5 s envelope window is 2 samples ([i-1, i], cut at the start).
#   trial 1 [1,-1,1,-1]: RMS 1,   largest envelope 1,    largest |sample| 1
#   trial 2 [0, 4,0, 0]: RMS 2,   largest envelope 2√2,  largest |sample| 4
#   trial 3 [0, 2,0, 2]: RMS √2,  largest envelope √2,   largest |sample| 2
TRIALS = [np.array([1.0, -1.0, 1.0, -1.0]), np.array([0.0, 4.0, 0.0, 0.0]), np.array([0, 2, 0, 2])]
RATE_HZ = 4.0
R2 = math.sqrt(2)
HAND = {
    "trial-rms": (2.0, [50.0, 100.0, 100 * R2 / 2]),
    "envelope": (2 * R2, [100 / (2 * R2), 100 * 2 / (2 * R2), 100 * R2 / (2 * R2)]),
    "raw": (4.0, [25.0, 50.0, 100 * R2 / 4]),
}


@pytest.mark.parametrize("amc", sorted(HAND))
def test_session_effort_matches_hand_computation(amc):
    effort = session_effort(
        TRIALS, RATE_HZ, muscle="biceps", params=EffortParams(amc=amc, envelope_window_s=0.5)
    )
    amc_v, percent = HAND[amc]
    np.testing.assert_allclose(effort.rms_v, [1.0, 2.0, R2], rtol=1e-14)
    assert effort.amc_v == pytest.approx(amc_v, rel=1e-14)
    np.testing.assert_allclose(effort.percent, percent, rtol=1e-12)
    assert effort.mean_percent == pytest.approx(np.mean(percent), rel=1e-12)
    assert effort.muscle == "biceps"


def test_default_amc_puts_the_hardest_trial_at_100_percent():
    effort = session_effort(TRIALS, RATE_HZ)
    assert EffortParams().amc == "trial-rms"
    assert effort.percent[np.argmax(effort.rms_v)] == 100.0
    assert effort.mean_percent == pytest.approx(float(np.mean(effort.percent)))
    with pytest.raises(ValueError, match="read-only"):
        effort.percent[0] = 1.0


@pytest.mark.parametrize(
    ("trials", "rate", "match"),
    [
        ([], 1000.0, "trials is empty"),
        ([np.ones(5), np.array([])], 1000.0, r"trial 2 \(of 2\) is empty"),
        ([np.ones(5), np.array([0.1, np.nan])], 1000.0, r"trial 2 \(of 2\) must be finite"),
        ([np.ones(5)], 0.0, "sample_rate_hz must be a finite rate > 0"),
        ([np.ones(5)], -10.0, "sample_rate_hz must be a finite rate > 0"),
        ([np.ones(5)], math.inf, "sample_rate_hz must be a finite rate > 0"),
        ([np.zeros(5), np.zeros(3)], 1000.0, "every sEMG sample of the session is zero"),
        (np.ones(5), 1000.0, "wrap a single trial"),
    ],
)
def test_session_effort_refuses_bad_input(trials, rate, match):
    with pytest.raises(ParameterError, match=match):
        session_effort(trials, rate)


@pytest.mark.parametrize("amc", ["trial-rms", "envelope", "raw"])
def test_all_zero_session_is_refused_for_every_amc(amc):
    with pytest.raises(ParameterError, match=f"AMC \\({amc}\\) is 0 V"):
        session_effort([np.zeros(10)], 100.0, params=EffortParams(amc=amc))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"amc": "peak"}, "amc must be one of 'trial-rms', 'envelope', 'raw', 'mvc'"),
        ({"envelope_window_s": 0.0}, "envelope_window_s must be a finite number of seconds > 0"),
        ({"envelope_window_s": math.nan}, "envelope_window_s must be a finite number"),
        ({"envelope_window_s": "long"}, "envelope_window_s must be a number of seconds"),
    ],
)
def test_effort_params_are_validated(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        EffortParams(**kwargs)


def test_a_signal_below_the_resolution_of_a_double_is_refused_by_name():
    # hypothesis found it: RMS of [5e-324, 0, 0, 0] is 2.5e-324, which rounds to 0
    with pytest.raises(ParameterError, match=r"is 0 V \(largest sample 4.94e-324 V\), below"):
        session_effort([np.array([5e-324, 0.0, 0.0, 0.0])], RATE_HZ)
    tiny = session_effort([np.array([1e-300, 0.0]), np.array([2e-300, 2e-300])], RATE_HZ)
    assert tiny.percent == pytest.approx([100 * 1e-300 / np.sqrt(2) / 2e-300, 100.0])


def test_session_effort_refuses_other_params_and_muscles():
    with pytest.raises(ParameterError, match="params must be an EffortParams"):
        session_effort(TRIALS, RATE_HZ, params={"amc": "raw"})
    with pytest.raises(ParameterError, match="muscle must be a non-empty name"):
        session_effort(TRIALS, RATE_HZ, muscle="")


# sEMG in volts: zero, or at least a picovolt (subnormal doubles have their own test below)
_sample = st.one_of(st.just(0.0), st.floats(1e-12, 5.0), st.floats(-5.0, -1e-12))
_trial = hnp.arrays(np.float64, st.integers(1, 40), elements=_sample)


@settings(max_examples=150, deadline=None)
@given(
    trials=st.lists(_trial, min_size=1, max_size=6),
    rate=st.floats(min_value=1.0, max_value=2000.0),
    window_s=st.floats(min_value=1e-3, max_value=0.2),
)
def test_percent_stays_within_0_and_100_for_every_amc(trials, rate, window_s):
    """[0, 100] % holds for all three AMCs, as the module's docstring argues:

    - trial-rms: the AMC is the largest of the RMS values themselves;
    - envelope: a trial splits into disjoint (cut) envelope windows, so its largest envelope is at
      least its RMS, and the session's largest envelope at least every trial's RMS;
    - raw: the mean of x² is at most max x², so no RMS exceeds the largest |sample|.

    And since max |x| ≥ max envelope ≥ max RMS, raw ≤ envelope ≤ trial-rms, trial by trial.
    """
    if not any(np.any(t != 0) for t in trials):
        with pytest.raises(ParameterError, match="zero"):
            session_effort(trials, rate)
        return
    results = {
        amc: session_effort(trials, rate, params=EffortParams(amc=amc, envelope_window_s=window_s))
        for amc in ("trial-rms", "envelope", "raw")
    }
    tol = 1e-9  # rounding of the envelope's cumulative sum
    for amc, effort in results.items():
        assert np.all(effort.percent >= 0.0), amc
        assert np.all(effort.percent <= 100.0 + tol), amc
        assert effort.mean_percent == pytest.approx(float(np.mean(effort.percent)))
        assert len(effort.percent) == len(trials)
    assert np.max(results["trial-rms"].percent) == 100.0
    assert np.all(results["raw"].percent <= results["envelope"].percent * (1 + tol) + tol)
    assert np.all(results["envelope"].percent <= results["trial-rms"].percent * (1 + tol) + tol)


@settings(max_examples=100, deadline=None)
@given(trials=st.lists(_trial, min_size=2, max_size=6), data=st.data())
def test_amc_over_session_attempts_or_training(trials, data):
    """sect. 5.4: the AMC is the maximum over the whole session (default); over the attempts or
    the training only it is an option. Session: every bar within [0, 100] %, the hardest at 100;
    the training mean is the mean of the first n bars; a narrower choice never has a larger AMC;
    the stored statistics give the same Effort."""
    from asneeded.analysis.effort import effort_from_stats

    if not all(np.any(t != 0) for t in trials):
        return
    n = data.draw(st.integers(1, len(trials) - 1))
    eff = {
        over: session_effort(trials, 100.0, params=EffortParams(amc_over=over), n_training=n)
        for over in ("session", "attempts", "training")
    }
    s = eff["session"]
    assert np.all(s.percent <= 100.0) and np.max(s.percent) == 100.0
    assert s.training_mean_percent == pytest.approx(np.mean(s.percent[:n]))
    assert s.attempts_mean_percent == pytest.approx(np.mean(s.percent[n:]))
    assert s.line_percent == s.training_mean_percent and s.n_training == n
    assert eff["attempts"].amc_v <= s.amc_v and eff["training"].amc_v <= s.amc_v
    assert max(eff["attempts"].amc_v, eff["training"].amc_v) == s.amc_v
    assert np.all(eff["attempts"].percent[n:] <= 100.0)
    again = effort_from_stats(s.rms_v, s.rms_v, n_training=n)
    assert again.percent == pytest.approx(s.percent)


def test_amc_over_is_validated_and_needs_its_trials():
    with pytest.raises(ParameterError, match="amc_over must be one of"):
        EffortParams(amc_over="attempt")
    with pytest.raises(ParameterError, match="no such trials"):
        session_effort([np.ones(10)], 100.0, params=EffortParams(amc_over="training"))
    with pytest.raises(ParameterError, match="n_training"):
        session_effort([np.ones(10)], 100.0, n_training=2)
    no_training = session_effort([np.ones(10), 2 * np.ones(10)], 100.0)
    assert math.isnan(no_training.training_mean_percent)
    assert no_training.line_percent == no_training.mean_percent  # no training: all trials


# --- figures and table ---------------------------------------------------------------------------


def _assert_png(path, min_w=400, min_h=300):
    assert path.exists()
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000  # axes, text and markers, not a blank canvas
    image = mpimg.imread(path)
    h, w = image.shape[:2]
    assert w >= min_w and h >= min_h
    assert np.ptp(image[..., :3]) > 0.5  # there is dark ink on the white background


def test_plot_model_writes_png(tmp_path):
    rng = np.random.default_rng(0)
    w = 15.0
    theta = rng.uniform(0, 60, 400)
    fsr = rng.uniform(0.2, 2.0, 400)
    z = np.sqrt(theta**2 + (w * fsr) ** 2)
    grid = np.linspace(0, 60, 61)
    lower = 0.012 * grid**2 + 0.3 * grid + 8.0
    upper = 0.012 * grid**2 + 0.3 * grid + 25.0
    out = plot_model(theta, z, grid, lower, upper, tmp_path / "fig12" / "model.png")
    assert out == tmp_path / "fig12" / "model.png"
    _assert_png(out)
    with pytest.raises(ParameterError, match="z_upper has 3 values but should have 61"):
        plot_model(theta, z, grid, lower, upper[:3], tmp_path / "bad.png")


def _attempts(n_trials=3, rate=50.0):
    t = np.arange(0, 6.0 * n_trials, 1 / rate)
    phase = (t % 6.0) / 6.0
    theta = 60 * np.sin(np.pi * phase) ** 2
    fsr = 1.0 + 0.8 * np.sin(2 * np.pi * phase)
    starts = np.arange(n_trials) * 6.0
    return t, theta, fsr, starts


@pytest.mark.parametrize("takeovers", [[1.3, 8.2, 14.9], []], ids=["with", "without"])
def test_plot_attempts_writes_png(tmp_path, takeovers):
    t, theta, fsr, starts = _attempts()
    out = plot_attempts(t, theta, fsr, takeovers, starts, tmp_path / "attempts.png")
    _assert_png(out)


def test_plot_attempts_refuses_takeover_outside_recording(tmp_path):
    t, theta, fsr, starts = _attempts()
    with pytest.raises(ParameterError, match="outside the recording"):
        plot_attempts(t, theta, fsr, [99.0], starts, tmp_path / "x.png")
    with pytest.raises(ParameterError, match="fsr_v has"):
        plot_attempts(t, theta, fsr[:-1], [], starts, tmp_path / "x.png")


def test_plot_effort_writes_png(tmp_path):
    rng = np.random.default_rng(1)
    trials = [rng.normal(0, s, 500) for s in np.linspace(0.05, 0.3, 10)]
    effort = session_effort(trials, 1000.0)
    assert isinstance(effort, Effort)
    out = plot_effort(effort, tmp_path / "effort.png")
    _assert_png(out)
    out2 = plot_effort(effort, tmp_path / "effort_titled.png", title="Subject 1")
    _assert_png(out2)
    with pytest.raises(ParameterError, match="effort must be an Effort"):
        plot_effort({"percent": [1, 2]}, tmp_path / "x.png")


def test_write_trial_table_round_trip(tmp_path):
    rows = [
        {"trial": 1, "rms_v": 0.123456789012345, "percent": 61.5, "took_over": True},
        {"trial": 2, "rms_v": 0.2, "percent": 100.0, "took_over": False},
        {"trial": 3, "rms_v": 1e-5, "took_over": None},
    ]
    out = write_trial_table(rows, tmp_path / "tables" / "trials.csv")
    with out.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == ["trial", "rms_v", "percent", "took_over"]
        back = list(reader)
    assert len(back) == 3
    assert [int(r["trial"]) for r in back] == [1, 2, 3]
    assert [float(r["rms_v"]) for r in back] == [0.123456789012345, 0.2, 1e-5]
    assert [r["percent"] for r in back] == ["61.5", "100.0", ""]
    assert [r["took_over"] for r in back] == ["True", "False", ""]


def test_write_trial_table_refuses_empty_and_unknown_columns(tmp_path):
    with pytest.raises(ParameterError, match="rows is empty"):
        write_trial_table([], tmp_path / "t.csv")
    with pytest.raises(ParameterError, match=r"row 2 has column\(s\) \['extra'\]"):
        write_trial_table([{"trial": 1}, {"trial": 2, "extra": 3}], tmp_path / "t.csv")


def test_mvc_normalization_divides_by_the_measured_maximal_contraction():
    from asneeded.analysis.effort import EffortParams, session_effort

    t = np.arange(2000) / 2000.0
    trials = [a * np.sin(2 * np.pi * 50 * t) for a in (0.2, 0.4)]  # RMS a / sqrt 2
    eff = session_effort(trials, 2000.0, params=EffortParams(amc="mvc", mvc_rms_v=0.5))
    np.testing.assert_allclose(eff.percent, 100 * np.array([0.2, 0.4]) / np.sqrt(2) / 0.5)
    assert eff.amc_v == 0.5
    with pytest.raises(ParameterError, match="mvc_rms_v"):
        EffortParams(amc="mvc")
    with pytest.raises(ParameterError, match="only used"):
        EffortParams(mvc_rms_v=1.0)
