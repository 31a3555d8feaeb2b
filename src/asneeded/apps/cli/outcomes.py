"""``asneeded outcomes record | show``: clinical outcome measures per visit (ARAT, MAS, GRASSP,
grip/pinch), validated to their scales and kept with the patient's pseudonymous record."""

from __future__ import annotations

import json
import math

import typer
from rich.console import Console
from rich.table import Table

from asneeded._validation import ParameterError
from asneeded.analysis.outcomes import (
    MEASURES,
    VISITS,
    OutcomeRecord,
    format_measure,
    load_outcomes,
    outcomes_table,
    prepost_change,
    record_outcomes,
)
from asneeded.apps.cli.session import _STORE_HELP, _TICKS_HELP, open_store

outcomes_app = typer.Typer(help="Clinical outcome measures per visit.", no_args_is_help=True)
console = Console()


@outcomes_app.command("record")
def record(
    code: str = typer.Argument(..., help="Pseudonymous patient code (e.g. sub-0001)."),
    visit: str = typer.Option(..., help=f"One of {', '.join(VISITS)}."),
    arat: int | None = typer.Option(None, help="ARAT total, 0-57."),
    mas: str | None = typer.Option(None, help="Modified Ashworth, 0-4 (1+ allowed)."),
    grassp_strength: int | None = typer.Option(None, help="GRASSP strength, 0-50."),
    grassp_sensation: int | None = typer.Option(None, help="GRASSP sensation, 0-24."),
    grassp_prehension_ability: int | None = typer.Option(None, help="GRASSP ability, 0-12."),
    grassp_prehension_performance: int | None = typer.Option(
        None, help="GRASSP performance, 0-30."
    ),
    grip_n: float | None = typer.Option(None, help="Grip strength, N (0-1000)."),
    pinch_n: float | None = typer.Option(None, help="Pinch strength, N (0-300)."),
    clear: list[str] = typer.Option(
        [], "--clear", help="Remove this measure from the visit, e.g. --clear arat (repeatable)."
    ),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP),
) -> None:
    """Record (or correct) measures of one visit of a patient.

    Merged per measure: a measure given replaces only that measure of the visit (a correction is
    printed old -> new), --clear removes one, everything else is kept. At least one measure or
    --clear is needed.
    """
    mas_value: float | str | None = mas
    if mas is not None and mas.strip() != "1+":
        try:
            mas_value = float(mas)
        except ValueError:
            mas_value = mas  # refused with the scale by OutcomeRecord
    rec = OutcomeRecord(
        visit,
        arat=arat,
        mas=mas_value,  # type: ignore[arg-type]
        grassp_strength=grassp_strength,
        grassp_sensation=grassp_sensation,
        grassp_prehension_ability=grassp_prehension_ability,
        grassp_prehension_performance=grassp_prehension_performance,
        grip_n=grip_n,
        pinch_n=pinch_n,
    )
    names = [c.strip().replace("-", "_") for c in clear]
    if not rec.measures() and not names:
        raise ParameterError(
            f"no measure given for visit {visit}: give at least one (e.g. --arat 25) or "
            "--clear MEASURE; nothing was recorded"
        )
    with open_store(store, ticks_dir, create=False) as db:
        changes = record_outcomes(db, code, rec, clear=names)
    for change in changes:
        console.print(f"{code}, {visit}: {change}", markup=False, highlight=False)


@outcomes_app.command("show")
def show(
    code: str = typer.Argument(..., help="Pseudonymous patient code."),
    store: str | None = typer.Option(None, help=_STORE_HELP),
    ticks_dir: str | None = typer.Option(None, help=_TICKS_HELP),
    as_json: bool = typer.Option(False, "--json", help="One JSON object for scripts."),
) -> None:
    """A patient's visits and the pre-post change of each measure (follow-up - baseline)."""
    with open_store(store, ticks_dir, create=False) as db:
        recs = load_outcomes(db, code)
    table = outcomes_table({code: recs})
    change = prepost_change(table) if not table.empty else table
    if as_json:
        out = {
            "patient": code,
            "visits": {r.visit: r.measures() for r in recs},
            "change": [
                {
                    "measure": r.measure,
                    "visit": str(r.visit),
                    "change": None if math.isnan(r.change) else float(r.change),
                }
                for r in change.itertuples()
            ],
        }
        typer.echo(json.dumps(out))
        return
    t = Table("measure", *VISITS, *(f"Δ {v}" for v in VISITS[1:]), title=f"{code}")
    for m in MEASURES:
        values = [next((r.measures().get(m) for r in recs if r.visit == v), None) for v in VISITS]
        if all(v is None for v in values):
            continue
        d = change[change["measure"] == m] if not change.empty else change
        deltas = [
            (d[d["visit"] == v]["change"].iloc[0] if len(d[d["visit"] == v]) else None)
            for v in VISITS[1:]
        ]
        cells = [format_measure(m, v) if v == v else "-" for v in values]
        cells += ["-" if v is None or v != v else f"{v:g}" for v in deltas]
        t.add_row(m, *cells)
    console.print(t)
