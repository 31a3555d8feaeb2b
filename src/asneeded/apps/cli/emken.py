"""``asneeded emken``: the trial-level assist-as-needed system of Emken, Bobrow & Reinkensmeyer."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from asneeded.analysis.identification import (
    DEFAULT_LAGS,
    METHODS,
    identify_learner,
    read_step_csv,
)
from asneeded.apps.cli.options import seed_option
from asneeded.apps.cli.paths import (
    PLOT_SUFFIXES,
    input_file,
    output_file,
    output_folder,
    plot_file,
)
from asneeded.apps.emken_report import write_experiment, write_scenario
from asneeded.control.emken import EmkenControllerParams
from asneeded.study.emken_experiment import (
    PAPER_NOISE_CM,
    ExperimentConfig,
    VirtualWalker,
    run_experiment,
)
from asneeded.study.emken_scenarios import (
    SCENARIOS,
    TOLERABLE_ERROR,
    TOLERABLE_ERROR_READINGS,
    EmkenScenarioConfig,
    ScenarioResult,
    run_scenario,
)

app = typer.Typer(
    help=(
        "The optimal assist-as-needed controller of Emken, Bobrow & Reinkensmeyer: trial-to-trial "
        "learner (eq. 2-6, 14-15), robot controller (eq. 9-10), stability (eq. 11-13), the paper's "
        "simulations (Fig. 1-4) and identification from catch trials (sect. VI)."
    ),
    no_args_is_help=True,
)
console = Console()

ToleranceReading = StrEnum(
    "ToleranceReading", {r.replace("-", "_"): r for r in TOLERABLE_ERROR_READINGS}
)

ScenarioName = StrEnum("ScenarioName", {name.replace("-", "_"): name for name in SCENARIOS})

_SCENARIO_HELP = "Which simulation: " + "; ".join(
    f"{name} ({sc.figure}{', ' + sc.robot + ' robot' if sc.robot else ', no robot'}"
    f"{', weakness' if sc.weak else ''})"
    for name, sc in SCENARIOS.items()
)

MAX_STEPS = 1_000_000
"""Most steps ``emken simulate`` runs: each of its six per-step series is 8 MB then."""

_PLOT_HELP = "Write the paper's figure; the suffix picks the format: " + ", ".join(PLOT_SUFFIXES)


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


def _summary_table(result: ScenarioResult) -> Table:
    sim = result.simulation
    e = sim.error[0]
    onset = result.config.onset
    after = e[onset - 1 :]
    below = int(np.sum(after < TOLERABLE_ERROR))
    table = Table(title=f"{result.scenario.name}: {result.scenario.figure}", show_header=False)
    table.add_row("robot", result.label.split(": ", 1)[1])
    table.add_row("steps", str(result.config.steps))
    table.add_row("worst error after onset", f"{after.min():.4g}")
    table.add_row(f"steps below tolerable error ({TOLERABLE_ERROR:g})", str(below))
    table.add_row("tolerable error reading", result.config.tolerable_error_reading)
    table.add_row("final error", f"{e[-1]:.4g}")
    table.add_row("final muscle force (N)", f"{sim.muscle_force[0, -1]:.4g}")
    table.add_row("final robot force (N)", f"{sim.robot_force[0, -1]:.4g}")
    if np.isfinite(sim.strength[0, -1]):
        table.add_row("final strength (N)", f"{sim.strength[0, -1]:.4g}")
    return table


@app.command("simulate")
def simulate(
    scenario: ScenarioName = typer.Option(..., "--scenario", "-s", help=_SCENARIO_HELP),
    impairment: float | None = typer.Option(None, help="Impairment force I in N (default -1)."),
    g_h: float | None = typer.Option(
        None, "--g-h", help="Human learning gain g_H, N/m (default 0.3)."
    ),
    k: float | None = typer.Option(None, "--k", help="Limb stiffness K, N/m (default 1)."),
    f_h: float | None = typer.Option(
        None, "--f-h", help="Human forgetting factor f_H (default 1)."
    ),
    lambda_r: float | None = typer.Option(
        None, "--lambda-r", help="Force weight λ_R (default 0.01)."
    ),
    onset: int | None = typer.Option(None, help="Step of the impairment onset (default 25)."),
    robot_onset: int | None = typer.Option(
        None,
        "--robot-onset",
        help="Step the robot starts (default impairment onset; 50 for fig4-*).",
    ),
    m: float | None = typer.Option(
        None, "--m", help="Strength time constant m, eq. 15 (default 0.98)."
    ),
    s_max: float | None = typer.Option(None, "--s-max", help="Full strength S_max, N (default 1)."),
    f_r: float | None = typer.Option(None, "--f-r", help="Hand-set robot forgetting factor f_R."),
    g_r: float | None = typer.Option(None, "--g-r", help="Hand-set robot error gain g_R."),
    steps: int | None = typer.Option(
        None, min=1, max=MAX_STEPS, help=f"Number of steps, 1 to {MAX_STEPS} (default 400)."
    ),
    csv: Path | None = typer.Option(
        None,
        help="Write one row per step: step,impairment,robot_force,muscle_force,strength,error.",
    ),
    plot: Path | None = typer.Option(None, help=_PLOT_HELP),
    allow_unstable: bool = typer.Option(
        False, "--allow-unstable", help="Simulate gains that fail Observation 1 or 2 anyway."
    ),
    tolerable_error_reading: ToleranceReading = typer.Option(
        ToleranceReading.marker,
        "--tolerable-error-reading",
        help=(
            "How the maximum tolerable error (-0.2) acts: marker (default, a line on the plot; "
            "eq. 3 and 15 run every step, as in the paper's Fig. 3) or no-practice (a step below "
            "it is not practice: strength and muscle force are held until the error is bounded)."
        ),
    ),
) -> None:
    """Run one of the paper's simulations (Fig. 1-4) and write its CSV and figure."""
    csv = None if csv is None else output_file(csv, "--csv")
    plot = None if plot is None else plot_file(plot, "--plot")
    cfg = EmkenScenarioConfig.with_overrides(
        impairment=impairment,
        g_h=g_h,
        k=k,
        f_h=f_h,
        lambda_r=lambda_r,
        onset=onset,
        robot_onset=robot_onset,
        m=m,
        s_max=s_max,
        f_r=f_r,
        g_r=g_r,
        steps=steps,
        allow_unstable=allow_unstable or None,
        tolerable_error_reading=(
            None
            if tolerable_error_reading is ToleranceReading.marker
            else tolerable_error_reading.value
        ),
    )
    result = run_scenario(scenario.value, cfg)
    for note in result.notes:
        console.print(Text.assemble(("note:", "yellow"), f" {note}"))
    if result.controller is not None and not result.controller.assist_as_needed:
        console.print(
            Text.assemble(
                ("not assist-as-needed:", "bold yellow"), " ", result.controller.describe()
            )
        )
    console.print(_summary_table(result))
    for path in write_scenario(result, csv=csv, plot=plot):
        console.print(f"wrote {path}", markup=False, highlight=False)


@app.command("scenarios")
def scenarios() -> None:
    """List the scenarios with what the paper's figure shows."""
    table = Table("name", "figure", "weakness", "robot", "what it shows")
    for name, sc in SCENARIOS.items():
        table.add_row(name, sc.figure, "yes" if sc.weak else "no", sc.robot or "none", sc.caption)
    console.print(table)


IdentifyMethod = StrEnum("IdentifyMethod", {m: m for m in METHODS})

_METHOD_HELP = (
    "ols: the paper's multiple linear regression (biased when the step height is noisy, since "
    "it is also a regressor); iv: instrumental variables (LIML) with the earlier steps' field "
    "forces as instruments, consistent under measurement noise."
)


@app.command("identify")
def identify(
    csv: Path = typer.Argument(..., help="CSV with the columns step,field_force,step_height."),
    method: IdentifyMethod = typer.Option(IdentifyMethod.iv, "--method", help=_METHOD_HELP),
    lags: int = typer.Option(
        DEFAULT_LAGS, "--lags", min=1, help="iv: earlier steps whose forces are instruments."
    ),
    lambda_r: float = typer.Option(0.01, "--lambda-r", help="Force weight λ_R for eq. 10."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    allow_unstable: bool = typer.Option(
        False,
        "--allow-unstable",
        help="Print gains that fail Observation 1 or 2 anyway (with a warning).",
    ),
) -> None:
    """Fit the learner of eq. 2 to catch-trial data (sect. VI) and derive the robot gains (eq. 10).

    Field force in N; step height in any length unit (K comes out in N per that unit, x_d in it).
    The 95 % intervals of f_H, g_H, K and x_d are by the delta method. Gains that fail
    Observation 1 or 2 are refused as by ``emken simulate`` (exit 2) unless ``--allow-unstable``.
    """
    step, force, height = read_step_csv(input_file(csv, "CSV"))
    fit = identify_learner(force, height, step=step, method=method.value, lags=lags)
    # the check of `emken simulate`: refused unless the user insists
    gains = EmkenControllerParams.optimal(
        fit.f_h, fit.g_h, fit.k, lambda_r, allow_unstable=allow_unstable
    )
    values: dict[str, object] = {"method": fit.method, "n": fit.n_pairs}
    for key, name in (("f_H", "f_h"), ("g_H", "g_h"), ("K", "k"), ("x_d", "x_d")):
        values[key] = getattr(fit, name)
        values[f"{key}_ci95"] = list(getattr(fit, f"{name}_ci95"))
    values |= {
        "r2": fit.r2,
        "r2_ols": fit.r2_ols,
        "lags": fit.lags,
        "first_stage_f": fit.first_stage_f,
        "f_R": float(gains.f_r[0]),
        "g_R": float(gains.g_r[0]),
        "c_R": float(gains.c_r[0]),
    }
    weak = fit.first_stage_f is not None and fit.first_stage_f < 10
    if as_json:
        typer.echo(json.dumps(values))
    else:
        title = f"identified learner ({fit.method}, {fit.n_pairs} step pairs)"
        table = Table("parameter", "value", "95 % interval", title=title)
        for key in ("f_H", "g_H", "K", "x_d"):
            low, high = values[f"{key}_ci95"]  # type: ignore[misc]
            table.add_row(key, f"{values[key]:.6g}", f"[{low:.4g}, {high:.4g}]")
        table.add_row("R²", f"{fit.r2:.4g}", "")
        if fit.first_stage_f is not None:
            table.add_row("R² of OLS", f"{fit.r2_ols:.4g}", "")
            table.add_row("first-stage F", f"{fit.first_stage_f:.4g}", f"{fit.lags} lags")
        for key in ("f_R", "g_R", "c_R"):
            table.add_row(key, f"{values[key]:.6g}", "")
        console.print(table)
    if weak:
        typer.echo(
            f"warning: weak instruments (first-stage F = {fit.first_stage_f:.3g} < 10): the IV "
            "estimates and intervals are unreliable; record more catch trials.",
            err=True,
        )
    if not gains.assist_as_needed:
        message = "warning: the derived gains are not assist-as-needed: " + gains.describe()
        if as_json:
            typer.echo(message, err=True)
        else:
            console.print(
                Text.assemble(
                    ("warning:", "bold yellow"),
                    " the derived gains are not assist-as-needed: ",
                    gains.describe(),
                )
            )


def _run_experiment(
    out: Path, seed: int, noise: float, lambda_r: float, method: str = "iv"
) -> None:
    cfg = ExperimentConfig(
        subject=VirtualWalker(measurement_noise_cm=noise),
        lambda_r=lambda_r,
        seed=seed,
        method=method,
    )
    result = run_experiment(cfg)
    fit = result.fit
    table = Table(
        "parameter",
        "true",
        "identified",
        "95 % interval",
        "relative error",
        title=(
            f"identification by {fit.method} (R² of the paper's OLS regression = "
            f"{fit.r2_ols:.3f}; paper: 0.68)"
        ),
    )
    for name, row in result.true_vs_identified().iterrows():
        low, high = getattr(fit, f"{_FIT_NAME[str(name)]}_ci95")
        table.add_row(
            str(name),
            f"{row['true']:.4g}",
            f"{row['identified']:.4g}",
            f"[{low:.4g}, {high:.4g}]",
            f"{row['relative_error']:+.2%}",
        )
    console.print(table)
    console.print(
        f"robot gains (eq. 10, λ_R = {lambda_r:g}): " + result.gains.describe(), markup=False
    )
    from asneeded.apps.report import human_label  # the reports' labels, with units

    eff = Table("effect", "value", title="second experiment")
    for key, value in result.effects.items():
        eff.add_row(human_label(key), f"{value:.3f}")
    console.print(eff)
    tt = result.ttest
    console.print(
        f"t-test of the direct effects ({tt['test']}): assisted step(s) {tt['assisted_steps']} "
        f"vs unassisted {tt['unassisted_steps']}: t = {tt['t']:.3f}, df = {tt['df']}, "
        f"p = {tt['p']:.3g} (paper: {tt['paper']})",
        markup=False,
        highlight=False,
    )
    for path in write_experiment(result, out):
        console.print(f"wrote {path}", markup=False, highlight=False)


_FIT_NAME = {"f_H": "f_h", "g_H": "g_h", "K": "k", "x_d": "x_d"}


@app.command("experiment")
def experiment(
    out: Path = typer.Option(Path("emken-experiment"), help="Folder for CSVs and figures."),
    seed: int = seed_option("Random seed of catch trials and noise."),
    noise: float = typer.Option(
        PAPER_NOISE_CM,
        help=(
            "Measurement noise of step height, SD in cm (default: the paper's R² of 0.68; "
            "it was 0.1 before the iv estimator)."
        ),
    ),
    lambda_r: float = typer.Option(0.01, "--lambda-r", help="Force weight λ_R (cm²/N²)."),
    method: IdentifyMethod = typer.Option(IdentifyMethod.iv, "--method", help=_METHOD_HELP),
) -> None:
    """Both experiments of sect. VI on a virtual walker: identify, then assist as needed."""
    _run_experiment(output_folder(out, "--out"), seed, noise, lambda_r, method.value)


@app.command("demo")
def demo(
    out: Path = typer.Option(Path("asneeded-demo"), help="Folder for every CSV and figure."),
) -> None:
    """The whole Emken demonstration: the five scenarios and the validation experiment."""
    out = output_folder(out, "--out")
    with _progress() as progress:
        task = progress.add_task("paper scenarios", total=len(SCENARIOS))
        results = []
        for name in SCENARIOS:
            result = run_scenario(name)
            write_scenario(result, csv=out / f"{name}.csv", plot=out / f"{name}.png")
            results.append(result)
            progress.advance(task)
    for result in results:
        console.print(_summary_table(result))
    _run_experiment(out / "experiment", seed=0, noise=PAPER_NOISE_CM, lambda_r=0.01)
    console.print(
        Text.assemble(
            ("done:", "bold green"),
            f" scenario CSVs and PNGs in {out}/, experiment in {out / 'experiment'}/",
        )
    )
