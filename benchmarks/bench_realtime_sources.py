"""Benchmark: where the host's late ticks come from (docs/firmware.md, "The host's real-time path").

Run:  python benchmarks/bench_realtime_sources.py  [--seconds 20] [--rate-hz 1000]

The bare tick loop of bench_realtime.py (a thread at the tick loop's priority that waits for each
deadline t0 + k·dt) runs once alone and once beside each of the disturbances a real session
brings, one at a time, in the same run; each row is printed with its p99 and p99.9 lateness and
missed deadlines as ratios of the undisturbed loop's:

- gc: the tick allocates what a runner tick allocates (a few small numpy arrays, some in
  reference cycles) with the cycle collector on, as it would be without run_movement's
  gc.disable();
- gil-reader: a second Python thread that decodes one SAMPLE frame every tick (the serial
  reader's work), at the link's priority;
- gil-hog: a second Python thread that runs pure Python without pause, with the interpreter's
  default switch interval (5 ms) and then with the runner's (0.2 ms);
- serial: a real SerialDevice reading the posix firmware streaming at the rate (the whole read
  path: poll, read, decode, the reader thread's lock), with no commands;
- cpu-other: one CPU-bound process pinned to the last core;
- cpu-all: one CPU-bound process per core (the tick thread's core too).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np

from asneeded._priority import LINK_PRIORITY, try_realtime_priority
from asneeded.devices.protocol import FrameReader, Message, MsgType, encode
from asneeded.session.realtime import GIL_SWITCH_S

sys.path.insert(0, os.path.dirname(__file__))
from bench_realtime import bare_loop, firmware_device  # the loop; the posix firmware on a pty

#: Ratios are taken to the undisturbed lateness or this, whichever is larger, µs.
FLOOR_US = 1.0


def tick_loop(seconds: float, rate_hz: float, work: Callable[[], None] | None = None) -> dict:
    """The bare loop, optionally doing ``work`` each tick; its timing summary."""
    return bare_loop(seconds, rate_hz, work).summary()


def _allocating_tick() -> Callable[[], None]:
    keep: list = []

    def work() -> None:  # a runner tick's garbage: small arrays, a few in cycles
        a = np.zeros(1)
        b = {"pos": a, "vel": np.ones(1)}
        b["self"] = b
        keep.append(b)
        if len(keep) > 50:
            keep.clear()

    return work


@contextlib.contextmanager
def python_thread(body: Callable[[threading.Event], None]) -> Iterator[None]:
    stop = threading.Event()
    thread = threading.Thread(target=body, args=(stop,), daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _reader(rate_hz: float) -> Callable[[threading.Event], None]:
    frame = encode(
        Message(MsgType.SAMPLE, 1, 1000, {"ack_seq": 0, "status": 12, "position_rad": [0.5],
                                          "velocity_rad_s": [0.1], "torque_nm": [0.2]})
    )  # fmt: skip

    def body(stop: threading.Event) -> None:
        try_realtime_priority(LINK_PRIORITY)
        reader = FrameReader()
        while not stop.is_set():
            reader.feed(frame)
            time.sleep(1.0 / rate_hz)

    return body


def _hog(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(1000):
            x += i * i


@contextlib.contextmanager
def cpu_processes(cores: list[int]) -> Iterator[None]:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            preexec_fn=(lambda c=c: os.sched_setaffinity(0, {c})),
        )
        for c in cores
    ]
    try:
        time.sleep(0.5)
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


@contextlib.contextmanager
def switch_interval(seconds: float) -> Iterator[None]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


@contextlib.contextmanager
def gc_enabled(on: bool) -> Iterator[None]:
    was = gc.isenabled()
    (gc.enable if on else gc.disable)()
    try:
        yield
    finally:
        (gc.enable if was else gc.disable)()


@contextlib.contextmanager
def streaming_firmware(rate_hz: float) -> Iterator[None]:
    with firmware_device(rate_hz):
        yield


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="per row (default 20 s)")
    parser.add_argument("--rate-hz", type=float, default=1000.0)
    args = parser.parse_args(argv)
    s, hz = args.seconds, args.rate_hz
    cores = sorted(os.sched_getaffinity(0))
    rows: list[tuple[str, Callable[[], dict]]] = [
        ("bare", lambda: tick_loop(s, hz)),
        ("gc off", lambda: _with(gc_enabled(False), lambda: tick_loop(s, hz, _allocating_tick()))),
        ("gc on", lambda: _with(gc_enabled(True), lambda: tick_loop(s, hz, _allocating_tick()))),
        ("gil-reader", lambda: _with(python_thread(_reader(hz)), lambda: tick_loop(s, hz))),
        ("gil-hog 5ms", lambda: _with(switch_interval(0.005), lambda: _with(
            python_thread(_hog), lambda: tick_loop(s, hz)))),
        ("gil-hog 0.2ms", lambda: _with(switch_interval(GIL_SWITCH_S), lambda: _with(
            python_thread(_hog), lambda: tick_loop(s, hz)))),
        ("serial", lambda: _with(streaming_firmware(hz), lambda: tick_loop(s, hz))),
        ("cpu-other", lambda: _with(cpu_processes(cores[-1:]), lambda: tick_loop(s, hz))),
        ("cpu-all", lambda: _with(cpu_processes(cores), lambda: tick_loop(s, hz))),
    ]  # fmt: skip
    results = {name: run() for name, run in rows}
    base = results["bare"]
    print(
        f"bare tick loop at {hz:.0f} Hz, {s:.0f} s per row; lateness in µs, and as a ratio to the"
        f" undisturbed loop's (floored at {FLOOR_US:g} µs: the undisturbed p99 is often 0)"
    )
    for name, r in results.items():
        us = {q: 1e3 * r[f"lateness_{q}_ms"] for q in ("p99", "p99_9", "max")}
        ratio = {q: us[q] / max(1e3 * base[f"lateness_{q}_ms"], FLOOR_US) for q in ("p99", "p99_9")}
        print(
            f"{name:>14}: p99 {us['p99']:8.1f} µs ({ratio['p99']:7.1f}x)  p99.9 {us['p99_9']:8.1f}"
            f" µs ({ratio['p99_9']:7.1f}x)  max {us['max']:8.1f} µs  missed"
            f" {100 * r['missed_rate']:.3f} %"
        )
    return 0 if all(math.isfinite(r["lateness_p99_ms"]) for r in results.values()) else 1


def _with(cm: contextlib.AbstractContextManager, run: Callable[[], dict]) -> dict:
    with cm:
        return run()


if __name__ == "__main__":
    sys.exit(main())
