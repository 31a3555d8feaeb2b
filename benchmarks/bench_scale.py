"""The same batch of replications in this process, on a LocalCluster of 1 worker and of 2 workers.

Each mode runs the batch through the study's own path (:func:`asneeded.study.scale.run_tasks`:
tasks submitted, results stored by the one writer into a store of its own); what is timed is the
batch, from the first submission to the last stored result. The cluster's start and its warm-up
(one tiny replication per worker, :func:`asneeded.study.scale._warm_up`) are reported beside
it, not in it: a study pays them once, however many replications it has. The three runs must
give the same results to the bit (the check is part of the benchmark).

Targets (issue 15): 2 workers at least 1.7x one worker; the Dask overhead (1 worker against this
process) at most 10 %. Exits 1 when one is missed.

    python benchmarks/bench_scale.py [--replications 12]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from asneeded.store import Store
from asneeded.study.power import POWER_DESIGN, power_spec, power_tasks
from asneeded.study.replication import run_replication
from asneeded.study.scale import Executor, run_tasks

SPEEDUP_TARGET = 1.7
OVERHEAD_TARGET = 0.10


def _batch(replications: int) -> dict:
    return power_tasks(power_spec(replace(POWER_DESIGN, seed=100), [4], replications,
                                  first_seed=100))  # fmt: skip


def _run(workers: int, tasks: dict, folder: Path) -> tuple[float, float, dict]:
    started = time.perf_counter()
    with Executor(workers=workers) as ex, Store(folder / f"w{workers}.db") as store:
        ready = time.perf_counter()
        study = store.create_study("power", {"bench": workers})
        t0 = time.perf_counter()
        run_tasks(store, study, tasks, run_replication, ex)
        batch = time.perf_counter() - t0
        results = store.study_results(study)
    for r in results.values():
        r.pop("elapsed_s")
    return ready - started, batch, results


def _plain_processes(tasks: dict, n: int) -> float:
    """The machine's own ceiling: the batch on ``n`` plain worker processes (no Dask), timed
    after each has warmed up as a Dask worker does."""
    import multiprocessing as mp

    from asneeded.study.scale import _warm_up

    with mp.get_context("spawn").Pool(n, initializer=_warm_up) as pool:
        pool.map(_sleep, range(n))  # every process started and warmed up
        t0 = time.perf_counter()
        list(pool.imap_unordered(_star, list(tasks.values())))
        return time.perf_counter() - t0


def _sleep(_: int) -> None:
    time.sleep(0.5)


def _star(args: tuple) -> dict:
    return run_replication(*args)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replications", type=int, default=12, help="replications in the batch")
    args = ap.parse_args()
    tasks = _batch(args.replications)
    d = POWER_DESIGN
    print(f"batch: {len(tasks)} replications of {d.sessions} sessions x {d.minutes:g} min "
          f"({', '.join(d.dofs)}), 8 patients each")  # fmt: skip
    figures = {}
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        for label, workers in (("in-process", 0), ("1 worker", 1), ("2 workers", 2)):
            start, batch, results = _run(workers, tasks, Path(tmp))
            figures[label] = (start, batch, results)
            print(f"{label:>11}: batch {batch:7.1f} s   (start and warm-up {start:5.1f} s)",
                  flush=True)  # fmt: skip
    t_plain = _plain_processes(tasks, 2)
    print(f"2 plain processes (no Dask): batch {t_plain:7.1f} s", flush=True)
    ref = figures["in-process"][2]
    same = all(figures[k][2] == ref for k in figures)
    t_in, t_1, t_2 = (figures[k][1] for k in ("in-process", "1 worker", "2 workers"))
    speedup = t_1 / t_2
    overhead = t_1 / t_in - 1.0
    ok_speed, ok_over = speedup >= SPEEDUP_TARGET, overhead <= OVERHEAD_TARGET
    print(f"results identical in the three modes: {'yes' if same else 'NO'}")
    print(f"2 workers vs 1 worker: {speedup:.2f}x (target >= {SPEEDUP_TARGET}x: "
          f"{'met' if ok_speed else 'MISSED'})")  # fmt: skip
    print(f"this machine's ceiling, 2 plain processes vs this process: "
          f"{t_in / t_plain:.2f}x (2 Dask workers reach {t_plain / t_2:.0%} of it)")  # fmt: skip
    print(f"Dask overhead, 1 worker vs in-process: {100 * overhead:+.1f} % (target <= "
          f"{100 * OVERHEAD_TARGET:.0f} %: {'met' if ok_over else 'MISSED'})")  # fmt: skip
    return 0 if (ok_speed and ok_over and same) else 1


if __name__ == "__main__":
    sys.exit(main())
