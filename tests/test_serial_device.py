"""SerialDevice against a small fake board on a real pseudo-terminal, speaking the real protocol.

The fake board (:class:`FakeBoard`) lives here on purpose: it answers HELLO_REQUEST, CONFIG_SET
(ACK, then the CONFIG read-back) and CMD_RESET, streams SAMPLEs at 1 kHz (or answers each command
with one), echoes the last command's sequence number as ``ack_seq``, and lets a test inject
faults, sequence gaps, duplicates, corrupted frames and a hang-up. No mocks: pyserial opens the
pty's slave, the board reads and writes its master.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import struct
import threading
import time
import tty
import zlib
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from asneeded._validation import ParameterError
from asneeded.devices.base import Device, Sample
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
    cobs_encode,
    encode,
    is_firmware_version,
    is_model_identifier,
)
from asneeded.devices.serial_device import (
    DeviceRefusedError,
    FaultRecord,
    SerialConfig,
    SerialDevice,
    SerialDeviceError,
)

ELBOW = {
    "name": "elbow",
    "torque_limit_nm": 5.0,
    "position_min_rad": -0.5,
    "position_max_rad": 2.5,
    "encoder_counts_per_rev": 40_000,
}
FOREARM = {
    "name": "forearm",
    "torque_limit_nm": 3.0,
    "position_min_rad": -1.5,
    "position_max_rad": 1.5,
    "encoder_counts_per_rev": 20_000,
}
ALL_SENSORS = SENSOR_BITS["position"] | SENSOR_BITS["velocity"] | SENSOR_BITS["torque"]


class FakeBoard:
    """The device side of the protocol on a pty master, on its own thread.

    ``stream_hz`` > 0: SAMPLEs at that rate once the host sets STREAM = 1; 0: one SAMPLE in
    reply to each command. ``hello_after_s``: HELLO_REQUESTs before that time (since start) go
    unanswered (a board still booting). ``version``: the protocol version of the frames sent.
    """

    def __init__(
        self,
        *,
        dofs: tuple[dict, ...] = (ELBOW,),
        sensors: int = ALL_SENSORS,
        commands: int = COMMAND_BITS["torque"],
        stream_hz: float = 1000.0,
        hello_after_s: float = 0.0,
        answer_hello: bool = True,
        version: int = PROTOCOL_VERSION,
        take_host_timeout: bool = True,
        reset_refusal: str | None = None,
        patient: dict | None = None,
        hello_name: str = "fake-board",
        hello_firmware: str = "fake-0.1",
    ) -> None:
        self.hello_name, self.hello_firmware = hello_name, hello_firmware
        self.dofs, self.sensors, self.commands = dofs, sensors, commands
        self.stream_hz, self.hello_after_s, self.answer_hello = (
            stream_hz,
            hello_after_s,
            answer_hello,
        )
        self.version, self.take_host_timeout = version, take_host_timeout
        self.reset_refusal, self.patient = reset_refusal, patient
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)  # a full buffer drops frames, as a board would
        self.port = os.ttyname(self.slave)
        self.config = {
            ConfigKey.SAMPLE_RATE_HZ: float(stream_hz or 1000.0),
            ConfigKey.HOST_TIMEOUT_S: 0.25,
            ConfigKey.TORQUE_LIMIT_NM: 5.0,
            ConfigKey.STREAM: 0.0,
        }
        self.received: list[Message] = []
        self.seq = 0
        self.torque = [0.0] * len(dofs)
        self.ack_seq = 0
        self.position = [0.25 * (i + 1) for i in range(len(dofs))]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="fake-board", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- sending

    def frame(self, kind: MsgType, payload: dict, *, consume: bool = True) -> bytes:
        with self._lock:
            seq = self.seq
            if consume:
                self.seq = (self.seq + 1) & 0xFFFF
        t_us = int(time.monotonic() * 1e6)
        return encode(Message(kind, seq, t_us, payload, version=self.version))

    def write(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self.master, data)

    def send(self, kind: MsgType, payload: dict) -> bytes:
        frame = self.frame(kind, payload)
        self.write(frame)
        return frame

    def sample_payload(self) -> dict:
        return {
            "ack_seq": self.ack_seq,
            "status": 0,
            "position_rad": list(self.position),
            "velocity_rad_s": [0.5] * len(self.dofs),
            "torque_nm": list(self.torque),
        }

    def sample(self) -> bytes:
        return self.send(MsgType.SAMPLE, self.sample_payload())

    def skip(self, n: int) -> None:
        """Lose ``n`` frames: their sequence numbers are used, nothing is sent."""
        with self._lock:
            self.seq = (self.seq + n) & 0xFFFF

    def hello(self) -> None:
        payload = {
            "rate_hz": int(self.stream_hz or 1000),
            "host_timeout_ms": 250,
            "sensors": self.sensors,
            "commands": self.commands,
            "name": self.hello_name,
            "firmware": self.hello_firmware,
            "dofs": list(self.dofs),
        }
        names = [self.hello_name, *(d["name"] for d in self.dofs)]
        if all(map(is_model_identifier, names)) and is_firmware_version(self.hello_firmware):
            self.send(MsgType.HELLO, payload)
        else:  # encode() refuses such a HELLO: build the frame by the document's layout
            self.write(self.raw_hello(payload))

    def raw_hello(self, p: dict) -> bytes:
        """A HELLO frame whatever its strings (docs/protocol.md: header, payload, CRC-32, COBS)."""

        def text(s: str) -> bytes:
            raw = s.encode("utf-8")
            return bytes([len(raw)]) + raw

        head = (p["rate_hz"], p["host_timeout_ms"], p["sensors"], p["commands"])
        payload = struct.pack("<HHBB", *head) + text(p["name"]) + text(p["firmware"])
        payload += bytes([len(p["dofs"])])
        for d in p["dofs"]:
            limits = (d["torque_limit_nm"], d["position_min_rad"], d["position_max_rad"])
            payload += text(d["name"])
            payload += struct.pack("<fffI", *limits, d["encoder_counts_per_rev"])
        with self._lock:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFFFF
        t_us = int(time.monotonic() * 1e6)
        body = struct.pack("<BBHQ", PROTOCOL_VERSION, MsgType.HELLO, seq, t_us) + payload
        body += struct.pack("<I", zlib.crc32(body))
        return cobs_encode(body) + b"\x00"

    def hangup(self) -> None:
        """The board disappears: its thread stops and the master side closes."""
        self.stop_thread()
        if not self._closed:
            self._closed = True
            os.close(self.master)

    def stop_thread(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def close(self) -> None:
        self.hangup()
        os.close(self.slave)

    def of_type(self, kind: MsgType) -> list[Message]:
        with self._lock:
            return [m for m in self.received if m.type is kind]

    # -------------------------------------------------------------- the board's loop

    def _run(self) -> None:
        reader = FrameReader()
        period = 1.0 / self.stream_hz if self.stream_hz else None
        next_sample = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            streaming = period is not None and self.config[ConfigKey.STREAM] == 1.0
            wait = max(0.0, next_sample - now) if streaming else 0.01
            ready, _, _ = select.select([self.master], [], [], wait)
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    return
                for msg in reader.feed(data):
                    with self._lock:
                        self.received.append(msg)
                    self._answer(msg)
            if streaming and time.monotonic() >= next_sample:
                self.sample()
                next_sample += period
                if time.monotonic() - next_sample > 0.01:  # far behind: do not burst
                    next_sample = time.monotonic() + period

    def _answer(self, msg: Message) -> None:
        kind = msg.type
        if kind is MsgType.HELLO_REQUEST:
            if self.answer_hello and time.monotonic() - self.t0 >= self.hello_after_s:
                self.hello()
        elif kind is MsgType.CONFIG_SET:
            for key, value in msg["values"].items():
                if key is ConfigKey.HOST_TIMEOUT_S and not self.take_host_timeout:
                    continue
                self.config[key] = value
            self.send(MsgType.ACK, {"seq": msg.seq, "type": kind, "status": AckStatus.OK})
            self.send(MsgType.CONFIG, {"values": dict(self.config)})
        elif kind in (MsgType.CMD_TORQUE, MsgType.CMD_STOP):
            self.torque = (
                list(msg["torque_nm"]) if kind is MsgType.CMD_TORQUE else [0.0] * len(self.dofs)
            )
            self.ack_seq = msg.seq
            if not self.stream_hz:
                self.sample()
        elif kind is MsgType.CMD_RESET:
            status = AckStatus.REFUSED if self.reset_refusal else AckStatus.OK
            reason = self.reset_refusal or ""
            self.send(
                MsgType.ACK, {"seq": msg.seq, "type": kind, "status": status, "reason": reason}
            )
        elif kind is MsgType.TRIAL and not msg["begin"] and self.patient is not None:
            self.send(MsgType.PATIENT, {"json": json.dumps(self.patient)})


# ------------------------------------------------------------------ fixtures and helpers


@pytest.fixture
def make_board() -> Iterator[Callable[..., FakeBoard]]:
    boards: list[FakeBoard] = []

    def make(**kwargs) -> FakeBoard:
        board = FakeBoard(**kwargs)
        boards.append(board)
        return board

    yield make
    for board in boards:
        board.close()


@pytest.fixture
def open_device(make_board) -> Iterator[Callable[..., tuple[SerialDevice, FakeBoard]]]:
    devices: list[SerialDevice] = []

    def make(config: dict | None = None, **board_kwargs) -> tuple[SerialDevice, FakeBoard]:
        board = make_board(**board_kwargs)
        dev = SerialDevice(SerialConfig(board.port, **(config or {})))
        dev.open()
        devices.append(dev)
        return dev, board

    yield make
    for dev in devices:
        dev.close()


def wait_until(condition: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.002)
    return condition()


# ------------------------------------------------------------------ opening


def test_open_reads_hello_and_configures_the_device(open_device):
    dev, board = open_device()
    assert isinstance(dev, Device)
    info = dev.info
    assert info.name == "fake-board"
    assert info.dofs == ("elbow",)
    assert info.rate_hz == 1000.0
    assert info.torque_limit_nm == 5.0
    assert (info.position_min_rad, info.position_max_rad) == (-0.5, 2.5)
    assert info.encoder_counts_per_rev == 40_000
    assert info.sensors == ("position", "velocity", "torque")
    assert info.command_kind == "torque"
    assert dev.firmware == "fake-0.1"
    assert dev.connected
    # the device took the host timeout and streams; the read-back says so
    assert board.config[ConfigKey.HOST_TIMEOUT_S] == pytest.approx(0.1, rel=1e-6)
    assert board.config[ConfigKey.STREAM] == 1.0
    assert dev.device_config[ConfigKey.HOST_TIMEOUT_S] == pytest.approx(0.1, rel=1e-6)
    sample = dev.wait_sample(1.0)
    assert isinstance(sample, Sample)
    assert sample.position_rad.tolist() == [0.25]
    assert sample.velocity_rad_s.tolist() == [0.5]
    assert sample.device_time_s > 0


def test_several_dofs_smallest_torque_limit_and_absent_sensors(open_device):
    sensors = SENSOR_BITS["position"] | SENSOR_BITS["velocity"]
    dev, _ = open_device(dofs=(ELBOW, FOREARM), sensors=sensors)
    info = dev.info
    assert info.dofs == ("elbow", "forearm")
    assert info.torque_limit_nm == 3.0  # the smallest of the DOFs'
    assert (info.position_min_rad, info.position_max_rad) == (-0.5, 2.5)  # the first DOF's
    assert [d.torque_limit_nm for d in dev.dof_info] == [5.0, 3.0]
    assert [d.encoder_counts_per_rev for d in dev.dof_info] == [40_000, 20_000]
    assert info.sensors == ("position", "velocity")
    sample = dev.wait_sample(1.0)
    assert sample is not None
    assert sample.position_rad.tolist() == [0.25, 0.5]
    assert np.isnan(sample.torque_nm).all() and sample.torque_nm.shape == (2,)


def test_a_hello_after_a_board_reset_is_waited_for(make_board):
    board = make_board(hello_after_s=0.7)
    started = time.monotonic()
    with SerialDevice(SerialConfig(board.port, open_timeout_s=2.5)) as dev:
        elapsed = time.monotonic() - started
        assert dev.info.name == "fake-board"
    assert 0.7 <= elapsed < 2.0
    # the host asked again every 0.5 s while the board was booting
    assert len(board.of_type(MsgType.HELLO_REQUEST)) >= 2


def test_no_hello_is_a_clear_error_within_the_open_timeout(make_board):
    board = make_board(answer_hello=False)
    dev = SerialDevice(SerialConfig(board.port, open_timeout_s=0.6))
    started = time.monotonic()
    with pytest.raises(SerialDeviceError, match=r"no HELLO from .* within 0.6 s: wrong port"):
        dev.open()
    assert 0.6 <= time.monotonic() - started < 1.5
    assert not dev.is_open
    # the port was released: it opens again
    board.answer_hello = True
    with SerialDevice(SerialConfig(board.port)) as again:
        assert again.connected


FREE_TEXT = "John Smith, born 1980-01-01, john.smith@example.com"


@pytest.mark.parametrize(
    ("board_kwargs", "why"),
    [
        (
            {"hello_name": FREE_TEXT},
            "HELLO name is not a model identifier (1-32 of A-Z a-z 0-9 . _ -)",
        ),
        ({"hello_firmware": FREE_TEXT}, "HELLO firmware string is not a version"),
        ({"dofs": ({**ELBOW, "name": FREE_TEXT},)}, "HELLO name of DOF 0 is not an identifier"),
    ],
    ids=["name", "firmware", "dof-name"],
)
def test_a_free_text_hello_is_refused_and_its_text_never_repeated(make_board, board_kwargs, why):
    """A board whose HELLO carries free text (here a person's name, birth date and e-mail) is
    not an asneeded device: open() fails within its timeout, and no message repeats the text."""
    board = make_board(**board_kwargs)
    dev = SerialDevice(SerialConfig(board.port, open_timeout_s=0.6))
    with pytest.raises(SerialDeviceError) as err:
        dev.open()
    assert not dev.is_open
    stats = dev.link_stats()
    assert stats["malformed_frames"] >= 1
    assert why in stats["last_protocol_error"]
    for text in (str(err.value), stats["last_protocol_error"]):
        assert "John" not in text and "example.com" not in text and "1980" not in text


def test_a_free_text_hello_stores_nothing_through_the_command_line(make_board, tmp_path):
    """``session run --device serial:PORT`` against such a board: refused (one line, non-zero
    exit, the text not repeated), no session in the store, and the text in none of its files."""
    from asneeded.store import Store
    from clitools import run_cli

    board = make_board(hello_name=FREE_TEXT)
    store = tmp_path / "store" / "s.db"
    store.parent.mkdir()
    env = os.environ | {"ASNEEDED_STORE": str(store), "COLUMNS": "200"}
    proc = run_cli(
        "session", "run", "--patient-preset", "isci-moderate", "--device", f"serial:{board.port}",
        "--minutes", "1", "--no-ticks", env=env, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    for text in ("John", "example.com", "1980"):
        assert text not in proc.stdout + proc.stderr
    kept = b"".join(f.read_bytes() for f in tmp_path.rglob("*") if f.is_file())
    assert b"John" not in kept and b"example.com" not in kept
    if store.exists():
        with Store(store) as db:
            assert db.list_sessions() == [] and db.list_patients() == []


def test_a_missing_port_is_a_clear_error():
    dev = SerialDevice(SerialConfig("/dev/ttyASNEEDED-NOPE"))
    with pytest.raises(
        SerialDeviceError,
        match=r"no serial port at /dev/ttyASNEEDED-NOPE: is the device plugged in\?",
    ):
        dev.open()


def test_a_busy_port_is_a_clear_error(open_device):
    dev, board = open_device()
    second = SerialDevice(SerialConfig(board.port))
    with pytest.raises(SerialDeviceError, match=r"is busy: another program holds it") as err:
        second.open()
    assert board.port in str(err.value)
    assert dev.connected  # the first holder is undisturbed


def test_a_wrong_protocol_version_names_both_versions(make_board):
    board = make_board(version=PROTOCOL_VERSION + 1)
    dev = SerialDevice(SerialConfig(board.port, open_timeout_s=2.0))
    started = time.monotonic()
    with pytest.raises(SerialDeviceError) as err:
        dev.open()
    assert str(err.value) == (
        f"device speaks protocol version {PROTOCOL_VERSION + 1}; "
        f"this host speaks {PROTOCOL_VERSION}"
    )
    assert time.monotonic() - started < 1.0  # told at once, not after the open timeout


def test_a_configuration_the_device_did_not_take_is_an_error(make_board):
    board = make_board(take_host_timeout=False)
    with pytest.raises(SerialDeviceError, match=r"did not take HOST_TIMEOUT_S = 0.1.*0.25"):
        SerialDevice(SerialConfig(board.port)).open()


def test_bad_configuration_values_are_parameter_errors():
    with pytest.raises(ParameterError, match="port"):
        SerialConfig("")
    with pytest.raises(ParameterError, match="open_timeout_s"):
        SerialConfig("/dev/x", open_timeout_s=0.0)
    with pytest.raises(ParameterError, match="ack_timeout_s"):
        SerialConfig("/dev/x", ack_timeout_s=math.nan)
    with pytest.raises(ParameterError, match="at most half of host_timeout_s"):
        SerialConfig("/dev/x", heartbeat_s=0.06, host_timeout_s=0.1)
    with pytest.raises(ParameterError, match="baudrate"):
        SerialConfig("/dev/x", baudrate=115200.0)  # type: ignore[arg-type]


def test_calls_before_open_are_clear_errors():
    dev = SerialDevice("/dev/ttyASNEEDED-NOPE")
    with pytest.raises(SerialDeviceError, match="not open: call open"):
        dev.read()
    with pytest.raises(SerialDeviceError, match="not open"):
        _ = dev.info
    dev.stop()  # the safety path never raises
    dev.close()


# ------------------------------------------------------------------ commanding


def test_command_reaches_the_device_exactly_and_is_clamped(open_device):
    dev, board = open_device(stream_hz=0)
    dev.command(np.array([1.25]))
    assert wait_until(lambda: len(board.of_type(MsgType.CMD_TORQUE)) == 1)
    assert board.of_type(MsgType.CMD_TORQUE)[0]["torque_nm"] == [1.25]
    sample = dev.wait_sample(1.0)
    assert sample is not None and sample.torque_nm.tolist() == [1.25]
    assert sample.ack_seq == board.of_type(MsgType.CMD_TORQUE)[0].seq
    dev.command(-9.0)  # a scalar, beyond the DOF's 5 N·m
    assert wait_until(lambda: len(board.of_type(MsgType.CMD_TORQUE)) == 2)
    assert board.of_type(MsgType.CMD_TORQUE)[1]["torque_nm"] == [-5.0]
    dev.stop()
    assert wait_until(lambda: len(board.of_type(MsgType.CMD_STOP)) == 1)
    with pytest.raises(SerialDeviceError, match="does not take velocity commands"):
        dev.command_velocity([0.1])


def test_nan_and_misshapen_commands_are_refused_before_sending(open_device):
    dev, board = open_device(stream_hz=0)
    with pytest.raises(ParameterError, match="torque_nm must be finite"):
        dev.command(np.array([math.nan]))
    with pytest.raises(ParameterError, match="torque_nm must be finite"):
        dev.command(math.inf)
    with pytest.raises(ParameterError, match="one per DOF"):
        dev.command(np.zeros(3))
    dev.command(0.5)  # a good one after the bad ones: the only one the board sees
    assert wait_until(lambda: len(board.of_type(MsgType.CMD_TORQUE)) == 1)
    time.sleep(0.05)
    assert [m["torque_nm"] for m in board.of_type(MsgType.CMD_TORQUE)] == [[0.5]]


def test_cursor_and_trials(open_device):
    summary = {"reached": [True], "peak_speed_rad_s": [1.5]}
    dev, board = open_device(stream_hz=0, patient=summary)
    dev.cursor(np.array([[0.5], [0.25], [math.nan], [1.0]]))
    dev.begin_trial(np.array([1.0]))
    assert dev.end_trial(timeout_s=1.0) == summary
    cursors = board.of_type(MsgType.CURSOR)
    assert len(cursors) == 1
    row = cursors[0]["rows"][0]
    assert row[:2] == [0.5, 0.25] and math.isnan(row[2]) and row[3] == 1.0
    trials = board.of_type(MsgType.TRIAL)
    assert [t["begin"] for t in trials] == [True, False]
    assert trials[0]["target_rad"] == [1.0]
    with pytest.raises(ParameterError, match=r"shape \(4, 1\)"):
        dev.cursor(np.zeros((3, 1)))


def test_end_trial_without_a_patient_reply_returns_none(open_device):
    dev, _ = open_device(stream_hz=0)
    dev.begin_trial(0.5)
    started = time.monotonic()
    assert dev.end_trial(timeout_s=0.2) is None
    assert time.monotonic() - started >= 0.2


def test_reset_fault_refused_carries_the_device_reason(open_device):
    dev, board = open_device(stream_hz=0, reset_refusal="encoder still out of range")
    with pytest.raises(DeviceRefusedError, match="encoder still out of range") as err:
        dev.reset_fault()
    assert err.value.status is AckStatus.REFUSED
    assert err.value.reason == "encoder still out of range"
    assert isinstance(err.value, SerialDeviceError)
    assert "CMD_RESET" in str(err.value)
    board.reset_refusal = None
    dev.reset_fault()  # an OK ACK returns quietly


def test_the_host_sends_heartbeats_when_silent(open_device):
    dev, board = open_device(stream_hz=0)
    before = len(board.of_type(MsgType.HEARTBEAT))
    time.sleep(0.3)
    beats = board.of_type(MsgType.HEARTBEAT)[before:]
    assert 5 <= len(beats) <= 20  # every 20 ms of silence
    gaps = np.diff([m.time_us for m in beats]) * 1e-6
    assert gaps.max() < 0.1  # never as long as the host timeout
    assert dev.link_stats()["heartbeats_sent"] >= len(beats)


# ------------------------------------------------------------------ the link's statistics


def test_gaps_repeats_and_corrupted_frames_are_counted(open_device):
    dev, board = open_device(stream_hz=0)
    board.sample()
    board.skip(3)  # three frames lost on the way
    frame = board.sample()
    board.write(frame)  # the same frame again
    bad = bytearray(board.frame(MsgType.SAMPLE, board.sample_payload()))
    bad[len(bad) // 2] ^= 0x01 if bad[len(bad) // 2] != 0x01 else 0x02  # never a zero
    board.write(bytes(bad))  # damaged on the wire: malformed, and its number is missing
    board.sample()
    assert wait_until(lambda: dev.link_stats()["samples"] >= 3)
    stats = dev.link_stats()
    assert stats["lost_frames"] == 4
    assert stats["duplicate_frames"] == 1
    assert stats["malformed_frames"] == 1
    assert stats["last_protocol_error"]  # CRC mismatch, or COBS if a code byte was hit
    assert stats["samples"] == 3  # the duplicate was not taken as a new sample


def test_fault_frames_are_collected_with_their_cause(make_board):
    board = make_board(stream_hz=0)
    seen: list[FaultRecord] = []
    with SerialDevice(SerialConfig(board.port), on_fault=seen.append) as dev:
        before = time.monotonic()
        board.send(
            MsgType.FAULT,
            {"code": DeviceFault.ENCODER_JUMP, "dof": 0, "message": "angle jumped 0.4 rad"},
        )
        assert wait_until(lambda: len(dev.faults) == 1)
        fault = dev.faults[0]
        assert fault.code is DeviceFault.ENCODER_JUMP
        assert (fault.dof, fault.message) == (0, "angle jumped 0.4 rad")
        assert before <= fault.t_s <= time.monotonic()
        assert wait_until(lambda: seen == [fault])
        assert dev.link_stats()["faults"] == 1


def test_a_hang_up_is_seen_and_nothing_raises_into_the_control_loop(open_device):
    dev, board = open_device(stream_hz=1000.0)
    assert dev.wait_sample(1.0) is not None
    board.hangup()
    assert wait_until(lambda: not dev.connected, 2.0)
    last = dev.read()
    assert math.isfinite(last.t_s)
    assert "failed" in (dev.last_error or "")
    assert dev.disconnected_at_s is not None and dev.disconnected_at_s >= last.t_s
    time.sleep(0.05)
    again = dev.read()
    assert again.t_s == last.t_s  # the old timestamp: the watchdog sees the age grow
    assert time.monotonic() - again.t_s >= 0.05
    dev.command(0.5)  # must not raise
    dev.cursor(np.zeros((4, 1)))
    dev.stop()
    assert dev.wait_sample(1.0) is None
    stats = dev.link_stats()
    assert not stats["connected"]
    assert stats["commands_dropped"] >= 3
    with pytest.raises(SerialDeviceError, match="disconnected"):
        dev.reset_fault()
    dev.close()


def test_read_before_any_sample_is_nan_and_close_stops_and_reopens(make_board):
    board = make_board(stream_hz=0)
    dev = SerialDevice(SerialConfig(board.port))
    dev.open()
    first = dev.read()
    assert math.isnan(first.t_s) and np.isnan(first.position_rad).all()  # the watchdog trips
    assert first.position_rad.shape == (1,)
    dev.close()
    assert wait_until(lambda: len(board.of_type(MsgType.CMD_STOP)) == 1)  # torque off on close
    assert not dev.connected
    dev.open()  # the same object opens again, with fresh statistics
    assert dev.connected and dev.link_stats()["lost_frames"] == 0
    dev.command(0.25)
    assert dev.wait_sample(1.0) is not None
    dev.close()
    dev.close()  # idempotent
