"""Reports: one self-contained HTML file (figures embedded as PNG) plus the PNGs and the tables
behind them as CSV, for a session, a patient's programme or a whole study.

Figures in the manner of Frullo et al.: Fig. 5 (change in mean K_D and in the allotted time of
the last task relative to session 1, per DOF, with regression lines), Fig. 6 (change in
repetitions per session, per group) and Fig. 9 (change in SAL, MAPR and normalized speed per
session, per group). Groups are the controllers (AAN, ST).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

import asneeded
from asneeded._validation import ParameterError
from asneeded.analysis.controller_validation import controller_metrics
from asneeded.analysis.evaluation import evaluation_metrics
from asneeded.analysis.trends import change_from_first, session_trend
from asneeded.store import Store

__all__ = [
    "COLUMN_LABELS",
    "FAULT_COLUMNS",
    "abort_reason",
    "human_label",
    "patient_report",
    "session_faults",
    "session_report",
    "study_report",
    "study_tables",
]

_MOVEMENT = (("sal", "ΔSAL"), ("mapr", "ΔMAPR (%)"), ("normalized_speed", "Δ normalized speed"))

#: What a reader sees for a table's column (and for a quantity or metric named in a cell): one
#: mapping for every table of every report, with the unit in parentheses. The CSV files keep the
#: keys (scripts read them); only the HTML shows these.
COLUMN_LABELS: dict[str, str] = {
    # who and when
    "patient": "patient", "session_id": "session id", "session": "patient's session",
    "controller": "controller", "dof": "DOF", "status": "status", "faults": "faults",
    "aborted_because": "aborted because", "visit": "visit", "measure": "measure",
    "trial": "trial", "trial_index": "trial", "trial_kind": "trial kind", "kind": "kind",
    "ticks_lost": "ticks lost", "time_s": "time (s)", "cause": "cause", "message": "message",
    # the controllers (Frullo et al. Figs. 5, 6)
    "repetitions": "repetitions", "completed": "completed",
    "mean_kd_nms_per_deg": "mean K_D (N·m·s/deg)", "kd": "K_D (N·m·s/deg)",
    "t_end_last_s": "allotted time, last task (s)", "t_end": "allotted time (s)",
    "final_t_end_s": "final allotted time (s)", "f_th_nm": "F_th (N·m)",
    "final_f_th_nm": "final F_th (N·m)",
    # movement quality (Fig. 9)
    "movements": "movements", "sparc": "SPARC", "sal": "SAL", "mapr": "MAPR (%)",
    "normalized_speed": "normalized speed", "peak_speed": "peak speed (rad/s)",
    "movement_time_s": "movement time (s)", "n_peaks": "speed peaks",
    # regressions on session and ANOVAs
    "quantity": "quantity", "metric": "metric", "slope": "slope (per session)",
    "slope_se": "slope SE", "intercept": "intercept", "ci_low": "slope 95 % CI low",
    "ci_high": "slope 95 % CI high", "t": "t", "p": "p", "r2": "R²", "n": "n",
    "significant": "significant (CI excludes 0)", "effect": "effect", "df1": "df1",
    "df2": "df2", "F": "F", "np2": "partial η²", "eps_gg": "Greenhouse-Geisser ε",
    "p_gg": "p (Greenhouse-Geisser)", "excluded_subjects": "subjects left out",
    "mean": "mean", "se": "SE", "sd": "SD",
    # the elbow exoskeleton's attempts (Delgado & Yihun)
    "attempt": "attempt", "completed_by": "completed by", "takeover_time_s": "take-over time (s)",
    "takeover_angle_deg": "take-over angle (deg)", "aim_deg": "aim (deg)",
    "time_flexion_s": "time in flexion (s)", "time_rest_s": "time at rest (s)",
    "time_extension_s": "time in extension (s)", "biceps_effort_pct": "biceps effort (%)",
    "triceps_effort_pct": "triceps effort (%)", "model_accuracy_pct": "model accuracy (%)",
    "takeovers": "take-overs", "biceps_training_effort_pct": "biceps effort, training (%)",
    "biceps_effort_mean_pct": "biceps effort, attempts (%)",
    # the Emken experiment's effects (cm of step height, N of robot force)
    "direct_effect_no_assist_step51_cm": "direct effect, no assistance, step 51 (cm)",
    "direct_effect_no_assist_step401_cm": "direct effect, no assistance, step 401 (cm)",
    "direct_effect_assisted_step151_cm": "direct effect, assisted, step 151 (cm)",
    "aftereffect_step101_cm": "after-effect, step 101 (cm)",
    "aftereffect_step451_cm": "after-effect, step 451 (cm)",
    "aftereffect_catch_trials_mean_cm": "after-effect, mean of the catch trials (cm)",
    "peak_robot_force_N": "peak robot force (N)",
    "robot_force_step350_N": "robot force, step 350 (N)",
}  # fmt: skip
#: Columns whose cells name a quantity or metric by its key: shown by their labels too.
_NAMING_COLUMNS = ("quantity", "metric")


def human_label(key: str) -> str:
    """The label of a table column or quantity (:data:`COLUMN_LABELS`); an unlisted key is
    shown with spaces for its underscores rather than raw."""
    return COLUMN_LABELS.get(key, key.replace("_", " "))


def _change(table: pd.DataFrame, value: str, by: Sequence[str]) -> pd.DataFrame:
    data = table.dropna(subset=[value])
    if data.empty:
        return pd.DataFrame(columns=[*by, "session", "mean", "se", "n"])
    return change_from_first(data, value, "session", "patient", by=tuple(by))


def _trend(change: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    rows = []
    for key, part in change.groupby(list(by), sort=True) if by else [((), change)]:
        if part["mean"].notna().sum() < 3:
            continue
        t = session_trend(part, by=())
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, key, strict=True)), **t.iloc[0].to_dict()})
    return pd.DataFrame(rows)


def study_tables(store: Store, patients: list[str] | None = None) -> dict[str, pd.DataFrame]:
    """The tables behind the figures: per-session controller metrics and movement metrics, their
    changes relative to session 1 (mean ± SE over subjects) and the regressions on session."""
    ctrl = controller_metrics(store, patients)
    if ctrl.empty:
        raise ParameterError("no completed MAHI Exo-II sessions to report on")
    move = evaluation_metrics(store, patients)
    aan = ctrl[ctrl["controller"] == "aan"]
    reps = ctrl.groupby(["patient", "controller", "session"], as_index=False)["repetitions"].sum()
    out = {
        "controller_metrics": ctrl,
        "movement_metrics": move,
        "change_kd": _change(aan, "mean_kd_nms_per_deg", ["dof"]),
        "change_t_end": _change(aan, "t_end_last_s", ["dof"]),
        "change_repetitions": _change(reps, "repetitions", ["controller"]),
    }
    for metric, _ in _MOVEMENT:
        out[f"change_{metric}"] = (
            _change(move, metric, ["controller", "dof"]) if not move.empty else pd.DataFrame()
        )
    trends = []
    for name, by in (("change_kd", ["dof"]), ("change_t_end", ["dof"])):
        t = _trend(out[name], by)
        if not t.empty:
            trends.append(t.assign(quantity=name.removeprefix("change_")))
    t = _trend(out["change_repetitions"], ["controller"])
    if not t.empty:
        trends.append(t.assign(quantity="repetitions"))
    for metric, _ in _MOVEMENT:
        if not out[f"change_{metric}"].empty:
            t = _trend(out[f"change_{metric}"], ["controller", "dof"])
            if not t.empty:
                trends.append(t.assign(quantity=metric))
    out["trends"] = pd.concat(trends, ignore_index=True) if trends else pd.DataFrame()
    out["anova"] = _group_anova(move)
    outcomes = _outcomes(store, ctrl)
    out["outcome_change"] = _outcome_change(outcomes)
    out["outcome_anova"] = _outcome_anova(outcomes)
    return out


def _outcomes(store: Store, ctrl: pd.DataFrame) -> pd.DataFrame:
    """The clinical measures of the reported patients, long, grouped by the patient's controller."""
    from asneeded.analysis.outcomes import load_outcomes, outcomes_table

    groups = ctrl.drop_duplicates("patient").set_index("patient")["controller"].to_dict()
    records = {code: load_outcomes(store, code) for code in groups}
    return outcomes_table({c: r for c, r in records.items() if r}, groups)


def _outcome_change(table: pd.DataFrame) -> pd.DataFrame:
    """Pre-post change of the clinical measures (Fig. 8): per group (the patient's controller),
    measure and follow-up, the mean ± SE over patients."""
    from asneeded.analysis.outcomes import prepost_change

    if table.empty:
        return pd.DataFrame()
    change = prepost_change(table).dropna(subset=["change"])
    if change.empty:
        return pd.DataFrame()
    g = change.groupby(["group", "measure", "visit"], observed=True)["change"]
    out = g.agg(mean="mean", sd="std", n="count").reset_index()
    out["se"] = out["sd"] / out["n"] ** 0.5
    return out.rename(columns={"group": "controller"})


def _outcome_anova(table: pd.DataFrame) -> pd.DataFrame:
    """Table 3: group x visit per clinical measure, when two groups have recorded visits."""
    from asneeded.analysis.outcomes import outcomes_anova

    if table.empty or table["group"].nunique() < 2:
        return pd.DataFrame()
    return outcomes_anova(table)


def _group_anova(move: pd.DataFrame) -> pd.DataFrame:
    """Mixed ANOVA (between: controller; within: session) of each movement metric per DOF, after
    the paper's missing-data rule (a subject missing three or more sessions is left out, other
    gaps take the subject's mean). Designs without error degrees of freedom are skipped."""
    from asneeded.analysis.anova import missing_data, mixed_anova

    rows = []
    if move.empty or move["controller"].nunique() < 2:
        return pd.DataFrame()
    for dof, part in move.groupby("dof", sort=True):
        for metric, _ in _MOVEMENT:
            data = part[["patient", "controller", "session", metric]]
            try:
                complete, excluded = missing_data(data, metric, "session", "patient")
                res = mixed_anova(complete, metric, "session", "controller", "patient")
            except ParameterError:
                continue  # too few subjects for an error term, or too few sessions
            res.insert(0, "metric", metric)
            res.insert(0, "dof", dof)
            res["excluded_subjects"] = len(excluded)
            rows.append(res)
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


#: The columns of a report's fault list (faults.csv): the session, when (s of session time),
#: the supervisor's cause and message, and the trial in progress (its index and kind).
FAULT_COLUMNS = ("session_id", "time_s", "cause", "message", "trial_index", "trial_kind")


def session_faults(detail: Any) -> pd.DataFrame:
    """The faults of one stored session (its events of kind "fault"), in time order."""
    kinds = {t.index: t.kind for t in detail.trials}
    rows = [
        {
            "session_id": detail.id,
            "time_s": e.time_s,
            "cause": e.cause,
            "message": (e.detail or {}).get("message", ""),
            "trial_index": e.trial_index,
            "trial_kind": kinds.get(e.trial_index, "") if e.trial_index is not None else "",
        }
        for e in detail.events
        if e.kind == "fault"
    ]
    table = pd.DataFrame(rows, columns=list(FAULT_COLUMNS))
    table["trial_index"] = table["trial_index"].astype("Int64")  # a whole number, or none
    return table


def abort_reason(detail: Any) -> str | None:
    """Why an aborted session was given up: the message of its last "session"/"aborted" event
    (None when it has none, or the session was not aborted)."""
    if str(detail.status) != "aborted":
        return None
    for e in reversed(detail.events):
        if e.kind == "session" and e.cause == "aborted" and (e.detail or {}).get("message"):
            return str(e.detail["message"])
    return None


def _status_html(detail: Any) -> str:
    status = str(detail.status)
    text = f"<p>Session status: <strong>{html.escape(status)}</strong>"
    if status == "aborted":
        why = abort_reason(detail)
        text += f"; reason: {html.escape(why)}" if why else "; no reason was recorded"
    return text + ".</p>"


def _faults_html(faults: pd.DataFrame, caption: str) -> str:
    if faults.empty:
        return f"<h3>{html.escape(caption)}</h3><p>No faults.</p>"
    return _table(faults, f"{caption} ({len(faults)})")


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}"></figure>'
    )


def _table(df: pd.DataFrame, caption: str) -> str:
    if df.empty:
        return f"<p><em>{html.escape(caption)}: no data.</em></p>"
    df = df.copy()
    for name in _NAMING_COLUMNS:
        if name in df.columns:
            df[name] = df[name].map(lambda v: human_label(v) if isinstance(v, str) else v)
    df.columns = [human_label(str(c)) for c in df.columns]
    body = df.to_html(index=False, float_format=lambda v: f"{v:.4g}", na_rep="", border=0)
    return f"<h3>{html.escape(caption)}</h3>{body}"


def _page(title: str, parts: list[str]) -> str:
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;font-size:13px;margin:0.5em 0 1.5em}"
        "td,th{padding:3px 8px;border-bottom:1px solid #ddd;text-align:right}"
        "img{max-width:100%}figure{margin:1em 0}"
    )
    head = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>"
        f"<p>asneeded {asneeded.__version__}. Research software, not a medical device. "
        "Patients are pseudonymous codes.</p>"
    )
    return head + "\n".join(parts) + "</body></html>"


def _figures(tables: dict[str, pd.DataFrame], out: Path, by_group: bool) -> list[Path]:
    from asneeded.apps.figures.study import plot_change_per_session, plot_group_change

    paths = []
    if not tables["change_kd"].empty:
        paths.append(
            plot_change_per_session(
                tables["change_kd"], tables["change_t_end"], out / "fig5-kd-allotted-time.png"
            )
        )
    if not tables["change_repetitions"].empty:
        paths.append(
            plot_group_change(
                tables["change_repetitions"],
                "Δ repetitions",
                out / "fig6-repetitions.png",
                "Change in repetitions relative to session 1",
            )
        )
    oc = tables.get("outcome_change")
    if oc is not None and not oc.empty:
        from asneeded.apps.figures.study import plot_outcome_change

        paths.append(plot_outcome_change(oc, out / "fig8-clinical-outcomes.png"))
    for metric, label in _MOVEMENT:
        t = tables.get(f"change_{metric}")
        if t is not None and not t.empty:
            paths.append(
                plot_group_change(
                    t, label, out / f"fig9-{metric}.png", f"{label} relative to session 1"
                )
            )
    return paths


def _write(title: str, tables: dict[str, pd.DataFrame], out: Path, intro: list[str]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for name, df in tables.items():
        if not df.empty:  # a table that does not apply (e.g. one group: no ANOVA) is not written
            df.to_csv(out / f"{name}.csv", index=False)
    figs = _figures(tables, out, by_group=True)
    parts = [*intro]
    parts += [_img(p) for p in figs]
    parts.append(_table(tables["trends"], "Regression of the change on session (95 % CI)"))
    if "anova" in tables and not tables["anova"].empty:
        cols = ["dof", "metric", "effect", "df1", "df2", "F", "p", "np2", "eps_gg", "p_gg"]
        parts.append(_table(tables["anova"][cols], "Mixed ANOVA (between: group; within: session)"))
    elif "anova" in tables:
        parts.append(
            "<p>No mixed ANOVA of the movement metrics: it compares groups (controllers) over "
            "sessions and needs two groups with enough patients for an error term.</p>"
        )
    if "outcome_anova" in tables and not tables["outcome_anova"].empty:
        cols = ["measure", "effect", "df1", "df2", "F", "p", "np2", "eps_gg", "p_gg"]
        caption = "Clinical measures: mixed ANOVA (between: group; within: visit; Table 3)"
        parts.append(_table(tables["outcome_anova"][cols], caption))
    parts.append(_table(tables["controller_metrics"], "Per session and DOF"))
    parts.append(_table(tables["movement_metrics"], "Movement quality of the evaluation blocks"))
    page = out / "report.html"
    page.write_text(_page(title, parts), encoding="utf-8")
    return page


def study_report(store: Store, out: Path) -> Path:
    """Every patient of the store, grouped by controller."""
    tables = study_tables(store)
    ctrl = tables["controller_metrics"]
    groups = ctrl.groupby("controller")["patient"].nunique().to_dict()
    intro = [
        "<p>Groups: "
        + ", ".join(f"{g.upper()} {n} patient(s)" for g, n in sorted(groups.items()))
        + f"; sessions per patient up to {int(ctrl['session'].max())}.</p>"
    ]
    return _write("Study report", tables, out, intro)


def patient_report(store: Store, code: str, out: Path) -> Path:
    """One patient's programme."""
    store.get_patient(code)  # a clear error for an unknown code
    tables = study_tables(store, [code])
    n = tables["controller_metrics"]["session"].nunique()
    sessions, faults = _patient_faults(store, code)
    out.mkdir(parents=True, exist_ok=True)
    sessions.to_csv(out / "sessions.csv", index=False)
    faults.to_csv(out / "faults.csv", index=False)  # no faults is a finding: header only
    # which recovery hypothesis drove the virtual patient (docs/recovery.md), session by session
    recs = [
        (store.get_session(i.id).manifest or {}).get("recovery") for i in store.list_sessions(code)
    ]
    said = sorted({f"{r['hypothesis']} ({', '.join(f'{k}={v}' for k, v in r['params'].items())}): "
                   f"{r['says']}" if r else "not recorded" for r in recs})  # fmt: skip
    intro = [
        f"<p>{n} completed session(s). Recovery hypothesis: {html.escape('; '.join(said))}.</p>",
        _table(sessions, "Sessions: status, faults and why an aborted session ended"),
        _faults_html(faults, "Faults of every session (time in s of session time)"),
    ]
    return _write(f"Patient {code}", tables, out, intro)


def _patient_faults(store: Store, code: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per session of a patient its status, fault count and abort reason; and all its faults."""
    from asneeded.apps.cli.session import session_numbers

    rows, found = [], []
    numbers = session_numbers(store, code)
    for info in store.list_sessions(code):
        detail = store.get_session(info.id)
        f = session_faults(detail)
        if not f.empty:
            found.append(f)
        rows.append(
            {
                "session_id": info.id,
                "session": numbers[info.id],
                "status": str(detail.status),
                "faults": len(f),
                "aborted_because": abort_reason(detail) or "",
            }
        )
    columns = ["session_id", "session", "status", "faults", "aborted_because"]
    table = (
        pd.concat(found, ignore_index=True) if found else pd.DataFrame(columns=list(FAULT_COLUMNS))
    )
    return pd.DataFrame(rows, columns=columns), table


def session_report(store: Store, session_id: int, out: Path) -> Path:
    """One session: per DOF its summary, and its evaluation movements' quality."""
    from asneeded.apps.cli.session import session_label, session_summary

    s = session_summary(store, session_id)
    label = session_label(session_id, s["patient"], s["session_number"])
    out.mkdir(parents=True, exist_ok=True)
    rows = [
        {
            "dof": dof,
            "repetitions": d["repetitions"],
            "completed": d["completed"],
            "mean_kd_nms_per_deg": d["mean_kd_nms_per_deg"],
            "final_t_end_s": d["final_t_end_s"],
            "final_f_th_nm": d["final_f_th_nm"],
        }
        for dof, d in s["dofs"].items()
    ]
    if "attempts" in s:  # an elbow-exoskeleton session: its own columns, not the MAHI ones
        from asneeded.apps.cli.exo import exo_report_row

        rows = [exo_report_row(s)]
    per_dof = pd.DataFrame(rows)
    per_dof.to_csv(out / "session.csv", index=False)
    detail = store.get_session(session_id)
    faults = session_faults(detail)
    faults.to_csv(out / "faults.csv", index=False)  # no faults is a finding: header only
    parts = [
        f"<p>Patient {html.escape(str(s['patient']))}, status {html.escape(s['status'])}, "
        f"controller {html.escape(str((s['manifest'].get('controller') or {}).get('kind')))}.</p>",
        _status_html(detail),
        _faults_html(faults, "Faults (time in s of session time)"),
        _table(per_dof, "Per DOF"),
    ]
    lost = [  # ticks a store check found missing or damaged: those trials are left out below
        {"trial": t.index, "dof": t.dof, "kind": t.kind, "ticks_lost": t.ticks_lost}
        for t in store.get_session(session_id).trials
        if t.ticks_lost
    ]
    if lost:
        parts.append(_table(pd.DataFrame(lost), "Trials whose ticks are lost (not analysed)"))
    if "attempts" in s:
        att = pd.DataFrame(s["attempts"])
        att.to_csv(out / "attempts.csv", index=False)
        acc = s.get("model_accuracy_pct")
        parts.append(f"<p>Model accuracy (eq. 7): {acc:.1f} %.</p>" if acc is not None else "")
        parts.append(_table(att, "Attempted trials"))
    else:
        move = evaluation_metrics(store, [s["patient"]])
        move = move[move["session_id"] == session_id]
        move.to_csv(out / "movement_metrics.csv", index=False)
        parts.append(_table(move, "Movement quality of the evaluation block"))
        parts += [_img(p) for p in _session_figures(store, session_id, out)]
    page = out / "report.html"
    page.write_text(_page(label[0].upper() + label[1:], parts), encoding="utf-8")
    return page


def _session_figures(store: Store, session_id: int, out: Path) -> list[Path]:
    """K_D and T_end over the session's training movements, per DOF."""
    from asneeded.apps.figures.common import integer_ticks, plt, save_figure

    detail = store.get_session(session_id)
    per_dof: dict[str, list[dict[str, Any]]] = {}
    for t in detail.trials:
        if t.kind == "training":
            per_dof.setdefault(t.dof, []).append(t.summary or {})
    if not per_dof or not any("controller_kd" in s for v in per_dof.values() for s in v):
        return []
    fig, axes = plt.subplots(1, len(per_dof), figsize=(4.5 * len(per_dof), 3.2), squeeze=False)
    for ax, (dof, sums) in zip(axes.flat, per_dof.items(), strict=True):
        kd = [s.get("controller_kd", math.nan) * math.pi / 180 for s in sums]
        te = [s.get("controller_t_end", math.nan) for s in sums]
        moves = range(1, len(sums) + 1)  # the session's training movements, counted from 1
        ax.plot(moves, kd, color="tab:blue", lw=1)
        ax.set_ylabel("K_D (N·m·s/deg)", color="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(moves, te, color="tab:red", lw=1)
        ax2.set_ylabel("T_end (s)", color="tab:red")
        ax.set_xlabel("training movement")
        integer_ticks(ax)
        ax.set_title(dof, fontsize=10)
    fig.tight_layout()
    return [save_figure(fig, out / "session-kd-t-end.png")]
