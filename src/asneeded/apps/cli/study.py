"""``asneeded study assign``: group assignment by covariate minimization (Frullo et al. 2.2).

The participants CSV holds one row per participant in arrival order: a ``code`` column of
pseudonymous codes (the store's form, ``sub-`` and 1 to 16 letters or digits; each once) and the
prognostic factors. It is refused, with a one-line message naming the column and the row but never
the value, when a code is missing, not of that form or repeated, or when a column looks like a
personal identifier (names, birth dates, addresses, phone numbers, e-mail, record numbers: see
:data:`asneeded.study.assignment.IDENTIFIER_COLUMNS`). Without a ``code`` column the participants
are named by their row number.

The balance check ranks the assignment among every assignment with the same group sizes: all of
them up to :data:`~asneeded.study.assignment.ENUMERATION_LIMIT`, else :data:`MC_SAMPLES` random
ones (seeded by ``--seed``). It needs two groups with at least one participant each; otherwise
it is reported as not defined (``null`` in ``--json``) and the assignment still stands.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from asneeded._validation import ParameterError
from asneeded.apps.cli import studies
from asneeded.apps.cli.options import seed_option
from asneeded.apps.cli.paths import input_file
from asneeded.study.assignment import (
    ENUMERATION_LIMIT,
    balance_percentile,
    check_codes,
    identifier_columns,
    imbalance,
    minimize_assign,
)

study_app = typer.Typer(
    help="Study design and studies: group assignment; the stored power analyses and sweeps.",
    no_args_is_help=True,
)
console = Console()

MC_SAMPLES = 200_000
"""Random assignments the balance check draws when there are too many to enumerate."""


def _bins(specs: list[str]) -> dict[str, list[float]]:
    out = {}
    for spec in specs:
        name, sep, edges = spec.partition("=")
        if not sep or not edges:
            raise ParameterError(f"--bins takes FACTOR=EDGE,EDGE,..., got {spec!r}")
        try:
            out[name.strip()] = [float(e) for e in edges.split(",")]
        except ValueError as exc:
            raise ParameterError(f"--bins {spec!r}: the edges must be numbers") from exc
    return out


def _read(participants: Path) -> pd.DataFrame:
    participants = input_file(participants, "PARTICIPANTS")
    try:
        table = pd.read_csv(participants)
    except (OSError, ValueError, UnicodeDecodeError) as exc:  # ParserError, EmptyDataError
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise ParameterError(f"cannot read {participants}: {reason}") from None
    named = identifier_columns(list(table.columns))
    if named:  # before anything of the table is shown or used
        raise ParameterError(
            f"{participants}: column(s) {named} look like personal identifiers (names, birth "
            "dates, addresses, phone numbers, e-mail, record numbers); keep only the "
            "pseudonymous 'code' and the factors"
        )
    return table


def _balance(
    result: pd.Series,
    table: pd.DataFrame,
    names: list[str],
    levels: dict[str, list[float]] | None,
    groups: tuple[str, ...],
    seed: int,
) -> tuple[float | None, str]:
    """The balance percentile and how it was found, or None and why it is not defined."""
    if len(groups) != 2:
        return None, f"the balance check compares two groups, not {len(groups)}"
    sizes = [int((result == g).sum()) for g in groups]
    if min(sizes) == 0:
        empty = groups[sizes.index(0)]
        return None, f"group {empty} is empty, so there is no other assignment to compare with"
    kwargs: dict[str, object] = {"groups": groups}
    how = "all assignments"
    if math.comb(len(table), sizes[0]) > ENUMERATION_LIMIT:
        kwargs.update(n_samples=MC_SAMPLES, seed=seed)
        how = f"{MC_SAMPLES} random assignments"
    pct = balance_percentile(result, table, names, levels, **kwargs)
    return pct, how


@study_app.command("assign")
def assign(
    participants: Path = typer.Argument(
        ..., help="CSV, one row per participant in arrival order (a 'code' column, the factors)."
    ),
    factors: str = typer.Option(..., help="Comma-separated prognostic factors, e.g. age,arat."),
    bins: list[str] = typer.Option(
        [], "--bins", help="Levels of a numeric factor: FACTOR=EDGE,EDGE,... (repeatable)."
    ),
    fixed_start: str = typer.Option(
        "", help="Groups of the first participants, e.g. ST,ST,ST,ST (the paper's start)."
    ),
    groups: str = typer.Option("AAN,ST", help="Comma-separated group names."),
    p_best: float = typer.Option(0.8, help="Probability of the imbalance-minimizing group."),
    seed: int = seed_option("Random seed."),
    as_json: bool = typer.Option(False, "--json", help="One JSON object for scripts."),
) -> None:
    """Assign participants to groups by minimization; report the imbalance and how it ranks
    among all possible assignments of the same group sizes."""
    table = _read(participants)
    codes = (
        check_codes(table["code"].tolist())
        if "code" in table.columns
        else [f"row {i + 1}" for i in range(len(table))]
    )
    names = [f.strip() for f in factors.split(",") if f.strip()]
    levels = _bins(bins) or None
    for f in names:  # a numeric factor needs levels: minimization balances level counts
        if (
            f in table.columns
            and pd.api.types.is_numeric_dtype(table[f])
            and table[f].nunique() > 5
            and f not in (levels or {})
        ):
            raise ParameterError(
                f"factor {f!r} is numeric with {table[f].nunique()} values: give its levels, "
                f"e.g. --bins {f}=40,55"
            )
    labels = tuple(g.strip() for g in groups.split(","))
    start = {k: g.strip() for k, g in enumerate(fixed_start.split(",")) if g.strip()}
    result = minimize_assign(
        table,
        names,
        labels,
        bins=levels,
        fixed_start=start or None,
        p_best=p_best,
        seed=seed,
    )
    score = imbalance(result, table, names, levels, groups=labels)
    rank, how = _balance(result, table, names, levels, labels, seed)
    if as_json:
        out: dict[str, object] = {
            "assignment": dict(zip(codes, result.astype(str), strict=True)),
            "imbalance": score,
            "better_than_pct": rank,
        }
        if rank is None:
            out["balance_note"] = how
        typer.echo(json.dumps(out))
        return
    t = Table("participant", *names, "group", title="assignment by minimization")
    for code, (_, row), group in zip(codes, table.iterrows(), result, strict=True):
        t.add_row(Text(code), *(Text(str(row[f])) for f in names), Text(str(group)))
    console.print(t)
    if rank is None:
        console.print(f"imbalance {score:g}; balance percentile not defined: {how}", markup=False)
    else:
        console.print(
            f"imbalance {score:g}; better than {rank:.0f} % of {how} with these group sizes",
            markup=False,
        )


# Studies of many replications (power analyses, sweeps): apps/cli/studies.py.
study_app.command("list")(studies.study_list)
study_app.command("show")(studies.study_show)
study_app.command("resume")(studies.study_resume)
