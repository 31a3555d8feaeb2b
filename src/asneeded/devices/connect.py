"""Opening the device a session runs on: ``--device emulator`` or ``--device serial:PATH``.

:func:`device_factory` turns the CLI's device text into a
:data:`~asneeded.session.therapy.DeviceFactory`: a callable ``(dof, preset, seed)`` that opens
the device of one DOF for one session and closes it afterwards.

- ``emulator``: starts ``asneeded emulate`` in its own process (so that its real-time loop and
  the host's never share an interpreter), with the virtual patient of ``preset`` and ``seed``,
  reads the pseudo-terminal it prints, and opens a :class:`SerialDevice` on it. The emulator is
  stopped when the session ends, whatever the outcome.
- ``serial:PATH``: the microcontroller at PATH (e.g. ``serial:/dev/ttyACM0``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from asneeded._validation import ParameterError
from asneeded.devices.serial_device import SerialConfig, SerialDevice, SerialDeviceError

__all__ = [
    "DEVICE_KINDS",
    "EmulatorProcess",
    "device_factory",
    "emulator_device",
    "serial_port_device",
]

DEVICE_KINDS = ("emulator", "serial:PATH")
#: How long a starting emulator may take to print its port (it compiles the patient model).
EMULATOR_START_S = 60.0


@contextlib.contextmanager
def emulator_device(
    dof: str,
    preset: str,
    seed: int,
    *,
    pace: str = "realtime",
    rate_hz: float = 1000.0,
    host_timeout_s: float = 0.1,
    inject: Sequence[str] = (),
    serial: SerialConfig | None = None,
    patient_state_file: str | None = None,
) -> Iterator[SerialDevice]:
    """An emulator process with the virtual patient ``preset``/``seed`` on ``dof``, and a
    SerialDevice open on its pseudo-terminal. ``inject``: the emulator's ``--inject`` specs;
    ``patient_state_file``: the patient's state to continue from, rewritten when it stops."""
    args = [
        sys.executable, "-m", "asneeded", "emulate", "--dof", dof, "--patient-preset", preset,
        "--seed", str(seed), "--pace", pace, "--rate-hz", str(rate_hz),
        "--host-timeout-s", str(host_timeout_s),
    ]  # fmt: skip
    for spec in inject:
        args += ["--inject", spec]
    if patient_state_file is not None:
        args += ["--patient-state", str(patient_state_file)]
    proc = subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        bufsize=1,
        start_new_session=True,  # Ctrl-C at the terminal reaches the host, which stops it
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, name="asneeded-emulator-stdout", daemon=True).start()
    try:
        port = _await_port(proc, lines)
        # a lock-step emulator's clock counts ticks, not wall time: date samples on arrival
        if serial is None:
            cfg = SerialConfig(
                port=port, host_timeout_s=host_timeout_s, device_clock=pace != "lockstep"
            )
        else:
            cfg = dataclasses.replace(serial, port=port)
        dev = SerialDevice(cfg)
        dev.emulator = EmulatorProcess(proc, lines)  # its stdin commands, for tests and operators
        with dev:
            yield dev
    finally:
        _stop(proc)


class EmulatorProcess:
    """A running ``asneeded emulate``: ``command("nan")`` sends a stdin command and returns the
    emulator's reply line ("ok: ..." or "error: ..."); ``proc`` is the process."""

    def __init__(self, proc: subprocess.Popen, lines: queue.Queue) -> None:
        self.proc = proc
        self._lines = lines

    @property
    def stdin(self) -> Any:
        return self.proc.stdin

    def command(self, line: str, timeout_s: float = 5.0) -> str:
        """Send one command line; wait for its reply (other output lines are skipped)."""
        if self.proc.stdin is None or self.proc.poll() is not None:
            raise SerialDeviceError("the emulator is not running")
        self.proc.stdin.write(line.strip() + "\n")
        self.proc.stdin.flush()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                reply = self._lines.get(timeout=0.05)
            except queue.Empty:
                continue
            if reply is None:
                raise SerialDeviceError("the emulator exited")
            if reply.startswith(("ok:", "error:")):
                return reply.strip()
        raise SerialDeviceError(f"no reply from the emulator to {line!r} within {timeout_s} s")


def _await_port(proc: subprocess.Popen, lines: queue.Queue) -> str:
    deadline = time.monotonic() + EMULATOR_START_S
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        if line is None:
            err = proc.stderr.read().strip() if proc.stderr else ""
            raise SerialDeviceError(f"the emulator exited before opening its port: {err}")
        if line.startswith("port: "):
            return line.removeprefix("port: ").strip()
    raise SerialDeviceError(f"the emulator printed no port within {EMULATOR_START_S:.0f} s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(OSError, ValueError):
            if proc.stdin is not None:
                proc.stdin.close()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@contextlib.contextmanager
def serial_port_device(path: str, config: SerialConfig | None = None) -> Iterator[SerialDevice]:
    """The device at the serial port ``path``, opened (HELLO, configuration) and closed."""
    cfg = SerialConfig(port=path) if config is None else config
    with SerialDevice(cfg) as dev:
        yield dev


def device_factory(
    spec: str,
    *,
    pace: str = "realtime",
    inject: Sequence[str] = (),
    host_timeout_s: float = 0.1,
) -> Callable[..., contextlib.AbstractContextManager[SerialDevice]]:
    """The factory of ``spec``: "emulator" or "serial:PATH" (see the module). ``pace``,
    ``inject`` and ``host_timeout_s`` (the device's own watchdog) are the emulator's."""
    if spec == "emulator":

        def open_emulator(dof: str, preset: str, seed: int, state_file: str | None = None):
            return emulator_device(
                dof, preset, seed, pace=pace, inject=inject, host_timeout_s=host_timeout_s,
                patient_state_file=state_file,
            )  # fmt: skip

        return open_emulator
    if spec.startswith("serial:") and len(spec) > len("serial:"):
        path = spec.removeprefix("serial:")

        # a device in lock step (an emulator started by hand) has a clock of ticks, not time
        config = SerialConfig(port=path, device_clock=pace != "lockstep")

        def open_serial(dof: str, preset: str, seed: int, state_file: str | None = None):
            return serial_port_device(path, config)  # a real patient: no model state to carry

        return open_serial
    raise ParameterError(
        f"unknown device {spec!r}: use one of {', '.join(DEVICE_KINDS)} (e.g. serial:/dev/ttyACM0)"
    )
