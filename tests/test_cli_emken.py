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

import cli_inprocess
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


# The paper's values (sect. III-A, IV), written out here so the check does not use the code
# under test: g_H = 0.3 N/m, K = 1 N/m, f_H = 1, λ_R = 0.01, I = -1 N from step 25,
# m = 0.98, S_max = 1; the robot from step 25 (fig2) or 50 (fig4-*).
PAPER = {"g_h": 0.3, "k": 1.0, "f_h": 1.0, "lambda_r": 0.01, "m": 0.98, "s_max": 1.0}
ROBOT_ONSET = {"fig1": None, "fig2": 25, "fig3": None, "fig4-aan": 50, "fig4-fixed": 50}


def check_paper_equations(df: pd.DataFrame, scenario: str) -> None:
    """Every row of a scenario CSV obeys the paper's equations, recomputed from the CSV."""
    g, k, f = PAPER["g_h"], PAPER["k"], PAPER["f_h"]
    e, u, r, i = (df[c].to_numpy() for c in ("error", "muscle_force", "robot_force", "impairment"))
    np.testing.assert_allclose(i, np.where(df["step"] >= 25, -1.0, 0.0))
    np.testing.assert_allclose(k * e, u + r + i, atol=1e-9)  # the spring: K e = u + R + I
    weak = SCENARIOS[scenario].weak
    s = df["strength"].to_numpy()
    if weak:  # eq. 15 from S = 0 at the injury, eq. 14 clamps u
        np.testing.assert_allclose(s[24], 0.0)
        np.testing.assert_allclose(s[25:], PAPER["m"] * s[24:-1] + (1 - PAPER["m"]), rtol=1e-9)
    cap = s[1:] if weak else np.inf
    np.testing.assert_allclose(u[1:], np.minimum(f * u[:-1] - g * e[:-1], cap), atol=1e-9)  # eq. 3
    onset = ROBOT_ONSET[scenario]
    if onset is None:
        assert np.all(r == 0)
        return
    assert np.all(r[: onset - 1] == 0)
    denom = PAPER["lambda_r"] * k**2 + 1  # eq. 10
    f_r = 1.0 if scenario == "fig4-fixed" else f / denom
    g_r, c_r = (f - g / k) / denom, 1 / denom
    t = np.arange(onset - 1, len(df))
    r_prev = np.where(t == onset - 1, 0.0, r[t - 1])
    np.testing.assert_allclose(  # eq. 9
        r[t], f_r * r_prev - g_r * k * e[t - 1] + c_r * (f * i[t - 1] - i[t]), atol=1e-9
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
    check_paper_equations(df, scenario)
    if scenario == "fig1":  # closed form: f_H = 1, e_{25+n} = (I/K) (1 - g_H/K)^n
        n = np.arange(0, 376)
        np.testing.assert_allclose(df["error"][24:], -1.0 * 0.7**n, rtol=1e-9, atol=1e-15)
    if scenario == "fig2":  # eq. 13: the error contracts with d0 = f_H - λK²/(λK²+1) ĝ_H
        d0 = 1 - 0.01 / 1.01 * 0.3
        e = df["error"].to_numpy()
        np.testing.assert_allclose(e[26:100] / e[25:99], d0, rtol=1e-9)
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
    assert "t-test of the direct effects" in proc.stdout and "p < 0.03" in proc.stdout
    # the effects table is labelled with units, as the reports are, never by its raw keys
    assert "peak robot force (N)" in proc.stdout
    assert "direct effect, assisted, step 151 (cm)" in proc.stdout
    assert "peak_robot_force_N" not in proc.stdout and "_cm " not in proc.stdout
    summary = json.loads((out / "identification.json").read_text())
    assert summary["identified"]["method"] == "iv"
    assert summary["direct_effect_ttest"]["df"] == 1
    assert 0.6 < summary["identified"]["r2_ols"] < 0.76  # the paper's 0.68 at the default noise

    # the rest in-process (fast); the console script itself ran the experiment above
    ident = cli_inprocess.run(["emken", "identify", str(out / "baseline.csv"), "--json"])
    assert ident.code == 0, ident
    values = json.loads(ident.out)
    keys = {"f_H", "g_H", "K", "x_d", "f_H_ci95", "g_H_ci95", "K_ci95", "x_d_ci95", "r2"}
    assert keys | {"method", "n", "f_R", "g_R", "c_R"} <= set(values)
    assert values["method"] == "iv" and values["n"] == 450 - 1 - 5
    for key, name in (("f_H", "f_h"), ("g_H", "g_h"), ("K", "k"), ("x_d", "x_d")):
        low, high = values[f"{key}_ci95"]
        assert low < values[key] < high
        assert values[key] == pytest.approx(summary["identified"][name], rel=1e-6)  # CSV: 6+ digits
    denom = 0.01 * values["K"] ** 2 + 1  # eq. 10 with the default λ_R
    assert values["f_R"] == pytest.approx(values["f_H"] / denom)
    assert values["g_R"] == pytest.approx((values["f_H"] - values["g_H"] / values["K"]) / denom)
    assert values["c_R"] == pytest.approx(1 / denom)

    ols = json.loads(
        cli_inprocess.run(
            ["emken", "identify", str(out / "baseline.csv"), "--method", "ols", "--json"]
        ).out
    )
    assert ols["method"] == "ols" and ols["n"] == 449
    assert ols["r2"] == pytest.approx(summary["identified"]["r2_ols"], abs=0.02)
    assert ols["g_H"] > 2 * values["g_H"]  # errors in variables: OLS's g_H is ~2.7x

    table = cli_inprocess.run(["emken", "identify", str(out / "baseline.csv"), "--lambda-r", "0.1"])
    assert table.code == 0 and "f_R" in table.out and "95 % interval" in table.out


def _walker_csv(path: Path, n_steps: int, seed: int = 0, lags_gap: bool = False) -> Path:
    """A noise-free record of the spring + eq. 3 walker under the baseline protocol."""
    rng = np.random.default_rng(seed)
    force = np.where(rng.random(n_steps) < 0.15, rng.uniform(17, 71, n_steps), 0.0)
    u, heights = 0.0, []
    for f in force:
        e = (u + f) / 10.0
        heights.append(8.0 + e)
        u = 0.98 * u - 1.8 * e
    pd.DataFrame(
        {"step": np.arange(1, n_steps + 1), "field_force": force, "step_height": heights}
    ).to_csv(path, index=False)
    return path


def test_identify_recovers_known_parameters_from_a_csv(tmp_path):
    csv = _walker_csv(tmp_path / "w.csv", 200)
    for method in ("ols", "iv"):
        ran = cli_inprocess.run(["emken", "identify", str(csv), "--method", method, "--json"])
        assert ran.code == 0, ran
        values = json.loads(ran.out)
        assert values["method"] == method
        assert values["f_H"] == pytest.approx(0.98, rel=1e-6)
        assert values["g_H"] == pytest.approx(1.8, rel=1e-6)
        assert values["K"] == pytest.approx(10.0, rel=1e-6)
        assert values["x_d"] == pytest.approx(8.0, rel=1e-6)


def test_identify_rejects_a_bad_csv(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,force,height\n1,0,8\n")
    cases = [
        (bad, [], "field_force"),
        (tmp_path / "missing.csv", [], "missing.csv"),
    ]
    garbled = tmp_path / "garbled.csv"
    garbled.write_text("step,field_force,step_height\n1,0,8\n2,abc,8\n")
    cases.append((garbled, [], "is not a number"))
    short = _walker_csv(tmp_path / "short.csv", 12)
    cases.append((short, [], "at least 16 pairs"))
    shorter = _walker_csv(tmp_path / "shorter.csv", 8)
    cases.append((shorter, ["--method", "ols"], "at least 10 pairs"))
    flat = tmp_path / "flat.csv"
    pd.DataFrame({"step": range(1, 41), "field_force": 0.0, "step_height": 8.0}).to_csv(flat)
    cases.append((flat, [], "catch trials"))
    cases.append((short, ["--method", "gmm"], "gmm"))
    for path, extra, message in cases:
        ran = cli_inprocess.run(["emken", "identify", str(path), *extra])  # fast: in-process
        assert ran.code == 2, ran
        assert message in ran.err, ran
        assert ran.err.startswith("error:") and "Traceback" not in ran.err, ran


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


def test_simulate_tolerable_error_reading_option(tmp_path):
    csvs = {}
    for reading in ("marker", "no-practice"):
        csvs[reading] = tmp_path / f"{reading}.csv"
        args = ["emken", "simulate", "-s", "fig3", "--steps", "120", "--csv", str(csvs[reading])]
        ran = cli_inprocess.run([*args, "--tolerable-error-reading", reading])
        assert ran.code == 0, ran
        assert reading in ran.out
    marker, gated = (pd.read_csv(csvs[r]) for r in ("marker", "no-practice"))
    assert marker["strength"].iloc[-1] > 0.8  # eq. 15 on every step: 1 - 0.98^95
    assert (gated["strength"][24:] == 0).all() and (gated["error"][24:] == -1).all()
    bad = cli_inprocess.run(["emken", "simulate", "-s", "fig3", "--tolerable-error-reading", "x"])
    assert bad.code == 2 and "Traceback" not in bad.err
