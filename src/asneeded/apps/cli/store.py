"""``asneeded store check [--repair]``: verify the store, and repair what a crash or a damaged
file left in it."""

from __future__ import annotations

import typer
from rich.console import Console

from asneeded.apps.cli.session import _STORE_HELP, _TICKS_HELP, open_store
from asneeded.store import StoreDamagedError

store_app = typer.Typer(help="Look after the store.", no_args_is_help=True)
console = Console()
_REPAIR_HELP = (
    "Mark sessions left running aborted, recover interrupted trials from their journals, "
    "remove orphan tick files, move damaged tick files and journals into damaged/ (their "
    "trials' ticks marked lost). Live sessions are left alone; a damaged database is not "
    "repaired (restore a backup)."
)


@store_app.command("check")
def check(
    repair: bool = typer.Option(False, "--repair", help=_REPAIR_HELP),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP),
) -> None:
    """The database's integrity, sessions left running, trials interrupted mid-movement, every
    tick file (readable, with its trial's row count), orphan files, journals.

    A session being recorded (its patient's lease live) is reported as live and left alone.
    Exit code 0 when the store is consistent (or everything found was repaired), 1 when something
    is found and not repaired.
    """
    try:
        db = open_store(store, ticks_dir, create=False)
    except StoreDamagedError as exc:  # not even its schema can be read
        console.print(f"database damaged: {exc}", markup=False, highlight=False, soft_wrap=True)
        if repair:
            console.print(
                "not repaired: restore the store from a backup", markup=False, soft_wrap=True
            )
        raise typer.Exit(1) from None
    with db:
        report = db.check(repair=repair)
        console.print(str(report), markup=False, highlight=False, soft_wrap=True)
        console.print(f"store: {db.location}", markup=False, highlight=False, soft_wrap=True)
    if repair and report.unrepaired:
        raise typer.Exit(1)
    if not report.ok and not repair:
        if not report.database_problems:
            console.print("run `asneeded store check --repair` to repair it")
        raise typer.Exit(1)
