"""The asneeded wire protocol for a microcontroller device (docs/protocol.md is the reference).

A frame on the wire is ``COBS(header + payload + CRC-32) + 0x00``: Consistent Overhead Byte
Stuffing removes every zero byte from the frame body, so a zero always ends a frame and a
receiver that lost bytes resynchronizes at the next zero. The body, little-endian:

=======  ======  ===========================================================================
offset   type    field
=======  ======  ===========================================================================
0        u8      protocol version (:data:`PROTOCOL_VERSION`)
1        u8      message type (:class:`MsgType`)
2        u16     sequence number, per sender, wrapping at 65536
4        u64     sender's timestamp, microseconds (the device's clock, or the host's)
12       ...     payload (layout per message type, :data:`PAYLOADS`)
end-4    u32     CRC-32 (IEEE 802.3, as zlib.crc32) of every byte before it
=======  ======  ===========================================================================

:func:`encode` builds a frame; :func:`decode` checks and parses one (COBS, length, CRC, version,
type and payload) and raises only :class:`ProtocolError`; :class:`FrameReader` splits a byte
stream into messages, counting (not raising) the frames it had to drop.

COBS is written out here (a dozen lines of the published algorithm, Cheshire & Baker 1999): the
PyPI package ships as a source distribution that needs a C compiler to install.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

__all__ = [
    "FIRMWARE_RULE",
    "MAX_FRAME_BYTES",
    "MODEL_ID_RULE",
    "PROTOCOL_VERSION",
    "AckStatus",
    "ConfigKey",
    "DeviceFault",
    "FrameReader",
    "Message",
    "MsgType",
    "ProtocolError",
    "cobs_decode",
    "cobs_encode",
    "decode",
    "encode",
    "is_firmware_version",
    "is_model_identifier",
]

PROTOCOL_VERSION = 1
HEADER = struct.Struct("<BBHQ")  # version, type, sequence, timestamp (µs)
CRC = struct.Struct("<I")
#: Largest frame body (header + payload + CRC) a receiver must accept, bytes.
MAX_FRAME_BYTES = 1024
MAX_DOFS = 16

# HELLO's strings reach the session's manifest: they are identifiers, never free text (a name,
# a birth date or an e-mail address typed into a board's configuration must not be stored).
#: The device and DOF names of HELLO: a model identifier.
MODEL_ID_RULE = "1-32 of A-Z a-z 0-9 . _ -"
#: HELLO's firmware string: a version.
FIRMWARE_RULE = "1-32 of A-Z a-z 0-9 . _ + -"
_MODEL_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,31}", re.ASCII)
_FIRMWARE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,31}", re.ASCII)


def is_model_identifier(text: object) -> bool:
    """True for a device or DOF name HELLO may carry: 1-32 characters of A-Z a-z 0-9 . _ -,
    starting with a letter or a digit (e.g. "mahi-exo-ii", "elbow", "wrist-fe")."""
    return isinstance(text, str) and _MODEL_ID.fullmatch(text) is not None


def is_firmware_version(text: object) -> bool:
    """True for a firmware string HELLO may carry: 1-32 characters of A-Z a-z 0-9 . _ + -,
    starting with a letter or a digit (e.g. "1.4.2", "fw-2.0.1+teensy41")."""
    return isinstance(text, str) and _FIRMWARE.fullmatch(text) is not None


def _check_hello_text(name: object, firmware: object, dofs: list[object]) -> None:
    """HELLO's strings follow their rules; the error never repeats the offending text."""
    if not is_model_identifier(name):
        raise ProtocolError(f"the device's HELLO name is not a model identifier ({MODEL_ID_RULE})")
    if not is_firmware_version(firmware):
        raise ProtocolError(
            f"the device's HELLO firmware string is not a version ({FIRMWARE_RULE})"
        )
    for k, dof in enumerate(dofs):
        if not is_model_identifier(dof):
            raise ProtocolError(
                f"the device's HELLO name of DOF {k} is not an identifier ({MODEL_ID_RULE})"
            )


class ProtocolError(ValueError):
    """A frame or a message that does not follow the protocol; the message says what is wrong.

    ``header`` is ``(version, type code, sequence, time_us)`` when the frame itself was sound
    (COBS, length, CRC and version) and only its type or payload is not: the receiver can then
    answer it (a device: ACK UNSUPPORTED or BAD_VALUE). None otherwise. ``version`` is the
    frame's version byte whenever its COBS, length and CRC were good (a wrong version included).
    """

    def __init__(
        self,
        message: str,
        header: tuple[int, int, int, int] | None = None,
        version: int | None = None,
    ) -> None:
        super().__init__(message)
        self.header = header
        self.version = header[0] if header is not None else version


class MsgType(IntEnum):
    """Message types. Direction: D = device to host, H = host to device."""

    HELLO = 0x01  # D: who the device is (sent after reset and on HELLO_REQUEST)
    HELLO_REQUEST = 0x02  # H: send HELLO again
    CONFIG_SET = 0x03  # H: set configuration values (answered by ACK, then CONFIG)
    CONFIG_GET = 0x04  # H: ask for the configuration
    CONFIG = 0x05  # D: the configuration in force (read-back)
    CMD_TORQUE = 0x10  # H: motor torque per DOF, N·m
    CMD_POSITION = 0x11  # H: go to a position per DOF at a speed, rad and rad/s
    CMD_VELOCITY = 0x12  # H: joint speed per DOF, rad/s (position-controlled drives)
    CMD_STOP = 0x13  # H: safe torque (zero) on every motor until the next command
    CMD_RESET = 0x14  # H: clear a latched device fault (answered by ACK)
    SAMPLE = 0x20  # D: one sample of every DOF
    HEARTBEAT = 0x21  # H or D: I am alive (the device's watchdog listens for the host's)
    FAULT = 0x30  # D: the device detected a fault and went to safe torque
    ACK = 0x40  # D: a command or configuration frame was accepted or refused
    TRIAL = 0x50  # H: a movement begins (targets) or ends; displayed to the patient
    CURSOR = 0x51  # H: what the display shows the patient this tick
    PATIENT = 0x52  # D (emulator only): the virtual patient's trial summary, JSON


class ConfigKey(IntEnum):
    """Configuration values (all float32 on the wire)."""

    SAMPLE_RATE_HZ = 1  # how often the device sends SAMPLE
    HOST_TIMEOUT_S = 2  # host silence (no frame) after which the device goes to safe torque
    TORQUE_LIMIT_NM = 3  # software torque limit, at most the actuator's
    STREAM = 4  # 1: stream samples, 0: silent


class DeviceFault(IntEnum):
    """Why the device went to safe torque (FAULT frames)."""

    HOST_TIMEOUT = 1  # no frame from the host for HOST_TIMEOUT_S
    SENSOR = 2  # a sensor reads NaN or out of range, or stopped changing
    ENCODER_JUMP = 3  # the angle moved further in one sample than the joint can
    OVER_TORQUE = 4  # a command beyond the torque limit was refused
    BAD_FRAMES = 5  # too many malformed frames from the host
    INTERNAL = 6  # anything else the firmware detects


class AckStatus(IntEnum):
    """The result an ACK reports."""

    OK = 0
    REFUSED = 1  # well-formed but not allowed now (e.g. reset while the cause persists)
    BAD_VALUE = 2  # a value out of its range
    UNSUPPORTED = 3  # a message type or key the device does not implement


# Sensors and command kinds, as bits of HELLO's masks.
SENSOR_BITS = {"position": 1, "velocity": 2, "torque": 4, "fsr": 8, "emg": 16}
COMMAND_BITS = {"torque": 1, "position": 2, "velocity": 4}


@dataclass(frozen=True)
class Message:
    """One decoded message: the header fields and the payload as a dict (see PAYLOADS)."""

    type: MsgType
    seq: int = 0
    time_us: int = 0
    payload: dict[str, Any] = field(default_factory=dict)
    version: int = PROTOCOL_VERSION

    def __getitem__(self, key: str) -> Any:
        return self.payload[key]


# --------------------------------------------------------------------------- COBS


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data``: the result holds no zero byte (the frame delimiter is appended
    by :func:`encode`, not here)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Invert :func:`cobs_encode`; raise ProtocolError for a zero byte or a truncated block."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError(f"COBS: zero byte at offset {i} inside a frame")
        end = i + code
        if end > n:
            raise ProtocolError(f"COBS: block at offset {i} runs past the end of the frame")
        block = data[i + 1 : end]
        if 0 in block:
            raise ProtocolError("COBS: zero byte inside a block")
        out += block
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


# --------------------------------------------------------------------------- payloads

_U8, _U16, _U32, _F32 = struct.Struct("<B"), struct.Struct("<H"), struct.Struct("<I"), "<f"


class _Cursor:
    """Reads a payload left to right; every shortfall is a ProtocolError."""

    def __init__(self, data: bytes, what: str) -> None:
        self.data, self.pos, self.what = data, 0, what

    def take(self, fmt: str | struct.Struct) -> tuple:
        s = fmt if isinstance(fmt, struct.Struct) else struct.Struct(fmt)
        if self.pos + s.size > len(self.data):
            raise ProtocolError(f"{self.what}: payload too short ({len(self.data)} bytes)")
        values = s.unpack_from(self.data, self.pos)
        self.pos += s.size
        return values

    def u8(self) -> int:
        return self.take(_U8)[0]

    def count(self, limit: int = MAX_DOFS) -> int:
        n = self.u8()
        if n > limit:
            raise ProtocolError(f"{self.what}: count {n} exceeds {limit}")
        return n

    def floats(self, n: int) -> list[float]:
        return list(self.take(f"<{n}f")) if n else []

    def text(self) -> str:
        n = self.u8()
        if self.pos + n > len(self.data):
            raise ProtocolError(f"{self.what}: string runs past the end of the payload")
        raw = self.data[self.pos : self.pos + n]
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError(f"{self.what}: a string is not valid UTF-8") from exc

    def done(self) -> None:
        if self.pos != len(self.data):
            raise ProtocolError(
                f"{self.what}: {len(self.data) - self.pos} unexpected byte(s) after the payload"
            )


def _text(s: str) -> bytes:
    raw = s.encode("utf-8")
    if len(raw) > 255:
        raise ProtocolError(f"a string is {len(raw)} bytes long; at most 255")
    return _U8.pack(len(raw)) + raw


def _per_dof(values: list[float] | tuple[float, ...], what: str) -> bytes:
    n = len(values)
    if n > MAX_DOFS:
        raise ProtocolError(f"{what}: {n} DOFs; at most {MAX_DOFS}")
    return _U8.pack(n) + struct.pack(f"<{n}f", *values)


def _rows(rows: list, width: int, what: str) -> bytes:
    if len(rows) > MAX_DOFS:
        raise ProtocolError(f"{what}: {len(rows)} DOFs; at most {MAX_DOFS}")
    out = bytearray(_U8.pack(len(rows)))
    for row in rows:
        if len(row) != width:
            raise ProtocolError(f"{what}: each DOF needs {width} values, got {len(row)}")
        out += struct.pack(f"<{width}f", *row)
    return bytes(out)


def _enc_hello(p: dict) -> bytes:
    out = bytearray(struct.pack("<HHBB", p["rate_hz"], p["host_timeout_ms"], p["sensors"],
                                p["commands"]))  # fmt: skip
    dofs = p["dofs"]
    if not 1 <= len(dofs) <= MAX_DOFS:
        raise ProtocolError(f"HELLO: 1 to {MAX_DOFS} DOFs, got {len(dofs)}")
    _check_hello_text(p["name"], p["firmware"], [d["name"] for d in dofs])
    out += _text(p["name"]) + _text(p["firmware"])
    out += _U8.pack(len(dofs))
    for d in dofs:
        out += _text(d["name"])
        out += struct.pack("<fffI", d["torque_limit_nm"], d["position_min_rad"],
                           d["position_max_rad"], d["encoder_counts_per_rev"])  # fmt: skip
    return bytes(out)


def _dec_hello(c: _Cursor) -> dict:
    rate, timeout, sensors, commands = c.take("<HHBB")
    name, firmware = c.text(), c.text()
    n = c.count()
    if n < 1:
        raise ProtocolError("HELLO: a device has at least one DOF")
    dofs = []
    for _ in range(n):
        dof = c.text()
        lim, lo, hi, counts = c.take("<fffI")
        dofs.append({"name": dof, "torque_limit_nm": lim, "position_min_rad": lo,
                     "position_max_rad": hi, "encoder_counts_per_rev": counts})  # fmt: skip
    _check_hello_text(name, firmware, [d["name"] for d in dofs])
    return {"rate_hz": rate, "host_timeout_ms": timeout, "sensors": sensors,
            "commands": commands, "name": name, "firmware": firmware, "dofs": dofs}  # fmt: skip


def _enc_config(p: dict) -> bytes:
    items = p["values"]
    out = bytearray(_U8.pack(len(items)))
    for key, value in items.items():
        out += struct.pack("<Bf", int(ConfigKey(key)), value)
    return bytes(out)


def _dec_config(c: _Cursor) -> dict:
    n = c.count(len(ConfigKey))
    values = {}
    for _ in range(n):
        key, value = c.take("<Bf")
        try:
            config_key = ConfigKey(key)
        except ValueError as exc:
            raise ProtocolError(f"CONFIG: unknown key {key}") from exc
        if config_key in values:
            raise ProtocolError(f"CONFIG: key {key} given twice")
        values[config_key] = value
    return {"values": values}


def _enc_sample(p: dict) -> bytes:
    return struct.pack("<HI", p["ack_seq"], p["status"]) + _rows(
        [(a, b, c) for a, b, c in zip(p["position_rad"], p["velocity_rad_s"], p["torque_nm"],
                                      strict=True)], 3, "SAMPLE")  # fmt: skip


def _dec_sample(c: _Cursor) -> dict:
    ack, status = c.take("<HI")
    n = c.count()
    rows = [c.take("<3f") for _ in range(n)]
    return {"ack_seq": ack, "status": status, "position_rad": [r[0] for r in rows],
            "velocity_rad_s": [r[1] for r in rows], "torque_nm": [r[2] for r in rows]}  # fmt: skip


def _enc_fault(p: dict) -> bytes:
    return struct.pack("<BB", int(DeviceFault(p["code"])), p["dof"]) + _text(p["message"])


def _dec_fault(c: _Cursor) -> dict:
    code, dof = c.take("<BB")
    try:
        fault = DeviceFault(code)
    except ValueError as exc:
        raise ProtocolError(f"FAULT: unknown code {code}") from exc
    return {"code": fault, "dof": dof, "message": c.text()}


def _enc_ack(p: dict) -> bytes:
    # the acknowledged type is the code received, which may be one this side does not know
    kind = int(p["type"])
    if not 0 <= kind <= 255:
        raise ProtocolError(f"ACK: message type code {kind} is not a byte")
    return struct.pack("<HBB", p["seq"], kind, int(AckStatus(p["status"]))) + (
        _text(p.get("reason", ""))
    )


def _dec_ack(c: _Cursor) -> dict:
    seq, kind, status = c.take("<HBB")
    try:
        acked, result = MsgType(kind), AckStatus(status)
    except ValueError as exc:
        raise ProtocolError(f"ACK: unknown message type {kind} or status {status}") from exc
    return {"seq": seq, "type": acked, "status": result, "reason": c.text()}


def _enc_trial(p: dict) -> bytes:
    return _U8.pack(1 if p["begin"] else 0) + _per_dof(p.get("target_rad", []), "TRIAL")


def _dec_trial(c: _Cursor) -> dict:
    flag = c.u8()
    if flag > 1:
        raise ProtocolError(f"TRIAL: begin flag must be 0 or 1, got {flag}")
    return {"begin": bool(flag), "target_rad": c.floats(c.count())}


def _enc_cursor(p: dict) -> bytes:
    return _rows(p["rows"], 4, "CURSOR")


def _dec_cursor(c: _Cursor) -> dict:
    return {"rows": [list(c.take("<4f")) for _ in range(c.count())]}


def _enc_json(p: dict) -> bytes:
    raw = p["json"].encode("utf-8")
    return _U16.pack(len(raw)) + raw


def _dec_json(c: _Cursor) -> dict:
    (n,) = c.take(_U16)
    if c.pos + n > len(c.data):
        raise ProtocolError("PATIENT: text runs past the end of the payload")
    raw = c.data[c.pos : c.pos + n]
    c.pos += n
    try:
        return {"json": raw.decode("utf-8")}
    except UnicodeDecodeError as exc:
        raise ProtocolError("PATIENT: text is not valid UTF-8") from exc


def _empty_enc(p: dict) -> bytes:
    return b""


def _empty_dec(c: _Cursor) -> dict:
    return {}


def _floats_enc(key: str):
    return lambda p: _per_dof(p[key], key)


def _floats_dec(key: str):
    return lambda c: {key: c.floats(c.count())}


def _enc_position(p: dict) -> bytes:
    rows = list(zip(p["position_rad"], p["speed_rad_s"], strict=True))
    return _rows(rows, 2, "CMD_POSITION")


def _dec_position(c: _Cursor) -> dict:
    rows = [c.take("<2f") for _ in range(c.count())]
    return {"position_rad": [r[0] for r in rows], "speed_rad_s": [r[1] for r in rows]}


#: Per message type: (encode payload dict -> bytes, decode cursor -> payload dict).
PAYLOADS = {
    MsgType.HELLO: (_enc_hello, _dec_hello),
    MsgType.HELLO_REQUEST: (_empty_enc, _empty_dec),
    MsgType.CONFIG_SET: (_enc_config, _dec_config),
    MsgType.CONFIG_GET: (_empty_enc, _empty_dec),
    MsgType.CONFIG: (_enc_config, _dec_config),
    MsgType.CMD_TORQUE: (_floats_enc("torque_nm"), _floats_dec("torque_nm")),
    MsgType.CMD_POSITION: (_enc_position, _dec_position),
    MsgType.CMD_VELOCITY: (_floats_enc("velocity_rad_s"), _floats_dec("velocity_rad_s")),
    MsgType.CMD_STOP: (_empty_enc, _empty_dec),
    MsgType.CMD_RESET: (_empty_enc, _empty_dec),
    MsgType.SAMPLE: (_enc_sample, _dec_sample),
    MsgType.HEARTBEAT: (_empty_enc, _empty_dec),
    MsgType.FAULT: (_enc_fault, _dec_fault),
    MsgType.ACK: (_enc_ack, _dec_ack),
    MsgType.TRIAL: (_enc_trial, _dec_trial),
    MsgType.CURSOR: (_enc_cursor, _dec_cursor),
    MsgType.PATIENT: (_enc_json, _dec_json),
}


# --------------------------------------------------------------------------- frames


def encode(msg: Message) -> bytes:
    """The frame of ``msg`` on the wire, delimiter included."""
    try:
        kind = MsgType(msg.type)
        payload = PAYLOADS[kind][0](msg.payload)
        header = HEADER.pack(msg.version, int(kind), msg.seq & 0xFFFF, msg.time_us)
    except (KeyError, TypeError, ValueError, OverflowError, struct.error) as exc:
        if isinstance(exc, ProtocolError):
            raise
        raise ProtocolError(f"cannot encode {msg.type!r}: {exc}") from exc
    body = header + payload
    body += CRC.pack(zlib.crc32(body))
    if len(body) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame body of {len(body)} bytes exceeds {MAX_FRAME_BYTES}")
    return cobs_encode(body) + b"\x00"


def decode(frame: bytes) -> Message:
    """Parse one frame (with or without its trailing zero); raise ProtocolError if malformed.

    Checked in this order: COBS, length, CRC, protocol version, message type, payload layout.
    """
    if frame.endswith(b"\x00"):
        frame = frame[:-1]
    if not frame:
        raise ProtocolError("empty frame")
    if len(frame) > MAX_FRAME_BYTES + MAX_FRAME_BYTES // 254 + 2:
        raise ProtocolError(f"frame of {len(frame)} bytes is longer than any valid frame")
    body = cobs_decode(bytes(frame))
    if len(body) < HEADER.size + CRC.size:
        raise ProtocolError(f"frame body of {len(body)} bytes is shorter than header + CRC")
    if len(body) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame body of {len(body)} bytes exceeds {MAX_FRAME_BYTES}")
    (crc,) = CRC.unpack_from(body, len(body) - CRC.size)
    if zlib.crc32(body[: -CRC.size]) != crc:
        raise ProtocolError("CRC mismatch")
    version, kind, seq, time_us = HEADER.unpack_from(body)
    if version != PROTOCOL_VERSION:
        raise ProtocolError(
            f"protocol version {version}; this host speaks {PROTOCOL_VERSION}", version=version
        )
    header = (version, kind, seq, time_us)
    try:
        mtype = MsgType(kind)
    except ValueError as exc:
        raise ProtocolError(f"unknown message type 0x{kind:02x}", header) from exc
    cursor = _Cursor(body[HEADER.size : -CRC.size], mtype.name)
    try:
        payload = PAYLOADS[mtype][1](cursor)
        cursor.done()
    except ProtocolError as exc:
        raise ProtocolError(str(exc), header) from exc
    return Message(mtype, seq, time_us, payload, version)


class FrameReader:
    """Splits a byte stream into messages; malformed frames are dropped and counted.

    ``feed(data)`` returns the messages completed by ``data``. ``dropped`` counts the frames
    that failed :func:`decode` (``last_error`` says why); a frame longer than any valid frame is
    discarded up to the next delimiter. ``answerable`` collects the errors of dropped frames
    that were sound but for their type or payload (their ``header`` set), for a device to answer;
    the caller empties it. ``on_drop``, when given, is called with every dropped frame's error.
    """

    def __init__(self, on_drop: Callable[[ProtocolError], None] | None = None) -> None:
        self.on_drop = on_drop
        self._buf = bytearray()
        self._overflow = False
        self.dropped = 0
        self.last_error: ProtocolError | None = None
        self.answerable: list[ProtocolError] = []

    def feed(self, data: bytes) -> list[Message]:
        out = []
        limit = MAX_FRAME_BYTES + MAX_FRAME_BYTES // 254 + 2
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._buf += data[start:]
                if len(self._buf) > limit:
                    self._buf.clear()
                    self._overflow = True
                break
            chunk = data[start:end]
            start = end + 1
            if self._overflow:  # the tail of an over-long frame
                self._overflow = False
                self._buf.clear()
                self._drop(ProtocolError("frame longer than any valid frame"))
                continue
            frame = bytes(self._buf) + chunk if self._buf else chunk
            self._buf.clear()
            if not frame:
                continue  # back-to-back delimiters: an idle line, not an error
            try:
                out.append(decode(frame))
            except ProtocolError as exc:
                self._drop(exc)
        return out

    def _drop(self, exc: ProtocolError) -> None:
        self.dropped += 1
        self.last_error = exc
        if exc.header is not None and len(self.answerable) < 64:
            self.answerable.append(exc)
        if self.on_drop is not None:
            self.on_drop(exc)
