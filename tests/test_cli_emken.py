"""End-to-end runs of the installed ``asneeded`` console script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib import image as mpimg

from asneeded.study.emken_scenarios import SCENARIOS, EmkenScenarioConfig, run_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
COLUMNS = ["step", "impairment", "robot_force", "muscle_force", "strength", "error"]


def _exe() -> list[str]:
    script = Path(sys.executable).with_name("asneeded")
    return [str(script)] if script.exists() else [sys.executable, "-m", "asneeded"]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"COLUMNS": "120", "NO_COLOR": "1"}
    return subprocess.run(
        [*_exe(), *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=300, check=False
    )


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_simulate_writes_csv_and_png(tmp_path, scenario):
    csv, png = tmp_path / f"{scenario}.csv", tmp_path / f"{scenario}.png"
    proc = run_cli(
        "emken", "simulate", "--scenario", scenario, "--csv", str(csv), "--plot", str(png)
    )
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(csv)
    assert list(df.columns) == COLUMNS
    assert len(df) == 400 and df["step"].tolist() == list(range(1, 401))
    ref = run_scenario(scenario).simulation
    np.testing.assert_allclose(df["error"], ref.error[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(df["robot_force"], ref.robot_force[0], rtol=1e-9, atol=1e-12)
    assert df["strength"].notna().all() == SCENARIOS[scenario].weak
    assert png.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not a blank canvas
    if scenario == "fig4-fixed":
        assert "not assist-as-needed" in proc.stdout


def test_simulate_flags_override_the_paper_defaults(tmp_path):
    csv = tmp_path / "f.csv"
    proc = run_cli(
        "emken",
        "simulate",
        "-s",
        "fig2",
        "--g-h",
        "0.5",
        "--k",
        "2",
        "--f-h",
        "0.9",
        "--lambda-r",
        "0.05",
        "--onset",
        "10",
        "--robot-onset",
        "15",
        "--impairment",
        "-2",
        "--steps",
        "120",
        "--csv",
        str(csv),
    )
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(csv)
    cfg = EmkenScenarioConfig(
        g_h=0.5, k=2, f_h=0.9, lambda_r=0.05, onset=10, robot_onset=15, impairment=-2, steps=120
    )
    ref = run_scenario("fig2", cfg).simulation
    assert len(df) == 120
    np.testing.assert_allclose(df["error"], ref.error[0], rtol=1e-9, atol=1e-12)
    assert (df["robot_force"][:14] == 0).all() and df["robot_force"][14] != 0
    assert df["impairment"][8] == 0 and df["impairment"][9] == -2


def test_hand_set_gains_and_refusal(tmp_path):
    ok = run_cli("emken", "simulate", "-s", "fig4-aan", "--f-r", "0.95", "--g-r", "0.5")
    assert ok.returncode == 0, ok.stderr
    assert "hand-set gains" in ok.stdout
    bad = run_cli(
        "emken",
        "simulate",
        "-s",
        "fig2",
        "--f-r",
        "1.0",
        "--g-r",
        "0.5",
        "--csv",
        str(tmp_path / "x.csv"),
    )
    assert bad.returncode == 2
    assert "does not out-forget" in bad.stderr and "Observation 1" in bad.stderr
    assert not (tmp_path / "x.csv").exists()
    unstable = run_cli("emken", "simulate", "-s", "fig2", "--f-r", "0.9", "--g-r", "3")
    assert unstable.returncode == 2 and "Observation 2" in unstable.stderr
    forced = run_cli(
        "emken",
        "simulate",
        "-s",
        "fig2",
        "--f-r",
        "0.9",
        "--g-r",
        "3",
        "--allow-unstable",
        "--steps",
        "60",
        "--csv",
        str(tmp_path / "u.csv"),
    )
    assert forced.returncode == 0, forced.stderr
    assert pd.read_csv(tmp_path / "u.csv")["error"].abs().iloc[-1] > 1.0


def test_bad_input_is_a_clear_error():
    proc = run_cli("emken", "simulate", "-s", "fig1", "--onset", "0")
    assert proc.returncode == 2 and "onset must be a step number" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = run_cli("emken", "simulate", "-s", "fig9")
    assert proc.returncode == 2 and "fig9" in proc.stderr
    proc = run_cli("emken", "simulate", "-s", "fig1", "--k", "-1")
    assert proc.returncode == 2 and "k must be > 0" in proc.stderr


def test_experiment_then_identify_its_baseline(tmp_path):
    out = tmp_path / "exp"
    proc = run_cli("emken", "experiment", "--out", str(out), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    for name in (
        "baseline.csv",
        "second_experiment.csv",
        "identification.json",
        "fig5_experiment.png",
        "fig6_prediction.png",
    ):
        assert (out / name).exists(), name
    assert "identified" in proc.stdout and "true" in proc.stdout
    summary = json.loads((out / "identification.json").read_text())

    ident = run_cli("emken", "identify", str(out / "baseline.csv"), "--json")
    assert ident.returncode == 0, ident.stderr
    values = json.loads(ident.stdout)
    assert set(values) == {"f_H", "g_H", "K", "x_d", "r2", "f_R", "g_R", "c_R"}
    for key, name in (("f_H", "f_h"), ("g_H", "g_h"), ("K", "k"), ("x_d", "x_d")):
        assert values[key] == pytest.approx(summary["identified"][name])
        assert values[key] == pytest.approx(summary["true"][key], rel=0.2)
    denom = 0.01 * values["K"] ** 2 + 1  # eq. 10 with the default λ_R
    assert values["f_R"] == pytest.approx(values["f_H"] / denom)
    assert values["g_R"] == pytest.approx((values["f_H"] - values["g_H"] / values["K"]) / denom)
    assert values["c_R"] == pytest.approx(1 / denom)

    table = run_cli("emken", "identify", str(out / "baseline.csv"), "--lambda-r", "0.1")
    assert table.returncode == 0 and "f_R" in table.stdout


def test_identify_rejects_a_bad_csv(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,force,height\n1,0,8\n")
    proc = run_cli("emken", "identify", str(bad))
    assert proc.returncode == 2 and "field_force" in proc.stderr
    proc = run_cli("emken", "identify", str(tmp_path / "missing.csv"))
    assert proc.returncode == 2 and "missing.csv" in proc.stderr


def test_demo_writes_everything(tmp_path):
    proc = run_cli("emken", "demo", "--out", str(tmp_path / "demo"))
    assert proc.returncode == 0, proc.stderr
    for name in SCENARIOS:
        assert (tmp_path / "demo" / f"{name}.csv").exists()
        assert (tmp_path / "demo" / f"{name}.png").read_bytes()[:8] == PNG_MAGIC
    assert (tmp_path / "demo" / "experiment" / "fig6_prediction.png").exists()


def test_help_and_version():
    proc = run_cli("--help")
    assert proc.returncode == 0 and "emken" in proc.stdout
    proc = run_cli("emken", "simulate", "--help")
    assert proc.returncode == 0
    for flag in (
        "--scenario",
        "--g-h",
        "--lambda-r",
        "--robot-onset",
        "--s-max",
        "--f-r",
        "--csv",
        "--plot",
        "--allow-unstable",
    ):
        assert flag in proc.stdout
    proc = run_cli("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("asneeded ")
