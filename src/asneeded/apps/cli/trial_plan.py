"""``asneeded trial plan``: the analytic sample size of Frullo et al. (sect. 2.1) and its check.

:func:`plan_command` is a plain function with typer options (registered as
``trial_app.command("plan")(plan_command)``). It prints, for the given inputs, the sample size by
the chosen method beside the exact t test and the paper's numbers (those only for the paper's
inputs), or with ``--json`` one JSON object. Bad values end as one line ``error: MESSAGE`` on
stderr with exit status 2, as everywhere in the command line (:mod:`asneeded.apps.cli.main`).
"""

from __future__ import annotations

import json
from enum import StrEnum
from typing import Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from asneeded._validation import ParameterError
from asneeded.study.sample_size import PAPER, SamplePlan, plan

__all__ = ["LossRule", "Method", "plan_command"]

BAD_INPUT = 2  # the command line's exit status for bad input (asneeded.apps.cli.main)

console = Console()
_err = Console(stderr=True, highlight=False, soft_wrap=True)


class Method(StrEnum):
    """How the power is computed: the normal approximation or the exact (noncentral) t test."""

    normal = "normal"
    t = "t"


class LossRule(StrEnum):
    """How the drop-outs are allowed for: completers x (1 + loss) or completers / (1 - loss)."""

    inflate = "inflate"
    divide = "divide"


def _fail(message: str) -> typer.Exit:
    """Print ``error: MESSAGE`` on stderr as one line of plain text (as main.error_line does)
    and return the exit to raise."""
    _err.print(Text.assemble(("error:", "bold red"), " ", " ".join(message.split())))
    return typer.Exit(BAD_INPUT)


def _cells(p: SamplePlan) -> list[str]:
    return [
        str(p.per_group),
        str(p.completers),
        str(p.admitted),
        f"{p.two_sample_power:.3f}",
        f"{p.pooled_power:.3f}",
        f"{p.detectable:.2f}",
    ]


def _paper_cells() -> list[str]:
    # The paper states the target power of the two-sample test, not an achieved one: "-".
    return [
        str(PAPER["per_group"]),
        str(PAPER["completers"]),
        str(PAPER["admitted"]),
        "-",
        f"{PAPER['pooled_power']:g}",
        f"{PAPER['pooled_difference']:g}",
    ]


def _table(chosen: SamplePlan, exact: SamplePlan, paper: bool) -> Table:
    table = Table(
        "",
        f"{chosen.method} (chosen)",
        "exact t test",
        "paper",
        title=(
            f"sample size: difference {chosen.difference:g} ARAT points, sd {chosen.sd:g}, "
            f"power {chosen.power:g}, alpha {chosen.alpha:g} (two-sided)"
        ),
    )
    labels = [
        "per group completing",
        "total completing",
        f"admitted (loss {chosen.loss:g}, {chosen.rule})",
        "two-sample power at that n",
        f"pooled one-sample power at {chosen.pooled_difference:g} points",
        f"pooled one-sample detectable difference at power {chosen.power:g} (points)",
    ]
    paper_cells = _paper_cells() if paper else ["-"] * len(labels)
    for row in zip(labels, _cells(chosen), _cells(exact), paper_cells, strict=True):
        table.add_row(*row)
    return table


def plan_command(
    difference: float = typer.Option(
        3.0, "--difference", help="Mean difference between the groups to detect (ARAT points)."
    ),
    sd: float = typer.Option(2.0, "--sd", help="Common standard deviation (ARAT points)."),
    power: float = typer.Option(0.9, "--power", help="Target power, between alpha and 1."),
    alpha: float = typer.Option(0.05, "--alpha", help="Two-sided type-I error, between 0 and 1."),
    loss: float = typer.Option(0.2, "--loss", help="Expected share of drop-outs, 0 to below 1."),
    pooled_difference: float = typer.Option(
        1.5,
        "--pooled-difference",
        help="ARAT increase at which the one-sample test of all completers is powered (points).",
    ),
    method: Method = typer.Option(
        Method.normal,
        "--method",
        help="normal: the normal approximation (the paper's numbers); t: the exact t test.",
    ),
    loss_rule: LossRule = typer.Option(
        LossRule.inflate,
        "--loss-rule",
        help="inflate: admit completers x (1 + loss) (the paper's); divide: completers / "
        "(1 - loss).",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the plans as one JSON object."),
    simulate: bool = typer.Option(
        False,
        "--simulate",
        help="Beside it, the simulated power of the same design: virtual "
        "trials of the admitted patients (the reduced design of `trial power`).",
    ),
    replications: int = typer.Option(20, min=1, max=100_000, help="--simulate: trials to run."),
    scheduler: str | None = typer.Option(
        None, "--scheduler", metavar="ADDRESS", help="--simulate: an existing Dask scheduler."
    ),
    workers: int | None = typer.Option(
        None, "--workers", min=0, max=512, help="--simulate: local worker processes (0: none)."
    ),
    store: str | None = typer.Option(None, help="--simulate: the store of the simulated study."),
) -> None:
    """The trial's sample size (Frullo et al., sect. 2.1) by the chosen method, beside the exact
    t test and the paper's numbers."""
    inputs: dict[str, Any] = {
        "difference": difference,
        "sd": sd,
        "power": power,
        "alpha": alpha,
        "loss": loss,
        "pooled_difference": pooled_difference,
        "rule": loss_rule.value,
    }
    try:
        chosen = plan(**inputs, method=method.value)
        exact = chosen if method is Method.t else plan(**inputs, method="t")
    except ParameterError as exc:
        raise _fail(str(exc)) from None
    paper = chosen.is_paper()
    if as_json:
        out = {
            "inputs": chosen.inputs(),
            chosen.method: chosen.results(),
            "t": exact.results(),
            "paper": dict(PAPER) if paper else None,
        }
        typer.echo(json.dumps(out))
        return
    console.print(_table(chosen, exact, paper))
    if simulate:
        _simulated(chosen, replications, scheduler, workers, store, alpha)
    console.print(
        "The paper's numbers follow from the normal approximation and the loss rule inflate "
        "(admitted = completers x (1 + loss)); the exact t test gives "
        f"{exact.per_group} per group, {exact.completers} completing and {exact.admitted} "
        "admitted instead.",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


def _simulated(
    chosen: SamplePlan, replications: int, scheduler: str | None, workers: int | None,
    store: str | None, alpha: float,
) -> None:  # fmt: skip
    """Run the admitted cohort as virtual trials (``trial power``'s reduced design, recovery
    ``work``) and print the simulated power of the ARAT comparison beside the plan's, with the
    effect and spread the virtual patients gave (the plan assumed its own)."""
    import numpy as np

    from asneeded.apps.cli.session import open_store
    from asneeded.apps.cli.studies import run_study
    from asneeded.study.power import POWER_DESIGN, power_spec, power_table, replication_table
    from asneeded.study.scale import Executor
    from asneeded.study.studies import start_study

    per_group = max(1, -(-chosen.admitted // 2))
    spec = power_spec(POWER_DESIGN, [per_group], replications)
    executor = Executor(scheduler=scheduler, workers=workers)
    with open_store(store) as db:
        study_id = start_study(db, "power", spec)
        run_study(db, study_id, executor, store)
        results = db.study_results(study_id)
    row = power_table(results, alpha).query("outcome == 'arat_change'").iloc[0]
    reps = replication_table(results).query("outcome == 'arat_change'")
    diff = (reps["arat_change_aan"].astype(float) - reps["arat_change_st"].astype(float)).mean()
    console.print(
        f"simulated (study {study_id}): {per_group} enrolled per group, {replications} virtual "
        f"trials of {POWER_DESIGN.sessions} sessions x {POWER_DESIGN.minutes:g} min "
        f"({', '.join(POWER_DESIGN.dofs)}), recovery work: power of the ARAT comparison "
        f"{row['power']:.3f} [{row['ci_low']:.3f}, {row['ci_high']:.3f}] "
        f"(plan: {chosen.two_sample_power:.3f}); the virtual patients' mean AAN - ST ARAT "
        f"change {float(np.nan_to_num(diff)):.2f} points (the plan assumed "
        f"{chosen.inputs()['difference']:g})",
        markup=False, highlight=False, soft_wrap=True,
    )  # fmt: skip
