"""The analytic sample size of Frullo et al. (sect. 2.1): asneeded.study.sample_size and the
``trial plan`` command (run in-process on a bare typer app, so it needs no registration)."""

from __future__ import annotations

import json
import math
import warnings

import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from typer.testing import CliRunner

from asneeded._validation import ParameterError
from asneeded.apps.cli.trial_plan import plan_command
from asneeded.study import sample_size as ss
from asneeded.study.sample_size import (
    PAPER,
    admitted,
    one_sample_detectable,
    one_sample_power,
    plan,
    two_sample_n,
    two_sample_power,
)

# -- the paper's numbers and the exact t test --------------------------------------------------


def test_the_defaults_give_the_papers_numbers_by_the_normal_approximation():
    p = plan()
    assert (p.method, p.rule) == ("normal", "inflate")
    z = stats.norm.isf(0.025) + stats.norm.ppf(0.9)
    assert 2 * z**2 * 2.0**2 / 3.0**2 == pytest.approx(9.34, abs=0.005)  # ceil -> 10
    assert p.per_group == PAPER["per_group"] == 10
    assert p.completers == PAPER["completers"] == 20
    assert p.pooled_n == PAPER["pooled_n"] == 20
    assert p.admitted == PAPER["admitted"] == 24
    assert p.detectable == pytest.approx(1.45, abs=0.005)
    # The paper's 1.5 is 1.45 rounded up (to one decimal it is 1.4): the claim it makes, power
    # >= 90 % at 1.5, holds because 1.45 <= 1.5.
    assert p.detectable == pytest.approx(PAPER["pooled_difference"], abs=0.06)
    assert p.detectable <= PAPER["pooled_difference"]
    assert p.pooled_power == pytest.approx(0.918, abs=1e-3)
    assert p.pooled_power >= PAPER["pooled_power"]
    assert p.two_sample_power >= 0.9
    assert p.is_paper()


def test_the_exact_t_test_needs_11_per_group():
    assert two_sample_n(3.0, 2.0, method="t") == 11
    assert two_sample_power(10, 3.0, 2.0, method="t") == pytest.approx(0.887, abs=1e-3)
    assert two_sample_power(11, 3.0, 2.0, method="t") == pytest.approx(0.917, abs=1e-3)
    assert one_sample_power(20, 1.5, 2.0, method="t") == pytest.approx(0.889, abs=1e-3)
    assert one_sample_power(20, 1.5, 2.0, method="normal") == pytest.approx(0.918, abs=1e-3)
    t = plan(method="t")
    assert (t.per_group, t.completers, t.admitted) == (11, 22, 27)
    assert t.is_paper()  # the paper's inputs, another method


def test_the_t_power_at_no_difference_is_alpha():
    # Both tails of the noncentral t: at a vanishing difference it is the central t's alpha.
    assert two_sample_power(10, 1e-12, 2.0, alpha=0.05) == pytest.approx(0.05, abs=1e-9)
    assert one_sample_power(5, 1e-12, 1.0, alpha=0.2) == pytest.approx(0.2, abs=1e-9)


def test_the_two_sample_t_power_matches_a_simulation():
    import numpy as np

    rng = np.random.default_rng(7)
    reps, n = 20_000, 10
    a = rng.normal(0.0, 2.0, (reps, n))
    b = rng.normal(3.0, 2.0, (reps, n))
    p = stats.ttest_ind(a, b, axis=1).pvalue
    rate = float(np.mean(p < 0.05))
    assert rate == pytest.approx(two_sample_power(n, 3.0, 2.0), abs=4 * math.sqrt(0.1 / reps))


def test_the_loss_rules():
    assert admitted(20, 0.2) == 24
    assert admitted(20, 0.2, rule="divide") == 25
    # Float error: 50 x (1 + 0.1) = 55.000000000000007 and 21 / (1 - 0.3) = 30.000000000000004.
    assert 50 * (1 + 0.1) > 55 and 21 / (1 - 0.3) > 30
    assert admitted(50, 0.1) == 55
    assert admitted(21, 0.3, rule="divide") == 30
    assert admitted(21, 0.2) == 26  # 25.2 rounds up
    assert admitted(22, 0.2, rule="divide") == 28  # 27.5 rounds up
    assert admitted(20, 0.0) == admitted(20, 0.0, rule="divide") == 20
    assert plan(rule="divide").admitted == 25


def test_other_inputs_are_not_the_papers():
    assert not plan(sd=2.5).is_paper()
    assert not plan(pooled_difference=1.0).is_paper()


def test_to_dict_is_json_and_holds_the_inputs_and_the_results():
    d = json.loads(json.dumps(plan().to_dict()))
    assert d["difference"] == 3.0 and d["method"] == "normal"
    assert {k: d[k] for k in ("per_group", "completers", "admitted", "pooled_n")} == {
        k: PAPER[k] for k in ("per_group", "completers", "admitted", "pooled_n")
    }
    assert set(plan().results()) | set(plan().inputs()) == set(d)


@pytest.mark.parametrize(
    ("difference", "sd", "alpha"),
    [(1e308, 2.0, 0.05), (3.0, 1e-320, 0.05), (3.0, 2.0, 1e-300), (1e300, 1e-300, 1e-300)],
)
@pytest.mark.parametrize("n", [2, 3, 50])
def test_extreme_inputs_give_a_power_without_warnings(n, difference, sd, alpha):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for method in ss.METHODS:
            p2 = two_sample_power(n, difference, sd, alpha, method)
            p1 = one_sample_power(n, difference, sd, alpha, method)
            assert 0.0 <= p2 <= 1.0 and 0.0 <= p1 <= 1.0


def test_a_hopelessly_small_difference_is_refused():
    for method in ss.METHODS:
        with pytest.raises(ParameterError, match="needs more than"):
            two_sample_n(1e-6, 2.0, method=method)
        with pytest.raises(ParameterError, match="needs more than"):
            plan(difference=1e-320, method=method)


# -- properties --------------------------------------------------------------------------------

# Sane ranges of a rehabilitation trial: effect sizes (difference / sd) from 0.25 to 4, alpha
# 0.01 to 0.05, power 0.8 to 0.95. (Outside them, at large alpha and low power with hundreds per
# group, the t test's far tail can make it need one fewer than the normal approximation, which
# ignores that tail, so "normal n <= t n" is a property of these ranges, not a theorem.)
sds = st.floats(0.5, 10.0)
effects = st.floats(0.25, 4.0)
alphas = st.floats(0.01, 0.05)
powers = st.floats(0.8, 0.95)
methods = st.sampled_from(ss.METHODS)


@settings(max_examples=60, deadline=None)
@given(effect=effects, sd=sds, power=powers, alpha=alphas)
def test_the_t_n_is_the_smallest_n_reaching_the_power(effect, sd, power, alpha):
    difference = effect * sd
    n = two_sample_n(difference, sd, power, alpha, method="t")
    assert two_sample_power(n, difference, sd, alpha, "t") >= power
    if n > 2:
        assert two_sample_power(n - 1, difference, sd, alpha, "t") < power
    assert two_sample_n(difference, sd, power, alpha, method="normal") <= n


@settings(max_examples=200, deadline=None)
@given(effect=effects, sd=sds, power=powers, alpha=alphas)
def test_the_closed_form_is_the_smallest_n_of_the_normal_approximation(effect, sd, power, alpha):
    difference = effect * sd
    n = two_sample_n(difference, sd, power, alpha, method="normal")
    assert two_sample_power(n, difference, sd, alpha, "normal") >= power - 1e-9
    if n > 2:
        assert two_sample_power(n - 1, difference, sd, alpha, "normal") < power


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 500), effect=st.floats(0.05, 4.0), sd=sds, alpha=alphas, method=methods)
def test_the_power_rises_with_n(n, effect, sd, alpha, method):
    d = effect * sd
    assert two_sample_power(n + 1, d, sd, alpha, method) >= two_sample_power(
        n, d, sd, alpha, method
    )
    assert one_sample_power(n + 1, d, sd, alpha, method) >= one_sample_power(
        n, d, sd, alpha, method
    )


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(2, 500),
    sd=sds,
    power=st.floats(0.5, 0.99),
    alpha=st.floats(0.001, 0.2),
    method=methods,
)
def test_the_detectable_difference_inverts_the_power(n, sd, power, alpha, method):
    d = one_sample_detectable(n, sd, power, alpha, method)
    assert d > 0
    assert one_sample_power(n, d, sd, alpha, method) == pytest.approx(power, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 500), sd=sds, power=powers, alpha=alphas)
def test_the_t_test_detects_no_less_than_the_normal_approximation(n, sd, power, alpha):
    normal = one_sample_detectable(n, sd, power, alpha, "normal")
    assert one_sample_detectable(n, sd, power, alpha, "t") >= normal * (1 - 1e-9)


# -- refused inputs ----------------------------------------------------------------------------

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: two_sample_power(10, 0.0, 2.0), "difference"),
        (lambda: two_sample_power(10, -3.0, 2.0), "difference"),
        (lambda: two_sample_power(10, NAN, 2.0), "difference"),
        (lambda: two_sample_power(10, 3.0, 0.0), "sd"),
        (lambda: two_sample_power(10, 3.0, INF), "sd"),
        (lambda: two_sample_power(10, 3.0, "2"), "sd"),
        (lambda: two_sample_power(1, 3.0, 2.0), "n_per_group"),
        (lambda: two_sample_power(10.5, 3.0, 2.0), "n_per_group"),
        (lambda: two_sample_power(True, 3.0, 2.0), "n_per_group"),
        (lambda: two_sample_power(10, 3.0, 2.0, alpha=0.0), "alpha"),
        (lambda: two_sample_power(10, 3.0, 2.0, alpha=1.0), "alpha"),
        (lambda: two_sample_power(10, 3.0, 2.0, alpha=2.0), "alpha"),
        (lambda: two_sample_power(10, 3.0, 2.0, method="z"), "method"),
        (lambda: two_sample_n(3.0, 2.0, power=0.0), "power"),
        (lambda: two_sample_n(3.0, 2.0, power=1.0), "power"),
        (lambda: two_sample_n(3.0, 2.0, power=NAN), "power"),
        (lambda: two_sample_n(3.0, 2.0, power=0.04), "power"),  # below alpha
        (lambda: two_sample_n(3.0, 2.0, method="exact"), "method"),
        (lambda: one_sample_power(0, 1.5, 2.0), "n"),
        (lambda: one_sample_power(20, 1.5, -2.0), "sd"),
        (lambda: one_sample_detectable(20, 2.0, power=1.5), "power"),
        (lambda: one_sample_detectable(20, 2.0, alpha=-0.1), "alpha"),
        (lambda: one_sample_detectable(1, 2.0), "n"),
        (lambda: admitted(20, 1.0), "loss"),
        (lambda: admitted(20, -0.1), "loss"),
        (lambda: admitted(20, NAN), "loss"),
        (lambda: admitted(0, 0.2), "completers"),
        (lambda: admitted(20, 0.2, rule="multiply"), "rule"),
        (lambda: plan(loss=1.2), "loss"),
        (lambda: plan(pooled_difference=0.0), "pooled_difference"),
        (lambda: plan(method="t-test"), "method"),
        (lambda: plan(rule="none"), "rule"),
        (lambda: plan(alpha=2.0), "alpha"),
    ],
)
def test_bad_input_is_refused_naming_the_parameter(call, name):
    with pytest.raises(ParameterError, match=rf"^{name} "):
        call()


# -- the command -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer()
    app.command("plan")(plan_command)

    @app.callback()
    def _root() -> None:  # keeps "plan" a sub-command, as under "asneeded trial"
        """test app"""

    return app


def _run(app: typer.Typer, *args: str):
    return CliRunner().invoke(app, ["plan", *args])


def test_plan_json(app):
    r = _run(app, "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert set(d) == {"inputs", "normal", "t", "paper"}
    assert d["inputs"]["difference"] == 3.0 and d["inputs"]["method"] == "normal"
    assert (d["normal"]["per_group"], d["normal"]["completers"], d["normal"]["admitted"]) == (
        10,
        20,
        24,
    )
    assert d["normal"]["detectable"] == pytest.approx(1.45, abs=0.005)
    assert (d["t"]["per_group"], d["t"]["completers"], d["t"]["admitted"]) == (11, 22, 27)
    assert d["t"]["two_sample_power"] == pytest.approx(0.917, abs=1e-3)
    assert d["paper"] == PAPER


def test_plan_json_other_inputs_have_no_paper(app):
    r = _run(app, "--json", "--sd", "3", "--method", "t", "--loss-rule", "divide")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert set(d) == {"inputs", "t", "paper"} and d["paper"] is None
    assert d["inputs"]["rule"] == "divide" and d["inputs"]["sd"] == 3.0
    assert d["t"]["per_group"] == two_sample_n(3.0, 3.0, method="t")


def test_plan_table(app):
    r = _run(app)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    row = next(line for line in lines if "admitted" in line)
    assert "24" in row and "27" in row
    row = next(line for line in lines if "per group completing" in line)
    assert [c.strip() for c in row.split("│")[2:5]] == ["10", "11", "10"]
    note = [line for line in lines if "normal approximation" in line]
    assert len(note) == 1 and "inflate" in note[0] and "11 per group" in note[0]


def test_plan_table_other_inputs_show_no_paper(app):
    r = _run(app, "--difference", "4")
    assert r.exit_code == 0, r.output
    row = next(line for line in r.stdout.splitlines() if "per group completing" in line)
    assert row.split("│")[4].strip() == "-"


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["--alpha", "2"], "alpha"),
        (["--sd", "nan"], "sd"),
        (["--loss", "1"], "loss"),
        (["--difference", "-3"], "difference"),
        (["--pooled-difference", "0"], "pooled_difference"),
        (["--power", "0.01"], "power"),
    ],
)
def test_plan_bad_values_end_in_one_line(app, args, name):
    r = _run(app, *args)
    assert r.exit_code == 2
    assert r.stdout == ""
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"error: {name} ")
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
