"""The firmware's device application (firmware/core/asn_device.c) through a scripted HAL.

The C program firmware/tests/test_device.c (CTest ``device_application``) is its own board: a
scripted clock, a byte queue from the host, a capture of the device's frames decoded with the
firmware's codec, scripted encoder counts and the motor command of each tick. It checks what the
posix board's plant cannot produce: ENCODER_JUMP, BAD_FRAMES, every CONFIG_SET bound and the
CONFIG read-back, the CMD_TORQUE refusals in their order, i2t, a fault of one DOF of two, the
CMD_RESET rules, the host timeout and HEARTBEAT when not streaming, with the linear fade checked
tick by tick. It must pass with its full count of checks, and fail (naming the check) when the
device application is changed in a way the protocol forbids.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware_build import FIRMWARE, build, ctest

SUMMARY = re.compile(r"^test_device: (\d+) passed, (\d+) failed$")
MIN_CHECKS = 8500  # the program makes 8,797 checks today: a run cut short fails this floor
CORE = FIRMWARE / "core"


def _summary(stdout: str) -> tuple[int, int]:
    lines = [line for line in stdout.splitlines() if line.startswith("test_device:")]
    assert len(lines) == 1, stdout
    match = SUMMARY.match(lines[0])
    assert match, lines[0]
    return int(match.group(1)), int(match.group(2))


def test_device_application_passes_every_check():
    exe = build("posix") / "test_device"
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    passed, failed = _summary(proc.stdout)
    assert failed == 0
    assert passed >= MIN_CHECKS
    assert proc.stdout.splitlines() == [f"test_device: {passed} passed, 0 failed"]


def test_ctest_runs_device_application():
    proc = ctest("device_application")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "100% tests passed, 0 tests failed out of 1" in proc.stdout


# Changes to asn_device.c that break sect. 5, and the check of test_device.c that must catch each.
MUTANTS = {
    "host timeout one tick early": (
        "now_us - d->last_rx_us > host_timeout_us(d)",
        "now_us - d->last_rx_us >= host_timeout_us(d)",
        "FAIL host_timeout: silent 50 ms: no FAULT got 1, want 0",
    ),
    "a FAULT frame every time a latch is hit": (
        "if (!(d->fault_sent & bit)) {",
        "if (1) {",
        "FAIL encoder_jump: a second jump while latched: no second FAULT got 1, want 0",
    ),
    "the limit in force ignores TORQUE_LIMIT_NM": (
        "return d->torque_limit_nm < own ? d->torque_limit_nm : own;",
        "return own;",
        "FAIL cmd_torque_refusals: 4 + 1 ulp: applied, clamped to 4 got 4.00000048, want 4",
    ),
}


@pytest.mark.parametrize("name", list(MUTANTS))
def test_a_broken_device_application_fails(tmp_path: Path, name: str):
    build("posix")  # the toolchain is there (skips otherwise)
    cc = shutil.which("cc")
    assert cc is not None
    before, after, expected = MUTANTS[name]
    source = (CORE / "asn_device.c").read_text(encoding="utf-8")
    assert source.count(before) == 1, f"asn_device.c changed: update the mutant {name!r}"
    mutant = tmp_path / "asn_device.c"
    mutant.write_text(source.replace(before, after), encoding="utf-8")
    exe = tmp_path / "test_device"
    sources = [FIRMWARE / "tests" / "test_device.c", mutant, CORE / "asn_safety.c",
               CORE / "asn_protocol.c"]  # fmt: skip
    subprocess.run(
        [cc, "-std=c99", "-O1", "-I", str(CORE), *map(str, sources), "-lm", "-o", str(exe)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 1, proc.stdout
    passed, failed = _summary(proc.stdout)
    assert failed > 0 and passed > 0
    assert any(line.startswith(expected) for line in proc.stdout.splitlines()), proc.stdout
