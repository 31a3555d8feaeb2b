"""Identification at the paper's noise: bias, spread and 95 % interval coverage, OLS vs IV.

Run:  python benchmarks/bench_identification.py  [--seeds 300] [--noise CM] [--lags 5] [--json]

Each seed runs the baseline experiment of Emken, Bobrow & Reinkensmeyer (sect. VI) on the
default virtual walker (``VirtualWalker()``: its parameters and its measurement noise, which is
chosen to give the paper's R^2 of 0.68) with that seed's catch trials and noise, and fits it by
both estimators of ``identify_learner``. For each estimator and parameter it prints the true
value, the mean bias with its standard error (SD / sqrt(seeds)), the spread (SD over seeds) and
the coverage of the 95 % intervals, with the binomial band a correct interval would fall in
(95 % +- 1.96 sqrt(0.95 0.05 / seeds)). The target coverage is 90-98 %.

It exits non-zero when the IV estimator's coverage of any parameter leaves 90-98 %.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from asneeded.analysis.identification import DEFAULT_LAGS, identify_learner
from asneeded.study.emken_experiment import (
    ExperimentConfig,
    VirtualWalker,
    baseline_protocol,
    measured_heights,
)
from asneeded.study.trial_simulation import simulate_trials

PARAMS = ("f_h", "g_h", "k", "x_d")
LABELS = {"f_h": "f_H", "g_h": "g_H (N/cm)", "k": "K (N/cm)", "x_d": "x_d (cm)"}
COVERAGE_TARGET = (0.90, 0.98)


def run(seeds: int, noise_cm: float | None, lags: int) -> dict:
    walker = VirtualWalker() if noise_cm is None else VirtualWalker(measurement_noise_cm=noise_cm)
    true = {"f_h": walker.f_h, "g_h": walker.g_h, "k": walker.k, "x_d": walker.x_d}
    est = {m: {p: [] for p in PARAMS} for m in ("ols", "iv")}
    hit = {m: {p: [] for p in PARAMS} for m in ("ols", "iv")}
    r2 = []
    for seed in range(seeds):
        cfg = ExperimentConfig(subject=walker, seed=seed)
        rng = np.random.default_rng(seed)
        force = baseline_protocol(cfg, rng)
        sim = simulate_trials(walker.params(), force)
        height = measured_heights(walker, sim.error[0], rng)
        for method in ("ols", "iv"):
            fit = identify_learner(force, height, method=method, lags=lags)
            for p in PARAMS:
                value = getattr(fit, p)
                low, high = getattr(fit, f"{p}_ci95")
                est[method][p].append(value)
                hit[method][p].append(low <= true[p] <= high)
            if method == "ols":
                r2.append(fit.r2)
    out = {
        "seeds": seeds,
        "noise_cm": walker.measurement_noise_cm,
        "lags": lags,
        "r2_ols_mean": float(np.mean(r2)),
        "r2_ols_sd": float(np.std(r2, ddof=1)),
        "true": true,
        "methods": {},
    }
    for method in ("ols", "iv"):
        rows = {}
        for p in PARAMS:
            values = np.asarray(est[method][p])
            sd = float(np.std(values, ddof=1))
            rows[p] = {
                "true": true[p],
                "mean": float(values.mean()),
                "bias": float(values.mean() - true[p]),
                "bias_se": sd / np.sqrt(seeds),
                "sd": sd,
                "coverage95": float(np.mean(hit[method][p])),
            }
        out["methods"][method] = rows
    return out


def print_table(out: dict) -> None:
    seeds = out["seeds"]
    band = 1.96 * np.sqrt(0.95 * 0.05 / seeds)
    print(
        f"{seeds} seeds, measurement noise {out['noise_cm']:.3g} cm, OLS R² "
        f"{out['r2_ols_mean']:.3f} ± {out['r2_ols_sd']:.3f} (paper: 0.68), IV lags {out['lags']}"
    )
    print(f"a correct 95 % interval covers 95 % ± {100 * band:.1f} % at {seeds} seeds")
    header = f"{'method':6} {'parameter':11} {'true':>7} {'mean':>8} {'bias':>8} {'± se':>7}"
    header += f" {'bias/se':>8} {'SD':>7} {'coverage':>9}"
    print(header)
    for method, rows in out["methods"].items():
        for p, r in rows.items():
            print(
                f"{method:6} {LABELS[p]:11} {r['true']:7.3f} {r['mean']:8.4f} {r['bias']:+8.4f}"
                f" {r['bias_se']:7.4f} {r['bias'] / r['bias_se']:+8.1f} {r['sd']:7.4f}"
                f" {100 * r['coverage95']:8.1f}%"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=300, help="number of seeds (default 300)")
    parser.add_argument(
        "--noise", type=float, default=None, help="measurement noise SD in cm (default: walker's)"
    )
    parser.add_argument("--lags", type=int, default=DEFAULT_LAGS, help="IV instrument lags")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if args.seeds < 2:
        parser.error("--seeds must be at least 2")
    start = time.perf_counter()
    out = run(args.seeds, args.noise, args.lags)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print_table(out)
        print(f"({time.perf_counter() - start:.1f} s)")
    low, high = COVERAGE_TARGET
    bad = [p for p, r in out["methods"]["iv"].items() if not low <= r["coverage95"] <= high]
    if bad:
        print(f"IV coverage outside {low:.0%}-{high:.0%} for {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
