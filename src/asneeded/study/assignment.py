"""Group assignment by covariate minimization (Frullo et al., sect. 2.2).

Participants arrive one at a time and each is put in the group that would leave the prognostic
factors (the paper: age and baseline ARAT) least imbalanced: Taves (1974) minimization with the
random element of Pocock & Simon (1975). The paper assigned its first four participants to the ST
group (``FRULLO_FIXED_START``) and checked post hoc that the final assignment was "better than 76 %
of the entire set of possible random assignments" (``balance_percentile``).

Levels. A factor without ``bins`` is categorical: each distinct value is a level. A factor with
``bins`` (increasing interior cut points ``e_0 < ... < e_m``) is continuous and binned into the
levels ``(-inf, e_0), [e_0, e_1), ..., [e_m, inf)``. The paper does not give its cut points.

Imbalance. For every level of every factor, the spread of the group counts in that level (the
absolute difference for two groups, the range max - min for more), summed over levels and factors.

Random element. The paper does not give it; the default ``p_best = 0.8`` assigns the participant to
the unique minimizing group with probability 0.8 and otherwise to one of the other groups at random.
Ties between minimizing groups go to the one with the fewest participants so far (Pocock & Simon's
secondary criterion, total group size), and only a tie in size too is broken uniformly at random.
Without it a participant whose levels nobody shares yet always meets a tie, and a small study
(three participants of distinct levels) could put everyone in one group. ``p_best = 1`` is
deterministic whenever there are no ties.

Minimization on the means (:func:`minimize_means`). The paper names age and baseline ARAT, both
continuous, gives no cut points, and reports its balance as the difference of the group means in
units of the participants' SD; :func:`minimize_means` minimizes exactly that (the sum over
factors of the spread of the group means / the factor's scale) and keeps the group sizes within
``max_size_difference`` (a fixed start counts, but is never moved). :func:`frullo_assignment` is
the paper's procedure as the trial engine calls it: the first four participants to ST, then
minimization on the means of age and baseline ARAT, and the balance as the paper reports it
(:class:`Balance`).

Privacy. Participants are pseudonymous codes (the store's rule: ``sub-`` and 1 to 16 letters or
digits, checked by :func:`check_codes`); a table with a column that looks like a personal
identifier (:data:`IDENTIFIER_COLUMNS`) is refused, and no message repeats a refused value (it may
be personal data): they name the column and the row.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from asneeded._validation import ParameterError
from asneeded.store.codes import CODE_RULE, is_valid_code
from asneeded.store.payloads import IDENTIFIER_KEYS

FRULLO_FIXED_START: Mapping[int, str] = {0: "ST", 1: "ST", 2: "ST", 3: "ST"}
"""The paper's fixed start: the first four participants (arrival positions 0-3) to ST."""

DEFAULT_P_BEST = 0.8
"""Probability of the minimizing group (not given in the paper; a common choice)."""

ENUMERATION_LIMIT = 2_000_000
#: Random assignments that rank a trial's balance when there are more than ENUMERATION_LIMIT
#: (seed 0: the same trial, the same percentile; its standard error is below 0.12 points).
BALANCE_SAMPLES = 200_000
"""Most assignments ``balance_percentile`` enumerates; beyond it, pass ``n_samples``."""

_CHUNK = 65_536
_CACHED_COMBINATIONS = 250_000  # C(n, n_A) up to this is enumerated once and kept (bool matrix)

FRULLO_SCALES: Mapping[str, float] = {"age_y": 7.2, "arat": 17.24}
"""The scales of the paper's balance (sect. 2.2): sigma_age = 7.2 y, sigma_ARAT = 17.24 points.
:func:`frullo_assignment` minimizes the group mean differences in these units: a sequential
assignment cannot know the final cohort's SDs, and these are the paper's own."""

FRULLO_P_BEST = 1.0
"""The paper's random element: none. Sect. 2.2 names no random element, and sect. 5 says the
method "guarantees the desired level of balance", which a random element would not (Taves's
deterministic minimization; ties still go to the smaller group, then at random). Measured over
100 drawn ``frullo-isci`` cohorts of 17 (tests/test_assignment.py): with 1.0, 76 of 100 reach the
paper's 76th percentile (mean percentile 84.6); with 0.8, 57 (mean 72.5)."""

FRULLO_MAX_SIZE_DIFFERENCE = 2
"""Most the group sizes may differ after a minimized assignment (chosen: the percentile compares
assignments of the same sizes only, so nothing else keeps the groups comparable in size; with 2
and the first four fixed to ST, 17 participants always split 8/9; measured over 100 cohorts: 3
reaches the 76th percentile in 94 of 100 but splits as unevenly as 7/10; no cap, in all 100, with
splits down to 1/16)."""

IDENTIFIER_COLUMNS: frozenset[str] = IDENTIFIER_KEYS | frozenset(
    {
        "initials",
        "mail",
        "mobile",
        "telephone",
        "tel",
        "street",
        "city",
        "zip",
        "zipcode",
        "postcode",
        "postalcode",
        "birthday",
        "birthplace",
        "ssn",
        "socialsecurity",
        "socialsecuritynumber",
        "nhs",
        "nhsnumber",
        "insurance",
        "insurancenumber",
        "passport",
        "medicalrecord",
        "medicalrecordnumber",
        "patientid",
        "ip",
        "ipaddress",
    }
)
"""Column names refused in a participants table: the store's identifier keys
(:data:`asneeded.store.payloads.IDENTIFIER_KEYS`: name, birth date, address, phone, e-mail, MRN,
SSN, ...) and a few more, compared like the store compares them (lower case, every character that
is not a letter or digit removed, so ``Date of Birth``, ``e-mail`` and ``First_Name`` match). A
name is also refused when it *contains* one of :data:`IDENTIFIER_STEMS` (``patient_name``,
``contact_email``)."""

IDENTIFIER_STEMS: tuple[str, ...] = ("name", "email", "phone", "birth", "address", "initials")
"""Parts of a column name that make it identifier-like wherever they occur."""

_SQUASH = re.compile(r"[^a-z0-9]")


# --------------------------------------------------------------------------------------- checks
def identifier_columns(columns: Sequence[object]) -> list[str]:
    """The column names that look like personal identifiers (see :data:`IDENTIFIER_COLUMNS`)."""
    found = []
    for column in columns:
        squashed = _SQUASH.sub("", str(column).lower())
        if squashed in IDENTIFIER_COLUMNS or any(stem in squashed for stem in IDENTIFIER_STEMS):
            found.append(str(column))
    return found


def _row(i: int) -> str:
    return f"row {i + 1} (line {i + 2} of a CSV with a header)"


def check_codes(codes: Sequence[object], column: str = "code") -> list[str]:
    """Return ``codes`` (one per participant, in row order) when every one is a pseudonymous
    code of the store's form (``sub-`` and 1 to 16 letters or digits) and none repeats.

    Raises ParameterError naming the column and the first offending row (and for a repeat, the
    row it repeats), never the value: a refused code may be a name or an e-mail address.
    """
    seen: dict[str, int] = {}
    out = []
    for i, code in enumerate(codes):
        if not is_valid_code(code):
            missing = code is None or (isinstance(code, float) and math.isnan(code))
            raise ParameterError(
                f"column {column!r}, {_row(i)}: "
                + ("the code is missing" if missing else "not a pseudonymous code")
                + f"; participants are named only by codes: {CODE_RULE} (no name, initials, "
                "e-mail address or record number)"
            )
        assert isinstance(code, str)
        if code in seen:
            raise ParameterError(
                f"column {column!r}, {_row(i)}: the code of row {seen[code] + 1} again; "
                "every participant needs a code of their own"
            )
        seen[code] = i
        out.append(code)
    return out


def _check_participants(participants: pd.DataFrame, factors: Sequence[str]) -> list[str]:
    if not isinstance(participants, pd.DataFrame):
        raise ParameterError(
            f"participants must be a pandas DataFrame, got {type(participants).__name__}"
        )
    named = identifier_columns(list(participants.columns))
    if named:
        raise ParameterError(
            f"participants has column(s) {named} that look like personal identifiers (names, "
            "birth dates, addresses, phone numbers, e-mail or record numbers); use pseudonymous "
            "codes and drop identifying columns"
        )
    if len(participants) == 0:
        raise ParameterError("participants is empty: give at least one participant")
    if isinstance(factors, str):
        raise ParameterError(
            f"factors must be a sequence of column names, got the string {factors!r}"
        )
    factors = list(factors)
    if not factors:
        raise ParameterError("factors is empty: give at least one prognostic factor column")
    if len(set(factors)) != len(factors):
        raise ParameterError(f"factors has duplicates: {factors}")
    missing = [f for f in factors if f not in participants.columns]
    if missing:
        raise ParameterError(
            f"factor(s) {missing} are not columns of participants ({list(participants.columns)})"
        )
    for f in factors:
        if participants[f].isna().any():
            rows = participants.index[participants[f].isna()].tolist()[:5]
            raise ParameterError(f"factor {f!r} has missing values in row(s) {rows}")
    return factors


def _check_groups(groups: Sequence[str]) -> tuple[str, ...]:
    if isinstance(groups, str):
        raise ParameterError(f"groups must be a sequence of labels, got the string {groups!r}")
    groups = tuple(groups)
    if len(groups) < 2:
        raise ParameterError(f"groups needs at least two labels, got {groups}")
    if len(set(groups)) != len(groups):
        raise ParameterError(f"groups has duplicate labels: {groups}")
    return groups


def _levels(
    participants: pd.DataFrame,
    factors: list[str],
    bins: Mapping[str, Sequence[float]] | None,
) -> NDArray[np.int64]:
    """Level code of every participant (rows) for every factor (columns), codes 0..L_f-1."""
    bins = {} if bins is None else dict(bins)
    unknown = [b for b in bins if b not in factors]
    if unknown:
        raise ParameterError(f"bins given for {unknown}, which are not among factors {factors}")
    codes = np.empty((len(participants), len(factors)), dtype=np.int64)
    for j, f in enumerate(factors):
        column = participants[f]
        if f in bins:
            try:
                edges = np.asarray(bins[f], dtype=np.float64)
                values = np.asarray(column, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ParameterError(
                    f"bins for {f!r} and the column {f!r} must be numbers"
                ) from exc
            if edges.ndim != 1 or edges.size == 0:
                raise ParameterError(f"bins for {f!r} must be a non-empty 1-D list of cut points")
            if not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0):
                raise ParameterError(
                    f"bins for {f!r} must be finite and strictly increasing, got {edges.tolist()}"
                )
            if not np.all(np.isfinite(values)):
                raise ParameterError(f"factor {f!r} must be finite to be binned")
            codes[:, j] = np.searchsorted(edges, values, side="right")
        else:
            codes[:, j] = pd.factorize(column, sort=True)[0]
    return codes


def _one_hot(codes: NDArray[np.int64]) -> NDArray[np.float64]:
    """Participants x (all levels of all factors) indicator matrix."""
    blocks = []
    for j in range(codes.shape[1]):
        width = int(codes[:, j].max()) + 1
        blocks.append(np.eye(width)[codes[:, j]])
    return np.hstack(blocks)


def _check_assignment(
    assignment: Sequence[str] | pd.Series,
    participants: pd.DataFrame,
    groups: Sequence[str] | None,
) -> tuple[NDArray[np.object_], tuple[str, ...]]:
    if isinstance(assignment, pd.Series) and not assignment.index.equals(participants.index):
        if set(assignment.index) != set(participants.index) or assignment.index.has_duplicates:
            raise ParameterError("assignment's index does not match the participants' index")
        assignment = assignment.reindex(participants.index)
    labels = np.asarray(list(assignment), dtype=object)
    if labels.shape != (len(participants),):
        raise ParameterError(
            f"assignment has {labels.size} labels but there are {len(participants)} participants"
        )
    if pd.isna(labels).any():
        raise ParameterError("assignment has missing labels")
    if groups is None:
        groups = tuple(sorted({str(g) for g in labels}))
        if len(groups) == 1:  # the other group is empty
            groups = (*groups, f"<not {groups[0]}>")
    else:
        groups = _check_groups(groups)
        unknown = sorted({str(g) for g in labels} - set(groups))
        if unknown:
            raise ParameterError(f"assignment has label(s) {unknown} not in groups {groups}")
    return labels, groups


def _check_fixed_start(
    fixed_start: Mapping[int, str] | None, n: int, groups: tuple[str, ...]
) -> dict[int, str]:
    if fixed_start is None:
        return {}
    fixed: dict[int, str] = {}
    for position, group in dict(fixed_start).items():
        if isinstance(position, bool) or not isinstance(position, int | np.integer):
            raise ParameterError(f"fixed_start keys are arrival positions (int), got {position!r}")
        if not 0 <= position < n:
            raise ParameterError(
                f"fixed_start position {position} is outside the {n} participants (0..{n - 1})"
            )
        if group not in groups:
            raise ParameterError(f"fixed_start group {group!r} is not one of {groups}")
        fixed[int(position)] = group
    return fixed


# ---------------------------------------------------------------------------------- minimization
def minimize_assign(
    participants: pd.DataFrame,
    factors: Sequence[str],
    groups: Sequence[str] = ("AAN", "ST"),
    *,
    bins: Mapping[str, Sequence[float]] | None = None,
    fixed_start: Mapping[int, str] | None = None,
    p_best: float = DEFAULT_P_BEST,
    seed: int | np.random.Generator = 0,
) -> pd.Series:
    """Assign participants, in row (arrival) order, to ``groups`` by covariate minimization.

    ``fixed_start`` maps arrival positions (0-based rows) to a group that is imposed (e.g.
    ``FRULLO_FIXED_START``); those participants still count in later imbalances. Every other
    participant goes to the group minimizing the imbalance after adding them (see the module
    notes) with probability ``p_best`` (in [1/len(groups), 1]); a tie goes to the smallest group
    (then at random). Returns the group of every participant, indexed like ``participants``.
    """
    factors = _check_participants(participants, factors)
    groups = _check_groups(groups)
    k = len(groups)
    p_best = _check_p_best(p_best, k)
    n = len(participants)
    fixed = _check_fixed_start(fixed_start, n, groups)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    indicator = _one_hot(_levels(participants, factors, bins))  # n x levels
    counts = np.zeros((indicator.shape[1], k))  # levels x groups
    chosen = np.empty(n, dtype=np.int64)
    sizes = np.zeros(k, dtype=np.int64)  # participants per group so far
    for i in range(n):
        if i in fixed:
            g = groups.index(fixed[i])
        else:
            scores = np.empty(k)
            for c in range(k):
                trial = counts.copy()
                trial[:, c] += indicator[i]
                scores[c] = np.sum(trial.max(axis=1) - trial.min(axis=1))
            best = np.flatnonzero(np.isclose(scores, scores.min()))
            others = np.setdiff1d(np.arange(k), best)
            if best.size > 1 or others.size == 0:  # a tie: the smallest group, then at random
                smallest = best[sizes[best] == sizes[best].min()]
                g = int(rng.choice(smallest))
            elif rng.random() < p_best:
                g = int(best[0])
            else:
                g = int(rng.choice(others))
        chosen[i] = g
        sizes[g] += 1
        counts[:, g] += indicator[i]
    return pd.Series(
        [groups[g] for g in chosen], index=participants.index, name="group", dtype=object
    )


def imbalance(
    assignment: Sequence[str] | pd.Series,
    participants: pd.DataFrame,
    factors: Sequence[str],
    bins: Mapping[str, Sequence[float]] | None = None,
    *,
    groups: Sequence[str] | None = None,
) -> float:
    """Total imbalance the minimization uses: per factor level the spread of group counts, summed.

    For two groups the spread is |n_A - n_B|; for more, max - min. ``groups`` defaults to the
    labels in ``assignment`` (a second, empty group when only one label occurs).
    """
    factors = _check_participants(participants, factors)
    labels, groups = _check_assignment(assignment, participants, groups)
    indicator = _one_hot(_levels(participants, factors, bins))
    member = np.stack([labels == g for g in groups], axis=1).astype(np.float64)  # n x groups
    counts = indicator.T @ member
    return float(np.sum(counts.max(axis=1) - counts.min(axis=1)))


def _check_p_best(p_best: float, k: int) -> float:
    try:
        p_best = float(p_best)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"p_best must be a number, got {p_best!r}") from exc
    if not 1.0 / k <= p_best <= 1.0:
        raise ParameterError(
            f"p_best must be in [1/{k}, 1] so the minimizing group is favoured, got {p_best}"
        )
    return p_best


def minimize_means(
    participants: pd.DataFrame,
    factors: Sequence[str],
    groups: Sequence[str] = ("AAN", "ST"),
    *,
    scales: Mapping[str, float] | None = None,
    fixed_start: Mapping[int, str] | None = None,
    p_best: float = DEFAULT_P_BEST,
    max_size_difference: int | None = FRULLO_MAX_SIZE_DIFFERENCE,
    seed: int | np.random.Generator = 0,
) -> pd.Series:
    """Assign participants, in row (arrival) order, by minimizing the imbalance of the group
    *means* of continuous factors (no bins).

    The imbalance after a candidate assignment is the sum over factors of (largest - smallest
    group mean) / the factor's scale, over the groups that have members; a candidate that leaves
    a group empty scores infinity (so the first participants fill the groups). ``scales`` maps
    each factor to its scale (default: the factor's sample SD over all participants, known only
    after enrolment: a sequential study passes its expected SDs, e.g. :data:`FRULLO_SCALES`).
    The minimizing group is taken with probability ``p_best`` (else one of the others at random);
    ties go to the smallest group, then at random; and a choice that would make a group more than
    ``max_size_difference`` larger than the smallest goes to the smallest group instead (``None``:
    no cap). ``fixed_start`` positions are imposed as given and count in later imbalances.
    Returns the group of every participant, indexed like ``participants``.
    """
    factors = _check_participants(participants, factors)
    groups = _check_groups(groups)
    k = len(groups)
    p_best = _check_p_best(p_best, k)
    n = len(participants)
    fixed = _check_fixed_start(fixed_start, n, groups)
    try:
        x = participants[factors].to_numpy(dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError("minimize_means needs numeric factors (use bins otherwise)") from exc
    if not np.all(np.isfinite(x)):
        raise ParameterError("factors must be finite for minimize_means")
    if scales is None:
        sd = x.std(axis=0, ddof=1) if n > 1 else np.zeros(len(factors))
        scale = np.where(sd > 0, sd, 1.0)
    else:
        unknown = [f for f in scales if f not in factors]
        missing = [f for f in factors if f not in scales]
        if unknown or missing:
            raise ParameterError(
                f"scales must give exactly the factors {factors} (missing {missing}, "
                f"unknown {unknown})"
            )
        scale = np.array([scales[f] for f in factors], dtype=np.float64)
        if not np.all(np.isfinite(scale) & (scale > 0)):
            raise ParameterError(f"scales must be finite and > 0, got {dict(scales)}")
    if max_size_difference is not None and (
        isinstance(max_size_difference, bool)
        or not isinstance(max_size_difference, int | np.integer)
        or max_size_difference < 1
    ):
        raise ParameterError(
            f"max_size_difference must be a whole number >= 1 or None, got {max_size_difference!r}"
        )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    z = x / scale
    sums = np.zeros((k, z.shape[1]))
    sizes = np.zeros(k, dtype=np.int64)
    chosen = np.empty(n, dtype=np.int64)
    eye = np.eye(k, dtype=np.int64)
    for i in range(n):
        if i in fixed:
            g = groups.index(fixed[i])
        else:
            # candidate c: sums and sizes with participant i in group c (rows: candidates)
            t_sums = sums[None, :, :] + eye[:, :, None] * z[i][None, None, :]
            t_sizes = sizes[None, :] + eye
            full = np.all(t_sizes > 0, axis=1)
            means = t_sums / np.maximum(t_sizes, 1)[:, :, None]
            scores = np.where(full, (means.max(axis=1) - means.min(axis=1)).sum(axis=1), np.inf)
            best = np.flatnonzero(np.isclose(scores, scores.min()) | (scores == scores.min()))
            others = np.setdiff1d(np.arange(k), best)
            if best.size > 1 or others.size == 0:  # a tie: the smallest group, then at random
                smallest = best[sizes[best] == sizes[best].min()]
                g = int(rng.choice(smallest))
            elif rng.random() < p_best:
                g = int(best[0])
            else:
                g = int(rng.choice(others))
            if max_size_difference is not None and sizes[g] + 1 - sizes.min() > max_size_difference:
                smallest = np.flatnonzero(sizes == sizes.min())
                g = int(smallest[0]) if smallest.size == 1 else int(rng.choice(smallest))
        chosen[i] = g
        sizes[g] += 1
        sums[g] += z[i]
    return pd.Series(
        [groups[g] for g in chosen], index=participants.index, name="group", dtype=object
    )


# ------------------------------------------------------------------------------- post-hoc check
def _means_design(participants: pd.DataFrame, factors: list[str]) -> NDArray[np.float64]:
    """Factors as columns scaled by their sample SD (constant factors contribute nothing)."""
    try:
        x = participants[factors].to_numpy(dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            'score="means" needs numeric factors; give bins (score="levels") for categories'
        ) from exc
    if not np.all(np.isfinite(x)):
        raise ParameterError("factors must be finite for score='means'")
    sd = x.std(axis=0, ddof=1) if len(x) > 1 else np.zeros(x.shape[1])
    return np.where(sd > 0, x / np.where(sd > 0, sd, 1.0), 0.0)


def _scores(
    member: NDArray[np.float64], design: NDArray[np.float64], score: str, n_a: int, n_b: int
) -> NDArray[np.float64]:
    """Imbalance of each row of ``member`` (1 = first group) for the design matrix."""
    in_a = member @ design
    total = design.sum(axis=0)
    if score == "levels":
        return np.abs(2.0 * in_a - total).sum(axis=1)
    return np.abs(in_a / n_a - (total - in_a) / n_b).sum(axis=1)


@functools.lru_cache(maxsize=8)
def _combination_matrix(n: int, n_a: int) -> NDArray[np.bool_]:
    """Every n_A-subset of n as a read-only bool membership matrix (small cases only)."""
    rows = np.fromiter(
        itertools.chain.from_iterable(itertools.combinations(range(n), n_a)), dtype=np.int64
    ).reshape(-1, n_a)
    member = np.zeros((rows.shape[0], n), dtype=bool)
    np.put_along_axis(member, rows, True, axis=1)
    member.setflags(write=False)
    return member


def _combination_chunks(n: int, n_a: int) -> Iterator[NDArray[np.float64]]:
    if math.comb(n, n_a) <= _CACHED_COMBINATIONS:  # e.g. C(17, 8) = 24310: enumerate once
        member = _combination_matrix(n, n_a)
        for start in range(0, member.shape[0], _CHUNK):
            yield member[start : start + _CHUNK].astype(np.float64)
        return
    combos = itertools.combinations(range(n), n_a)
    while True:
        flat = np.fromiter(
            itertools.chain.from_iterable(itertools.islice(combos, _CHUNK)), dtype=np.int64
        )
        if flat.size == 0:
            return
        rows = flat.reshape(-1, n_a)
        member = np.zeros((rows.shape[0], n))
        np.put_along_axis(member, rows, 1.0, axis=1)
        yield member


def balance_percentile(
    assignment: Sequence[str] | pd.Series,
    participants: pd.DataFrame,
    factors: Sequence[str],
    bins: Mapping[str, Sequence[float]] | None = None,
    *,
    groups: Sequence[str] | None = None,
    score: str | None = None,
    limit: int = ENUMERATION_LIMIT,
    n_samples: int | None = None,
    seed: int = 0,
) -> float:
    """Percentage of all assignments with the same group sizes that are worse balanced.

    Two groups only. ``score="levels"`` (the default when ``bins`` is given) is ``imbalance``;
    ``score="means"`` (the default without ``bins``, the paper's post-hoc check) is the sum over
    factors of |mean_A - mean_B| / SD (sample SD over all participants). Returns
    ``100 * (#worse + #equal / 2) / #all``: the observed assignment is among them and ties
    (within 1e-9) count half, so a uniquely best assignment scores just below 100. All
    C(n, n_A) assignments are enumerated up to ``limit``; beyond it a ParameterError asks for
    ``n_samples``, which instead draws that many random assignments with the ``seed``.
    """
    factors = _check_participants(participants, factors)
    labels, groups = _check_assignment(assignment, participants, groups)
    if len(groups) != 2:
        raise ParameterError(f"balance_percentile compares two groups, got {groups}")
    if score is None:
        score = "means" if bins is None else "levels"
    if score == "levels":
        design = _one_hot(_levels(participants, factors, bins))
    elif score == "means":
        if bins is not None:
            raise ParameterError('score="means" uses the raw factors: do not give bins')
        design = _means_design(participants, factors)
    else:
        raise ParameterError(f'score must be "levels" or "means", got {score!r}')
    n = len(participants)
    observed = (labels == groups[0]).astype(np.float64)
    n_a = int(observed.sum())
    n_b = n - n_a
    if n_a == 0 or n_b == 0:
        raise ParameterError(f"both groups {groups} need at least one participant")
    ref = float(_scores(observed[None, :], design, score, n_a, n_b)[0])
    tol = 1e-9 * max(1.0, abs(ref))

    if n_samples is None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise ParameterError(f"limit must be a positive integer, got {limit!r}")
        total = math.comb(n, n_a)
        if total > limit:
            raise ParameterError(
                f"C({n}, {n_a}) = {total} assignments exceed the enumeration limit {limit}; "
                "pass n_samples for a Monte Carlo estimate or raise limit"
            )
        chunks: Iterator[NDArray[np.float64]] = _combination_chunks(n, n_a)
    else:
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ParameterError(f"n_samples must be a positive integer, got {n_samples!r}")
        total = n_samples
        rng = np.random.default_rng(seed)

        def sampled() -> Iterator[NDArray[np.float64]]:
            left = n_samples
            while left > 0:
                m = min(left, _CHUNK)
                keys = rng.random((m, n))
                ranks = np.argsort(keys, axis=1)
                member = np.zeros((m, n))
                np.put_along_axis(member, ranks[:, :n_a], 1.0, axis=1)
                left -= m
                yield member

        chunks = sampled()

    worse = 0
    equal = 0
    for member in chunks:
        s = _scores(member, design, score, n_a, n_b)
        worse += int(np.count_nonzero(s > ref + tol))
        equal += int(np.count_nonzero(np.abs(s - ref) <= tol))
    return 100.0 * (worse + 0.5 * equal) / total


# ------------------------------------------------------------------------ the paper's procedure
@dataclass(frozen=True)
class Balance:
    """The balance of a two-group assignment as Frullo et al. report it (sect. 2.2).

    ``delta_age_y`` and ``delta_arat``: |mean_AAN - mean_ST|; ``sd_age_y`` and ``sd_arat``: the
    sample SD over all participants (ddof 1); ``percentile``: :func:`balance_percentile` with
    ``score="means"`` (the share of all assignments with the same group sizes that are worse
    balanced, ties half; NaN when a group is empty)."""

    n_aan: int
    n_st: int
    mean_age_y: dict[str, float]
    mean_arat: dict[str, float]
    delta_age_y: float
    delta_arat: float
    sd_age_y: float
    sd_arat: float
    percentile: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (NaN as None)."""
        clean = lambda v: None if isinstance(v, float) and math.isnan(v) else v  # noqa: E731
        return {
            "n_aan": self.n_aan,
            "n_st": self.n_st,
            "mean_age_y": {k: clean(v) for k, v in self.mean_age_y.items()},
            "mean_arat": {k: clean(v) for k, v in self.mean_arat.items()},
            "delta_age_y": clean(self.delta_age_y),
            "delta_arat": clean(self.delta_arat),
            "sd_age_y": clean(self.sd_age_y),
            "sd_arat": clean(self.sd_arat),
            "percentile": clean(self.percentile),
        }


def _covariate(name: str, values: Any, n: int | None) -> NDArray[np.float64]:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be numbers, one per participant") from exc
    if arr.ndim != 1 or (n is not None and arr.size != n):
        raise ParameterError(
            f"{name} must give one number per participant ({n}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite (a participant's value is missing)")
    return arr


def assignment_balance(groups: Sequence[str] | pd.Series, age_y: Any, arat: Any) -> Balance:
    """The balance (:class:`Balance`) of an AAN/ST assignment on age and baseline ARAT."""
    labels = np.asarray(list(groups), dtype=object)
    n = labels.size
    age = _covariate("age_y", age_y, n)
    score = _covariate("arat", arat, n)
    unknown = sorted({str(g) for g in labels} - {"AAN", "ST"})
    if unknown:
        raise ParameterError(f"groups must be 'AAN' or 'ST', got {unknown}")
    a, b = labels == "AAN", labels == "ST"
    mean = lambda v, m: float(v[m].mean()) if m.any() else math.nan  # noqa: E731
    sd = lambda v: float(v.std(ddof=1)) if n > 1 else math.nan  # noqa: E731
    percentile = math.nan
    if a.any() and b.any():
        frame = pd.DataFrame({"age_y": age, "arat": score})
        sampled: dict[str, Any] = {}
        if math.comb(n, int(a.sum())) > ENUMERATION_LIMIT:  # from about 24 participants on
            sampled = {"n_samples": BALANCE_SAMPLES, "seed": 0}
        percentile = balance_percentile(
            list(labels), frame, ["age_y", "arat"], groups=("AAN", "ST"), score="means",
            **sampled,
        )  # fmt: skip
    return Balance(
        n_aan=int(a.sum()),
        n_st=int(b.sum()),
        mean_age_y={"AAN": mean(age, a), "ST": mean(age, b)},
        mean_arat={"AAN": mean(score, a), "ST": mean(score, b)},
        delta_age_y=abs(mean(age, a) - mean(age, b)),
        delta_arat=abs(mean(score, a) - mean(score, b)),
        sd_age_y=sd(age),
        sd_arat=sd(score),
        percentile=percentile,
    )


def frullo_assignment(
    codes: Sequence[str],
    age_y: Any,
    arat: Any,
    *,
    first_st: int = 4,
    p_best: float = FRULLO_P_BEST,
    max_size_difference: int | None = FRULLO_MAX_SIZE_DIFFERENCE,
    scales: Mapping[str, float] = FRULLO_SCALES,
    seed: int | np.random.Generator = 0,
) -> tuple[pd.Series, Balance]:
    """Frullo et al.'s assignment (sect. 2.2) of participants in enrolment order.

    ``codes``: the participants' pseudonymous codes (:func:`check_codes`), ``age_y`` and
    ``arat`` (baseline ARAT, as measured at the screening visit) one per participant. The first
    ``first_st`` go to ST (all of them when no more enrol); every later one by
    :func:`minimize_means` on age and ARAT in the paper's units (:data:`FRULLO_SCALES`), with
    :data:`FRULLO_P_BEST` and :data:`FRULLO_MAX_SIZE_DIFFERENCE`. Returns the groups
    ("AAN"/"ST", indexed by code, in enrolment order) and the :class:`Balance` as the paper
    reports it.
    """
    codes = check_codes(list(codes))
    n = len(codes)
    if n == 0:
        raise ParameterError("give at least one participant")
    age = _covariate("age_y", age_y, n)
    score = _covariate("arat", arat, n)
    if isinstance(first_st, bool) or not isinstance(first_st, int | np.integer):
        raise ParameterError(f"first_st must be a whole number, got {first_st!r}")
    if first_st < 0:
        raise ParameterError(f"first_st must be 0 or more, got {first_st}")
    frame = pd.DataFrame({"age_y": age, "arat": score}, index=pd.Index(codes, name="code"))
    groups = minimize_means(
        frame,
        ["age_y", "arat"],
        ("AAN", "ST"),
        scales=scales,
        fixed_start={i: "ST" for i in range(min(int(first_st), n))},
        p_best=p_best,
        max_size_difference=max_size_difference,
        seed=seed,
    )
    return groups, assignment_balance(groups, age, score)
