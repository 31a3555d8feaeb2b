"""What the store hands back: small frozen dataclasses, detached from the database."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

SessionStatus = Literal["running", "completed", "aborted"]


@dataclass(frozen=True, slots=True)
class PatientInfo:
    """A patient: pseudonymous code, virtual-patient preset (or None), creation time (UTC)."""

    code: str
    preset: str | None
    created_at: datetime
    attributes: dict[str, Any]


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """A session as listed: times of day in UTC (``ended_at`` None while running or unknown)."""

    id: int
    patient_code: str
    started_at: datetime
    ended_at: datetime | None
    status: SessionStatus
    n_trials: int


@dataclass(frozen=True, slots=True)
class TrialRecord:
    """A completed trial; ``started_s``/``ended_s`` in s of session time.

    ``ticks_path`` is relative to ``Store.ticks_dir`` (None when the trial has no tick stream);
    ``n_ticks`` is the tick file's row count (None without ticks, or recorded before schema 2);
    ``ticks_lost`` says why the trial's ticks are gone (set by ``Store.check(repair=True)`` for a
    missing or damaged tick file; ``ticks_path`` is then None), else None.
    """

    index: int
    dof: str
    kind: str
    started_s: float
    ended_s: float
    summary: dict[str, Any]
    controller_state: dict[str, Any] | None
    ticks_path: str | None
    n_ticks: int | None = None
    ticks_lost: str | None = None


@dataclass(frozen=True, slots=True)
class EventRecord:
    """An event at ``time_s`` (s of session time), during trial ``trial_index`` if given."""

    time_s: float
    kind: str
    cause: str
    detail: dict[str, Any] | None
    trial_index: int | None


@dataclass(frozen=True, slots=True)
class SessionDetail:
    """A session with its manifest, its trials (by index) and its events (by time)."""

    id: int
    patient_code: str
    started_at: datetime
    ended_at: datetime | None
    status: SessionStatus
    manifest: dict[str, Any]
    trials: tuple[TrialRecord, ...]
    events: tuple[EventRecord, ...]


@dataclass(frozen=True, slots=True)
class CheckReport:
    """What :meth:`Store.check` found, and whether it repaired it.

    Findings (each makes ``ok`` False):

    - ``database_problems``: what SQLite's ``PRAGMA integrity_check`` (or reading the tables)
      reported; a damaged database is never repaired (restore a backup).
    - ``running_sessions``: sessions left "running" by a process that is gone (no live lease);
      marked "aborted" when repaired.
    - ``missing_ticks``: ``(session_id, trial_index)`` of trial rows whose tick file is gone;
      ``damaged_ticks``: ``(session_id, trial_index, what)`` of tick files that cannot be read or
      hold another row count than the trial says. When repaired, a damaged file is moved into
      ``damaged/`` in the ticks folder and the trial's ticks are marked lost (its row, summary
      and controller state are kept).
    - ``orphan_files``: tick files (or temporary files of an interrupted write) that no trial row
      points at; removed when repaired.
    - ``interrupted_trials``: ``(session_id, trial_index, ticks)`` of trials a crash left in their
      journal (see :mod:`asneeded.store.journal`); when repaired, each becomes a trial row of
      kind ``interrupted-<kind>`` with the ticks recovered. ``damaged_journals``: journals that
      cannot be read; moved into ``damaged/`` when repaired.

    Information (``ok`` stays True): ``live_sessions`` (being recorded now, under a live patient
    lease: left alone, files and journals included), ``lost_ticks`` (``(session_id,
    trial_index, note)`` of trials whose ticks an earlier repair marked lost), ``empty_patients``
    (patients with no session and no clinical outcomes). ``unrepaired`` says what a repair could
    not do; ``integrity_checked`` is False where the backend has no integrity check (PostgreSQL).
    """

    running_sessions: tuple[int, ...]
    missing_ticks: tuple[tuple[int, int], ...]
    orphan_files: tuple[Path, ...]
    repaired: bool
    interrupted_trials: tuple[tuple[int, int, int], ...] = ()
    live_sessions: tuple[int, ...] = ()
    damaged_ticks: tuple[tuple[int, int, str], ...] = ()
    damaged_journals: tuple[Path, ...] = ()
    database_problems: tuple[str, ...] = ()
    integrity_checked: bool = True
    lost_ticks: tuple[tuple[int, int, str], ...] = ()
    empty_patients: tuple[str, ...] = ()
    unrepaired: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """True when nothing was found (information such as live sessions does not count)."""
        return not (
            self.database_problems or self.running_sessions or self.missing_ticks
            or self.damaged_ticks or self.orphan_files or self.interrupted_trials
            or self.damaged_journals
        )  # fmt: skip

    def __str__(self) -> str:
        fixed = self.repaired
        lines = []
        for problem in self.database_problems:
            lines.append(f"database damaged: {problem}")
        if self.running_sessions:
            ids = ", ".join(map(str, self.running_sessions))
            lines.append(f"sessions left running: {ids}" + (" -> aborted" if fixed else ""))
        for sid, idx in self.missing_ticks:
            lines.append(
                f"session {sid} trial {idx}: tick file missing"
                + (" -> ticks marked lost" if fixed else "")
            )
        for sid, idx, what in self.damaged_ticks:
            lines.append(
                f"session {sid} trial {idx}: tick file damaged ({what})"
                + (" -> moved to damaged/, ticks marked lost" if fixed else "")
            )
        for path in self.orphan_files:
            lines.append(f"orphan tick file: {path}" + (" (removed)" if fixed else ""))
        for sid, idx, n in self.interrupted_trials:
            lines.append(
                f"session {sid} trial {idx}: interrupted, {n} ticks in its journal"
                + (" -> recovered" if fixed else "")
            )
        for path in self.damaged_journals:
            lines.append(
                f"journal damaged (unreadable): {path}" + (" -> moved to damaged/" if fixed else "")
            )
        if self.database_problems and not fixed:
            lines.append(
                "a damaged database cannot be repaired: restore the store from a backup (copy "
                "the damaged file aside first)"
            )
        for what in self.unrepaired:
            lines.append(f"not repaired: {what}")
        if self.ok:
            lines.insert(0, "store is consistent")
        for sid in self.live_sessions:
            lines.append(f"session {sid}: live (recording), left alone")
        for sid, idx, note in self.lost_ticks:
            lines.append(f"session {sid} trial {idx}: ticks lost ({note})")
        if self.empty_patients:
            lines.append(
                f"patients with no session and no outcomes: {', '.join(self.empty_patients)} "
                "(information)"
            )
        if not self.integrity_checked:
            lines.append("database integrity: not checked (PostgreSQL checks its own pages)")
        return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class VirtualTrialInfo:
    """A virtual clinical trial: ``definition`` is its JSON (see ``study.frullo_trial``)."""

    id: int
    design: str
    status: Literal["running", "completed"]
    created_at: datetime
    updated_at: datetime
    definition: dict[str, Any]


@dataclass(frozen=True)
class StudyInfo:
    """A study of many tasks (``study.scale``): ``spec`` is its JSON specification, ``done``
    how many of its tasks have a stored result."""

    id: int
    kind: str
    status: Literal["running", "stopped", "completed", "failed"]
    created_at: datetime
    updated_at: datetime
    spec: dict[str, Any]
    done: int


@dataclass(frozen=True, slots=True)
class NewTrial:
    """A trial (movement) to record with :meth:`Store.record_session`: as :meth:`record_trial`
    takes it (times in s of session time, JSON summary and controller state, tick columns)."""

    index: int
    dof: str
    kind: str
    started_s: float
    ended_s: float
    summary: dict[str, Any]
    controller_state: dict[str, Any] | None = None
    ticks: dict[str, Any] | None = None


@dataclass(frozen=True, slots=True)
class NewEvent:
    """An event to record with :meth:`Store.record_session` (as :meth:`record_event` takes it)."""

    time_s: float
    kind: str
    cause: str
    detail: dict[str, Any] | None = None
    trial_index: int | None = None
