"""Where a study's tasks run: in this process, or on Dask distributed (docs/scale.md).

A study (a power analysis, a parameter sweep) is a set of independent tasks, each one replication
of a virtual trial (:func:`~asneeded.study.replication.run_replication`: a few seconds to minutes;
measured in benchmarks/bench_scale.py, a replication is large enough that Dask's per-task cost is
lost in it, and small enough to balance two to hundreds of workers). :class:`Executor` runs them:

- ``workers=0``: one after the other in this process (no Dask; the reference run);
- otherwise on ``dask.distributed``: a :class:`~distributed.LocalCluster` of ``workers`` worker
  processes on this machine, one thread each, bound to 127.0.0.1 (default), or with
  ``scheduler="tcp://HOST:PORT"`` an existing cluster. Both go through the same
  :class:`~distributed.Client` code; only where the cluster comes from differs.

**One writer.** Workers never touch the study's store: a task returns its result (and, when the
study keeps its sessions, its trial as a bundle) to the client, which stores it with
:meth:`Store.record_study_result` in one transaction under the task's key. The key is unique in
the store, so a task that ran twice (its worker died after finishing it, the scheduler ran it
again) is stored once; a task whose worker died before it finished is rerun by the scheduler.
So the store holds exactly one copy of every session whatever dies, and a study that was
stopped (Ctrl-C, SIGTERM, a killed client) continues with the tasks that have no stored result.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from asneeded._validation import ParameterError
from asneeded.session.errors import SessionAbortedError, StopRequest, stopped
from asneeded.store import Store

__all__ = ["Executor", "StudyError", "run_tasks"]

#: Told the progress after each stored task: ``on_progress(done, total, workers)``.
Progress = Callable[[int, int, int], None]


class StudyError(RuntimeError):
    """A study's task failed (its message names the task), or the cluster could not be used."""


def _dashboard_available() -> bool:
    return importlib.util.find_spec("bokeh") is not None


def _warm_up() -> int:
    """Import the simulation and analysis and load their compiled kernels: one tiny replication
    (2 patients, 1 session of 10 min, the elbow; about 2 s), run once on every worker before
    the study's tasks, so that none of them pays it (measured: the first task of a fresh worker
    took 13 s instead of 5)."""
    from asneeded.study.frullo_trial import TrialDesign
    from asneeded.study.replication import run_replication

    tiny = TrialDesign(patients=2, sessions=1, minutes=10.0, dofs=("elbow",), first_st=1)
    run_replication(tiny.to_dict())
    return os.getpid()


class _IgnoreSigint(WorkerPlugin):
    """A worker plugin: the local cluster's workers ignore SIGINT. Ctrl-C at a terminal reaches
    every process of its group; the client handles it (it stops the study and closes the cluster)
    and a worker must not die of it with a traceback on the operator's terminal. Applied by Dask
    to every worker, also to one a nanny restarts after a crash."""

    name = "asneeded-ignore-sigint"

    def setup(self, worker: Any) -> None:
        with contextlib.suppress(ValueError):  # only the main thread may set it
            signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _sigint_ignored() -> Any:
    """SIGINT ignored while the local cluster spawns its workers: an ignored signal stays ignored
    across exec, and Python keeps it so, so a worker is safe from Ctrl-C from its first line."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class Executor:
    """Runs a study's tasks: in this process (``workers=0``) or on Dask (see the module).

    Args:
        scheduler: address of an existing Dask scheduler (``tcp://HOST:PORT``), or None.
        workers: worker processes of the local cluster (default: this machine's cores); 0 runs
            in this process. Ignored with ``scheduler`` (the cluster has its own).
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
            raise ParameterError(
                f"the scheduler is an address like tcp://127.0.0.1:8786, got {scheduler!r}"
            )
        if workers is not None and (
            isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers <= 512
        ):
            raise ParameterError(f"workers must be a whole number from 0 to 512, got {workers!r}")
        self.scheduler = scheduler
        self.workers = (os.cpu_count() or 1) if workers is None else workers
        self._cluster: Any = None
        self._client: Any = None

    @property
    def in_process(self) -> bool:
        return self.scheduler is None and self.workers == 0

    def __enter__(self) -> Executor:
        if self.in_process:
            _warm_up()
            return self
        from distributed import Client, LocalCluster

        logging.getLogger("distributed").setLevel(logging.ERROR)
        try:
            if self.scheduler is None:
                import dask

                # one task per worker at a time (the default 1.1 sends a one-thread worker a
                # second task while it runs the first; at a study's end one worker then held two
                # long tasks while the other idled: 2 workers gave 1.5x instead of 1.7x)
                dask.config.set({"distributed.scheduler.worker-saturation": 1.0})
                with _sigint_ignored():
                    self._cluster = LocalCluster(
                        n_workers=self.workers, threads_per_worker=1, processes=True,
                        host="127.0.0.1",
                        dashboard_address="127.0.0.1:0",  # a free port: never a clash warning
                        silence_logs=logging.ERROR,
                    )  # fmt: skip
                self._client = Client(self._cluster)
                self._client.register_plugin(_IgnoreSigint())
            else:
                self._client = Client(self.scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            self.__exit__()
            where = self.scheduler or "a local cluster"
            raise StudyError(f"cannot reach the Dask scheduler at {where}: {exc}") from None
        try:
            self._client.run(_warm_up)
        except Exception as exc:  # a worker without asneeded: say so before any task runs
            self.__exit__()
            raise StudyError(
                f"the cluster's workers cannot run asneeded ({type(exc).__name__}: {exc}); "
                "install the same asneeded on every worker (docs/scale.md)"
            ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        for thing in (self._client, self._cluster):
            if thing is not None:
                with contextlib.suppress(Exception):  # closing a cluster that is already gone
                    thing.close()
        self._client = self._cluster = None

    def n_workers(self) -> int:
        """Workers of the cluster now (1 in this process)."""
        if self._client is None:
            return 1
        return len(self._client.scheduler_info().get("workers", {}))

    @property
    def dashboard_link(self) -> str | None:
        """The Dask dashboard's address, when the cluster serves one."""
        if self._client is None:
            return None
        if self._cluster is not None and not _dashboard_available():
            return None
        try:
            link = self._client.dashboard_link
        except Exception:
            return None
        return link or None

    def run(
        self,
        fn: Callable[..., Any],
        tasks: Mapping[str, tuple[Any, ...]],
        on_result: Callable[[str, Any], None],
        stop: StopRequest | None = None,
        on_wait: Callable[[], None] | None = None,
    ) -> None:
        """Run ``fn(*args)`` for every ``key: args`` of ``tasks``; tell ``on_result(key, value)``
        in this thread as each finishes (in any order). A stop (``stop`` set) ends it with
        SessionAbortedError: in this process after the task in progress, on Dask at once (the
        running tasks are cancelled). A task that raises ends it with :class:`StudyError`."""
        if self._client is None:
            for key, args in tasks.items():
                if stop is not None and stop.is_set():
                    raise stopped(stop)
                try:
                    value = fn(*args)
                except SessionAbortedError:
                    raise
                except Exception as exc:
                    raise StudyError(f"task {key} failed: {type(exc).__name__}: {exc}") from exc
                on_result(key, value)
            return
        run_id = uuid.uuid4().hex[:8]
        futures = {
            self._client.submit(fn, *args, key=f"asneeded-{run_id}-{key}", pure=False): key
            for key, args in tasks.items()
        }
        pending = set(futures)
        try:
            while pending:
                done = {f for f in pending if f.done()}  # the client's view: no round trip
                pending -= done
                if not done:
                    time.sleep(0.1)
                if on_wait is not None:
                    on_wait()
                for f in done:
                    key = futures.pop(f)
                    if f.status != "finished":
                        exc = f.exception()
                        raise StudyError(f"task {key} failed: {type(exc).__name__}: {exc}")
                    on_result(key, f.result())
                    f.release()
                if stop is not None and stop.is_set():
                    raise stopped(stop)
        finally:
            if pending:
                self._client.cancel(list(pending), force=True)


def run_tasks(
    store: Store,
    study_id: int,
    tasks: Mapping[str, tuple[Any, ...]],
    fn: Callable[..., Any],
    executor: Executor,
    *,
    on_progress: Progress | None = None,
    stop: StopRequest | None = None,
) -> None:
    """Run the study's tasks that have no stored result yet and store each result as it comes
    (``fn`` returns ``{"result": ..., "bundle": ...}``). The study's status ends "completed",
    "stopped" (a stop: SessionAbortedError is raised on) or "failed" (StudyError raised on)."""
    done = set(store.study_results(study_id))
    todo = {k: v for k, v in tasks.items() if k not in done}
    total = len(tasks)
    count = [len(tasks) - len(todo)]
    lock = threading.Lock()
    last = [0.0]

    def tell() -> None:
        if on_progress is not None:
            on_progress(count[0], total, executor.n_workers())

    def on_result(key: str, value: Any) -> None:
        with lock:
            if store.record_study_result(study_id, key, value["result"], value.get("bundle")):
                count[0] += 1
        tell()
        last[0] = time.monotonic()

    def on_wait() -> None:
        if time.monotonic() - last[0] > 1.0:  # the worker count may change: say so each second
            last[0] = time.monotonic()
            tell()

    store.update_study(study_id, "running")
    tell()
    try:
        executor.run(fn, todo, on_result, stop=stop, on_wait=on_wait)
    except (SessionAbortedError, KeyboardInterrupt):
        store.update_study(study_id, "stopped")
        raise
    except BaseException:
        store.update_study(study_id, "failed")
        raise
    store.update_study(study_id, "completed")
