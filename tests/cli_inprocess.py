"""Running ``asneeded ARGS`` in the test process (fast) with its output and warnings captured.

:func:`run` calls :func:`asneeded.apps.cli.main.main` as the console script does, with stdout and
stderr redirected, every warning recorded, ``ASNEEDED_DEBUG=1`` (so the last-resort handler, if
reached, prints a traceback the checks see) and a wall-clock bound. :func:`check_clean_end` is
the rule every command must keep: success, or one ``error:`` line on stderr with a non-zero exit;
never a traceback, never the last resort, never a RuntimeWarning.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import warnings
from dataclasses import dataclass, field

from asneeded.apps.cli import main as _main_module
from asneeded.apps.cli.main import main

INTERNAL_ERROR = getattr(_main_module, "INTERNAL_ERROR", 1)  # the last resort's exit status


class CommandTimeout(BaseException):
    """A command ran past its bound (a BaseException: the CLI's handlers do not catch it)."""


@dataclass
class Ran:
    argv: list[str]
    code: int
    out: str
    err: str
    warnings: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return (
            f"asneeded {' '.join(a[:80] for a in self.argv)}\n  exit {self.code}\n"
            f"  stderr: {self.err[-2000:]!r}\n  stdout: {self.out[-500:]!r}\n"
            f"  warnings: {self.warnings}"
        )


def _alarm(signum: int, frame: object) -> None:
    raise CommandTimeout("the command ran past its bound")


def run(argv: list[str], timeout_s: float = 60.0) -> Ran:
    """``asneeded ARGV`` in-process; raises CommandTimeout past ``timeout_s`` (wall time)."""
    out, err = io.StringIO(), io.StringIO()
    before = os.environ.get("ASNEEDED_DEBUG")
    os.environ["ASNEEDED_DEBUG"] = "1"
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        with (
            warnings.catch_warnings(record=True) as caught,
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            warnings.simplefilter("always")
            code = main(list(argv))
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if before is None:
            os.environ.pop("ASNEEDED_DEBUG", None)
        else:
            os.environ["ASNEEDED_DEBUG"] = before
    shown = [
        f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})"
        for w in caught
        if issubclass(w.category, RuntimeWarning)
    ]
    return Ran(list(argv), code, out.getvalue(), err.getvalue(), shown)


def check_clean_end(ran: Ran, quiet_codes: frozenset[int] = frozenset()) -> list[str]:
    """What is wrong with how the command ended (empty when it kept the rule).

    ``quiet_codes``: exit codes the command gives on purpose with its report on stdout and
    nothing on stderr (``store check`` exits 1 when it finds damage)."""
    problems = []
    if "Traceback" in ran.err or "Traceback" in ran.out:
        problems.append("a Python traceback")
    if ran.code == INTERNAL_ERROR and ran.err.startswith("error:") and "failed:" in ran.err:
        problems.append("the last-resort handler")
    if ran.warnings:
        problems.append("RuntimeWarning(s)")
    if ran.code != 0 and not (ran.code in quiet_codes and not ran.err.strip()):
        lines = ran.err.strip().splitlines()
        if len(lines) != 1 or not lines[0].startswith("error: "):
            problems.append(f"not a one-line 'error:' message ({len(lines)} lines)")
    return problems
