"""Running the installed ``asneeded`` console script from tests (the real entry point)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def run_cli(
    *args: str, env: dict[str, str], cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """``asneeded ARGS`` in a subprocess (``python -m asneeded`` if the script is missing)."""
    exe = Path(sys.executable).with_name("asneeded")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "asneeded"]
    return subprocess.run(
        [*cmd, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=600, check=False
    )


def readonly_folder(tmp: Path) -> Path | None:
    """A folder no file can be created in: a chmod 555 one, or (as root, which ignores the
    permission bits) /sys; None when this machine has none."""
    ro = tmp / "read-only"
    ro.mkdir()
    ro.chmod(0o555)
    for candidate in (ro, Path("/sys")):
        try:
            (candidate / ".probe").write_text("")
        except OSError:
            return candidate
        (candidate / ".probe").unlink()
    return None
