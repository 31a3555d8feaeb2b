"""Benchmark: 10,000 trial-level learners x 1,000 steps, batch kernel vs plain Python.

Run:  python benchmarks/bench_learners.py  [--learners 10000] [--steps 1000]

The model is the full Emken learner with weakness (eq. 3, 14, 15) under the optimal robot
(eq. 9-10) switched on at step 50, each learner with its own parameters. Three paths run the same
model in the same process, so their ratio is meaningful on a shared, noisy machine:

- batch: ``simulate_trials`` (one compiled call over the cohort axis);
- numpy: a per-step loop vectorized over learners (what one writes without a compiler);
- python: a plain Python loop per learner and step (the baseline), timed on a subset of the
  cohort and reported as learner-steps per second.

Each path is timed keeping the error series (what a cohort study keeps; the headline ratio,
like for like) and the batch and python paths again keeping all four series (error, muscle
force, robot force, strength: 320 MB of results at the default size).

The batch result is checked against both baselines before any figure is printed; the run exits
non-zero when the batch path keeping the error is less than 50x the plain Python baseline.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from asneeded.control.emken import EmkenControllerParams
from asneeded.models.trial_learner import TrialLearnerParams
from asneeded.study.trial_simulation import ROBOT_OFF, ROBOT_ON, simulate_trials, step_impairment

REQUIRED_SPEEDUP = 50.0


def make_cohort(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    learner = TrialLearnerParams(
        f_h=rng.uniform(0.9, 1.0, n),
        g_h=rng.uniform(0.1, 0.5, n),
        k=rng.uniform(0.8, 1.2, n),
        weak=True,
        m=rng.uniform(0.95, 0.99, n),
        s_max=np.ones(n),
    )
    ctl = EmkenControllerParams.optimal(learner.f_h, learner.g_h, learner.k, 0.01)
    return learner, ctl


def python_loop(learner, ctl, imp, sched, idx, keep_all):
    """The same model, one learner and one step at a time, in plain Python floats.

    Keeps the error series, or all four (error, muscle force, robot force, strength).
    """
    out = np.empty((4 if keep_all else 1, len(idx), imp.size))
    imp_l, sched_l = imp.tolist(), sched.tolist()
    for row, n in enumerate(idx):
        f_h, g_h, k = float(learner.f_h[n]), float(learner.g_h[n]), float(learner.k[n])
        m, s_max = float(learner.m[n]), float(learner.s_max[n])
        f_r, g_r, c_r = float(ctl.f_r[n]), float(ctl.g_r[n]), float(ctl.c_r[n])
        u = e_prev = r_mem = e_mem = i_mem = 0.0
        s = s_max
        errs, us, rs, ss = [], [], [], []
        injury = imp_l.index(next(v for v in imp_l if v != 0)) + 1
        for t, i_now in enumerate(imp_l):
            step = t + 1
            if step == injury:
                s = 0.0
            elif step > injury:
                s = m * s + (1 - m) * s_max  # eq. 15
            u = f_h * u - g_h * e_prev  # eq. 3
            u = min(u, s)  # eq. 14
            if sched_l[t] == ROBOT_ON:
                r = f_r * r_mem - g_r * k * e_mem + c_r * (f_h * i_mem - i_now)  # eq. 9
                r_mem = r
            else:
                r = r_mem = 0.0
            e = (u + r + i_now) / k
            e_mem, i_mem, e_prev = e, i_now, e
            errs.append(e)
            if keep_all:
                us.append(u)
                rs.append(r)
                ss.append(s)
        out[:, row] = (errs, us, rs, ss) if keep_all else (errs,)
    return out


def numpy_loop(learner, ctl, imp, sched, injury):
    n, steps = learner.n, imp.size
    u, e_prev, r_mem, e_mem, i_mem = (np.zeros(n) for _ in range(5))
    s = learner.s_max.copy()
    out = np.empty((n, steps))
    for t in range(steps):
        step = t + 1
        if step == injury:
            s[:] = 0.0
        elif step > injury:
            s = learner.m * s + (1 - learner.m) * learner.s_max  # eq. 15
        u = np.minimum(learner.f_h * u - learner.g_h * e_prev, s)  # eq. 3, 14
        if sched[t] == ROBOT_ON:
            r = ctl.f_r * r_mem - ctl.g_r * ctl.k * e_mem + ctl.c_r * (ctl.f_h * i_mem - imp[t])
            r_mem = r
        else:
            r = np.zeros(n)
            r_mem = r
        e = (u + r + imp[t]) / learner.k
        e_mem, i_mem, e_prev = e, np.full(n, imp[t]), e
        out[:, t] = e
    return out


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--learners", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=1_000)
    ap.add_argument(
        "--python-learners",
        type=int,
        default=200,
        help="learners timed in the plain Python baseline (default 200)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    learner, ctl = make_cohort(args.learners)
    imp = step_impairment(args.steps, 25, -1.0)
    sched = np.where(np.arange(1, args.steps + 1) >= 50, ROBOT_ON, ROBOT_OFF).astype(np.int8)
    simulate_trials(
        learner.learner(0), imp[:60], ctl.__class__.optimal(1.0, 0.3, 1.0), sched[:60]
    )  # compile (or load the cache) before timing

    work = args.learners * args.steps
    t_batch, batch = best_of(lambda: simulate_trials(learner, imp, ctl, sched), args.repeats)
    t_err, _ = best_of(
        lambda: simulate_trials(learner, imp, ctl, sched, record=("error",)), args.repeats
    )
    t_numpy, numpy_err = best_of(lambda: numpy_loop(learner, ctl, imp, sched, 25), args.repeats)
    idx = np.linspace(0, args.learners - 1, min(args.python_learners, args.learners)).astype(int)
    t_py, _ = best_of(lambda: python_loop(learner, ctl, imp, sched, idx, False), args.repeats)
    t_py4, py_out = best_of(lambda: python_loop(learner, ctl, imp, sched, idx, True), args.repeats)

    for got, name in zip(py_out, ("error", "muscle_force", "robot_force", "strength"), strict=True):
        np.testing.assert_allclose(getattr(batch, name)[idx], got, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(batch.error, numpy_err, rtol=1e-9, atol=1e-12)
    del batch  # free the 320 MB before the figures are printed

    py_work = len(idx) * args.steps
    rate_py, rate_py4 = py_work / t_py, py_work / t_py4
    print(
        f"learners x steps: {args.learners:,} x {args.steps:,} (python baseline: {len(idx)} "
        "learners, scaled)"
    )
    print(f"{'path':<34}{'seconds':>9}{'learner-steps/s':>17}{'x python':>10}")
    rows = (
        ("error kept:", None, None, None),
        ("  batch (compiled kernel)", t_err, work / t_err, rate_py),
        ("  numpy per-step loop", t_numpy, work / t_numpy, rate_py),
        ("  plain python (baseline)", work / rate_py, rate_py, rate_py),
        ("all four series kept (320 MB):", None, None, None),
        ("  batch (compiled kernel)", t_batch, work / t_batch, rate_py4),
        ("  plain python (baseline)", work / rate_py4, rate_py4, rate_py4),
    )
    for name, secs, rate, base in rows:
        if secs is None:
            print(name)
        else:
            print(f"{name:<34}{secs:>9.3f}{rate:>17,.0f}{rate / base:>10.1f}")
    speedup = (work / t_err) / rate_py  # like for like: both keep the error series
    speedup4 = (work / t_batch) / rate_py4
    verdict = "PASS" if speedup >= REQUIRED_SPEEDUP else "FAIL"
    print(
        f"batch speed-up over plain python, error kept: {speedup:.0f}x "
        f"(required >= {REQUIRED_SPEEDUP:.0f}x): {verdict}"
    )
    print(
        f"batch speed-up over plain python, all four series kept: {speedup4:.0f}x "
        "(fresh memory for 320 MB of results costs much of it on this machine)"
    )
    return 0 if speedup >= REQUIRED_SPEEDUP else 1


if __name__ == "__main__":
    sys.exit(main())
