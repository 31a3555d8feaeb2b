"""The ``asneeded`` command line: one sub-command group per system.

How it ends (:func:`main`):

- 0 when the command succeeded (or a command's own exit code, e.g. ``store check`` finding
  damage);
- 2 for bad input: a usage error of the parser (unknown option, a value out of its range) or a
  ParameterError, StoreError or SerialDeviceError raised by the command, printed as one line
  ``error: MESSAGE`` on stderr;
- 130 for Ctrl-C (``error: interrupted ...``);
- 1 for anything else, the last resort: ``error: asneeded COMMAND failed: TYPE: MESSAGE`` (for an
  OSError the path and the system's reason), one line, with the full traceback as well when the
  environment has ``ASNEEDED_DEBUG=1``. Reaching it is a defect to report and fix at its cause:
  the test over every command's options (``tests/test_cli_hostile.py``) fails on it.

Messages are printed as plain text (never as rich markup, which would swallow ``[...]``) on
one line.
"""

from __future__ import annotations

import errno
import os
import sys
import traceback
from collections.abc import Sequence
from typing import Any

import typer
import typer.main
from rich.console import Console
from rich.text import Text
from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError

import asneeded
from asneeded._validation import ParameterError
from asneeded.apps.cli import console as console_cli
from asneeded.apps.cli import (
    emken,
    emulate,
    exo,
    outcomes,
    population,
    report,
    session,
    store,
    studies,
    study,
    trial,
)
from asneeded.devices.serial_device import SerialDeviceError
from asneeded.store import StoreError

__all__ = ["BAD_INPUT", "INTERNAL_ERROR", "INTERRUPTED", "app", "main"]

BAD_INPUT = 2
"""Exit status for bad input (usage errors and refused values)."""
INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""
INTERNAL_ERROR = 1
"""Exit status of the last-resort handler: an error no check anticipated."""

DEBUG_ENV = "ASNEEDED_DEBUG"
"""Set to 1 to get the full traceback of an unexpected error."""

app = typer.Typer(
    name="asneeded",
    help=(
        "asneeded: assist-as-needed robotic rehabilitation. Controllers, virtual patients and "
        "analysis from three published systems. Research software, not a medical device."
    ),
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="rich",
)
app.add_typer(emken.app, name="emken")
app.add_typer(session.session_app, name="session")
app.add_typer(session.sessions_app, name="sessions")
app.add_typer(exo.exo_app, name="exo")
app.add_typer(report.report_app, name="report")
app.add_typer(outcomes.outcomes_app, name="outcomes")
app.add_typer(study.study_app, name="study")
app.add_typer(population.population_app, name="population")
app.add_typer(store.store_app, name="store")
app.add_typer(trial.trial_app, name="trial")
app.command("sweep")(studies.sweep_command)
app.command("emulate")(emulate.emulate)
app.command("console")(console_cli.run_console)

_err = Console(stderr=True, highlight=False, soft_wrap=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"asneeded {asneeded.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """asneeded: assist-as-needed robotic rehabilitation."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def error_line(message: str) -> None:
    """Print ``error: MESSAGE`` on stderr as one line of plain text (no markup is read)."""
    _err.print(Text.assemble(("error:", "bold red"), " ", _one_line(message)))


def _command_path(root: Any, args: Sequence[str]) -> str:
    """``asneeded emken simulate`` for ``args`` = ``["emken", "simulate", ...]``."""
    words, cmd = ["asneeded"], root
    for arg in args:
        commands = getattr(cmd, "commands", None)
        if commands is None:
            break
        if arg in commands:
            cmd = commands[arg]
            words.append(arg)
        elif not arg.startswith("-"):
            break
    return " ".join(words)


def _describe(exc: BaseException) -> str:
    """``TYPE: MESSAGE``; for an OSError ``TYPE: PATH: REASON`` (both paths of a rename)."""
    name = type(exc).__name__
    if isinstance(exc, OSError) and exc.strerror:
        paths = [os.fsdecode(p) for p in (exc.filename, exc.filename2) if p is not None]
        return ": ".join([name, *(paths or []), exc.strerror])
    text = str(exc)
    return f"{name}: {text}" if text else name


def _usage_line(exc: UsageError) -> str:
    hint = ""
    if exc.ctx is not None:
        hint = f" (see '{exc.ctx.command_path} --help')"
    return f"{exc.format_message()}{hint}"


def _quiet_broken_pipe() -> None:
    """stdout's reader went away (``asneeded ... | head``): send what is left to /dev/null."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _run(root: Any, args: list[str]) -> int:
    with root.make_context("asneeded", args) as ctx:
        code = root.invoke(ctx)
    return code if isinstance(code, int) and not isinstance(code, bool) else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script: run ``asneeded ARGS`` and return the exit status.

    Every error ends as one line on stderr (see the module for the exit statuses).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    root = typer.main.get_command(app)
    try:
        return _run(root, args)
    except (ParameterError, StoreError, SerialDeviceError) as exc:
        error_line(str(exc))
        return BAD_INPUT
    except typer.Exit as exc:  # --help, --version, a command's typer.Exit(code)
        return int(exc.exit_code or 0)
    except NoArgsIsHelpError as exc:
        exc.show()
        return BAD_INPUT
    except UsageError as exc:
        error_line(_usage_line(exc))
        return BAD_INPUT
    except ClickException as exc:
        error_line(exc.format_message())
        return int(getattr(exc, "exit_code", 1) or 1)
    except (KeyboardInterrupt, typer.Abort):
        error_line(f"interrupted: {_command_path(root, args)} was stopped (Ctrl-C)")
        return INTERRUPTED
    except BrokenPipeError:
        _quiet_broken_pipe()
        return INTERNAL_ERROR
    except Exception as exc:  # the last resort: a defect, reported in one line
        if isinstance(exc, OSError) and exc.errno == errno.EPIPE:
            _quiet_broken_pipe()
            return INTERNAL_ERROR
        if os.environ.get(DEBUG_ENV) == "1":
            traceback.print_exception(exc, file=sys.stderr)
        error_line(
            f"{_command_path(root, args)} failed: {_describe(exc)}"
            + ("" if os.environ.get(DEBUG_ENV) == "1" else f" (set {DEBUG_ENV}=1 for details)")
        )
        return INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
