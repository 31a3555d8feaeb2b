"""Files the Emken commands write: scenario CSV/PNG, experiment CSVs, JSON and figures."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from asneeded.apps.figures.emken import plot_experiment, plot_fig6, plot_scenario
from asneeded.study.emken_experiment import ExperimentResult
from asneeded.study.emken_scenarios import ScenarioResult
from asneeded.study.trial_simulation import CSV_COLUMNS, ROBOT_CATCH, ROBOT_ON

__all__ = ["write_experiment", "write_scenario"]


def write_scenario(
    result: ScenarioResult, csv: str | Path | None = None, plot: str | Path | None = None
) -> list[Path]:
    """Write a scenario's per-step CSV (columns of CSV_COLUMNS) and/or its PNG figure."""
    files: list[Path] = []
    if csv is not None:
        path = Path(csv)
        path.parent.mkdir(parents=True, exist_ok=True)
        frame = result.simulation.to_frame()
        frame[list(CSV_COLUMNS)].to_csv(path, index=False, float_format="%.10g")
        files.append(path)
    if plot is not None:
        files.append(plot_scenario(result, plot))
    return files


def write_experiment(result: ExperimentResult, out_dir: str | Path) -> list[Path]:
    """Write the CSVs, the identification JSON and the figures (Fig. 5, 6) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    steps = np.arange(1, result.second_force.size + 1)
    base = pd.DataFrame(
        {
            "step": np.arange(1, result.baseline_force.size + 1),
            "field_force": result.baseline_force,
            "step_height": result.baseline_height,
        }
    )
    files.append(out / "baseline.csv")
    base.to_csv(files[-1], index=False)
    sched_name = np.array(["off", "on", "catch"])[result.second_schedule]
    second = pd.DataFrame(
        {
            "step": steps,
            "field_force": result.second_force,
            "robot_state": sched_name,
            "robot_force": result.second.robot_force[0],
            "step_height": result.second_height,
            "error": result.second_height - result.config.subject.x_d,
            "predicted_robot_force": result.predicted.robot_force[0],
            "predicted_error": result.predicted.error[0],
        }
    )
    files.append(out / "second_experiment.csv")
    second.to_csv(files[-1], index=False)
    summary = {
        "true": {k: float(v) for k, v in result.true_vs_identified()["true"].items()},
        "identified": result.fit.as_dict(),
        "robot_gains": {
            "lambda_r": result.config.lambda_r,
            "f_R": float(result.gains.f_r[0]),
            "g_R": float(result.gains.g_r[0]),
            "c_R": float(result.gains.c_r[0]),
        },
        "effects": result.effects,
        "direct_effect_ttest": result.ttest,
        "config": {k: v for k, v in asdict(result.config).items() if k != "subject"},
        "subject": asdict(result.config.subject),
    }
    files.append(out / "identification.json")
    files[-1].write_text(json.dumps(summary, indent=2) + "\n")
    field_on = result.second_force != 0
    robot_on = result.second_schedule == ROBOT_ON
    files.append(
        plot_experiment(
            steps,
            second["error"].to_numpy(),
            field_on,
            robot_on,
            out / "fig5_experiment.png",
            "Second experiment: step height error (virtual subject, assist-as-needed robot "
            "designed from the identified model)\n"
            f"direct effect, step 151 vs 51 and 401: t = {result.ttest['t']:.2f}, "
            f"df = {result.ttest['df']}, p = {result.ttest['p']:.2g} (paper: p < 0.03)",
            catch=result.second_schedule == ROBOT_CATCH,
        )
    )
    files.append(plot_fig6(result, out / "fig6_prediction.png"))
    return files
