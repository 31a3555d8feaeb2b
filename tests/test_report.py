"""Reports and the evaluation-block metrics behind them, end to end through the CLI."""

from __future__ import annotations

import csv
import os
import re

import numpy as np
import pandas as pd
import pytest
from scipy.stats import linregress

from asneeded.analysis.evaluation import evaluation_metrics, movement_table
from asneeded.session.protocols import ProtocolParams
from asneeded.session.therapy import TherapyConfig, run_programme
from asneeded.store import Store
from clitools import run_cli as _cli


def test_evaluation_movements_of_a_healthy_arm_are_smoother_than_severe(tmp_path):
    with Store(tmp_path / "e.db") as db:
        cfg = TherapyConfig(
            dofs=("elbow",),
            protocol=ProtocolParams(session_minutes=1.5, setup_minutes=0.1),
            record_ticks=False,  # the evaluation movements are recorded all the same
        )
        for preset in ("healthy", "isci-severe"):
            run_programme(db, preset, cfg, sessions=1, seed=2)
        moves = movement_table(db)
        per = evaluation_metrics(db)
    assert set(per["movements"]) == {8}  # every evaluation movement segmented
    healthy, severe = (moves[moves.patient == p] for p in ("sub-0001", "sub-0002"))
    assert healthy["sparc"].mean() > severe["sparc"].mean()
    assert healthy["n_peaks"].mean() < severe["n_peaks"].mean()
    assert (moves["mapr"] > 0).all() and (moves["mapr"] <= 100).all()


@pytest.fixture(scope="module")
def two_groups(tmp_path_factory):
    """Ten sessions of two virtual groups (two AAN, two ST patients) through the CLI."""
    root = tmp_path_factory.mktemp("study")
    env = os.environ | {"ASNEEDED_STORE": str(root / "study.db"), "COLUMNS": "120"}
    for controller in ("aan", "st", "aan", "st"):  # sub-0001 aan, sub-0002 st, ...
        proc = _cli(
            "session", "run", "--patient-preset", "isci-moderate", "--controller", controller,
            "--dof", "elbow", "--sessions", "10", "--minutes", "2.5", "--no-ticks",
            env=env, cwd=root,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
    return root, env


def test_report_study_writes_html_figures_and_tables(two_groups):
    root, env = two_groups
    gains = (("sub-0001", 4, 4), ("sub-0002", 1, 1), ("sub-0003", 3, 5), ("sub-0004", 2, 0))
    for code, post, late in gains:  # clinical measures (Fig. 8, Table 3)
        for visit, arat in (("baseline", 20), ("post", 20 + post), ("2mo", 20 + post + late)):
            rec = _cli("outcomes", "record", code, "--visit", visit, "--arat", str(arat), env=env)
            assert rec.returncode == 0, rec.stderr
    proc = _cli("report", "study", "--out", "rep", env=env, cwd=root)
    assert proc.returncode == 0, proc.stderr
    rep = root / "rep"
    page = (rep / "report.html").read_text()
    figures = ["fig5-kd-allotted-time", "fig6-repetitions", "fig8-clinical-outcomes"]
    figures += ["fig9-sal", "fig9-mapr"]
    figures.append("fig9-normalized_speed")
    for name in figures:
        data = (rep / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert f'alt="{name}"' in page  # embedded: the page stands alone
    assert page.count("data:image/png;base64,") == len(figures)
    with open(rep / "trends.csv", newline="") as f:
        trends = list(csv.DictReader(f))
    groups = {(r["quantity"], r["controller"]) for r in trends}
    assert {("repetitions", "aan"), ("repetitions", "st"), ("sal", "aan"), ("sal", "st")} <= groups
    with open(rep / "outcome_change.csv", newline="") as f:
        oc = {(r["controller"], r["visit"]): float(r["mean"]) for r in csv.DictReader(f)}
    assert oc[("aan", "2mo")] == 8.0 and oc[("st", "post")] == 1.5
    with open(rep / "outcome_anova.csv", newline="") as f:
        table3 = {r["effect"]: r for r in csv.DictReader(f) if r["measure"] == "arat"}
    # four visits (2wk missing: the patient's mean change), 2 + 2 patients: df (3, 6)
    assert (float(table3["visit"]["df1"]), float(table3["visit"]["df2"])) == (3.0, 6.0)
    assert 0 < float(table3["group:visit"]["F"]) < float("inf") and "Table 3" in page
    assert float(table3["visit"]["p"]) < float(table3["group:visit"]["p"])  # all gain, AAN more
    with open(rep / "controller_metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 40 and {r["controller"] for r in rows} == {"aan", "st"}
    _no_raw_keys(page)


def _no_raw_keys(page: str) -> None:
    """Every table heading is a human label (with its unit) of the one mapping, and no heading
    or cell is a raw key such as ``mean_kd_nms_per_deg`` or ``peak_robot_force_N``."""
    from asneeded.apps.report import COLUMN_LABELS

    headers = set(re.findall(r"<th>([^<]*)</th>", page))
    cells = set(re.findall(r"<td>([^<]*)</td>", page))
    assert headers and headers <= set(COLUMN_LABELS.values()), headers - set(COLUMN_LABELS.values())
    raw = {k for k in COLUMN_LABELS if "_" in k}
    assert not (headers | cells) & raw, (headers | cells) & raw
    assert "mean K_D (N·m·s/deg)" in headers and "peak speed (rad/s)" in headers


def test_report_session_and_patient(two_groups):
    root, env = two_groups
    proc = _cli("report", "session", "3", "--out", "s3", env=env, cwd=root)
    assert proc.returncode == 0, proc.stderr
    page = (root / "s3" / "report.html").read_text()
    assert "Session id 3: sub-0001&#x27;s session 3" in page and "Movement quality" in page
    assert (root / "s3" / "session-kd-t-end.png").exists()
    proc = _cli("report", "patient", "sub-0002", "--out", "p2", env=env, cwd=root)
    assert proc.returncode == 0, proc.stderr
    page = (root / "p2" / "report.html").read_text()
    assert "Patient sub-0002" in page
    _no_raw_keys(page)
    # one patient, one group: no ANOVA, said on the page, and no empty CSV beside it
    assert "No mixed ANOVA" in page and "Mixed ANOVA (between" not in page
    assert not (root / "p2" / "anova.csv").exists()
    assert (root / "p2" / "trends.csv").stat().st_size > 100
    assert all(f.stat().st_size > 1 for f in (root / "p2").glob("*.csv"))
    bad = _cli("report", "patient", "sub-0099", env=env, cwd=root)
    assert bad.returncode == 2 and "unknown patient" in bad.stderr


# ---- faults and status (issue 11: reports never mentioned faults) ---------------------------

FAULTS = (  # (time_s, cause, message, trial index)
    (12.5, "POSITION_LIMIT", "position 2.1 rad beyond the limit 2.0 rad", 0),
    (47.25, "WATCHDOG", "no fresh sample for 0.08 s (watchdog 0.05 s)", 1),
    (80.0, "DEVICE_LOST", "the device stopped answering", None),
)


def _session_with_faults(db: Store, code: str, number: int, *, aborted: bool) -> int:
    """A MAHI Exo-II session built in the store: two training trials, three faults, and (when
    aborted) the reason as a "session"/"aborted" event."""
    sid = db.start_session(code, {"controller": {"kind": "aan"}, "session_number": number})
    for index in range(2):
        db.record_trial(
            sid,
            index,
            dof="elbow",
            kind="training",
            started_s=40.0 * index,
            ended_s=40.0 * index + 30.0,
            summary={"completed": True, "controller_kd": 0.5, "controller_t_end": 2.0},
            controller_state=None,
            ticks=None,
        )
    for time_s, cause, message, index in FAULTS:
        db.record_event(sid, time_s, "fault", cause, {"message": message}, trial_index=index)
    db.record_event(sid, 1.0, "supervisor", "operator reset", trial_index=0)  # not a fault
    if aborted:
        db.record_event(sid, 80.5, "session", "aborted", {"message": "the device was lost"})
    db.end_session(sid, status="aborted" if aborted else "completed")
    return sid


def _faults_csv(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_session_report_lists_faults_status_and_abort_reason(tmp_path):
    from asneeded.apps.report import session_report

    with Store(tmp_path / "f.db") as db:
        code = db.new_patient(preset="isci-moderate")
        sid = _session_with_faults(db, code, 1, aborted=True)
        page = session_report(db, sid, tmp_path / "rep").read_text()
        calm = _session_with_faults(db, code, 2, aborted=False)
        db_page_calm = session_report(db, calm, tmp_path / "calm").read_text()
    assert "Session status: <strong>aborted</strong>; reason: the device was lost" in page
    assert "Faults (time in s of session time) (3)" in page
    for time_s, cause, message, _ in FAULTS:
        assert cause in page and message in page and f"{time_s:.4g}" in page
    assert "operator reset" not in page  # only faults are listed as faults
    rows = _faults_csv(tmp_path / "rep" / "faults.csv")
    assert [r["cause"] for r in rows] == [c for _, c, _, _ in FAULTS]
    assert [float(r["time_s"]) for r in rows] == [t for t, _, _, _ in FAULTS]
    assert [r["trial_index"] for r in rows] == ["0", "1", ""]
    assert [r["trial_kind"] for r in rows] == ["training", "training", ""]
    assert rows[1]["message"] == FAULTS[1][2]
    assert "Session status: <strong>completed</strong>." in db_page_calm
    assert "reason" not in db_page_calm.split("Session status")[1].split("</p>")[0]


def test_session_report_says_so_when_there_are_no_faults_or_no_reason(tmp_path):
    from asneeded.apps.report import session_report

    with Store(tmp_path / "n.db") as db:
        code = db.new_patient(preset="isci-moderate")
        sid = db.start_session(code, {"controller": {"kind": "aan"}, "session_number": 1})
        db.end_session(sid, status="aborted")  # aborted, no reason recorded, no faults
        page = session_report(db, sid, tmp_path / "rep").read_text()
    assert "No faults." in page and "no reason was recorded" in page
    assert _faults_csv(tmp_path / "rep" / "faults.csv") == []  # the header, no rows


def test_patient_report_counts_faults_per_session_and_lists_them(tmp_path):
    from asneeded.apps.report import patient_report

    with Store(tmp_path / "p.db") as db:
        code = db.new_patient(preset="isci-moderate")
        first = _session_with_faults(db, code, 1, aborted=False)
        second = _session_with_faults(db, code, 2, aborted=True)
        page = patient_report(db, code, tmp_path / "rep").read_text()
    assert "Faults of every session (time in s of session time) (6)" in page
    assert "the device was lost" in page
    with open(tmp_path / "rep" / "sessions.csv", newline="") as f:
        sessions = {int(r["session_id"]): r for r in csv.DictReader(f)}
    assert sessions[first]["status"] == "completed" and sessions[first]["faults"] == "3"
    assert sessions[first]["aborted_because"] == ""
    assert sessions[second]["status"] == "aborted" and sessions[second]["faults"] == "3"
    assert sessions[second]["aborted_because"] == "the device was lost"
    rows = _faults_csv(tmp_path / "rep" / "faults.csv")
    assert [int(r["session_id"]) for r in rows] == [first] * 3 + [second] * 3
    assert {r["message"] for r in rows} == {m for _, _, m, _ in FAULTS}


# ---- figures (issue 12: fractional session ticks, unlabelled regression lines) -----------------


@pytest.fixture
def drawn(monkeypatch):
    """The figures the study module draws, kept open to read their axes."""
    import matplotlib.pyplot as plt

    import asneeded.apps.figures.study as study

    figures = []

    def keep(fig, path, dpi=120):
        figures.append(fig)
        return path

    monkeypatch.setattr(study, "save_figure", keep)
    yield figures
    for fig in figures:
        plt.close(fig)


def _three_sessions(by: str, groups, means) -> pd.DataFrame:
    rows = [
        {by: g, "session": k + 1, "mean": m[k], "se": 0.1, "n": 2}
        for g, m in zip(groups, means, strict=True)
        for k in range(3)
    ]
    return pd.DataFrame(rows)


def _session_axes(fig):
    return [ax for ax in fig.axes if ax.get_visible() and ax.get_xlabel() == "session"]


def _whole_ticks(ax) -> bool:
    lo, hi = ax.get_xlim()
    ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
    return len(ticks) >= 2 and all(float(t).is_integer() for t in ticks)


def _slopes(ax) -> dict[str, float]:
    """The regression lines' legend entries: what each fits and its slope per session."""
    found = {}
    for text in ax.get_legend().get_texts():
        pattern = r"(.+) regression: (0|[+-][0-9.e+-]+)(?: .+)? per session"
        m = re.fullmatch(pattern, text.get_text())
        if m:
            found[m.group(1)] = float(m.group(2))
    return found


def test_group_change_figure_has_whole_session_ticks_and_labelled_regressions(drawn, tmp_path):
    from asneeded.apps.figures.study import plot_group_change

    means = ([0.0, 0.4, 1.1], [0.0, -0.2, -0.3])
    change = _three_sessions("controller", ("aan", "st"), means)
    plot_group_change(change, "Δ repetitions", tmp_path / "f6.png")
    (fig,) = drawn
    (ax,) = _session_axes(fig)
    assert _whole_ticks(ax), ax.get_xticks()  # three sessions: the default put ticks at 1.5, 2.5
    slopes = _slopes(ax)
    for group, m in zip(("AAN", "ST"), means, strict=True):
        assert slopes[group] == pytest.approx(linregress([1, 2, 3], m).slope, rel=1e-2)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:2] == ["AAN", "ST"]  # the data, then their regressions


def test_kd_and_allotted_time_figure_labels_both_regressions(drawn, tmp_path):
    from asneeded.apps.figures.study import plot_change_per_session

    kd = _three_sessions("dof", ("elbow",), ([0.0, -0.03, -0.05],))
    t_end = _three_sessions("dof", ("elbow",), ([0.0, 0.2, 0.25],))
    plot_change_per_session(kd, t_end, tmp_path / "f5.png")
    (fig,) = drawn
    (ax,) = _session_axes(fig)
    assert _whole_ticks(ax), ax.get_xticks()
    slopes = _slopes(ax)
    assert slopes["ΔK_D"] == pytest.approx(-0.025, rel=1e-2)
    assert slopes["ΔT"] == pytest.approx(0.125, rel=1e-2)
    assert np.isclose(slopes["ΔT"], linregress([1, 2, 3], [0.0, 0.2, 0.25]).slope, rtol=1e-2)
