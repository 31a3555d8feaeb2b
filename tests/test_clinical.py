"""The clinical-outcome model (models/clinical.py): scores within their scales for any latent
state, the documented couplings, test-retest agreement as published, seeded visits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asneeded._validation import ParameterError
from asneeded.analysis.outcomes import MAS_GRADES, MEASURES, OutcomeRecord
from asneeded.models.clinical import LatentState, latent_state, measure, measure_visits
from asneeded.models.population import draw_cohort

frac = st.floats(0.0, 1.0, allow_nan=False)
tone = st.floats(0.0, 4.0, allow_nan=False)


@st.composite
def states(draw):
    n = draw(st.integers(1, 6))
    col = lambda s: draw(st.lists(s, min_size=n, max_size=n))  # noqa: E731
    return LatentState(
        function=col(frac), strength=col(frac), coordination=col(frac), sensation=col(frac),
        tone_elbow=col(tone), tone_forearm=col(tone), tone_wrist=col(tone),
    ), draw(st.lists(st.sampled_from("MF"), min_size=n, max_size=n))  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(states(), st.sampled_from(["baseline", "post", "2wk", "2mo"]), st.integers(0, 2**32 - 1))
def test_scores_stay_within_their_scales(state_sex, visit, seed):
    state, sex = state_sex
    for rec in measure(state, visit, sex=sex, profile_seed=seed, visit_seed=seed % 7):
        again = OutcomeRecord(visit=visit, **rec.measures())  # the outcomes scales validate
        assert again == rec
        for m, v in rec.measures().items():
            lo, hi = MEASURES[m]
            assert lo <= v <= hi, (m, v)
        assert rec.mas in MAS_GRADES


@pytest.fixture(scope="module")
def cohort_state():
    c = draw_cohort(n=400, seed=5)
    return c, latent_state(c), [p.sex for p in c.patients]


def _icc(x, y):
    """ICC(1,1)-style agreement of two measurements per patient."""
    m = np.stack([np.asarray(x, float), np.asarray(y, float)], 1)
    n = len(m)
    msr = 2 * ((m.mean(1) - m.mean()) ** 2).sum() / (n - 1)
    mse = ((m - m.mean(1, keepdims=True)) ** 2).sum() / n
    return (msr - mse) / (msr + mse)


def test_test_retest_agreement_as_published(cohort_state):
    """Same latent state, two visits: the GRASSP subtests agree with the ICC Kalsi-Ryan et al.
    2012 report (0.86-0.98); the ARAT more than 0.98 (van der Lee et al. 2001: > .98)."""
    _, s, sex = cohort_state
    a = measure(s, "baseline", sex=sex, profile_seed=1, visit_seed=0)
    b = measure(s, "post", sex=sex, profile_seed=1, visit_seed=1)
    for m in (
        "grassp_strength", "grassp_sensation", "grassp_prehension_ability",
        "grassp_prehension_performance",
    ):  # fmt: skip
        icc = _icc([getattr(r, m) for r in a], [getattr(r, m) for r in b])
        assert 0.86 <= icc <= 0.98, (m, icc)
    assert _icc([r.arat for r in a], [r.arat for r in b]) > 0.98
    diffs = np.array([x.arat - y.arat for x, y in zip(a, b, strict=True)])
    assert diffs.std() < 2.5  # van der Lee's limits of agreement span about +-3 points


def test_baseline_arat_follows_the_population(cohort_state):
    c, s, sex = cohort_state
    recs = measure(s, "baseline", sex=sex, profile_seed=2, visit_seed=0)
    arat = np.array([r.arat for r in recs])
    true = np.array([p.arat_true for p in c.patients])
    assert np.abs(arat - true).mean() < 2.0
    grip = np.array([r.grip_n for r in recs])
    gs = np.array([r.grassp_strength for r in recs])
    assert np.corrcoef(arat, grip)[0, 1] > 0.5 and np.corrcoef(s.strength, gs)[0, 1] > 0.5


def test_a_stronger_state_scores_higher():
    lo = dict(function=0.2, strength=0.2, coordination=0.5, sensation=0.3,
              tone_elbow=2.0, tone_forearm=2.0, tone_wrist=2.0)  # fmt: skip
    hi = {**lo, "function": 0.7, "strength": 0.7, "sensation": 0.8}
    n = 200
    a = measure(LatentState(**{k: [v] * n for k, v in lo.items()}), "post", sex="M",
                profile_seed=3, visit_seed=0)  # fmt: skip
    b = measure(LatentState(**{k: [v] * n for k, v in hi.items()}), "post", sex="M",
                profile_seed=3, visit_seed=0)  # fmt: skip
    for m in ("arat", "grassp_strength", "grassp_sensation", "grip_n", "pinch_n"):
        assert np.mean([getattr(r, m) for r in b]) > np.mean([getattr(r, m) for r in a]), m


def test_visits_are_seeded():
    c = draw_cohort(n=5, seed=1)
    s, sex = latent_state(c), [p.sex for p in c.patients]
    one = measure_visits({"baseline": s, "post": s}, sex=sex, seed=4)
    two = measure_visits({"baseline": s, "post": s}, sex=sex, seed=4)
    assert one == two
    other = measure_visits({"baseline": s, "post": s}, sex=sex, seed=5)
    assert one != other


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(function=1.5), "function must be in"),
        (dict(tone_wrist=-1), "tone_wrist must be in"),
        (dict(strength=float("nan")), "finite"),
    ],
)
def test_bad_latent_state_is_refused(kwargs, message):
    base = dict(function=0.5, strength=0.5, coordination=0.5, sensation=0.5,
                tone_elbow=1.0, tone_forearm=1.0, tone_wrist=1.0)  # fmt: skip
    with pytest.raises(ParameterError, match=message):
        LatentState(**{**base, **kwargs})


def test_bad_visit_sex_and_seed_are_refused():
    s = latent_state(draw_cohort(n=2, seed=0))
    with pytest.raises(ParameterError, match="visit must be one of"):
        measure(s, "week-3", sex="M", profile_seed=0, visit_seed=0)
    with pytest.raises(ParameterError, match="sex must be"):
        measure(s, "post", sex=["M"], profile_seed=0, visit_seed=0)
    with pytest.raises(ParameterError, match="seed must be"):
        measure_visits({"post": s}, sex="M", seed=-1)
