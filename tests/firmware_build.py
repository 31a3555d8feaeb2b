"""Building the reference firmware (firmware/) from the tests, once per test session.

``build("posix")`` configures and builds one board with CMake into ``firmware/build/<board>``
(warnings are errors) and returns that folder. A board whose toolchain is missing is skipped,
except where ``ASNEEDED_REQUIRE_FIRMWARE=1`` (CI, which installs the toolchains), where it fails.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE = ROOT / "firmware"
BUILD = FIRMWARE / "build"
TOOLCHAIN = {
    "posix": None,
    "cortex-m": FIRMWARE / "cmake" / "arm-none-eabi.cmake",
    "avr": FIRMWARE / "cmake" / "avr.cmake",
}
TOOLS = {
    "posix": ("cmake", "cc"),
    "cortex-m": ("cmake", "arm-none-eabi-gcc", "qemu-system-arm"),
    "avr": ("cmake", "avr-gcc", "avr-size"),
}


class BuildError(RuntimeError):
    """CMake failed; the message holds its output."""


def require_tools(board: str) -> None:
    """Skip the calling test when ``board``'s toolchain is missing (fail where required)."""
    missing = [tool for tool in TOOLS[board] if shutil.which(tool) is None]
    if missing:
        message = f"the {board} firmware needs {', '.join(missing)} (docs/firmware.md)"
        if os.environ.get("ASNEEDED_REQUIRE_FIRMWARE") == "1":
            pytest.fail(message)
        pytest.skip(message)


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")


@functools.cache
def build(board: str) -> Path:
    """Configure (once) and build ``board``; the build folder."""
    require_tools(board)
    out = BUILD / board
    cmd = ["cmake", "-S", str(FIRMWARE), "-B", str(out), f"-DASN_BOARD={board}"]
    if TOOLCHAIN[board] is not None:
        cmd.append(f"-DCMAKE_TOOLCHAIN_FILE={TOOLCHAIN[board]}")
    _run(cmd)
    _run(["cmake", "--build", str(out), "-j", "2"])
    return out


def ctest(name: str) -> subprocess.CompletedProcess:
    """Run the one CTest entry ``name`` of the posix build (built first)."""
    out = build("posix")
    return subprocess.run(
        ["ctest", "--test-dir", str(out), "-R", f"^{name}$", "--output-on-failure"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
