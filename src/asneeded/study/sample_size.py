"""The analytic sample size of Frullo et al. (sect. 2.1): a two-sample t test on the ARAT change.

The paper: "Sample size was calculated for a 2-sample t test to detect a mean difference of 3
points in the primary outcome measure (ARAT) with 90 % power, assuming a common standard deviation
of 2 points, and a loss rate of 20 % (STPLAN). A sample size of 24 admitted participants was
required ..., resulting in a final population of 10 subjects per group completing the study (20
in total) ... the resulting 1-sample t test with the 20 participants has 90% power to test
significant differences in the increase in ARAT score of 1.5, with a type-I error rate of 0.05."

Units: every difference and standard deviation is in ARAT points (the Action Research Arm Test,
0-57); sample sizes are whole participants; alpha is two-sided.

Two methods, chosen by ``method``:

- ``"normal"``: the normal approximation of the power, ``Phi(delta - z_{1-alpha/2})`` with the
  noncentrality ``delta`` (the far tail ignored), whose inverse is the closed form
  ``n = ceil(2 (z_{1-alpha/2} + z_power)^2 sd^2 / difference^2)`` per group. The paper's numbers
  follow from it: ceil(9.34) = 10 per group, 20 completing, 24 admitted with the ``"inflate"``
  loss rule (20 x 1.2), and a detectable one-sample difference of 1.45 (printed 1.5) for 20.
- ``"t"``: the exact power of the t test from the noncentral t distribution, both tails. It needs
  11 per group (power 0.917; 0.887 at 10), and the one-sample t test of 20 at 1.5 has power 0.889.

Two loss rules, chosen by ``rule``: ``"inflate"`` admits ``completers x (1 + loss)`` (the
paper's 24), ``"divide"`` admits ``completers / (1 - loss)`` (25 for 20 at 20 %), the number whose
expected completers, after a share ``loss`` drops out, is ``completers``.

Bad input raises :class:`asneeded._validation.ParameterError` naming the parameter.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from numbers import Integral, Real
from typing import Any

from scipy import optimize, stats

from asneeded._validation import ParameterError

__all__ = [
    "METHODS",
    "N_MAX",
    "PAPER",
    "RULES",
    "SamplePlan",
    "admitted",
    "one_sample_detectable",
    "one_sample_power",
    "plan",
    "two_sample_n",
    "two_sample_power",
]

METHODS = ("normal", "t")
"""The power calculations: the normal approximation (the paper's) and the exact t test."""
RULES = ("inflate", "divide")
"""The loss rules: completers x (1 + loss) (the paper's) and completers / (1 - loss)."""
N_MAX = 10_000_000
"""Largest sample size (per group, or in all for one sample) the searches return; a difference
that needs more is refused as too small for its standard deviation."""

# Frullo et al., sect. 2.1 (Study Design): 10 per group completing, 20 in total, 24 admitted
# (20 % loss), and the pooled 1-sample t test of the 20 with 90 % power at an ARAT increase of 1.5
# (alpha 0.05; the two-sample test: difference 3, sd 2, power 90 %).
PAPER: dict[str, float | int] = {
    "per_group": 10,
    "completers": 20,
    "admitted": 24,
    "pooled_n": 20,
    "pooled_difference": 1.5,
    "pooled_power": 0.9,
}

_ROUND_TOL = 1e-9  # relative: 50 x (1 + 0.1) = 55.000000000000007 in floats counts as 55


# -- validation -------------------------------------------------------------------------------


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {x!r}")
    return x


def _positive(name: str, value: Any, unit: str = "ARAT points") -> float:
    x = _real(name, value)
    if x <= 0:
        raise ParameterError(f"{name} must be > 0 {unit}, got {x:g}")
    return x


def _probability(name: str, value: Any) -> float:
    x = _real(name, value)
    if not 0 < x < 1:
        raise ParameterError(f"{name} must be between 0 and 1 (both excluded), got {x:g}")
    return x


def _target(power: Any, alpha: float) -> float:
    p = _probability("power", power)
    if p <= alpha:
        raise ParameterError(
            f"power must be greater than alpha (a test has power alpha when there is no "
            f"difference), got power {p:g} with alpha {alpha:g}"
        )
    return p


def _loss(value: Any) -> float:
    x = _real("loss", value)
    if not 0 <= x < 1:
        raise ParameterError(f"loss must be a share from 0 (included) to 1 (excluded), got {x:g}")
    return x


def _whole(name: str, value: Any, smallest: int = 2) -> int:
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be a whole number >= {smallest}, got {value!r}")
    whole = isinstance(value, Integral) or (
        isinstance(value, Real) and math.isfinite(float(value)) and float(value).is_integer()
    )
    if not whole:
        raise ParameterError(f"{name} must be a whole number >= {smallest}, got {value!r}")
    n = int(value)
    if n < smallest:
        raise ParameterError(f"{name} must be a whole number >= {smallest}, got {n}")
    return n


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    value = getattr(value, "value", value)  # an Enum member of the command line
    if value not in allowed:
        raise ParameterError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    return str(value)


def _ceil(x: float) -> int:
    """ceil(x), with a relative tolerance for float error (55.000000000000007 -> 55)."""
    return math.ceil(x - _ROUND_TOL * max(1.0, abs(x)))


# -- power ------------------------------------------------------------------------------------


def _normal_power(ncp: float, alpha: float) -> float:
    """Phi(ncp - z_{1-alpha/2}): the normal approximation (the far tail ignored)."""
    return float(stats.norm.cdf(ncp - stats.norm.isf(alpha / 2)))


def _t_tails_by_integral(c: float, df: float, ncp: float) -> tuple[float, float]:
    """P(T > c) and P(T < -c) for T noncentral t, as expectations over S = sqrt(chi2_df / df):
    T = (Z + ncp) / S. The fallback where scipy's noncentral t fails (a huge ncp or df)."""
    s = stats.chi(df, scale=1 / math.sqrt(df))
    lo, hi = float(s.ppf(1e-15)), float(s.isf(1e-15))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        upper = s.expect(lambda v: stats.norm.sf(c * v - ncp), lb=lo, ub=hi)
        lower = s.expect(lambda v: stats.norm.cdf(-ncp - c * v), lb=lo, ub=hi)
    return float(upper), float(lower)


def _t_power(ncp: float, df: float, alpha: float) -> float:
    """Two-sided power of a t test: P(T > c) + P(T < -c), T noncentral t (df, ncp >= 0)."""
    if math.isinf(ncp):
        return 1.0
    c = float(stats.t.isf(alpha / 2, df))
    if math.isinf(c):  # alpha so small that no finite statistic reaches it
        return 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy warns where its result is unreliable
        try:
            upper = float(stats.nct.sf(c, df, ncp))
        except RuntimeWarning:
            upper = math.nan
        try:
            lower = float(stats.nct.cdf(-c, df, ncp))
        except RuntimeWarning:
            lower = math.nan
    # The far tail is at most P(T < 0) = Phi(-ncp) and at most the central alpha / 2.
    lower_bound = min(alpha / 2, float(stats.norm.cdf(-ncp)))
    if not math.isfinite(upper):
        upper, lower = _t_tails_by_integral(c, df, ncp)
    elif not math.isfinite(lower):
        lower = 0.0 if lower_bound < 1e-12 else _t_tails_by_integral(c, df, ncp)[1]
    return min(1.0, max(0.0, upper) + min(max(0.0, lower), lower_bound))


def _power(ncp: float, df: float, alpha: float, method: str) -> float:
    return _normal_power(ncp, alpha) if method == "normal" else _t_power(ncp, df, alpha)


def _two_sample_ncp(n: int, effect: float) -> float:
    return effect * math.sqrt(n / 2)


def two_sample_power(
    n_per_group: int, difference: float, sd: float, alpha: float = 0.05, method: str = "t"
) -> float:
    """Power of the two-sided two-sample t test with ``n_per_group`` in each of two groups.

    ``difference`` is the true mean difference and ``sd`` the common standard deviation (ARAT
    points). ``method="t"``: the exact power from the noncentral t with 2n - 2 degrees of freedom
    and noncentrality difference / (sd sqrt(2 / n)), both rejection tails; ``"normal"``: the
    normal approximation Phi(noncentrality - z_{1-alpha/2}).
    """
    n = _whole("n_per_group", n_per_group)
    effect = _positive("difference", difference) / _positive("sd", sd)
    a = _probability("alpha", alpha)
    m = _choice("method", method, METHODS)
    return _power(_two_sample_ncp(n, effect), 2 * n - 2, a, m)


def one_sample_power(
    n: int, difference: float, sd: float, alpha: float = 0.05, method: str = "t"
) -> float:
    """Power of the two-sided one-sample (or paired) t test of ``n`` participants whose true mean
    change is ``difference`` with standard deviation ``sd`` (ARAT points).

    ``method="t"``: the noncentral t with n - 1 degrees of freedom and noncentrality
    difference sqrt(n) / sd, both tails; ``"normal"``: Phi(noncentrality - z_{1-alpha/2}).
    """
    n = _whole("n", n)
    effect = _positive("difference", difference) / _positive("sd", sd)
    a = _probability("alpha", alpha)
    m = _choice("method", method, METHODS)
    return _power(effect * math.sqrt(n), n - 1, a, m)


# -- sample size ------------------------------------------------------------------------------


def _smallest_n(power_at: Any, target: float, what: str) -> int:
    """The smallest n >= 2 with power_at(n) >= target; power_at rises with n, so doubling and
    then bisecting gives what a search upward from 2 gives, in O(log n) evaluations."""
    if power_at(2) >= target:
        return 2
    lo, hi = 2, 4  # power_at(lo) < target throughout
    while power_at(hi) < target:
        if hi >= N_MAX:
            raise ParameterError(f"{what} needs more than {N_MAX} participants")
        lo, hi = hi, min(2 * hi, N_MAX)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if power_at(mid) >= target:
            hi = mid
        else:
            lo = mid
    return hi


def two_sample_n(
    difference: float, sd: float, power: float = 0.9, alpha: float = 0.05, method: str = "normal"
) -> int:
    """The smallest whole number per group (>= 2) whose two-sample test reaches ``power``.

    ``method="normal"``: the closed form ceil(2 (z_{1-alpha/2} + z_power)^2 sd^2 / difference^2)
    (the paper's 10 for a difference of 3, sd 2, 90 %, alpha 0.05); ``"t"``: the smallest n
    whose exact t-test power (:func:`two_sample_power`) reaches ``power`` (11 for the paper's
    inputs). ``power`` must exceed ``alpha``. Refused (ParameterError) above :data:`N_MAX`.
    """
    effect = _positive("difference", difference) / _positive("sd", sd)
    a = _probability("alpha", alpha)
    p = _target(power, a)
    m = _choice("method", method, METHODS)
    what = f"a difference of {difference:g} with sd {sd:g} at power {p:g}"
    if m == "normal":
        z = float(stats.norm.isf(a / 2)) + float(stats.norm.ppf(p))
        if effect < z / math.sqrt(N_MAX / 2):  # the n below would exceed N_MAX (or overflow)
            raise ParameterError(f"{what} needs more than {N_MAX} participants per group")
        return max(2, _ceil(2 * (z / effect) ** 2))
    return _smallest_n(
        lambda n: _t_power(_two_sample_ncp(n, effect), 2 * n - 2, a), p, what + " per group"
    )


def one_sample_detectable(
    n: int, sd: float, power: float = 0.9, alpha: float = 0.05, method: str = "normal"
) -> float:
    """The true mean change (ARAT points) the one-sample test of ``n`` detects with ``power``.

    ``method="normal"``: (z_{1-alpha/2} + z_power) sd / sqrt(n) (1.45 for the paper's 20 at 90 %
    with sd 2, printed 1.5); ``"t"``: the root of :func:`one_sample_power` = ``power`` (brentq).
    It inverts :func:`one_sample_power` of the same method. ``power`` must exceed ``alpha``.
    """
    n = _whole("n", n)
    s = _positive("sd", sd)
    a = _probability("alpha", alpha)
    p = _target(power, a)
    m = _choice("method", method, METHODS)
    z = float(stats.norm.isf(a / 2)) + float(stats.norm.ppf(p))
    if m == "normal":
        effect = z / math.sqrt(n)
    else:

        def gap(e: float) -> float:
            return _t_power(e * math.sqrt(n), n - 1, a) - p

        hi = max(z, 1.0) / math.sqrt(n)  # the t test needs more than the normal: widen upward
        while gap(hi) < 0:
            hi *= 2
            if hi > 1e150:
                raise ParameterError(
                    f"no difference is detectable with power {p:g} by {n} participants at "
                    f"alpha {a:g}"
                )
        effect = float(optimize.brentq(gap, 0.0, hi, xtol=1e-15 * hi, rtol=1e-15, maxiter=500))
    d = effect * s
    if not math.isfinite(d):
        raise ParameterError(f"the detectable difference overflows for sd {s:g}")
    return d


def admitted(completers: int, loss: float, rule: str = "inflate") -> int:
    """Participants to admit so that ``completers`` complete when a share ``loss`` drops out.

    ``rule="inflate"``: ceil(completers x (1 + loss)) (the paper's 20 x 1.2 = 24);
    ``"divide"``: ceil(completers / (1 - loss)) (25 for 20 at 20 %: 25 x 0.8 = 20). Both round
    with a tolerance for float error, so 50 x (1 + 0.1) (55.000000000000007 in floats) gives
    55, not 56, and 21 / (1 - 0.3) gives 30, not 31.
    """
    c = _whole("completers", completers, smallest=1)
    x = _loss(loss)
    r = _choice("rule", rule, RULES)
    return _ceil(c * (1 + x)) if r == "inflate" else _ceil(c / (1 - x))


# -- the plan ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SamplePlan:
    """A sample-size plan of the two-group trial and its pooled one-sample test.

    Inputs: ``difference``, ``sd`` and ``pooled_difference`` in ARAT points; ``power`` the
    target; ``alpha`` two-sided; ``loss`` the expected share of drop-outs; ``method`` and
    ``rule`` as in the module. Results: ``per_group`` completers in each group, ``completers``
    in all (= ``pooled_n``), ``admitted`` under the loss rule, ``two_sample_power`` achieved at
    ``per_group``, ``pooled_power`` of the one-sample test of the ``pooled_n`` completers at
    ``pooled_difference``, and ``detectable``: the change that test detects with ``power``.
    """

    difference: float
    sd: float
    power: float
    alpha: float
    loss: float
    pooled_difference: float
    method: str
    rule: str
    per_group: int
    completers: int
    admitted: int
    two_sample_power: float
    pooled_n: int
    pooled_power: float
    detectable: float

    INPUTS = ("difference", "sd", "power", "alpha", "loss", "pooled_difference", "method", "rule")

    def inputs(self) -> dict[str, Any]:
        """The inputs, by name."""
        return {k: getattr(self, k) for k in self.INPUTS}

    def results(self) -> dict[str, Any]:
        """The results, by name (the keys of :data:`PAPER` among them)."""
        return {k: v for k, v in asdict(self).items() if k not in self.INPUTS}

    def is_paper(self) -> bool:
        """Whether the numeric inputs are the paper's (difference 3, sd 2, power 0.9, alpha
        0.05, loss 0.2, pooled difference 1.5), whatever the method and rule."""
        return all(
            math.isclose(getattr(self, k), v, rel_tol=1e-12) for k, v in _PAPER_INPUTS.items()
        )

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain JSON-able values."""
        return asdict(self)


_PAPER_INPUTS = {
    "difference": 3.0,
    "sd": 2.0,
    "power": 0.9,
    "alpha": 0.05,
    "loss": 0.2,
    "pooled_difference": 1.5,
}


def plan(
    difference: float = 3.0,
    sd: float = 2.0,
    power: float = 0.9,
    alpha: float = 0.05,
    loss: float = 0.2,
    pooled_difference: float = 1.5,
    method: str = "normal",
    rule: str = "inflate",
) -> SamplePlan:
    """The trial's sample size by ``method`` (the defaults are the paper's inputs, and with them
    ``plan()`` gives the paper's 10 per group, 20 completing, 24 admitted, 1.45 detectable)."""
    m = _choice("method", method, METHODS)
    r = _choice("rule", rule, RULES)
    x = _loss(loss)
    pooled = _positive("pooled_difference", pooled_difference)
    n = two_sample_n(difference, sd, power, alpha, m)
    total = 2 * n
    return SamplePlan(
        difference=float(difference),
        sd=float(sd),
        power=float(power),
        alpha=float(alpha),
        loss=x,
        pooled_difference=pooled,
        method=m,
        rule=r,
        per_group=n,
        completers=total,
        admitted=admitted(total, x, r),
        two_sample_power=two_sample_power(n, difference, sd, alpha, m),
        pooled_n=total,
        pooled_power=one_sample_power(total, pooled, sd, alpha, m),
        detectable=one_sample_detectable(total, sd, power, alpha, m),
    )
