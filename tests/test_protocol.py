"""The device wire protocol (docs/protocol.md; asneeded.devices.protocol).

tests/data/protocol_vectors.json holds reference frames: each decodes to its message and the
message encodes to the same bytes, and each is checked against a COBS decoder and a bitwise
CRC-32 written here from the document. The published COBS examples and the CRC-32 check value pin
the two algorithms. FrameReader must split any chunking of a stream and resynchronize after noise.
The fuzz test feeds more than 100,000 random and mutated frames to decode and to FrameReader.
"""

from __future__ import annotations

import json
import math
import random
import re
import struct
import time
import zlib
from enum import Enum
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asneeded.devices.protocol import (
    MAX_FRAME_BYTES,
    PROTOCOL_VERSION,
    AckStatus,
    ConfigKey,
    DeviceFault,
    FrameReader,
    Message,
    MsgType,
    ProtocolError,
    cobs_decode,
    cobs_encode,
    decode,
    encode,
    is_firmware_version,
    is_model_identifier,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = json.loads((ROOT / "tests" / "data" / "protocol_vectors.json").read_text(encoding="utf-8"))
VECTORS: list[dict] = DATA["vectors"]
INVALID: list[dict] = DATA["invalid"]
#: The longest run of bytes between two delimiters that can be a valid frame.
MAX_ENCODED = MAX_FRAME_BYTES + MAX_FRAME_BYTES // 254 + 2
NAN, INF = float("nan"), float("inf")

# --------------------------------------------------------------------------- helpers


def ref_crc32(data: bytes) -> int:
    """CRC-32 bit by bit as docs/protocol.md states it (reflected 0xEDB88320, init and final
    xor 0xFFFFFFFF); slow, for the vectors only."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def ref_cobs_decode(data: bytes) -> bytes | None:
    """COBS decoding as docs/protocol.md states it; None where ``data`` is not valid COBS."""
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data) or 0 in data[i + 1 : i + code]:
            return None
        out += data[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def cobs_codes(encoded: bytes) -> list[int]:
    """The block codes of a COBS-encoded frame (no delimiter)."""
    codes, i = [], 0
    while i < len(encoded):
        codes.append(encoded[i])
        i += encoded[i]
    return codes


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def to_json(value: Any) -> Any:
    """A message (or a part of one) in the vectors' JSON convention."""
    if isinstance(value, Message):
        return {
            "type": value.type.name,
            "seq": value.seq,
            "time_us": value.time_us,
            "payload": to_json(value.payload),
        }
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, dict):
        return {(k.name if isinstance(k, Enum) else k): to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    return value


_FLOAT_KEYS = {
    "torque_nm",
    "position_rad",
    "velocity_rad_s",
    "speed_rad_s",
    "target_rad",
    "rows",
    "torque_limit_nm",
    "position_min_rad",
    "position_max_rad",
}
_NONFINITE = {"nan": NAN, "inf": INF, "-inf": -INF}


def _floats(value: Any) -> Any:
    if isinstance(value, list):
        return [_floats(v) for v in value]
    return _NONFINITE[value] if isinstance(value, str) else float(value)


def _payload_from_json(kind: MsgType, payload: dict) -> dict:
    out: dict[str, Any] = {}
    for key, value in payload.items():
        if key in _FLOAT_KEYS:
            out[key] = _floats(value)
        elif key == "dofs":
            out[key] = [_payload_from_json(kind, dof) for dof in value]
        elif key == "values":
            out[key] = {ConfigKey[k]: _floats(v) for k, v in value.items()}
        elif kind is MsgType.ACK and key == "type":
            out[key] = MsgType[value]
        elif kind is MsgType.ACK and key == "status":
            out[key] = AckStatus[value]
        elif kind is MsgType.FAULT and key == "code":
            out[key] = DeviceFault[value]
        else:
            out[key] = value
    return out


def from_json(obj: dict) -> Message:
    kind = MsgType[obj["type"]]
    return Message(kind, obj["seq"], obj["time_us"], _payload_from_json(kind, obj["payload"]))


def has_nan(value: Any) -> bool:
    if isinstance(value, float):
        return math.isnan(value)
    if isinstance(value, dict):
        return any(has_nan(v) for v in value.values())
    if isinstance(value, list | tuple):
        return any(has_nan(v) for v in value)
    return False


def check_accepted(frame: bytes, msg: Message) -> None:
    """``decode(frame)`` returned ``msg``: the frame's body must carry a correct CRC-32 and a
    version-1 header that says what ``msg`` says, and ``msg`` must re-encode to a frame that
    decodes to it again (with the very same body unless a NaN's bits were normalized)."""
    raw = frame[:-1] if frame.endswith(b"\x00") else frame
    body = ref_cobs_decode(raw)
    assert body is not None and 16 <= len(body) <= MAX_FRAME_BYTES
    assert zlib.crc32(body[:-4]) == int.from_bytes(body[-4:], "little")
    assert struct.unpack_from("<BBHQ", body) == (PROTOCOL_VERSION, msg.type, msg.seq, msg.time_us)
    again = encode(msg)
    assert to_json(decode(again)) == to_json(msg)
    if not has_nan(msg.payload):
        assert ref_cobs_decode(again[:-1]) == body


def try_decode(frame: bytes) -> Message | None:
    """decode, which may refuse a frame with ProtocolError and nothing else."""
    try:
        return decode(frame)
    except ProtocolError:
        return None
    except Exception as exc:  # the bug this test exists to find
        pytest.fail(f"decode({frame.hex()}) raised {exc!r} instead of ProtocolError")


def feed_in_chunks(reader: FrameReader, stream: bytes, sizes: list[int]) -> list[Message]:
    out: list[Message] = []
    pos, k = 0, 0
    while pos < len(stream):
        size = sizes[k % len(sizes)]
        out += reader.feed(stream[pos : pos + size])
        pos += size
        k += 1
    return out


def reader_model(stream: bytes) -> tuple[list[Message], int]:
    """What FrameReader must return for ``stream``: the decodable runs between delimiters, in
    order, and the number of non-empty runs that are not (a trailing unterminated run is pending,
    neither)."""
    runs = [run for run in stream.split(b"\x00")[:-1] if run]
    msgs = [m for m in map(try_decode, runs) if m is not None]
    return msgs, len(runs) - len(msgs)


# --------------------------------------------------------------------------- the vectors


def test_vectors_cover_every_type_and_the_edge_cases():
    frames = [bytes.fromhex(v["hex"]) for v in VECTORS]
    assert {v["message"]["type"] for v in VECTORS} == {t.name for t in MsgType}
    assert all(v["hex"] == v["hex"].lower() for v in VECTORS + INVALID)
    assert any(v["message"]["seq"] == 65535 for v in VECTORS)
    assert any(v["message"]["time_us"] >= 2**63 for v in VECTORS)
    assert any("nan" in json.dumps(v["message"]["payload"]) for v in VECTORS)
    codes = [cobs_codes(f[:-1]) for f in frames]
    assert any(0xFF in c for c in codes), "no frame with a 254-byte COBS block"
    assert any(c[-2:] == [0xFF, 0x01] for c in codes), "no body of exactly 254 non-zero bytes"
    assert any(len(f) == MAX_FRAME_BYTES + 5 for f in frames), "no frame of the largest body"
    # zero bytes inside a body: many one-byte blocks (code 0x01 = a zero right after a zero)
    assert any(c.count(1) >= 4 for c in codes)


def check_vector_decodes(vector: dict) -> None:
    """A valid vector's frame decodes to its message, with or without its delimiter, and
    FrameReader takes it as one message."""
    frame = bytes.fromhex(vector["hex"])
    msg = decode(frame)
    assert to_json(msg) == vector["message"]
    assert msg.version == PROTOCOL_VERSION
    assert decode(frame[:-1]) == msg or has_nan(msg.payload)  # the delimiter is optional
    if not has_nan(msg.payload):
        assert msg == from_json(vector["message"])
    reader = FrameReader()
    assert [to_json(m) for m in reader.feed(frame)] == [vector["message"]]
    assert reader.dropped == 0


def check_vector_encodes(vector: dict) -> None:
    """A valid vector's message encodes to its frame, byte for byte."""
    assert encode(from_json(vector["message"])).hex() == vector["hex"]


def check_vector_by_the_document(vector: dict) -> None:
    """A valid vector's frame checked with the document's algorithms, not the module's."""
    frame = bytes.fromhex(vector["hex"])
    assert frame.endswith(b"\x00") and 0 not in frame[:-1]
    body = ref_cobs_decode(frame[:-1])
    assert body is not None and 16 <= len(body) <= MAX_FRAME_BYTES
    (crc,) = struct.unpack("<I", body[-4:])
    assert ref_crc32(body[:-4]) == crc == zlib.crc32(body[:-4])
    m = vector["message"]
    assert struct.unpack_from("<BBHQ", body) == (1, MsgType[m["type"]], m["seq"], m["time_us"])


def check_invalid_vector(vector: dict) -> None:
    """An invalid vector's frame is refused with its reason, by decode and by FrameReader."""
    frame = bytes.fromhex(vector["hex"])
    try:
        decode(frame)
    except ProtocolError as exc:
        assert vector["reason"] in str(exc), f"refused for another reason: {exc}"
    else:
        raise AssertionError("decode accepted it")
    if frame.count(0) == 1 and frame.endswith(b"\x00") and len(frame) > 1:
        reader = FrameReader()
        assert reader.feed(frame) == []
        assert reader.dropped == 1
        assert vector["reason"] in str(reader.last_error)


VALID_CHECKS = (check_vector_decodes, check_vector_encodes, check_vector_by_the_document)


def vector_failures(path: Path) -> list[str]:
    """Every check of this module's vector tests run on the vectors file at ``path``: one line
    per failed check, naming the vector (empty if all pass). The firmware's tests run the C
    codec on the same file and use this to show that a corrupted file fails both."""
    data = json.loads(path.read_text(encoding="utf-8"))
    runs = [(check, "vector", v) for v in data["vectors"] for check in VALID_CHECKS]
    runs += [(check_invalid_vector, "invalid vector", v) for v in data["invalid"]]
    failures = []
    for check, kind, vector in runs:
        try:
            check(vector)
        except Exception as exc:  # an AssertionError, a ProtocolError or a malformed entry
            failures.append(f"{kind} {vector.get('name')!r}: {check.__name__}: {exc!r}")
    return failures


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"][:60] for v in VECTORS])
def test_vector_decodes_to_its_message(vector: dict):
    check_vector_decodes(vector)


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"][:60] for v in VECTORS])
def test_vector_message_encodes_to_its_frame(vector: dict):
    check_vector_encodes(vector)


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"][:60] for v in VECTORS])
def test_vector_frame_by_the_document(vector: dict):
    check_vector_by_the_document(vector)


def test_vector_file_has_no_failures():
    assert vector_failures(ROOT / "tests" / "data" / "protocol_vectors.json") == []


#: docs/protocol.md's worked example: SAMPLE seq 42 at 1.234567 s, acknowledging command 41,
#: streaming with motors enabled, one DOF at 0.5 rad, -1.25 rad/s, 2 N·m.
WORKED_EXAMPLE = "0401202a0487d612010101010229020c010102010101023f0103a0bf0101064052f3920300"


def test_worked_example_field_by_field():
    body = (
        bytes([1, 0x20])
        + (42).to_bytes(2, "little")
        + (1_234_567).to_bytes(8, "little")
        + (41).to_bytes(2, "little")
        + (0b1100).to_bytes(4, "little")
        + bytes([1])
        + bytes.fromhex("0000003f")
        + bytes.fromhex("0000a0bf")
        + bytes.fromhex("00000040")
    )
    assert len(body) == 31
    crc = ref_crc32(body)
    assert crc == 0x0392F352
    body += crc.to_bytes(4, "little")
    # COBS by hand: each zero becomes the distance to the next zero (or to the end)
    by_hand = bytes.fromhex(
        "04 01202a 04 87d612 01 01 01 01 02 29 02 0c 01 01 02 01 01 01 02 3f 01 03 a0bf 01 01"
        " 06 40 52f39203 00"
    )
    assert cobs_encode(body) + b"\x00" == by_hand == bytes.fromhex(WORKED_EXAMPLE)
    [vector] = [v for v in VECTORS if v["hex"] == WORKED_EXAMPLE]
    payload = {
        "ack_seq": 41,
        "status": 12,
        "position_rad": [0.5],
        "velocity_rad_s": [-1.25],
        "torque_nm": [2.0],
    }
    assert vector["message"]["payload"] == payload
    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    assert WORKED_EXAMPLE in re.sub(r"\s", "", doc), "docs/protocol.md shows another frame"


@pytest.mark.parametrize("vector", INVALID, ids=[v["name"][:60] for v in INVALID])
def test_invalid_vector_is_refused(vector: dict):
    check_invalid_vector(vector)


def test_invalid_vectors_cover_the_failure_kinds():
    reasons = {v["reason"] for v in INVALID}
    for needed in (
        "empty frame",
        "CRC mismatch",
        "protocol version",
        "unknown message type",
        "too short",
        "unexpected byte",
        "COBS",
        "exceeds 1024",
        "HELLO name is not a model identifier",
        "HELLO firmware string is not a version",
        "HELLO name of DOF 1 is not an identifier",
    ):
        assert any(needed in r for r in reasons), needed


# --------------------------------------------------------------------------- HELLO's strings

FREE_TEXT = "John Smith, born 1980-01-01, john.smith@example.com"
_ID_CHARS = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")


def _hello(name: str = "elbow-exo", firmware: str = "1.0.0", dof: str = "elbow") -> Message:
    return Message(
        MsgType.HELLO,
        payload={
            "rate_hz": 100,
            "host_timeout_ms": 250,
            "sensors": 1,
            "commands": 4,
            "name": name,
            "firmware": firmware,
            "dofs": [
                {
                    "name": dof,
                    "torque_limit_nm": 1.0,
                    "position_min_rad": 0.0,
                    "position_max_rad": 1.0,
                    "encoder_counts_per_rev": 4096,
                }
            ],
        },
    )


def test_free_text_in_hello_is_refused_without_repeating_it():
    """The issue's device: a HELLO name that is a person's name, birth date and e-mail."""
    vector = next(v for v in INVALID if "name is free text" in v["name"])
    with pytest.raises(ProtocolError) as err:
        decode(bytes.fromhex(vector["hex"]))
    assert str(err.value) == (
        "the device's HELLO name is not a model identifier (1-32 of A-Z a-z 0-9 . _ -)"
    )
    assert err.value.header is not None and err.value.header[1] == MsgType.HELLO
    for field in ("name", "firmware", "dof"):
        with pytest.raises(ProtocolError) as err:
            encode(_hello(**{field: FREE_TEXT}))  # the encoder refuses it too
        assert "John" not in str(err.value) and "example" not in str(err.value)


def test_hello_strings_at_the_rules_edges():
    for name in ("a", "0", "A" * 32, "mahi-exo-ii", "elbow_exo.v2", "emulated-mahi-exo-ii"):
        assert decode(encode(_hello(name=name, dof=name)))["name"] == name
    for firmware in ("1", "1.4.2", "fw-2.0.1+teensy41", "asneeded-emulator-0.1.0", "9" * 32):
        assert decode(encode(_hello(firmware=firmware)))["firmware"] == firmware
    for bad in ("", "A" * 33, "-exo", ".exo", "_exo", "exo 2", "exo\n", "exö", "exo+1", "exo/1"):
        assert not is_model_identifier(bad), bad
    for bad in ("", "9" * 33, "+1", "fw 1.0", "1.0\t", "1.0;", "1.0é"):
        assert not is_firmware_version(bad), bad
    assert not is_model_identifier(None) and not is_firmware_version(1.0)


@settings(max_examples=300, deadline=None)
@given(name=st.text(max_size=40), firmware=st.text(alphabet="ab1.+- _é", max_size=40))
def test_hello_accepts_exactly_the_strings_of_the_rules(name: str, firmware: str):
    """The rules written out (character sets, length, first character) against the module."""
    name_ok = 1 <= len(name) <= 32 and set(name) <= _ID_CHARS and name[0] not in "._-"
    fw_ok = (
        1 <= len(firmware) <= 32
        and set(firmware) <= _ID_CHARS | {"+"}
        and firmware[0] not in "._+-"
    )
    assert is_model_identifier(name) == name_ok
    assert is_firmware_version(firmware) == fw_ok
    if len(name.encode("utf-8")) <= 255 and len(firmware.encode("utf-8")) <= 255:
        ok = name_ok and fw_ok
        if ok:
            assert decode(encode(_hello(name=name, firmware=firmware)))["name"] == name
        else:
            with pytest.raises(ProtocolError, match="HELLO"):
                encode(_hello(name=name, firmware=firmware))


# --------------------------------------------------------------------------- CRC and COBS


def test_crc32_check_value():
    assert ref_crc32(b"123456789") == zlib.crc32(b"123456789") == 0xCBF43926
    assert ref_crc32(b"") == zlib.crc32(b"") == 0


_RUN_254 = bytes(range(1, 255))  # 01 02 ... fe

#: (data, COBS encoding); the published examples (Cheshire & Baker 1999; Wikipedia's list).
COBS_EXAMPLES = [
    (b"", b"\x01"),
    (bytes.fromhex("00"), bytes.fromhex("0101")),
    (bytes.fromhex("0000"), bytes.fromhex("010101")),
    (bytes.fromhex("001100"), bytes.fromhex("01021101")),
    (bytes.fromhex("11220033"), bytes.fromhex("0311220233")),
    (bytes.fromhex("11223344"), bytes.fromhex("0511223344")),
    (bytes.fromhex("11000000"), bytes.fromhex("0211010101")),
    # 254 non-zero bytes: one full block (code ff), then the final block, empty (code 01)
    (_RUN_254, b"\xff" + _RUN_254 + b"\x01"),
    (b"\x00" + _RUN_254, b"\x01\xff" + _RUN_254 + b"\x01"),
    # 255 non-zero bytes: a full block, then a block of one
    (_RUN_254 + b"\xff", b"\xff" + _RUN_254 + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize(
    "data, encoded", COBS_EXAMPLES, ids=[e[0][:4].hex() or "empty" for e in COBS_EXAMPLES]
)
def test_cobs_examples(data: bytes, encoded: bytes):
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data
    assert ref_cobs_decode(encoded) == data


def test_cobs_accepts_the_form_without_the_final_empty_block():
    """Some COBS encoders (Wikipedia's C code among them) drop the final 01 after a full block:
    receivers must accept both forms (docs/protocol.md)."""
    assert cobs_decode(b"\xff" + _RUN_254) == _RUN_254
    assert cobs_decode(b"\x01\xff" + _RUN_254) == b"\x00" + _RUN_254
    [vector] = [v for v in VECTORS if cobs_codes(bytes.fromhex(v["hex"])[:-1])[-2:] == [255, 1]]
    frame = bytes.fromhex(vector["hex"])
    assert frame.endswith(b"\x01\x00")
    assert to_json(decode(frame[:-2] + b"\x00")) == vector["message"]


@pytest.mark.parametrize("bad", ["00", "0511", "031100", "02", "ff" + "01" * 253, "0300"])
def test_cobs_refuses_malformed(bad: str):
    with pytest.raises(ProtocolError, match="COBS"):
        cobs_decode(bytes.fromhex(bad))


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=1500))
def test_cobs_round_trip(data: bytes):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(encoded) == data
    assert ref_cobs_decode(encoded) == data


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_cobs_decode_random_input(data: bytes):
    try:
        out = cobs_decode(data)
    except ProtocolError:
        assert ref_cobs_decode(data) is None
    else:
        assert out == ref_cobs_decode(data)
        assert cobs_decode(cobs_encode(out)) == out


# --------------------------------------------------------------------------- encoder


_TEXT = "abcdefghijklmnopqrstuvwxyz ABC-_.:;0123456789éü°µ→"


def _text(rng: random.Random, most: int) -> str:
    return "".join(rng.choice(_TEXT) for _ in range(rng.randint(0, most)))


_IDENT_FIRST = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789"


def _ident(rng: random.Random, rest: str = "._-") -> str:
    """A HELLO name (or, with "+" in ``rest``, a firmware version): 1-32 characters."""
    tail = _IDENT_FIRST + rest
    return rng.choice(_IDENT_FIRST) + "".join(rng.choice(tail) for _ in range(rng.randint(0, 31)))


def _value(rng: random.Random) -> float:
    if rng.random() < 0.08:
        return rng.choice([0.0, -0.0, NAN, INF, -INF, f32(1e-45), f32(3.4028234663852886e38)])
    return f32(rng.uniform(-20.0, 20.0))


def random_message(rng: random.Random) -> Message:
    """Any message the encoder accepts, with random contents."""
    kind = rng.choice(list(MsgType))
    n = rng.randint(0, 16)
    vals = [_value(rng) for _ in range(n)]
    p: dict[str, Any]
    if kind is MsgType.HELLO:
        p = {
            "rate_hz": rng.randrange(65536),
            "host_timeout_ms": rng.randrange(65536),
            "sensors": rng.randrange(32),
            "commands": rng.randrange(8),
            "name": _ident(rng),
            "firmware": _ident(rng, "._+-"),
            "dofs": [
                {
                    "name": _ident(rng),
                    "torque_limit_nm": _value(rng),
                    "position_min_rad": _value(rng),
                    "position_max_rad": _value(rng),
                    "encoder_counts_per_rev": rng.randrange(2**32),
                }
                for _ in range(max(n, 1))
            ],
        }
    elif kind in (MsgType.CONFIG_SET, MsgType.CONFIG):
        keys = rng.sample(list(ConfigKey), rng.randint(0, len(ConfigKey)))
        p = {"values": {k: _value(rng) for k in keys}}
    elif kind is MsgType.CMD_TORQUE:
        p = {"torque_nm": vals}
    elif kind is MsgType.CMD_VELOCITY:
        p = {"velocity_rad_s": vals}
    elif kind is MsgType.CMD_POSITION:
        p = {"position_rad": vals, "speed_rad_s": [_value(rng) for _ in vals]}
    elif kind is MsgType.SAMPLE:
        p = {
            "ack_seq": rng.randrange(65536),
            "status": rng.randrange(2**32),
            "position_rad": vals,
            "velocity_rad_s": [_value(rng) for _ in vals],
            "torque_nm": [_value(rng) for _ in vals],
        }
    elif kind is MsgType.FAULT:
        p = {
            "code": rng.choice(list(DeviceFault)),
            "dof": rng.randrange(256),
            "message": _text(rng, 80),
        }
    elif kind is MsgType.ACK:
        p = {
            "seq": rng.randrange(65536),
            "type": rng.choice(list(MsgType)),
            "status": rng.choice(list(AckStatus)),
            "reason": _text(rng, 80),
        }
    elif kind is MsgType.TRIAL:
        p = {"begin": rng.random() < 0.5, "target_rad": vals}
    elif kind is MsgType.CURSOR:
        p = {"rows": [[_value(rng) for _ in range(4)] for _ in vals]}
    elif kind is MsgType.PATIENT:
        p = {
            "json": json.dumps(
                {_text(rng, 8): _text(rng, 40) for _ in range(n)}, ensure_ascii=False
            )
        }
    else:
        p = {}
    time_us = rng.choice([0, rng.randrange(2**32), rng.randrange(2**64), 2**64 - 1])
    return Message(kind, rng.randrange(65536), time_us, p)


def test_encoder_round_trip_random_messages():
    rng = random.Random(20240517)
    for _ in range(3000):
        msg = random_message(rng)
        frame = encode(msg)
        assert frame.endswith(b"\x00") and 0 not in frame[:-1]
        back = decode(frame)
        assert to_json(back) == to_json(msg)
        assert encode(back) == frame
        check_accepted(frame, back)


@pytest.mark.parametrize(
    "msg",
    [
        Message(MsgType.CMD_TORQUE, payload={"torque_nm": [1e39]}),  # beyond float32
        Message(MsgType.CMD_TORQUE, payload={"torque_nm": [0.0] * 17}),
        Message(MsgType.CMD_TORQUE, payload={}),
        Message(
            MsgType.SAMPLE,
            payload={
                "ack_seq": 70000,
                "status": 0,
                "position_rad": [],
                "velocity_rad_s": [],
                "torque_nm": [],
            },
        ),
        Message(MsgType.CMD_POSITION, payload={"position_rad": [1.0], "speed_rad_s": []}),
        Message(MsgType.CURSOR, payload={"rows": [[1.0, 2.0]]}),
        Message(MsgType.FAULT, payload={"code": 99, "dof": 0, "message": ""}),
        Message(MsgType.FAULT, payload={"code": 1, "dof": 0, "message": "x" * 256}),
        Message(MsgType.CONFIG, payload={"values": {9: 1.0}}),
        Message(MsgType.PATIENT, payload={"json": "x" * 1007}),  # body of 1025 bytes
        Message(MsgType.HEARTBEAT, time_us=-1),
        Message(MsgType.HEARTBEAT, time_us=2**64),
        Message(0x7F),
    ],
    ids=lambda m: str(m.payload)[:30] or str(m.type),
)
def test_encode_refuses_what_cannot_be_sent(msg: Message):
    with pytest.raises(ProtocolError):
        encode(msg)


def test_sequence_wraps_at_65536():
    assert decode(encode(Message(MsgType.HEARTBEAT, 65536 + 7))).seq == 7


# --------------------------------------------------------------------------- FrameReader

_GOOD = [bytes.fromhex(v["hex"]) for v in VECTORS]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_frame_reader_splits_any_chunking(data: st.DataObject):
    picks = data.draw(st.lists(st.integers(0, len(_GOOD) - 1), min_size=1, max_size=40))
    idle = data.draw(st.lists(st.integers(0, 2), min_size=len(picks), max_size=len(picks)))
    stream = b"".join(b"\x00" * k + _GOOD[i] for i, k in zip(picks, idle, strict=True))
    sizes = data.draw(st.lists(st.integers(1, 700), min_size=1, max_size=30))
    reader = FrameReader()
    out = feed_in_chunks(reader, stream, sizes)
    assert [to_json(m) for m in out] == [VECTORS[i]["message"] for i in picks]
    assert reader.dropped == 0 and reader.last_error is None


def _bad_piece(data: st.DataObject) -> bytes:
    """A run of bytes without zero, ending in a delimiter, that is no valid frame."""
    frame = _GOOD[data.draw(st.integers(0, len(_GOOD) - 1))][:-1]
    kind = data.draw(st.sampled_from(["garbage", "truncated", "bitflip", "lost bytes"]))
    if kind == "garbage":
        run = data.draw(st.binary(min_size=1, max_size=80)).replace(b"\x00", b"\x55")
    elif kind == "truncated":
        run = frame[: data.draw(st.integers(1, len(frame) - 1))]
    elif kind == "bitflip":
        i = data.draw(st.integers(0, len(frame) - 1))
        bit = data.draw(st.integers(0, 7))
        run = frame[:i] + bytes([frame[i] ^ (1 << bit) or 0x80]) + frame[i + 1 :]
    else:
        i = data.draw(st.integers(0, len(frame) - 2))
        run = frame[:i] + frame[i + data.draw(st.integers(1, 4)) :]
    assert 0 not in run
    return run + b"\x00"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_frame_reader_resynchronizes_after_noise(data: st.DataObject):
    pieces, expected, bad = [], [], 0
    for _ in range(data.draw(st.integers(1, 25))):
        if data.draw(st.booleans()):
            i = data.draw(st.integers(0, len(_GOOD) - 1))
            pieces.append(_GOOD[i])
            expected.append(VECTORS[i]["message"])
        else:
            piece = _bad_piece(data)
            if try_decode(piece) is not None:  # a mutation that made another valid frame
                continue
            pieces.append(piece)
            bad += 1
    sizes = data.draw(st.lists(st.integers(1, 300), min_size=1, max_size=20))
    reader = FrameReader()
    out = feed_in_chunks(reader, b"".join(pieces), sizes)
    assert [to_json(m) for m in out] == expected
    assert reader.dropped == bad
    assert (reader.last_error is None) == (bad == 0)


def test_frame_reader_noise_before_the_first_frame():
    """Line noise (a board's boot output) merges with the first frame unless a delimiter ends it:
    senders start with a 0x00 (docs/protocol.md)."""
    noise = bytes(range(1, 40))
    reader = FrameReader()
    assert reader.feed(noise + _GOOD[0] + _GOOD[1]) == [decode(_GOOD[1])]
    assert reader.dropped == 1
    reader = FrameReader()
    out = reader.feed(noise + b"\x00" + _GOOD[0] + _GOOD[1])
    assert out == [decode(_GOOD[0]), decode(_GOOD[1])]
    assert reader.dropped == 1


@pytest.mark.parametrize("chunk", [1, 7, 100, 5000])
def test_frame_reader_discards_an_overlong_run(chunk: int):
    reader = FrameReader()
    stream = _GOOD[3] + b"\x5a" * 5000 + b"\x00" + _GOOD[4] + b"\x5a" * (MAX_ENCODED + 1)
    stream += b"\x00" + _GOOD[5]
    out = feed_in_chunks(reader, stream, [chunk])
    assert [to_json(m) for m in out] == [VECTORS[i]["message"] for i in (3, 4, 5)]
    assert reader.dropped == 2
    assert "longer than any valid frame" in str(reader.last_error)
    # the discarded run never piles up in the reader
    reader.feed(b"\x5a" * 100_000)
    assert len(reader._buf) <= MAX_ENCODED


def test_frame_reader_takes_the_longest_valid_frame_byte_by_byte():
    [big] = [f for f in _GOOD if len(f) == MAX_FRAME_BYTES + 5]
    reader = FrameReader()
    out = feed_in_chunks(reader, big + big, [1])
    assert len(out) == 2 and reader.dropped == 0


# --------------------------------------------------------------------------- the fuzz

#: Valid frames to mutate: the vectors and a few hundred random messages.
_POOL = _GOOD + [encode(random_message(random.Random(seed))) for seed in range(400)]


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One to three random edits: bit flips, insertions, deletions, truncations, duplicated
    segments, swapped bytes, overwritten bytes."""
    buf = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 3))):
        op = rng.randrange(7)
        n = len(buf)
        if op == 1 or n < 2:  # insertion
            buf.insert(rng.randint(0, n), rng.choice((0, 1, 0xFF, rng.randrange(256))))
        elif op == 0:  # bit flip
            buf[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif op == 2:  # deletion
            i = rng.randrange(n)
            del buf[i : i + rng.randint(1, 4)]
        elif op == 3:  # truncation
            del buf[rng.randint(1, n - 1) :]
        elif op == 4:  # duplicated segment
            i = rng.randrange(n)
            j = rng.randint(i + 1, min(n, i + 40))
            buf[j:j] = buf[i:j]
        elif op == 5:  # swapped bytes
            i, j = rng.randrange(n), rng.randrange(n)
            buf[i], buf[j] = buf[j], buf[i]
        else:  # overwritten byte
            buf[rng.randrange(n)] = rng.randrange(256)
    return bytes(buf)


def _with_crc(body: bytes) -> bytes:
    return cobs_encode(body + struct.pack("<I", zlib.crc32(body)))


def fuzz_frames(rng: random.Random, count: int) -> list[bytes]:
    """``count`` frames, no delimiter: a quarter random bytes, a sixth random payloads behind a
    valid header and CRC, and the rest valid frames mutated on the wire (where the CRC catches
    nearly every change) or in the body with the CRC recomputed (so that the header and payload
    parsers see the damage)."""
    out = []
    types = [int(t) for t in MsgType]
    for _ in range(count):
        r = rng.random()
        if r < 0.25:
            size = rng.choice((rng.randrange(24), rng.randrange(80), rng.randrange(1200)))
            small = rng.random() < 0.3
            out.append(bytes(rng.randrange(4 if small else 256) for _ in range(size)))
        elif r < 0.42:
            kind = rng.choice(types) if rng.random() < 0.95 else rng.randrange(256)
            header = struct.pack("<BBHQ", 1, kind, rng.randrange(65536), rng.randrange(2**64))
            size = rng.choice((rng.randrange(8), rng.randrange(40), rng.randrange(300)))
            payload = bytes(rng.choice((rng.randrange(256), rng.randrange(6))) for _ in range(size))
            out.append(_with_crc(header + payload))
        elif r < 0.70:
            out.append(mutate(rng, rng.choice(_POOL)[:-1]))
        else:
            body = ref_cobs_decode(rng.choice(_POOL)[:-1])
            assert body is not None
            out.append(_with_crc(mutate(rng, body[:-4])))
    return out


def test_fuzz_decode_and_frame_reader():
    """At least 100,000 random and mutated frames through decode and FrameReader.feed: decode
    raises nothing but ProtocolError, FrameReader nothing at all, and every message either
    returns is one a correct frame carries and re-encodes to."""
    rng = random.Random(0xA5EED)
    started = time.perf_counter()
    total = accepted = via_reader = dropped = 0
    kinds: set[MsgType] = set()
    for _ in range(105):
        frames = fuzz_frames(rng, 1000)
        for frame in frames:
            wire = frame + b"\x00" if rng.random() < 0.5 else frame
            msg = try_decode(wire)
            if msg is not None:
                check_accepted(wire, msg)
                accepted += 1
                kinds.add(msg.type)
        total += len(frames)
        stream = b"".join(f + b"\x00" for f in frames)
        reader = FrameReader()
        sizes = [rng.choice((1, 3, 64, 500, 4096)) for _ in range(8)]
        try:
            out = feed_in_chunks(reader, stream, sizes)
        except Exception as exc:
            pytest.fail(f"FrameReader.feed raised {exc!r}")
        expected, refused = reader_model(stream)
        assert [to_json(m) for m in out] == [to_json(m) for m in expected]
        assert reader.dropped == refused
        for msg in out:
            assert to_json(decode(encode(msg))) == to_json(msg)
        via_reader += len(out)
        dropped += reader.dropped
    elapsed = time.perf_counter() - started
    print(
        f"fuzz: {total} frames, {accepted} accepted by decode, {via_reader} by FrameReader, "
        f"{dropped} dropped, {elapsed:.1f} s"
    )
    assert total >= 100_000
    # the fuzz reached the payload parsers of every type, and refused most of what it sent
    assert kinds == set(MsgType)
    assert 0.05 * total < accepted < 0.6 * total
    assert dropped > 0.3 * total


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=1200))
def test_fuzz_decode_random_bytes(data: bytes):
    msg = try_decode(data)
    if msg is not None:
        check_accepted(data, msg)
    reader = FrameReader()
    out = reader.feed(data + b"\x00")
    expected, refused = reader_model(data + b"\x00")
    assert [to_json(m) for m in out] == [to_json(m) for m in expected]
    assert reader.dropped == refused


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(_POOL), st.randoms(use_true_random=False), st.booleans())
def test_fuzz_decode_mutated_frames(frame: bytes, rng: random.Random, fix_crc: bool):
    if fix_crc:
        body = ref_cobs_decode(frame[:-1])
        assert body is not None
        wire = _with_crc(mutate(rng, body[:-4]))
    else:
        wire = mutate(rng, frame[:-1])
    msg = try_decode(wire)
    if msg is not None:
        check_accepted(wire, msg)
    reader = FrameReader()
    out = reader.feed(frame + wire + b"\x00" + frame)
    assert len(out) + reader.dropped >= 2
    assert to_json(out[0]) == to_json(decode(frame)) == to_json(out[-1])
