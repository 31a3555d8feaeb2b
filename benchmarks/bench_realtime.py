"""Benchmark: the real-time runner at 1 kHz against the emulator and against the reference
firmware, beside a bare timekeeping loop, on a quiet machine and with one CPU-bound process.

Run:  python benchmarks/bench_realtime.py  [--seconds 60] [--rate-hz 1000]
                                           [--conditions quiet,loaded]

For each condition ("quiet"; "loaded": one process spinning a CPU-bound loop, pinned to the
last core), three loops run one after the other in this process, for the same time:

- bare: a thread that does nothing but wait for each deadline ``t0 + k·dt`` (the runner's own
  ``sleep_until``) at the runner's priority: the baseline of what this machine's scheduler allows;
- emulator: :class:`RealtimeRunner` driving the Python emulator (its own process, real time, a
  virtual isci-moderate elbow) through :class:`SerialDevice` and a pseudo-terminal, with the AAN
  controller and the safety supervisor, movement after movement;
- firmware: the same runner against the reference firmware's ``posix`` board (firmware/, built
  with CMake when missing): the C device loop with its joint plant, on a pseudo-terminal.

Printed: tick lateness (p50, p99, p99.9, max) and the missed-deadline rate (ticks starting more
than one period late) of each loop, each runner's p99.9 as a ratio of the bare loop's in the same
condition, watchdog trips (the host supervisor's and the device's own), and the command round
trip host -> device -> host (a command's send to the first sample that reports it applied;
p50, p99). Targets, per runner and condition: p99.9 at most 1.5x the bare loop's, missed
deadlines no more than the bare loop's, no watchdog trip, round trip p99 at most 2 ms. It exits
1 when a target is missed (all figures are printed first).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from asneeded._priority import TICK_PRIORITY, try_realtime_priority
from asneeded.control.base import Observation, TrialSpec
from asneeded.control.pehlivan_aan import AANController, AANParams
from asneeded.devices.connect import emulator_device
from asneeded.devices.serial_device import SerialConfig, SerialDevice
from asneeded.session.realtime import (
    RealtimeConfig,
    RealtimeRunner,
    TickTiming,
    sleep_until,
    warm_up_supervisor,
)
from asneeded.session.supervisor import FaultCause, SafetySupervisor, SupervisorLimits

DEG = math.pi / 180
ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_BUILD = ROOT / "firmware" / "build" / "posix"
FIRMWARE_BIN = FIRMWARE_BUILD / "asneeded-fw-posix"
HOST_TIMEOUT_S = 0.1
TARGET_P99_9_RATIO = 1.5
TARGET_ROUND_TRIP_P99_MS = 2.0


def bare_loop(seconds: float, rate_hz: float, work: Callable[[], None] | None = None) -> TickTiming:
    """Keep time and nothing else (or ``work`` each tick), on a thread of its own at the tick
    loop's priority."""
    dt = 1.0 / rate_hz
    timing = TickTiming(dt)
    spin = RealtimeConfig().spin_s

    def loop() -> None:
        try_realtime_priority(TICK_PRIORITY)
        t0 = time.perf_counter() + dt
        for k in range(round(seconds * rate_hz)):
            deadline = t0 + k * dt
            timing.tick(deadline, sleep_until(deadline, spin))
            if work is not None:
                work()

    worker = threading.Thread(target=loop, name="bare-loop")
    worker.start()
    worker.join()
    return timing


def build_firmware() -> Path:
    """The posix firmware, built (CMake, warnings as errors) when missing."""
    if not FIRMWARE_BIN.exists():
        for cmd in (
            ["cmake", "-S", str(ROOT / "firmware"), "-B", str(FIRMWARE_BUILD)],
            ["cmake", "--build", str(FIRMWARE_BUILD), "-j", "2"],
        ):
            subprocess.run(cmd, check=True, capture_output=True)
    return FIRMWARE_BIN


@contextlib.contextmanager
def firmware_device(rate_hz: float) -> Iterator[SerialDevice]:
    """The posix firmware (its own process, an elbow with its plant) and a SerialDevice on it."""
    proc = subprocess.Popen(
        [str(build_firmware()), "--dof", "elbow", "--rate-hz", f"{rate_hz:g}",
         "--host-timeout-s", f"{HOST_TIMEOUT_S:g}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("port: "):
            raise RuntimeError(f"the firmware printed {line!r}, not its port")
        port = line.removeprefix("port: ").strip()
        with SerialDevice(SerialConfig(port, host_timeout_s=HOST_TIMEOUT_S)) as dev:
            yield dev
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def emulator(rate_hz: float) -> contextlib.AbstractContextManager[SerialDevice]:
    return emulator_device(
        "elbow", "isci-moderate", 0, rate_hz=rate_hz, host_timeout_s=HOST_TIMEOUT_S
    )


DEVICES: dict[str, Callable[[float], contextlib.AbstractContextManager[SerialDevice]]] = {
    "emulator": emulator,
    "firmware": firmware_device,
}


def runner_loop(device: str, seconds: float, rate_hz: float) -> dict:
    """Training movements of an elbow for ``seconds``; timing, link figures and trips."""
    warm_up_supervisor()  # before the device's watchdog starts counting the host's silence
    ctrl = AANController(AANParams.for_dof("elbow", theta_max_nm=4.0), 1, 20 * DEG, 100 * DEG)
    ctrl.begin_trial(TrialSpec(0.4, 1.6, True, 1.4))
    ctrl.step(Observation(0.0, np.array([0.4]), np.array([0.0]), 1.0 / rate_hz))
    with DEVICES[device](rate_hz) as dev:
        info = dev.info
        lo, hi = 20 * DEG, 100 * DEG
        sup = SafetySupervisor(
            SupervisorLimits(
                info.position_min_rad, info.position_max_rad, 8.0, info.torque_limit_nm
            )
        )
        ctrl = AANController(
            AANParams.for_dof("elbow", theta_max_nm=info.torque_limit_nm / 2.5), 1, lo, hi
        )
        runner = RealtimeRunner(dev, ctrl, sup, RealtimeConfig(pace="clock"))
        end = time.monotonic() + seconds
        movements, target, resets = 0, hi, 0
        while time.monotonic() < end:
            start = runner.fresh_sample().position_rad
            spec = TrialSpec(start, target, target == hi, hi - lo)
            duration = min(float(ctrl.t_end[0]) + 0.5, max(0.01, end - time.monotonic()))
            runner.run_movement(spec, duration, record=False)
            movements += 1
            target = lo if target == hi else hi
            if np.any(sup.state != 0):
                resets += 1
                runner.operator_reset()
        link = dev.link_stats()
        host_trips = sum(
            1 for e in sup.events
            if e.is_fault and e.cause in (FaultCause.WATCHDOG, FaultCause.DEVICE_FAULT)
        )  # fmt: skip
        device_trips = sum(1 for f in dev.faults if f.code == 1)  # DeviceFault.HOST_TIMEOUT
        other = [str(e) for e in sup.events if e.is_fault][:3]
    return {
        "timing": runner.timing.summary(),
        "link": link,
        "movements": movements,
        "host_trips": host_trips,
        "device_trips": device_trips,
        "faults": other,
    }


@contextlib.contextmanager
def cpu_load(active: bool) -> Iterator[None]:
    """One process spinning a CPU-bound loop on the last core (``active``), else nothing."""
    if not active:
        yield
        return
    cpus = sorted(os.sched_getaffinity(0))
    proc = subprocess.Popen(
        [sys.executable, "-c", "while True: pass"],
        preexec_fn=lambda: os.sched_setaffinity(0, {cpus[-1]}),
    )
    try:
        time.sleep(0.5)
        yield
    finally:
        proc.kill()
        proc.wait()


def _row(name: str, s: dict[str, float]) -> str:
    return (
        f"{name:>9}: lateness p50 {s['lateness_p50_ms']:7.3f} ms  p99 {s['lateness_p99_ms']:7.3f}"
        f" ms  p99.9 {s['lateness_p99_9_ms']:7.3f} ms  max {s['lateness_max_ms']:7.2f} ms  "
        f"missed {100 * s['missed_rate']:.3f} % of {int(s['ticks'])} ticks"
    )


def run_condition(condition: str, seconds: float, rate_hz: float) -> list[str]:
    """One condition's three loops, printed; the targets it missed."""
    missed: list[str] = []
    with cpu_load(condition == "loaded"):
        bare = bare_loop(seconds, rate_hz).summary()
        runs = {name: runner_loop(name, seconds, rate_hz) for name in DEVICES}
    print(f"\n[{condition}] {rate_hz:.0f} Hz, {seconds:.0f} s per loop")
    print(_row("bare", bare))
    for name, r in runs.items():
        t, link = r["timing"], r["link"]
        print(_row(name, t) + f"  ({r['movements']} movements)")
        ratio = (
            t["lateness_p99_9_ms"] / bare["lateness_p99_9_ms"]
            if bare["lateness_p99_9_ms"] > 0 else math.inf
        )  # fmt: skip
        print(
            f"           p99.9 / bare: {ratio:.2f}x (target <= {TARGET_P99_9_RATIO}x); missed "
            f"{100 * t['missed_rate']:.3f} % vs bare {100 * bare['missed_rate']:.3f} %; "
            f"watchdog trips: host {r['host_trips']}, device {r['device_trips']}"
        )
        print(
            f"           round trip host -> {name} -> host: p50 {link['latency_ms_p50']:.3f} ms,"
            f" p99 {link['latency_ms_p99']:.3f} ms (target <= {TARGET_ROUND_TRIP_P99_MS} ms;"
            f" {link['latency_n']} commands); frames lost {link['lost_frames']}, malformed "
            f"{link['malformed_frames']}"
        )
        for fault in r["faults"]:
            print(f"           fault: {fault}")
        tag = f"{condition}/{name}"
        if not ratio <= TARGET_P99_9_RATIO:
            missed.append(f"{tag}: p99.9 {ratio:.2f}x the bare loop's")
        if t["missed_rate"] > bare["missed_rate"]:
            missed.append(f"{tag}: missed {100 * t['missed_rate']:.3f} % > bare's")
        if r["host_trips"] or r["device_trips"]:
            missed.append(f"{tag}: watchdog tripped")
        if not link["latency_ms_p99"] <= TARGET_ROUND_TRIP_P99_MS:
            missed.append(f"{tag}: round trip p99 {link['latency_ms_p99']:.2f} ms")
    return missed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="per loop (default 60 s)")
    parser.add_argument("--rate-hz", type=float, default=1000.0)
    parser.add_argument("--conditions", default="quiet,loaded", help="quiet, loaded or both")
    args = parser.parse_args(argv)
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if not conditions or set(conditions) - {"quiet", "loaded"}:
        parser.error("--conditions takes quiet, loaded or quiet,loaded")
    build_firmware()
    missed: list[str] = []
    for condition in conditions:
        missed += run_condition(condition, args.seconds, args.rate_hz)
    print()
    if missed:
        print("targets missed:\n  " + "\n  ".join(missed))
        return 1
    print("every target met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
