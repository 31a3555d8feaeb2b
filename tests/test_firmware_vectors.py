"""The firmware's protocol codec (firmware/core/asn_protocol.c) on the shared test vectors.

The C program firmware/tests/test_vectors.c (CTest ``protocol_vectors``) checks the codec on
tests/data/protocol_vectors.json, the file tests/test_protocol.py checks the Python codec on. It
must pass on the real file and report that file's counts. A deliberately corrupted copy of the
file (one payload byte of a frame changed, its CRC left; or one float of a message changed) must
fail both the C program, which names the vector, and the Python checks. A short libFuzzer run of
the codec (firmware/fuzz/run-fuzz) must find nothing.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from asneeded.devices.protocol import cobs_decode, cobs_encode
from firmware_build import FIRMWARE, ROOT, build, ctest
from test_protocol import vector_failures

VECTORS_FILE = ROOT / "tests" / "data" / "protocol_vectors.json"
DATA = json.loads(VECTORS_FILE.read_text(encoding="utf-8"))
FUZZ_RUNS = 100_000
FAIL_LINE = re.compile(r"^FAIL \[(.*?)\]: ", re.MULTILINE)


def run_c_vectors(path: Path) -> subprocess.CompletedProcess[str]:
    exe = build("posix") / "test_vectors"
    return subprocess.run(
        [str(exe), str(path)], capture_output=True, text=True, timeout=120, check=False
    )


def test_c_codec_passes_every_vector():
    proc = run_c_vectors(VECTORS_FILE)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = f"{len(DATA['vectors'])} valid, {len(DATA['invalid'])} invalid"
    assert proc.stdout.splitlines() == [f"protocol vectors: {counts}, all passed"]
    assert len(DATA["vectors"]) >= 30 and len(DATA["invalid"]) >= 40  # the real file, not a stub


def test_ctest_runs_protocol_vectors():
    proc = ctest("protocol_vectors")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "100% tests passed, 0 tests failed out of 1" in proc.stdout


# --------------------------------------------------------------------------- a corrupted copy


def _position_vector(data: dict) -> dict:
    [vector] = [v for v in data["vectors"] if v["message"]["type"] == "CMD_POSITION"]
    return vector


def _untouched(data: dict) -> str | None:
    return None


def _payload_byte_changed(data: dict) -> str | None:
    """One payload byte of a frame flipped, the CRC left as it was: a frame on the wire that no
    longer is the message (and whose CRC fails)."""
    vector = _position_vector(data)
    body = bytearray(cobs_decode(bytes.fromhex(vector["hex"])[:-1]))
    body[12 + 1] ^= 0x01  # the lowest byte of position_rad[0] (the payload starts at 12)
    vector["hex"] = (cobs_encode(bytes(body)) + b"\x00").hex()
    return vector["name"]


def _message_float_changed(data: dict) -> str | None:
    """The frame kept, its message's first position changed: the expected value is wrong."""
    vector = _position_vector(data)
    vector["message"]["payload"]["position_rad"][0] = 0.25
    return vector["name"]


@pytest.mark.parametrize("corrupt", [_untouched, _payload_byte_changed, _message_float_changed])
def test_corrupted_vector_fails_c_and_python(tmp_path: Path, corrupt: Callable[[dict], str | None]):
    data = json.loads(VECTORS_FILE.read_text(encoding="utf-8"))
    name = corrupt(data)
    copy = tmp_path / "protocol_vectors.json"
    copy.write_text(json.dumps(data, indent=1, ensure_ascii=False), encoding="utf-8")
    proc = run_c_vectors(copy)
    failures = vector_failures(copy)
    if name is None:  # the copy as written here passes both: the corruption alone fails them
        assert proc.returncode == 0, proc.stdout
        assert failures == []
        return
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert set(FAIL_LINE.findall(proc.stdout)) == {name}, proc.stdout
    assert re.search(r"^protocol vectors: \d+ valid, \d+ invalid, \d+ failure", proc.stdout, re.M)
    assert failures, "the Python checks pass a corrupted vectors file"
    assert all(repr(name) in f for f in failures), failures


# --------------------------------------------------------------------------- fuzzing


def _libfuzzer_missing(tmp_path: Path) -> str | None:
    """Why clang cannot build a libFuzzer target here, or None."""
    if shutil.which("clang") is None or shutil.which("cmake") is None:
        return "fuzzing the codec needs clang and cmake (docs/firmware.md)"
    probe = tmp_path / "probe.c"
    probe.write_text(
        "#include <stddef.h>\n#include <stdint.h>\n"
        "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n);\n"
        "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n"
    )
    proc = subprocess.run(
        ["clang", "-fsanitize=fuzzer,address,undefined", str(probe), "-o", str(tmp_path / "p")],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        return f"clang cannot link a libFuzzer target (libclang-rt-dev): {proc.stderr[-300:]}"
    return None


def test_short_fuzz_run_finds_nothing(tmp_path: Path):
    missing = _libfuzzer_missing(tmp_path)
    if missing:
        if os.environ.get("ASNEEDED_REQUIRE_FIRMWARE") == "1":
            pytest.fail(missing)
        pytest.skip(missing)
    proc = subprocess.run(
        [str(FIRMWARE / "fuzz" / "run-fuzz"), str(FUZZ_RUNS)],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    executed = re.search(r"^fuzz_decode: (\d+) inputs executed", proc.stdout, re.M)
    assert executed is not None and int(executed.group(1)) >= FUZZ_RUNS, out
    coverage = re.search(r"^coverage: cov (\d+) ft (\d+)$", proc.stdout, re.M)
    # the seeds alone reach more than 200 edges of the instrumented codec: fewer means the
    # coverage instrumentation or the seed corpus is missing
    assert coverage is not None and int(coverage.group(1)) > 200, out
    assert re.search(
        r"^corpus: \d+/\S+ \(libFuzzer\), \d+ new inputs kept, \d+ seeds$", proc.stdout, re.M
    )
    assert proc.stdout.rstrip().endswith("result: no crash, no leak"), out
