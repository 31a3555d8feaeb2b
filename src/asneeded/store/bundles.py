"""A virtual trial as one portable bundle: read whole out of one store, written whole into another.

A study's task runs its trial in a store of its own (a temporary SQLite file on the worker, see
``study.scale``) and, when the study keeps its sessions, sends the trial back as a bundle: the
trial's row, its patients, their sessions with every trial (movement), event and tick table. The
study's one writer then stores the bundle in the study's store in the same transaction as the
task's result, under a new trial id, with the patients' codes renamed to that id
(``sub-t<id>p<k>``), so the store holds every session exactly once or not at all.

A bundle is plain data (dicts, lists, numbers, Arrow tables): Dask pickles it between processes.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from asneeded.store.errors import StoreError
from asneeded.store.schema import EventRow, PatientRow, SessionRow, TrialRow, VirtualTrialRow
from asneeded.store.ticks import read_ticks, tick_relpath, write_ticks_atomic

__all__ = ["BUNDLE_FORMAT", "export_trial", "import_trial"]

BUNDLE_FORMAT = 1

_TRIAL_COLUMNS = ("trial_index", "dof", "kind", "started_s", "ended_s", "summary",
                  "controller_state")  # fmt: skip
_EVENT_COLUMNS = ("trial_index", "time_s", "kind", "cause", "detail")


def _trial_codes(definition: dict[str, Any]) -> list[str]:
    return [str(e["code"]) for e in definition.get("patients", [])]


def export_trial(s: Session, ticks_dir: Path, trial_id: int) -> dict[str, Any]:
    """The bundle of virtual trial ``trial_id`` (its patients are those of its definition)."""
    row = s.get(VirtualTrialRow, trial_id)
    if row is None:
        raise StoreError(f"no virtual trial {trial_id} to export")
    codes = _trial_codes(row.definition or {})
    patients = s.scalars(select(PatientRow).where(PatientRow.code.in_(codes))).all()
    by_code = {p.code: p for p in patients}
    sessions = s.scalars(
        select(SessionRow).where(SessionRow.patient_code.in_(codes)).order_by(SessionRow.id)
    ).all()
    out_sessions = []
    for sess in sessions:
        if sess.status == "running":
            raise StoreError(f"session {sess.id} of the trial is still running: nothing exported")
        trials = s.scalars(
            select(TrialRow).where(TrialRow.session_id == sess.id).order_by(TrialRow.trial_index)
        ).all()
        events = s.scalars(
            select(EventRow).where(EventRow.session_id == sess.id).order_by(EventRow.id)
        ).all()
        ticks = {}
        for t in trials:
            if t.ticks_path is not None:
                ticks[t.trial_index] = read_ticks(ticks_dir / t.ticks_path)
        out_sessions.append(
            {
                "patient_code": sess.patient_code,
                "status": sess.status,
                "manifest": copy.deepcopy(sess.manifest),
                "trials": [[getattr(t, c) for c in _TRIAL_COLUMNS] for t in trials],
                "events": [[getattr(e, c) for c in _EVENT_COLUMNS] for e in events],
                "ticks": ticks,
            }
        )
    return {
        "format": BUNDLE_FORMAT,
        "trial": {
            "id": int(row.id),
            "design": row.design,
            "status": row.status,
            "definition": copy.deepcopy(row.definition),
        },
        "patients": [
            {
                "code": c,
                "preset": by_code[c].preset,
                "attributes": copy.deepcopy(by_code[c].attributes),
            }
            for c in codes
            if c in by_code
        ],
        "sessions": out_sessions,
    }


def _renamed(value: Any, codes: dict[str, str], old_id: int, new_id: int) -> Any:
    """``value`` (JSON) with every code renamed and every trial reference's id replaced."""
    text = json.dumps(value)
    for old, new in codes.items():
        text = text.replace(json.dumps(old), json.dumps(new))
    out = json.loads(text)

    def fix(node: Any) -> None:
        if isinstance(node, dict):
            trial = node.get("trial")
            if isinstance(trial, dict) and trial.get("id") == old_id:
                trial["id"] = new_id
            for v in node.values():
                fix(v)
        elif isinstance(node, list):
            for v in node:
                fix(v)

    fix(out)
    return out


def import_trial(
    s: Session, ticks_dir: Path, bundle: dict[str, Any], now: Any, written: list[Path]
) -> int:
    """Write ``bundle`` into the store of session ``s`` (in the caller's transaction) under a new
    trial id; return it. Tick files written are appended to ``written`` (the caller syncs them
    before its commit and removes them if the transaction fails)."""
    from asneeded.study.frullo_trial import trial_codes

    if not isinstance(bundle, dict) or bundle.get("format") != BUNDLE_FORMAT:
        raise StoreError("not a trial bundle of this asneeded version")
    trial = bundle["trial"]
    old_id = int(trial["id"])
    row = VirtualTrialRow(
        design=trial["design"], status=trial["status"], created_at=now, updated_at=now,
        definition={},
    )  # fmt: skip
    s.add(row)
    s.flush()
    new_id = int(row.id)
    old_codes = _trial_codes(trial["definition"])
    codes = dict(zip(old_codes, trial_codes(new_id, len(old_codes)), strict=True))
    definition = _renamed(trial["definition"], codes, old_id, new_id)
    definition["id"] = new_id
    row.definition = definition
    taken = s.scalars(select(PatientRow.code).where(PatientRow.code.in_(codes.values()))).all()
    if taken:
        raise StoreError(f"patient {taken[0]} is in the store already: the bundle is not imported")
    for p in bundle["patients"]:
        s.add(
            PatientRow(
                code=codes[p["code"]], preset=p["preset"], created_at=now,
                attributes=_renamed(p["attributes"], codes, old_id, new_id),
            )
        )  # fmt: skip
    s.flush()
    for sess in bundle["sessions"]:
        srow = SessionRow(
            patient_code=codes[sess["patient_code"]], started_at=now, ended_at=now,
            status=sess["status"], manifest=_renamed(sess["manifest"], codes, old_id, new_id),
        )  # fmt: skip
        s.add(srow)
        s.flush()
        trial_rows = []
        for values in sess["trials"]:
            t = dict(zip(_TRIAL_COLUMNS, values, strict=True))
            table = sess["ticks"].get(t["trial_index"])
            relpath = None
            if table is not None:
                relpath = tick_relpath(srow.id, t["trial_index"])
                write_ticks_atomic(ticks_dir / relpath, table, sync=False)
                written.append(ticks_dir / relpath)
            trial_rows.append(
                {**t, "session_id": srow.id, "ticks_path": relpath,
                 "n_ticks": None if table is None else table.num_rows, "ticks_lost": None}
            )  # fmt: skip
        if trial_rows:
            s.execute(insert(TrialRow), trial_rows)
        events = [
            {**dict(zip(_EVENT_COLUMNS, values, strict=True)), "session_id": srow.id}
            for values in sess["events"]
        ]
        if events:
            s.execute(insert(EventRow), events)
    if written:
        os.sync()  # every tick file on disk before the rows that name them commit
    return new_id
