"""SerialDevice: the :class:`~asneeded.devices.base.Device` interface over a serial link (pyserial).

A microcontroller (the MAHI Exo-II's joints at 1 kHz, the elbow exoskeleton's Teensy/Arduino at
100 Hz) or the emulator behind a pseudo-terminal speaks the wire protocol of
:mod:`asneeded.devices.protocol`; this class is the host's side of it::

    with SerialDevice(SerialConfig("/dev/ttyACM0")) as dev:   # HELLO, CONFIG_SET, read-back
        sample = dev.read()                                    # the latest SAMPLE
        dev.command(np.array([0.5]))                           # CMD_TORQUE

Opening. The port is opened exclusively (another program holding it is a clear error, not two
programs commanding one robot). Boards reset when the port opens, so the host waits up to
``open_timeout_s`` for HELLO and asks again (HELLO_REQUEST) every 0.5 s. A frame whose CRC is
good but whose protocol version is not :data:`~asneeded.devices.protocol.PROTOCOL_VERSION` ends
the wait at once with an error naming both versions. After HELLO the host sends CONFIG_SET (its
host timeout and stream = 1), waits for the ACK and the CONFIG read-back, and checks that the
device took both values.

Threads. A reader thread splits the byte stream into frames and keeps the state: the latest
SAMPLE, ACKs, CONFIG, FAULT and PATIENT frames, sequence statistics and latency. A heartbeat
thread sends HEARTBEAT whenever the host has sent nothing for ``heartbeat_s`` (the device goes to
safe torque after ``host_timeout_s`` of host silence). One lock serializes every write, so frames
from the control thread and the heartbeat never interleave.

Clocks. A sample's ``t_s`` is the host's ``time.monotonic()`` when its bytes arrived (the
supervisor's watchdog measures the age of a sample on the host's clock); the device's own
timestamp is kept in :attr:`DeviceSample.device_time_s`.

Disconnects. A read or write error (a board unplugged, a hung-up pty) marks the device
disconnected (:attr:`SerialDevice.connected` False, :attr:`SerialDevice.last_error` says why,
:attr:`SerialDevice.disconnected_at_s` when). Nothing raises into the control loop afterwards:
``read()`` keeps returning the last sample with its old timestamp, so the supervisor's watchdog
trips on its age; ``command()``, ``stop()``, ``cursor()`` and the trial calls record the dropped
frame and return. Calls that need the device's answer (``open()``, ``reset_fault()``) raise.

Choices (documented here because the protocol leaves them to the host):

- Errors: :class:`SerialDeviceError` (a RuntimeError) for the link and the device (port missing
  or busy, no HELLO, wrong protocol version, no ACK, configuration not taken, not open);
  :class:`DeviceRefusedError`, its subclass, for an ACK that is not OK (``status``, ``reason``).
  Bad values given by the caller (a configuration field, a NaN torque, a wrong array shape) are
  :class:`~asneeded._validation.ParameterError`, as everywhere in asneeded.
- :class:`~asneeded.devices.base.DeviceInfo` holds one torque limit: the smallest of the DOFs'
  (the conservative one). Its position range and encoder resolution are the first DOF's (exact
  for a one-DOF device). Every DOF's own values are in :attr:`SerialDevice.dof_info`, and
  ``command()`` clamps each DOF to its own limit (the device refuses, and faults on, a torque
  beyond it). ``command_kind`` is "torque" when HELLO offers torque commands, else "velocity".
- Frames are split by :class:`~asneeded.devices.protocol.FrameReader`; each frame it drops is
  counted in ``malformed_frames``, and one whose CRC was good but whose version is not this
  host's makes ``open()`` fail naming both versions. ``lost_frames`` counts gaps in the
  device's sequence numbers whatever their cause, so a corrupted frame counts as malformed and
  as lost. A repeated (or older) sequence
  number is a duplicate and is ignored.
- A HELLO after opening whose sequence number does not follow the last frame's is a device reset:
  counted (``device_resets``) and reported in ``last_error``; the device's configuration is gone
  (it stops streaming, so the watchdog trips). The host does not reconfigure behind the operator's
  back: close and open again.
- Latency: each command frame (CMD_TORQUE, CMD_VELOCITY, CMD_POSITION, CMD_STOP) is stamped with
  its send time by sequence number; the first SAMPLE whose ``ack_seq`` names it gives one round
  trip (host send -> device applies -> sample back), which includes the wait for the device's
  next tick. The last 100,000 round trips and sample intervals are kept.
- ``cursor()`` sends its frame at once; ``command(torque, cursor=rows)`` sends the CURSOR frame
  and the command in one write (the real-time runner's tick: one system call). ``end_trial()``
  waits ``timeout_s`` for a PATIENT reply (the emulator's virtual patient) and returns None when
  none comes (a real device).
- A write timeout (``write_timeout_s``: the device is not reading) is counted and reported but is
  not a disconnect; the next frame is preceded by a zero byte, so the device drops the partial
  frame and resynchronizes.
- System calls (docs/firmware.md, "The host's real-time path"). On POSIX the reader thread waits in
  ``poll`` on the port and pyserial's cancel pipe and reads whatever has arrived with one
  ``read``, stamping the bytes when ``poll`` returns; a write is one ``write`` on the port's
  non-blocking descriptor, with pyserial's timed write only for what the kernel did not take.
  pyserial's own calls cost five system calls per received frame and two per sent one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import select
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
import serial
from numpy.typing import ArrayLike, NDArray

from asneeded._priority import LINK_PRIORITY, try_realtime_priority
from asneeded._validation import ParameterError
from asneeded.devices.base import DeviceInfo, Sample
from asneeded.devices.protocol import (
    COMMAND_BITS,
    PROTOCOL_VERSION,
    SENSOR_BITS,
    AckStatus,
    ConfigKey,
    DeviceFault,
    FrameReader,
    Message,
    MsgType,
    ProtocolError,
    encode,
)

__all__ = [
    "DeviceRefusedError",
    "DeviceSample",
    "DofInfo",
    "FaultRecord",
    "SerialConfig",
    "SerialDevice",
    "SerialDeviceError",
]

#: How often the host repeats HELLO_REQUEST while it waits for HELLO, s.
HELLO_RETRY_S = 0.5
#: Round trips and sample intervals kept for :meth:`SerialDevice.link_stats`.
STATS_WINDOW = 100_000
#: Command frames awaiting their first SAMPLE (for latency); older ones are forgotten.
PENDING_COMMANDS = 4096
#: The most bytes one read of the port takes (a SAMPLE of one DOF is 37 bytes on the wire).
READ_CHUNK = 4096
#: How far back the device clock's offset to the host clock is taken from (a sliding minimum), s.
CLOCK_WINDOW_S = 5.0
#: FAULT records kept (the count in link_stats covers all of them).
FAULT_HISTORY = 1000

_COMMANDS = frozenset(
    {MsgType.CMD_TORQUE, MsgType.CMD_VELOCITY, MsgType.CMD_POSITION, MsgType.CMD_STOP}
)
# The longest a frame can be on the wire (COBS adds one byte per 254), delimiter excluded.


class SerialDeviceError(RuntimeError):
    """The serial link or the device failed; the message says what happened and what to check."""


class DeviceRefusedError(SerialDeviceError):
    """The device answered a request with an ACK that is not OK.

    Attributes:
        request: the message type refused.
        status: the ACK's status (REFUSED, BAD_VALUE or UNSUPPORTED).
        reason: the device's own explanation ("" when it gave none).
    """

    def __init__(self, request: MsgType, status: AckStatus, reason: str) -> None:
        self.request, self.status, self.reason = request, status, reason
        super().__init__(
            f"device refused {request.name} ({status.name}): {reason or 'no reason given'}"
        )


@dataclass(frozen=True)
class SerialConfig:
    """How to reach the device and how to keep the link alive.

    Attributes:
        port: the serial port's path (e.g. "/dev/ttyACM0", or the emulator's pty).
        baudrate: bits per second (irrelevant for USB CDC and ptys).
        open_timeout_s: how long ``open()`` waits for HELLO (boards reset when the port opens).
        read_timeout_s: pyserial's read timeout (how often the reader thread wakes when idle).
        write_timeout_s: pyserial's write timeout.
        heartbeat_s: send HEARTBEAT when the host has sent nothing for this long; at most half
            of ``host_timeout_s``, so one late heartbeat does not trip the device.
        host_timeout_s: host silence after which the device goes to safe torque (configured on
            the device at ``open()``).
        ack_timeout_s: how long a request waits for its ACK (and the CONFIG read-back).
        device_clock: date each sample by the device's clock (True): the sample's host time is
            its device timestamp plus the smallest host-minus-device offset of the last
            ``CLOCK_WINDOW_S``, so a sample that arrives late (delayed in a buffer, a cable, a
            stalled driver) is as old as it really is and the supervisor's watchdog sees it.
            False: the host's arrival time (for a device whose clock is not a wall clock, such
            as the emulator in lock step).
    """

    port: str
    baudrate: int = 1_000_000
    open_timeout_s: float = 3.0
    read_timeout_s: float = 0.05
    write_timeout_s: float = 0.05
    heartbeat_s: float = 0.02
    host_timeout_s: float = 0.1
    ack_timeout_s: float = 0.5
    device_clock: bool = True

    def __post_init__(self) -> None:
        try:
            port = os.fspath(self.port)
        except TypeError as exc:
            raise ParameterError(f"port must be a path, got {self.port!r}") from exc
        if not isinstance(port, str) or not port:
            raise ParameterError(f"port must be a non-empty path, got {self.port!r}")
        object.__setattr__(self, "port", port)
        if isinstance(self.baudrate, bool) or not isinstance(self.baudrate, int):
            raise ParameterError(f"baudrate must be a whole number, got {self.baudrate!r}")
        if self.baudrate <= 0:
            raise ParameterError(f"baudrate must be > 0, got {self.baudrate}")
        for name in (
            "open_timeout_s",
            "read_timeout_s",
            "write_timeout_s",
            "heartbeat_s",
            "host_timeout_s",
            "ack_timeout_s",
        ):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be a number of seconds > 0, got {value!r}")
        if self.heartbeat_s > self.host_timeout_s / 2:
            raise ParameterError(
                f"heartbeat_s ({self.heartbeat_s} s) must be at most half of host_timeout_s "
                f"({self.host_timeout_s} s), or the device times out between heartbeats"
            )


@dataclass(frozen=True)
class DofInfo:
    """One DOF as its HELLO describes it."""

    name: str
    torque_limit_nm: float
    position_min_rad: float
    position_max_rad: float
    encoder_counts_per_rev: int


@dataclass(frozen=True)
class DeviceSample(Sample):
    """A :class:`~asneeded.devices.base.Sample` with what the SAMPLE frame adds.

    ``t_s`` is when the sample was taken on the host's ``time.monotonic()`` clock (its device
    timestamp mapped to the host clock, or the time it arrived: see ``SerialConfig``);
    ``arrived_s`` when it arrived; ``device_time_s`` is the device's timestamp; ``seq`` the
    frame's sequence number; ``ack_seq`` the last host frame the device had applied; ``status``
    the device's status bits.
    """

    device_time_s: float = math.nan
    arrived_s: float = math.nan
    seq: int = -1
    ack_seq: int = -1
    status: int = 0


class FaultRecord(NamedTuple):
    """A FAULT frame: host time at reception (monotonic, s), cause, DOF index, message."""

    t_s: float
    code: DeviceFault
    dof: int
    message: str


class _Ring:
    """The last ``capacity`` floats of a stream."""

    def __init__(self, capacity: int) -> None:
        self._data = np.empty(capacity)
        self._n = 0

    def add(self, value: float) -> None:
        self._data[self._n % self._data.size] = value
        self._n += 1

    def values(self) -> NDArray[np.float64]:
        return self._data[: min(self._n, self._data.size)].copy()


def _readonly(values: list[float], present: bool, n: int) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64) if present else np.full(n, np.nan)
    arr.setflags(write=False)
    return arr


def _info_from_hello(hello: dict[str, Any]) -> tuple[DeviceInfo, tuple[DofInfo, ...]]:
    dofs = tuple(
        DofInfo(
            d["name"],
            float(d["torque_limit_nm"]),
            float(d["position_min_rad"]),
            float(d["position_max_rad"]),
            int(d["encoder_counts_per_rev"]),
        )
        for d in hello["dofs"]
    )
    commands = hello["commands"]
    if commands & COMMAND_BITS["torque"]:
        kind = "torque"
    elif commands & COMMAND_BITS["velocity"]:
        kind = "velocity"
    else:
        raise SerialDeviceError(
            f"device {hello['name']!r} takes neither torque nor velocity commands "
            f"(HELLO command mask 0x{commands:02x})"
        )
    try:
        info = DeviceInfo(
            name=hello["name"],
            dofs=tuple(d.name for d in dofs),
            rate_hz=float(hello["rate_hz"]),
            torque_limit_nm=min(d.torque_limit_nm for d in dofs),
            position_min_rad=dofs[0].position_min_rad,
            position_max_rad=dofs[0].position_max_rad,
            encoder_counts_per_rev=dofs[0].encoder_counts_per_rev,
            sensors=tuple(s for s, bit in SENSOR_BITS.items() if hello["sensors"] & bit),
            command_kind=kind,
        )
    except ParameterError as exc:
        raise SerialDeviceError(f"the device's HELLO is not usable: {exc}") from exc
    return info, dofs


def _open_port(cfg: SerialConfig) -> serial.Serial:
    try:
        return serial.Serial(
            cfg.port,
            cfg.baudrate,
            timeout=cfg.read_timeout_s,
            write_timeout=cfg.write_timeout_s,
            exclusive=True,
        )
    except (serial.SerialException, OSError) as exc:
        err = getattr(exc, "errno", None)
        text = str(exc)
        if err == errno.ENOENT or (err is None and not os.path.exists(cfg.port)):
            msg = f"no serial port at {cfg.port}: is the device plugged in?"
        elif err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY) or "exclusively lock" in text:
            msg = f"serial port {cfg.port} is busy: another program holds it"
        elif err == errno.EACCES:
            msg = (
                f"no permission to open serial port {cfg.port}: add your user to the group "
                "that owns it (often 'dialout') and log in again"
            )
        else:
            msg = f"cannot open serial port {cfg.port}: {text}"
        raise SerialDeviceError(msg) from exc


class SerialDevice:
    """A robot behind a serial port, speaking the asneeded wire protocol (see the module).

    ``SerialDevice(config)`` does not touch the port; ``open()`` (or ``with``) does. ``on_fault``
    is called on the reader thread with each :class:`FaultRecord`; it must return quickly (an
    exception it raises is recorded in ``last_error``, not propagated).
    """

    def __init__(
        self,
        config: SerialConfig | str,
        *,
        on_fault: Callable[[FaultRecord], None] | None = None,
    ) -> None:
        self.config = config if isinstance(config, SerialConfig) else SerialConfig(config)
        self.on_fault = on_fault
        self._serial: serial.Serial | None = None
        self._wlock = threading.Lock()  # every write, and the host's sequence number
        self._cond = threading.Condition()  # everything the reader thread updates
        self._stop_evt = threading.Event()
        self._threads: list[threading.Thread] = []
        self._reset_state()

    def _reset_state(self) -> None:
        self._info: DeviceInfo | None = None
        self._dofs: tuple[DofInfo, ...] = ()
        self._limits = np.zeros(0)
        self._open = False
        self._connected = False
        self._last_error: str | None = None
        self._disconnected_at: float | None = None
        self._tx_seq = 0
        self._last_tx = -math.inf
        self._resync = False
        self._frames = FrameReader(on_drop=self._dropped)
        self._last_protocol_error: str | None = None
        self._rx_seq: int | None = None
        self._hello: dict[str, Any] | None = None
        self._hello_count = 0
        self._foreign_version: int | None = None
        self._bad_hello: str | None = None
        self._config_values: dict[ConfigKey, float] = {}
        self._config_count = 0
        self._acks: dict[int, Message | None] = {}
        self._patient: str | None = None
        self._patient_count = 0
        self._latest: DeviceSample | None = None
        self._sample_count = 0
        self._returned = 0
        self._last_sample_t: float | None = None
        self._offsets: deque[tuple[float, float]] = deque()  # (arrival, host - device), rising
        self._sent_at: OrderedDict[int, float] = OrderedDict()
        self._latency = _Ring(STATS_WINDOW)
        self._intervals = _Ring(STATS_WINDOW)
        self._faults: deque[FaultRecord] = deque(maxlen=FAULT_HISTORY)
        self._n = {
            "frames_sent": 0,
            "frames_received": 0,
            "samples": 0,
            "heartbeats_sent": 0,
            "lost_frames": 0,
            "duplicate_frames": 0,
            "malformed_frames": 0,
            "faults": 0,
            "refused": 0,
            "commands_dropped": 0,
            "write_timeouts": 0,
            "device_resets": 0,
        }

    # ------------------------------------------------------------------ opening and closing

    def open(self) -> SerialDevice:
        """Open the port, wait for HELLO, configure the device; raise SerialDeviceError if any
        step fails (the port is closed again then). Returns ``self``."""
        if self._open:
            raise SerialDeviceError(f"{self.config.port} is already open")
        self._reset_state()
        self._serial = _open_port(self.config)
        self._connected = True
        self._stop_evt.clear()
        try:
            self._serial.reset_input_buffer()
            self._start_thread(self._reader_loop, "asneeded-serial-rx")
            hello = self._await_hello()
            info, dofs = _info_from_hello(hello)
            with self._cond:  # the reader thread reads these together
                self._dofs = dofs
                self._limits = np.array([d.torque_limit_nm for d in dofs])
                self._empty = self._nan_sample()
                self._info = info
                self._open = True
            self._start_thread(self._heartbeat_loop, "asneeded-serial-hb")
            self._configure()
        except BaseException:
            self._shutdown()
            raise
        return self

    def close(self) -> None:
        """Send CMD_STOP (best effort), stop the threads and close the port. Idempotent."""
        if self._serial is None:
            return
        if self._open and self._connected:
            # a failure is recorded in last_error; the device's host timeout stops it anyway
            with contextlib.suppress(SerialDeviceError):
                self._send(MsgType.CMD_STOP, {})
        self._shutdown()

    def __enter__(self) -> SerialDevice:
        if not self._open:
            self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _start_thread(self, target: Callable[[], None], name: str) -> None:
        """A thread of the link, at real-time priority where permitted (just below the tick
        loop's: it must not hold the interpreter lock the tick waits for while descheduled)."""

        def run() -> None:
            try_realtime_priority(LINK_PRIORITY)
            target()

        thread = threading.Thread(target=run, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _shutdown(self) -> None:
        self._stop_evt.set()
        port = self._serial
        if port is not None:
            with contextlib.suppress(Exception):  # the port may be half-closed after a hang-up
                port.cancel_read()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads = []
        with self._cond:
            self._open = False
            self._connected = False
            self._cond.notify_all()
        if port is not None:
            with contextlib.suppress(Exception):  # a port whose device is gone may fail to close
                port.close()
        self._serial = None

    def _await_hello(self) -> dict[str, Any]:
        cfg = self.config
        deadline = time.monotonic() + cfg.open_timeout_s
        next_request = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_request:
                self._send(MsgType.HELLO_REQUEST, {})
                next_request = now + HELLO_RETRY_S
            with self._cond:
                if self._hello is not None:
                    return self._hello
                if self._foreign_version is not None:
                    raise SerialDeviceError(
                        f"device speaks protocol version {self._foreign_version}; "
                        f"this host speaks {PROTOCOL_VERSION}"
                    )
                if self._bad_hello is not None:
                    raise SerialDeviceError(
                        f"{cfg.port} sent a HELLO asneeded refuses: {self._bad_hello}"
                    )
                if not self._connected:
                    raise SerialDeviceError(
                        f"serial port {cfg.port} failed while waiting for HELLO: {self._last_error}"
                    )
                if now >= deadline:
                    raise SerialDeviceError(
                        f"no HELLO from {cfg.port} within {cfg.open_timeout_s} s: wrong port, "
                        "wrong baud rate, or not an asneeded device"
                    )
                self._cond.wait(max(0.0, min(next_request, deadline) - now))

    def _configure(self) -> None:
        cfg = self.config
        want = {ConfigKey.HOST_TIMEOUT_S: cfg.host_timeout_s, ConfigKey.STREAM: 1.0}
        with self._cond:
            before = self._config_count
        self._request(MsgType.CONFIG_SET, {"values": want})
        with self._cond:
            got = self._cond.wait_for(
                lambda: self._config_count > before or not self._connected, cfg.ack_timeout_s
            )
            values = dict(self._config_values)
        if not got or self._config_count <= before:
            raise SerialDeviceError(
                f"no CONFIG read-back from {cfg.port} within {cfg.ack_timeout_s} s after CONFIG_SET"
            )
        for key, value in want.items():
            read = values.get(key)
            if read is None or abs(read - value) > 1e-6 * max(1.0, abs(value)):
                raise SerialDeviceError(
                    f"device did not take {key.name} = {value:g}: its CONFIG reads "
                    f"{'nothing' if read is None else f'{read:g}'}"
                )

    # ------------------------------------------------------------------ state

    @property
    def info(self) -> DeviceInfo:
        """What the device is (from its HELLO; see the module for the multi-DOF choices)."""
        return self._require_info()

    @property
    def dof_info(self) -> tuple[DofInfo, ...]:
        """Every DOF's limits and resolution, as HELLO gave them."""
        self._require_info()
        return self._dofs

    @property
    def firmware(self) -> str:
        """The firmware string of the device's HELLO."""
        self._require_info()
        assert self._hello is not None
        return str(self._hello["firmware"])

    @property
    def device_config(self) -> dict[ConfigKey, float]:
        """The device's configuration, as its last CONFIG frame read it back."""
        with self._cond:
            return dict(self._config_values)

    @property
    def is_open(self) -> bool:
        return self._open

    @property
    def connected(self) -> bool:
        """True while the port is open and no read or write has failed."""
        return self._open and self._connected

    @property
    def last_error(self) -> str | None:
        """The last link or device problem (disconnect, refused command, write timeout...)."""
        return self._last_error

    @property
    def disconnected_at_s(self) -> float | None:
        """Host ``time.monotonic()`` when the link was lost, or None."""
        return self._disconnected_at

    @property
    def faults(self) -> list[FaultRecord]:
        """FAULT frames received (the last 1000), oldest first."""
        with self._cond:
            return list(self._faults)

    def _require_info(self) -> DeviceInfo:
        if self._info is None or not self._open:
            raise SerialDeviceError(f"{self.config.port} is not open: call open() first")
        return self._info

    def _nan_sample(self) -> DeviceSample:
        n = len(self._dofs)
        nan = _readonly([], False, n)
        return DeviceSample(math.nan, nan, nan, nan)

    # ------------------------------------------------------------------ reading

    def read(self) -> DeviceSample:
        """The latest sample (arrays of one entry per DOF, read-only, NaN where the device has no
        such sensor). Before the first sample: all NaN with ``t_s`` NaN (the watchdog's "no
        timestamp"). After a disconnect: the last sample, with its old ``t_s``."""
        self._require_info()
        with self._cond:
            self._returned = self._sample_count
            return self._latest if self._latest is not None else self._empty

    def wait_sample(self, timeout_s: float) -> DeviceSample | None:
        """Block until a sample newer than the last one returned (by ``read`` or this) arrives;
        None after ``timeout_s`` or when the link is down."""
        self._require_info()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._sample_count <= self._returned:
                remaining = deadline - time.monotonic()
                if not self._connected or remaining <= 0:
                    return None
                self._cond.wait(remaining)
            self._returned = self._sample_count
            return self._latest

    # ------------------------------------------------------------------ commanding

    def _per_dof(self, value: ArrayLike, name: str) -> NDArray[np.float64]:
        n = len(self._dofs)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"{name} must be numbers, got {value!r}") from exc
        if arr.shape == ():
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            raise ParameterError(
                f"{name} must be a scalar or {n} value(s), one per DOF; got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{name} must be finite, got {arr.tolist()} (nothing was sent)")
        return arr

    def command(self, torque_nm: ArrayLike, cursor: ArrayLike | None = None) -> None:
        """Motor torque per DOF, N·m, each clamped to its DOF's limit (CMD_TORQUE); on a device
        whose ``command_kind`` is "velocity", the joint speed instead (see command_velocity).
        ``cursor``: this tick's display rows (as :meth:`cursor` takes them), sent before the
        command in the same write.

        Raises ParameterError for NaN/Inf or a wrong shape; never raises for a lost link."""
        info = self._require_info()
        if info.command_kind == "velocity":
            self.command_velocity(torque_nm, cursor)
            return
        tau = np.clip(self._per_dof(torque_nm, "torque_nm"), -self._limits, self._limits)
        before = () if cursor is None else (self._cursor_frame(cursor),)
        self._send_quietly(MsgType.CMD_TORQUE, {"torque_nm": tau.tolist()}, before)

    def command_velocity(self, velocity_rad_s: ArrayLike, cursor: ArrayLike | None = None) -> None:
        """Joint speed per DOF, rad/s (CMD_VELOCITY), on a device that offers it; ``cursor`` as
        in :meth:`command`."""
        info = self._require_info()
        assert self._hello is not None
        if not self._hello["commands"] & COMMAND_BITS["velocity"]:
            raise SerialDeviceError(
                f"device {info.name!r} does not take velocity commands (its command kind is "
                f"{info.command_kind!r})"
            )
        v = self._per_dof(velocity_rad_s, "velocity_rad_s")
        before = () if cursor is None else (self._cursor_frame(cursor),)
        self._send_quietly(MsgType.CMD_VELOCITY, {"velocity_rad_s": v.tolist()}, before)

    def stop(self) -> int | None:
        """Safe torque on every motor until the next command (CMD_STOP); its sequence number
        (a SAMPLE whose ``ack_seq`` names it has seen it applied), None if it was not sent. Never
        raises: on a closed port it does nothing (``close()`` already sent CMD_STOP)."""
        if self._open:
            return self._send_quietly(MsgType.CMD_STOP, {})
        return None

    def reset_fault(self) -> None:
        """Clear the device's latched fault (CMD_RESET) and wait for its ACK; raise
        DeviceRefusedError with the device's reason if it refuses (the cause persists)."""
        self._require_info()
        self._request(MsgType.CMD_RESET, {})

    def cursor(self, rows: ArrayLike) -> None:
        """What the display shows the patient this tick (CURSOR): rows (4, n) = position,
        velocity, acceleration, mode per DOF (NaN where nothing is shown). Sent at once."""
        self._require_info()
        self._send_quietly(*self._cursor_frame(rows))

    def _cursor_frame(self, rows: ArrayLike) -> tuple[MsgType, dict[str, Any]]:
        n = len(self._dofs)
        arr = np.asarray(rows, dtype=np.float64)
        if arr.shape == (4,) and n == 1:
            arr = arr.reshape(4, 1)
        if arr.shape != (4, n):
            raise ParameterError(f"cursor rows must have shape (4, {n}), got {arr.shape}")
        if np.any(np.isinf(arr)):
            raise ParameterError("cursor rows must not hold Inf (NaN means: nothing shown)")
        return MsgType.CURSOR, {"rows": arr.T.tolist()}

    def begin_trial(self, target_rad: ArrayLike) -> None:
        """A movement towards ``target_rad`` (one per DOF) begins (TRIAL, begin)."""
        self._require_info()
        target = self._per_dof(target_rad, "target_rad")
        self._send_quietly(MsgType.TRIAL, {"begin": True, "target_rad": target.tolist()})

    def end_trial(self, timeout_s: float = 0.5) -> dict[str, Any] | None:
        """The movement ends (TRIAL, end). The emulator answers with its virtual patient's trial
        summary (PATIENT, a JSON object), returned as a dict; None if no reply comes within
        ``timeout_s`` (a real device) or the link is down."""
        self._require_info()
        with self._cond:
            before = self._patient_count
        if self._send_quietly(MsgType.TRIAL, {"begin": False, "target_rad": []}) is None:
            return None
        with self._cond:
            self._cond.wait_for(
                lambda: self._patient_count > before or not self._connected, timeout_s
            )
            if self._patient_count <= before:
                return None
            text = self._patient
        try:
            summary = json.loads(text or "")
        except json.JSONDecodeError as exc:
            raise SerialDeviceError(f"the device's PATIENT summary is not JSON: {exc}") from exc
        if not isinstance(summary, dict):
            raise SerialDeviceError("the device's PATIENT summary is not a JSON object")
        return summary

    # ------------------------------------------------------------------ statistics

    def link_stats(self) -> dict[str, Any]:
        """Counters and timing of the link: frames sent/received, lost, duplicate, malformed,
        faults, refused commands, commands dropped (link down), write timeouts, device resets;
        round-trip latency p50/p99/max and sample interval p50/p99 in ms (NaN when none)."""
        with self._cond:
            stats: dict[str, Any] = {"connected": self.connected, **self._n}
            stats["last_protocol_error"] = self._last_protocol_error
            latency = self._latency.values() * 1e3
            intervals = self._intervals.values() * 1e3
        stats["latency_n"] = int(latency.size)
        if latency.size:
            p50, p99 = np.percentile(latency, [50, 99])
            stats.update(
                latency_ms_p50=float(p50),
                latency_ms_p99=float(p99),
                latency_ms_max=float(latency.max()),
            )
        else:
            stats.update(latency_ms_p50=math.nan, latency_ms_p99=math.nan, latency_ms_max=math.nan)
        if intervals.size:
            p50, p99 = np.percentile(intervals, [50, 99])
            stats.update(sample_interval_ms_p50=float(p50), sample_interval_ms_p99=float(p99))
        else:
            stats.update(sample_interval_ms_p50=math.nan, sample_interval_ms_p99=math.nan)
        return stats

    # ------------------------------------------------------------------ writing

    def _send(
        self,
        kind: MsgType,
        payload: dict[str, Any],
        before: tuple[tuple[MsgType, dict[str, Any]], ...] = (),
        *,
        expect_ack: bool = False,
    ) -> int:
        """Send one frame, after the frames ``before`` (kind, payload) in the same write; return
        its sequence number. Raise SerialDeviceError on failure."""
        port = self._serial
        if port is None:
            raise SerialDeviceError(f"{self.config.port} is not open: call open() first")
        if not self._connected:
            raise SerialDeviceError(f"{self.config.port} is disconnected: {self._last_error}")
        with self._wlock:
            t = time.monotonic()
            frame = b""
            for kind_before, payload_before in before:
                frame += encode(Message(kind_before, self._tx_seq, int(t * 1e6), payload_before))
                self._tx_seq = (self._tx_seq + 1) & 0xFFFF
            seq = self._tx_seq
            self._tx_seq = (seq + 1) & 0xFFFF
            frame += encode(Message(kind, seq, int(t * 1e6), payload))
            if self._resync:
                frame = b"\x00" + frame
            if expect_ack or kind in _COMMANDS:
                with self._cond:
                    if expect_ack:
                        self._acks[seq] = None
                    if kind in _COMMANDS:
                        self._sent_at[seq] = t
                        self._sent_at.move_to_end(seq)
                        if len(self._sent_at) > PENDING_COMMANDS:
                            self._sent_at.popitem(last=False)
            try:
                _write(port, frame)
            except serial.SerialTimeoutException as exc:
                self._resync = True
                msg = (
                    f"write to {self.config.port} timed out after {self.config.write_timeout_s} "
                    "s: the device is not reading"
                )
                with self._cond:
                    self._n["write_timeouts"] += 1
                    self._last_error = msg
                    self._acks.pop(seq, None)
                raise SerialDeviceError(msg) from exc
            except (serial.SerialException, OSError) as exc:
                self._disconnect(f"write to {self.config.port} failed: {exc}")
                raise SerialDeviceError(self._last_error or str(exc)) from exc
            self._resync = False
            self._last_tx = t
            self._n["frames_sent"] += 1 + len(before)
            if kind is MsgType.HEARTBEAT:
                self._n["heartbeats_sent"] += 1
        return seq

    def _send_quietly(
        self,
        kind: MsgType,
        payload: dict[str, Any],
        before: tuple[tuple[MsgType, dict[str, Any]], ...] = (),
    ) -> int | None:
        """Send for the control loop: a failure is recorded (last_error, commands_dropped), not
        raised. Returns the sequence number, or None if the frame was not sent."""
        try:
            return self._send(kind, payload, before)
        except SerialDeviceError:
            with self._cond:
                self._n["commands_dropped"] += 1
            return None

    def _request(self, kind: MsgType, payload: dict[str, Any]) -> Message:
        """Send and wait for the ACK of that frame; raise unless it is OK."""
        cfg = self.config
        seq = self._send(kind, payload, expect_ack=True)
        with self._cond:
            self._cond.wait_for(
                lambda: self._acks.get(seq) is not None or not self._connected, cfg.ack_timeout_s
            )
            ack = self._acks.pop(seq, None)
            connected = self._connected
        if ack is None:
            if not connected:
                raise SerialDeviceError(
                    f"link to {cfg.port} lost while waiting for the ACK of {kind.name}: "
                    f"{self._last_error}"
                )
            raise SerialDeviceError(
                f"no ACK for {kind.name} from {cfg.port} within {cfg.ack_timeout_s} s"
            )
        status = AckStatus(ack["status"])
        if status is not AckStatus.OK:
            raise DeviceRefusedError(kind, status, ack["reason"])
        return ack

    def _heartbeat_loop(self) -> None:
        period = self.config.heartbeat_s
        while not self._stop_evt.is_set() and self._connected:
            due = self._last_tx + period
            now = time.monotonic()
            if now < due:
                self._stop_evt.wait(due - now)
                continue
            try:
                self._send(MsgType.HEARTBEAT, {})
            except SerialDeviceError:  # recorded; a write timeout retries at the next period
                self._stop_evt.wait(period)

    # ------------------------------------------------------------------ reading thread

    def _disconnect(self, why: str) -> None:
        with self._cond:
            if self._connected:
                self._connected = False
                self._disconnected_at = time.monotonic()
                self._last_error = why
            self._cond.notify_all()

    def _reader_loop(self) -> None:
        port = self._serial
        assert port is not None
        fd = getattr(port, "fd", None)
        abort = getattr(port, "pipe_abort_read_r", None)
        if not hasattr(select, "poll") or not isinstance(fd, int) or not isinstance(abort, int):
            self._reader_loop_pyserial(port)
            return
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLPRI)
        poller.register(abort, select.POLLIN)
        timeout_ms = self.config.read_timeout_s * 1e3
        while not self._stop_evt.is_set():
            try:
                ready = poller.poll(timeout_ms)
                t = time.monotonic()  # the bytes' arrival: before the read, not after it
                if not ready:
                    continue
                if any(f == abort for f, _ in ready):
                    os.read(abort, 1000)  # cancel_read(): close() wakes the thread
                    continue
                data = os.read(fd, READ_CHUNK)
            except BlockingIOError:
                continue
            except (OSError, ValueError, TypeError) as exc:
                if not self._stop_evt.is_set():
                    self._disconnect(f"read from {self.config.port} failed: {exc}")
                return
            if not data:  # readable, yet nothing: the other end hung up
                if not self._stop_evt.is_set():
                    self._disconnect(
                        f"read from {self.config.port} failed: the device reports readiness to "
                        "read but returned no data (device disconnected?)"
                    )
                return
            self._receive(data, t)

    def _reader_loop_pyserial(self, port: serial.Serial) -> None:
        """The reader where the port has no POSIX descriptor (pyserial's own calls)."""
        while not self._stop_evt.is_set():
            try:
                data = port.read(1)
                if data:
                    waiting = port.in_waiting
                    if waiting:
                        data += port.read(waiting)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial's fd vanished under a concurrent close
                if not self._stop_evt.is_set():
                    self._disconnect(f"read from {self.config.port} failed: {exc}")
                return
            if data:
                self._receive(data, time.monotonic())

    def _receive(self, data: bytes, t: float) -> None:
        faults: list[FaultRecord] = []
        with self._cond:
            for msg in self._frames.feed(data):
                fault = self._handle(msg, t)
                if fault is not None:
                    faults.append(fault)
            self._cond.notify_all()
        for fault in faults:
            if self.on_fault is not None:
                try:
                    self.on_fault(fault)
                except Exception as exc:  # the reader thread must survive a bad callback
                    self._last_error = f"on_fault callback raised {exc!r}"

    def _dropped(self, exc: ProtocolError) -> None:
        """A frame the reader could not decode (called under ``_cond``, from ``_receive``)."""
        self._malformed(str(exc))
        if exc.version is not None and exc.version != PROTOCOL_VERSION:
            self._foreign_version = exc.version
        elif exc.header is not None and exc.header[1] == MsgType.HELLO and not self._open:
            self._bad_hello = str(exc)  # e.g. free text for a name: refused at once, by rule

    def _malformed(self, why: str) -> None:
        self._n["malformed_frames"] += 1
        self._last_protocol_error = why

    def _accept_seq(self, msg: Message) -> bool:
        """Track the device's sequence numbers; False for a duplicate (or older) frame."""
        last = self._rx_seq
        step = None if last is None else (msg.seq - last) & 0xFFFF
        if msg.type is MsgType.HELLO and step not in (None, 0, 1):
            # a HELLO that does not follow on: the device restarted its numbering (a reset)
            self._rx_seq = msg.seq
            self._offsets.clear()  # a reset board restarts its clock
            if self._open:
                self._n["device_resets"] += 1
                self._last_error = (
                    "the device reset (it sent a new HELLO): its configuration is lost; "
                    "close and open the device again"
                )
            return True
        self._rx_seq = msg.seq
        if step is None:
            return True
        if step == 0 or step >= 0x8000:
            self._rx_seq = last
            self._n["duplicate_frames"] += 1
            return False
        self._n["lost_frames"] += step - 1
        return True

    def _handle(self, msg: Message, t: float) -> FaultRecord | None:
        """Update the state from one decoded frame (called with self._cond held)."""
        self._n["frames_received"] += 1
        if not self._accept_seq(msg):
            return None
        kind = msg.type
        if kind is MsgType.SAMPLE:
            self._on_sample(msg, t)
        elif kind is MsgType.ACK:
            seq = msg["seq"]
            if seq in self._acks:
                self._acks[seq] = msg
            elif msg["status"] is not AckStatus.OK:
                self._n["refused"] += 1
                self._last_error = (
                    f"device refused {msg['type'].name} (seq {seq}, {msg['status'].name}): "
                    f"{msg['reason'] or 'no reason given'}"
                )
        elif kind is MsgType.FAULT:
            fault = FaultRecord(t, msg["code"], msg["dof"], msg["message"])
            self._faults.append(fault)
            self._n["faults"] += 1
            return fault
        elif kind is MsgType.HELLO:
            self._hello = msg.payload
            self._hello_count += 1
        elif kind is MsgType.CONFIG:
            self._config_values.update(msg["values"])
            self._config_count += 1
        elif kind is MsgType.PATIENT:
            self._patient = msg["json"]
            self._patient_count += 1
        return None  # HEARTBEAT, and host-direction types a device should not send

    def _host_time_of(self, device_t: float, arrived: float) -> float:
        """When a sample stamped ``device_t`` by the device was taken, on the host clock: the
        device time plus the least (host - device) offset seen over the last CLOCK_WINDOW_S
        (the least-delayed sample's transit; a sliding minimum, so clock drift stays small)."""
        offset = arrived - device_t
        window = self._offsets
        while window and window[-1][1] >= offset:
            window.pop()
        window.append((arrived, offset))
        while window[0][0] < arrived - CLOCK_WINDOW_S:
            window.popleft()
        return min(arrived, device_t + window[0][1])

    def _on_sample(self, msg: Message, t: float) -> None:
        self._n["samples"] += 1
        if self._info is None:
            return  # before HELLO: the DOFs are not known yet
        n = len(self._dofs)
        if len(msg["position_rad"]) != n:
            self._malformed(f"SAMPLE with {len(msg['position_rad'])} DOFs; the device has {n}")
            return
        sensors = self._info.sensors
        device_t = msg.time_us * 1e-6
        taken = self._host_time_of(device_t, t) if self.config.device_clock else t
        sample = DeviceSample(
            taken,
            _readonly(msg["position_rad"], "position" in sensors, n),
            _readonly(msg["velocity_rad_s"], "velocity" in sensors, n),
            _readonly(msg["torque_nm"], "torque" in sensors, n),
            device_time_s=device_t,
            arrived_s=t,
            seq=msg.seq,
            ack_seq=msg["ack_seq"],
            status=msg["status"],
        )
        sent = self._sent_at.pop(msg["ack_seq"], None)
        if sent is not None:
            self._latency.add(t - sent)
        if self._last_sample_t is not None:
            self._intervals.add(t - self._last_sample_t)
        self._last_sample_t = t
        self._latest = sample
        self._sample_count += 1


def _write(port: serial.Serial, data: bytes) -> None:
    """Write ``data``: one ``write`` on the port's non-blocking descriptor where it has one (the
    kernel takes a tick's frames at once), pyserial's timed write for whatever is left."""
    fd = getattr(port, "fd", None)
    if isinstance(fd, int):
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        if n == len(data):
            return
        data = data[n:]
    port.write(data)
