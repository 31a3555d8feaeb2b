"""``asneeded study assign`` end to end."""

from __future__ import annotations

import itertools
import json
import os

import numpy as np
import pytest

from clitools import run_cli


def test_assign_by_minimization_from_a_csv(tmp_path):
    rng = np.random.default_rng(1)
    lines = ["code,age,arat"] + [
        f"sub-{i + 1:04d},{int(rng.integers(20, 70))},{int(rng.integers(5, 50))}" for i in range(12)
    ]
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    env = dict(os.environ)
    args = ["study", "assign", str(tmp_path / "p.csv"), "--factors", "age,arat"]
    bins = ["--bins", "age=40,55", "--bins", "arat=20,35"]
    proc = run_cli(*args, *bins, "--fixed-start", "ST,ST,ST,ST", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    groups = list(out["assignment"].values())
    assert groups[:4] == ["ST"] * 4  # the paper's fixed start
    assert set(groups) == {"AAN", "ST"} and len(groups) == 12
    assert out["better_than_pct"] == pytest.approx(_percentile_by_hand(lines, groups), abs=1e-9)
    assert out["imbalance"] == _imbalance_by_hand(lines, groups)
    again = json.loads(
        run_cli(*args, *bins, "--fixed-start", "ST,ST,ST,ST", "--json", env=env).stdout
    )
    assert again == out  # seeded
    bad = run_cli(*args, env=env)  # numeric factors without levels
    assert bad.returncode == 2 and "--bins age=" in bad.stderr


AGE_EDGES, ARAT_EDGES = (40, 55), (20, 35)  # the --bins above


def _levels(lines: list[str]) -> list[tuple[str, ...]]:
    """Each participant's two levels, binned by hand: (-inf, e0), [e0, e1), [e1, inf)."""
    out = []
    for line in lines[1:]:
        _, age, arat = line.split(",")
        out.append(
            (
                f"age{sum(int(age) >= e for e in AGE_EDGES)}",
                f"arat{sum(int(arat) >= e for e in ARAT_EDGES)}",
            )
        )
    return out


def _imbalance_by_hand(lines: list[str], groups: list[str]) -> float:
    """Per level, |participants in AAN - participants in ST|, summed over the levels."""
    diff: dict[str, int] = {}
    for levels, group in zip(_levels(lines), groups, strict=True):
        for level in levels:
            diff[level] = diff.get(level, 0) + (1 if group == "AAN" else -1)
    return float(sum(abs(d) for d in diff.values()))


def _percentile_by_hand(lines: list[str], groups: list[str]) -> float:
    """The paper's post-hoc check, counted over every one of the C(12, n_AAN) assignments with
    the same group sizes: the share less balanced, ties counting half."""
    n, n_aan = len(groups), groups.count("AAN")
    mine = _imbalance_by_hand(lines, groups)
    worse = ties = total = 0
    for members in itertools.combinations(range(n), n_aan):
        other = ["AAN" if i in members else "ST" for i in range(n)]
        score = _imbalance_by_hand(lines, other)
        worse += score > mine
        ties += score == mine
        total += 1
    return 100.0 * (worse + ties / 2) / total
