"""The :class:`Store` facade: patients, sessions, trials, events and tick files in one place.

Times of day are timezone-aware UTC datetimes; times within a session are float seconds of
session time (0 at the session's start as the caller counts it).

One writer discipline: every write is one transaction that takes the write lock before it reads
(SQLite ``BEGIN IMMEDIATE``; PostgreSQL ``SELECT ... FOR UPDATE`` of the rows it changes), so a
read-modify-write never loses a concurrent update (:meth:`Store.edit_attributes`); a patient is
recorded by one process at a time (:meth:`Store.lease_patient`, :mod:`asneeded.store.leases`);
every database error leaves the store as a one-line :class:`StoreError` naming it.
"""

from __future__ import annotations

import copy
import errno
import logging
import math
import operator
import os
import shutil
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal, Self, TypeVar, cast, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sqlalchemy import Engine, create_engine, delete, func, insert, select, update
from sqlalchemy.exc import ArgumentError, NoSuchModuleError
from sqlalchemy.orm import Session, sessionmaker

from asneeded.store import bundles as _bundles
from asneeded.store import leases as _leases
from asneeded.store.codes import next_code, validate_code
from asneeded.store.database import (
    BUSY_TIMEOUT_S,
    WRITE,
    configure_sqlite,
    database_error,
    integrity_problems,
    is_database_error,
    prepare_schema,
    resolve_database,
    shown,
    use_wal,
)
from asneeded.store.errors import (
    PatientBusyError,
    StoreConflictError,
    StoreDatabaseError,
    StoreError,
    StoreLockedError,
    StoreReadOnlyError,
)
from asneeded.store.journal import JOURNAL_FILE, TrialJournal, journal_relpath, read_journal
from asneeded.store.payloads import check_payload
from asneeded.store.records import (
    CheckReport,
    EventRecord,
    NewEvent,
    NewTrial,
    PatientInfo,
    SessionDetail,
    SessionInfo,
    SessionStatus,
    StudyInfo,
    TrialRecord,
    VirtualTrialInfo,
)
from asneeded.store.schema import (
    EventRow,
    LeaseRow,
    PatientRow,
    SessionRow,
    StudyResultRow,
    StudyRow,
    TrialRow,
    VirtualTrialRow,
)
from asneeded.store.ticks import (
    TEMP_FILE,
    TICK_FILE,
    read_ticks,
    table_arrays,
    tick_file_problem,
    tick_relpath,
    ticks_table,
    write_ticks_atomic,
)

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)

T = TypeVar("T")

_NEW_CODE_ATTEMPTS = 5

RUN_ATTRIBUTE_KEYS = frozenset({"virtual_patient", "exo_subject", "fsr_intent_model"})
"""The patient attributes a session run writes (the virtual patient's or subject's model state,
the FSR intent model): :meth:`Store.delete_patient` deletes a patient whose attributes hold no
other key."""

DAMAGED_DIR = "damaged"
"""Folder of the ticks folder where :meth:`Store.check` moves damaged tick files and journals."""


class Store:
    """A store of therapy sessions, real or simulated.

    ``database`` is a file path (SQLite, the default: ``Store("study.db")``) or any SQLAlchemy
    URL (``"sqlite:///study.db"``, ``"postgresql+psycopg://user@host/db"``). With ``create``
    (the default) a missing SQLite file and its folder are created, and the tables of an empty
    database; with ``create=False`` only an existing asneeded store is opened (a missing file,
    an empty database or a foreign one is a StoreError, and nothing is created). A database of an
    older schema version is migrated on open (one transaction). A SQLite file is put in WAL mode
    (when opened with ``create``), with ``synchronous=NORMAL`` and foreign keys on.

    Tick files live in ``ticks_dir``; for a SQLite file it defaults to ``<db stem>.ticks`` beside
    the database, for any other URL it must be given.

    Use it as a context manager (``with Store(path) as store: ...``) or call :meth:`close`.
    ``lease_ttl_s`` and ``lease_renew_s`` (s) set this Store's patient leases (defaults:
    :data:`~asneeded.store.leases.LEASE_TTL_S`, :data:`~asneeded.store.leases.LEASE_RENEW_S`).
    """

    def __init__(
        self,
        database: str | os.PathLike[str],
        *,
        ticks_dir: str | os.PathLike[str] | None = None,
        create: bool = True,
        lease_ttl_s: float = _leases.LEASE_TTL_S,
        lease_renew_s: float = _leases.LEASE_RENEW_S,
    ) -> None:
        url, db_file = resolve_database(database)
        self._where = str(db_file) if db_file is not None else shown(url)
        if ticks_dir is None:
            if db_file is None:
                raise StoreError(
                    f"the store database {self._where} is not a file: give ticks_dir= "
                    "(the folder for the tick files)"
                )
            ticks_dir = db_file.parent / f"{db_file.stem}.ticks"
        if not (0 < lease_renew_s < lease_ttl_s) or not math.isfinite(lease_ttl_s):
            raise StoreError("the lease renewal must be > 0 s and shorter than its expiry")
        self._ticks_dir = Path(ticks_dir).absolute()
        self._url = url
        self._closed = True
        self._sqlite = url.get_backend_name() == "sqlite"
        self._owner = _leases.new_owner()
        self._lease_ttl = timedelta(seconds=lease_ttl_s)
        self._lease_renew_s = float(lease_renew_s)
        self._lease_lock = threading.RLock()
        self._held: dict[str, int] = {}  # patient code -> depth of lease_patient/start_session
        self._implicit: dict[int, str] = {}  # session id -> code, leased by start_session
        self._stop = threading.Event()
        self._renewer: threading.Thread | None = None
        for what, path in (("store database", db_file), ("tick folder", self._ticks_dir)):
            if path is not None:
                _usable_path(what, path)
        if db_file is not None:
            if create:
                try:
                    db_file.parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise StoreError(f"cannot create the folder of {db_file}: {exc}") from exc
            elif not db_file.is_file():
                raise StoreError(f"there is no store at {db_file} (no such file); nothing created")
        try:
            engine = create_engine(
                url, connect_args={"timeout": BUSY_TIMEOUT_S} if self._sqlite else {}
            )
        except (ImportError, NoSuchModuleError, ArgumentError, TypeError) as exc:
            raise StoreError(f"cannot open the store database {self._where}: {exc}") from exc
        if self._sqlite:
            configure_sqlite(engine)
        try:
            prepare_schema(engine, self._where, create=create)
            if self._sqlite and create:
                use_wal(engine)
        except StoreError:
            engine.dispose()
            raise
        except BaseException as exc:
            engine.dispose()
            if is_database_error(exc):
                raise database_error(exc, self._where) from exc
            raise
        self._engine = engine
        self._reader = sessionmaker(engine, expire_on_commit=False)
        self._writer = sessionmaker(
            engine.execution_options(**{WRITE: True}), expire_on_commit=False
        )
        self._closed = False

    # -- lifecycle -------------------------------------------------------------------------

    def close(self) -> None:
        """Release this Store's leases and close every database connection (the store cannot
        be used afterwards). A session still running is left "running" without its lease: to
        :meth:`check` it is then one a crash left behind."""
        if self._closed:
            return
        self._stop.set()
        if self._renewer is not None and self._renewer is not threading.current_thread():
            self._renewer.join(timeout=BUSY_TIMEOUT_S + 1.0)
        with self._lease_lock:
            codes = list(self._held)
            self._held.clear()
            self._implicit.clear()
        if codes:
            try:
                with self._transaction(write=True) as s:
                    s.execute(
                        delete(LeaseRow).where(
                            LeaseRow.patient_code.in_(codes), LeaseRow.owner == self._owner
                        )
                    )
            except StoreError as exc:  # the leases then expire on their own
                log.warning("could not release the leases of %s: %s", ", ".join(codes), exc)
        self._closed = True
        self._engine.dispose()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Store({self._where!r}, ticks_dir={str(self._ticks_dir)!r}, {state})"

    @property
    def url(self) -> str:
        """The database URL, password hidden."""
        return shown(self._url)

    @property
    def location(self) -> str:
        """Where the database is, to show a user: its file, or its URL with the password hidden."""
        return self._where

    @property
    def ticks_dir(self) -> Path:
        """The folder that holds the tick files (``session-<id>/trial-<index>.parquet``)."""
        return self._ticks_dir

    @property
    def engine(self) -> Engine:
        """The SQLAlchemy engine, for queries the facade does not offer (read-only use advised)."""
        self._require_open()
        return self._engine

    # -- patients --------------------------------------------------------------------------

    def new_patient(
        self, preset: str | None = None, attributes: Mapping[str, Any] | None = None
    ) -> str:
        """Add a patient under the next free code (``sub-0001``, ``sub-0002``, ...); return it.

        ``preset`` names a virtual-patient preset (None for a real patient); ``attributes`` are
        non-identifying model parameters (JSON). Keys that look like personal identifiers are
        refused with PrivacyError.
        """
        preset = _preset(preset)
        attrs = _attributes(attributes)
        for _ in range(_NEW_CODE_ATTEMPTS):
            try:
                with self._transaction(write=True) as s:
                    codes = s.scalars(select(PatientRow.code).where(PatientRow.code.like("sub-%")))
                    code = next_code(codes)
                    s.add(_patient_row(code, preset, attrs))
            except StoreConflictError:
                continue  # another writer took the code first (PostgreSQL): count again
            return code
        raise StoreError("could not allocate a new patient code (too many concurrent writers)")

    def add_patient(
        self,
        code: str,
        preset: str | None = None,
        attributes: Mapping[str, Any] | None = None,
    ) -> str:
        """Add a patient under a given pseudonymous code (``sub-`` + 1-16 letters/digits).

        Raises PrivacyError for any other code (the message never repeats it) or identifying
        attribute keys, StoreError when the code is taken.
        """
        code = validate_code(code)
        preset = _preset(preset)
        attrs = _attributes(attributes)
        try:
            with self._transaction(write=True) as s:
                if s.get(PatientRow, code) is not None:
                    raise StoreError(f"patient {code} already exists")
                s.add(_patient_row(code, preset, attrs))
        except StoreConflictError as exc:
            raise StoreError(f"patient {code} already exists") from exc
        return code

    def edit_attributes(self, code: str, edit: Callable[[dict[str, Any]], T]) -> T:
        """Read-modify-write of a patient's attributes, atomic: ``edit`` gets a copy of the
        attributes to change in place and its result is returned; the changed attributes (checked
        like :meth:`new_patient`'s) are written in the same transaction, with the patient's row
        locked, so a concurrent edit waits and then sees this one. Nothing is written when
        ``edit`` raises. Every change of patient attributes goes through here."""
        code = validate_code(code)
        with self._transaction(write=True) as s:
            row = _patient(s, code, lock=True)
            attrs = copy.deepcopy(row.attributes or {})
            result = edit(attrs)
            row.attributes = _attributes(attrs)
        return result

    def update_attributes(self, code: str, attributes: Mapping[str, Any]) -> None:
        """Merge ``attributes`` into the patient's (top-level keys replaced), e.g. a virtual
        patient's model state after a session. Checked like :meth:`new_patient`'s."""
        attrs = _attributes(attributes)
        self.edit_attributes(code, lambda current: current.update(attrs))

    def get_patient(self, code: str) -> PatientInfo:
        """The patient with this code; StoreError when unknown."""
        code = validate_code(code)
        with self._transaction() as s:
            return _patient_info(_patient(s, code))

    def list_patients(self) -> list[PatientInfo]:
        """All patients, by code."""
        with self._transaction() as s:
            rows = s.scalars(select(PatientRow).order_by(PatientRow.code))
            return [_patient_info(row) for row in rows]

    def delete_patient(self, code: str) -> None:
        """Delete a patient that holds nothing but what a run added: no session, and no
        attribute other than :data:`RUN_ATTRIBUTE_KEYS` (so never one with clinical outcomes).

        For undoing a run refused before its first session. StoreError (nothing deleted) for a
        patient with sessions or other attributes; PatientBusyError while another process holds
        the patient's lease. A lease this Store holds on the patient is released with it.
        """
        code = validate_code(code)
        with self._transaction(write=True) as s:
            row = _patient(s, code, lock=True)
            n = s.scalar(select(func.count(SessionRow.id)).where(SessionRow.patient_code == code))
            if n:
                raise StoreError(f"patient {code} has {n} session(s): not deleted")
            extra = sorted(set(row.attributes or {}) - RUN_ATTRIBUTE_KEYS)
            if extra:
                raise StoreError(
                    f"patient {code} has recorded data ({', '.join(extra)}): not deleted"
                )
            lease = s.get(LeaseRow, code, with_for_update=True)
            if lease is not None:
                if lease.owner != self._owner and self._live(lease, self._db_now(s)):
                    raise self._busy(s, lease)
                s.delete(lease)
                s.flush()
            s.delete(row)
        with self._lease_lock:
            self._held.pop(code, None)
            for sid in [k for k, c in self._implicit.items() if c == code]:
                del self._implicit[sid]

    # -- leases ----------------------------------------------------------------------------

    @contextmanager
    def lease_patient(self, code: str) -> Iterator[None]:
        """Hold the patient's lease for the ``with`` block: while it is held no other process
        (no other Store object) can start a session of the patient or record into one.

        Re-entrant for this Store object (nested blocks and :meth:`start_session` inside share
        the one lease, released when the outermost block ends). Taken in one transaction;
        PatientBusyError (the live session, since when, what to do) when another owner's lease
        is live. Renewed every ``lease_renew_s`` by a daemon thread while held; a holder that
        dies stops renewing and its lease expires (at once, for :meth:`check` and new leases on
        the same host, whose process is gone). StoreError for an unknown patient.
        """
        code = validate_code(code)
        self._acquire(code)
        try:
            yield
        finally:
            self._release(code)

    def holds_lease(self, code: str) -> bool:
        """Whether this Store object holds the patient's lease now."""
        with self._lease_lock:
            return self._held.get(code, 0) > 0

    def _acquire(self, code: str) -> None:
        with self._lease_lock:
            if self._held.get(code, 0) > 0:
                self._held[code] += 1
                return
            for _ in range(3):
                try:
                    with self._transaction(write=True) as s:
                        self._take(s, code)
                    break
                except StoreConflictError:
                    continue  # a concurrent first lease of the patient (PostgreSQL): look again
            else:
                raise StoreError(f"could not take the lease of patient {code}: try again")
            self._held[code] = 1
            self._start_renewer()

    def _take(self, s: Session, code: str) -> LeaseRow:
        """Take (or keep) the patient's lease in transaction ``s``; PatientBusyError if live."""
        _patient(s, code, lock=True)
        now = self._db_now(s)
        lease = s.get(LeaseRow, code, with_for_update=True, populate_existing=True)
        if lease is None:
            lease = LeaseRow(patient_code=code, owner=self._owner, acquired_at=now)
            s.add(lease)
        elif lease.owner != self._owner:
            if self._live(lease, now):
                raise self._busy(s, lease)
            lease.owner, lease.acquired_at, lease.session_id = self._owner, now, None
        lease.renewed_at, lease.expires_at = now, now + self._lease_ttl
        s.flush()
        return lease

    def _release(self, code: str) -> None:
        with self._lease_lock:
            depth = self._held.get(code, 0)
            if depth > 1:
                self._held[code] = depth - 1
                return
            if depth == 0:
                return  # deleted with its patient, or released by close()
            del self._held[code]
            if self._closed:
                return
            try:
                with self._transaction(write=True) as s:
                    s.execute(
                        delete(LeaseRow).where(
                            LeaseRow.patient_code == code, LeaseRow.owner == self._owner
                        )
                    )
            except StoreError as exc:  # it expires on its own
                log.warning("could not release the lease of patient %s: %s", code, exc)

    def _start_renewer(self) -> None:
        if self._renewer is None or not self._renewer.is_alive():
            self._renewer = threading.Thread(
                target=self._renew_loop, name="asneeded-store-leases", daemon=True
            )
            self._renewer.start()

    def _renew_loop(self) -> None:
        """Renew the held leases every ``lease_renew_s`` until the Store closes."""
        while not self._stop.wait(self._lease_renew_s):
            with self._lease_lock:
                codes = [c for c, depth in self._held.items() if depth > 0]
            if not codes or self._closed:
                continue
            try:
                with self._transaction(write=True) as s:
                    now = self._db_now(s)
                    lost = []
                    for code in codes:
                        done = s.execute(
                            update(LeaseRow)
                            .where(LeaseRow.patient_code == code, LeaseRow.owner == self._owner)
                            .values(renewed_at=now, expires_at=now + self._lease_ttl)
                        )
                        if done.rowcount == 0:
                            lost.append(code)
            except StoreError as exc:
                log.warning("could not renew the patient leases (retrying): %s", exc)
                continue
            except Exception as exc:  # the thread must not die while leases are held
                log.warning("could not renew the patient leases (retrying): %s", exc)
                continue
            for code in lost:
                if self.holds_lease(code):  # not released meanwhile (that deletes the row)
                    log.warning("the lease of patient %s was taken by another process", code)

    def _live(self, lease: LeaseRow, now: datetime) -> bool:
        if lease.owner == self._owner:
            return self.holds_lease(lease.patient_code)
        return _leases.is_live(lease.owner, lease.expires_at, now)

    def _busy(self, s: Session, lease: LeaseRow) -> PatientBusyError:
        session = None
        if lease.session_id is not None:
            row = s.get(SessionRow, lease.session_id)
            if row is not None and row.status == "running":
                session = (row.id, row.started_at)
        return _leases.busy_error(
            lease.patient_code, lease.owner, lease.acquired_at, lease.expires_at, session
        )

    def _db_now(self, s: Session) -> datetime:
        """Now, on the database's clock where there is one (PostgreSQL), else this machine's."""
        if self._sqlite:
            return _now()
        value = s.scalar(select(func.now()))
        return value.astimezone(UTC) if isinstance(value, datetime) else _now()

    def _check_lease(self, s: Session, session_id: int, code: str) -> None:
        """Refuse to record into a session whose patient another process now leases."""
        lease = s.get(LeaseRow, code)
        if lease is not None and lease.owner != self._owner and self._live(lease, self._db_now(s)):
            raise PatientBusyError(
                f"session {session_id} cannot be recorded: patient {code} is now leased by "
                f"another process (session {lease.session_id}); this process lost its lease "
                f"(was it paused longer than {self._lease_ttl.total_seconds():g} s?)"
            )

    # -- sessions --------------------------------------------------------------------------

    def start_session(self, patient_code: str, manifest: Mapping[str, Any]) -> int:
        """Open a "running" session for a patient and return its id.

        ``manifest`` is whatever makes the session reproducible (software version, device,
        controller and its parameters, supervisor limits, patient preset or code, seed); it
        must be JSON and free of personal identifiers.

        Takes the patient's lease (see :meth:`lease_patient`) when this Store does not hold it
        yet, and then releases it in :meth:`end_session`. PatientBusyError when another process
        holds it, or when this Store already records a running session of the patient.
        """
        code = validate_code(patient_code)
        checked = cast(dict[str, Any], check_payload("manifest", manifest, identifiers=True))
        with self._lease_lock:
            implicit = not self.holds_lease(code)
            if implicit:
                self._acquire(code)
            try:
                with self._transaction(write=True) as s:
                    lease = self._take(s, code)  # still ours (or taken back)
                    if lease.session_id is not None:
                        current = s.get(SessionRow, lease.session_id)
                        if current is not None and current.status == "running":
                            raise PatientBusyError(
                                f"patient {code} is already in session {current.id} of this "
                                "process: end it before starting another"
                            )
                    row = SessionRow(
                        patient_code=code,
                        started_at=_now(),
                        ended_at=None,
                        status="running",
                        manifest=checked,
                    )
                    s.add(row)
                    s.flush()
                    lease.session_id = row.id
                    session_id = row.id
            except BaseException:
                if implicit:
                    self._release(code)
                raise
            if implicit:
                self._implicit[session_id] = code
        return session_id

    def end_session(
        self, session_id: int, status: Literal["completed", "aborted"] = "completed"
    ) -> None:
        """Close a running session as "completed" or "aborted" (end time: now, UTC); release the
        lease :meth:`start_session` took for it."""
        if status not in ("completed", "aborted"):
            raise StoreError('a session ends as "completed" or "aborted"')
        session_id = _whole("session_id", session_id)
        with self._transaction(write=True) as s:
            row = _running(s, session_id, "end it")
            row.status = status
            row.ended_at = _now()
        with self._lease_lock:
            code = self._implicit.pop(session_id, None)
            if code is not None:
                self._release(code)

    def list_sessions(self, patient_code: str | None = None) -> list[SessionInfo]:
        """Sessions (of one patient when given), oldest first, with their trial counts."""
        n_trials = (
            select(func.count(TrialRow.id))
            .where(TrialRow.session_id == SessionRow.id)
            .correlate(SessionRow)
            .scalar_subquery()
        )
        query = select(SessionRow, n_trials).order_by(SessionRow.started_at, SessionRow.id)
        with self._transaction() as s:
            if patient_code is not None:
                code = validate_code(patient_code)
                _patient(s, code)
                query = query.where(SessionRow.patient_code == code)
            return [
                SessionInfo(
                    id=row.id,
                    patient_code=row.patient_code,
                    started_at=row.started_at,
                    ended_at=row.ended_at,
                    status=cast(SessionStatus, row.status),
                    n_trials=int(count),
                )
                for row, count in s.execute(query)
            ]

    def get_session(
        self,
        session_id: int,
        kinds: Sequence[str] | None = None,
        *,
        after_trial: int | None = None,
        events: bool = True,
    ) -> SessionDetail:
        """A session with its manifest, trials (by index) and events (by time); ``kinds``: only
        the trials of these kinds (e.g. ``("evaluation",)``: a 90-minute session holds some
        1,400 training trials a reader of its measurements does not need); ``after_trial``: only
        the trials of a higher index (a watcher of a session in progress); ``events`` False:
        none of its events."""
        session_id = _whole("session_id", session_id)
        query = select(TrialRow).where(TrialRow.session_id == session_id)
        if kinds is not None:
            query = query.where(TrialRow.kind.in_([_label("kind", k, 32) for k in kinds]))
        if after_trial is not None:
            query = query.where(TrialRow.trial_index > int(after_trial))
        with self._transaction() as s:
            row = _session(s, session_id)
            trials = s.scalars(query.order_by(TrialRow.trial_index))
            found = (
                s.scalars(
                    select(EventRow)
                    .where(EventRow.session_id == session_id)
                    .order_by(EventRow.time_s, EventRow.id)
                )
                if events
                else ()
            )
            return SessionDetail(
                id=row.id,
                patient_code=row.patient_code,
                started_at=row.started_at,
                ended_at=row.ended_at,
                status=cast(SessionStatus, row.status),
                manifest=row.manifest,
                trials=tuple(_trial_record(t) for t in trials),
                events=tuple(_event_record(e) for e in found),
            )

    # -- trials and events -----------------------------------------------------------------

    def record_trial(
        self,
        session_id: int,
        index: int,
        *,
        dof: str,
        kind: str,
        started_s: float,
        ended_s: float,
        summary: Mapping[str, Any],
        controller_state: Mapping[str, Any] | None,
        ticks: Mapping[str, ArrayLike] | None = None,
    ) -> None:
        """Record a completed trial of a running session.

        ``index`` is the trial's number within the session (unique, >= 0); ``dof`` the degree
        of freedom moved; ``kind`` e.g. "evaluation", "training" or "calibration";
        ``started_s``/``ended_s`` in s of session time; ``summary`` and ``controller_state``
        (the controller's learned state after the trial, or None) are JSON dicts; ``ticks`` a
        dict of equal-length 1-D numeric arrays (one per channel).

        The tick file is written (atomically) before the row, and the row in one transaction:
        a crash in between leaves at most an orphan file, never a row without its file.
        """
        session_id = _whole("session_id", session_id)
        index = _whole("index", index)
        dof = _label("dof", dof, 64)
        kind = _label("kind", kind, 32)
        started_s = _seconds("started_s", started_s)
        ended_s = _seconds("ended_s", ended_s)
        if ended_s < started_s:
            raise StoreError(f"trial {index} ends (ended_s) before it starts (started_s)")
        checked_summary = check_payload("summary", summary)
        checked_state = check_payload("controller_state", controller_state, optional=True)
        table = ticks_table(ticks) if ticks is not None else None

        with self._transaction() as s:
            row = _running(s, session_id, "record a trial")
            self._check_lease(s, session_id, row.patient_code)
            _trial_free(s, session_id, index)

        relpath = None
        if table is not None:
            relpath = tick_relpath(session_id, index)
            write_ticks_atomic(self._ticks_dir / relpath, table)
        try:
            with self._transaction(write=True) as s:
                row = _running(s, session_id, "record a trial")
                self._check_lease(s, session_id, row.patient_code)
                _trial_free(s, session_id, index)
                s.add(
                    TrialRow(
                        session_id=session_id,
                        trial_index=index,
                        dof=dof,
                        kind=kind,
                        started_s=started_s,
                        ended_s=ended_s,
                        summary=checked_summary,
                        controller_state=checked_state,
                        ticks_path=relpath,
                        n_ticks=None if table is None else table.num_rows,
                    )
                )
        except StoreError as exc:
            # Refused, or a write the database refused: nothing was committed, so the file just
            # written belongs to no row. (On a damaged or failing database the commit may have
            # happened: keep the file; check() reports it if it is an orphan.)
            uncommitted = not isinstance(exc, StoreDatabaseError) or isinstance(
                exc, StoreConflictError | StoreReadOnlyError | StoreLockedError
            )
            if relpath is not None and uncommitted:
                self._remove_quietly(self._ticks_dir / relpath)
            if isinstance(exc, StoreConflictError):
                raise StoreError(f"session {session_id} already has trial {index}") from exc
            raise
        # the trial is recorded in full: its journal (if one was kept) has served
        self._remove_quietly(self._ticks_dir / journal_relpath(session_id, index))

    def record_session(
        self,
        patient_code: str,
        manifest: Mapping[str, Any],
        trials: Sequence[NewTrial],
        events: Sequence[NewEvent] = (),
        *,
        attributes: Mapping[str, Any] | None = None,
        status: Literal["completed", "aborted"] = "completed",
    ) -> int:
        """Record a whole simulated session at once, in one transaction: the session (ended,
        ``status``), its trials and events, and ``attributes`` merged into the patient's (e.g.
        its virtual patient's state after the session). Return the session's id.

        For a simulation that keeps a session in memory until it ends (a virtual trial's cohort):
        the session is then in the store in full or not at all, so a run killed at any moment
        leaves no partial session to duplicate when it is resumed. Tick files are written first
        (each atomically, then one ``os.sync()`` for all of them before the commit); if the
        transaction fails they are removed. Checked like
        :meth:`start_session`, :meth:`record_trial` and :meth:`record_event`; the patient's
        lease is checked as for them (hold it with :meth:`lease_patient` to keep others out).
        """
        code = validate_code(patient_code)
        if status not in ("completed", "aborted"):
            raise StoreError('a session ends as "completed" or "aborted"')
        checked = cast(dict[str, Any], check_payload("manifest", manifest, identifiers=True))
        attrs = _attributes(attributes) if attributes is not None else None
        rows, seen = [], set()
        for t in trials:
            index = _whole("index", t.index)
            if index in seen:
                raise StoreError(f"the session has trial {index} twice")
            seen.add(index)
            started_s, ended_s = _seconds("started_s", t.started_s), _seconds("ended_s", t.ended_s)
            if ended_s < started_s:
                raise StoreError(f"trial {index} ends (ended_s) before it starts (started_s)")
            rows.append(
                (
                    index,
                    _label("dof", t.dof, 64),
                    _label("kind", t.kind, 32),
                    started_s,
                    ended_s,
                    check_payload("summary", t.summary),
                    check_payload("controller_state", t.controller_state, optional=True),
                    ticks_table(t.ticks) if t.ticks is not None else None,
                )
            )
        event_rows = []
        for e in events:
            if not isinstance(e.cause, str):
                raise StoreError("cause must be a string")
            event_rows.append(
                {
                    "trial_index": None
                    if e.trial_index is None
                    else _whole("trial_index", e.trial_index),
                    "time_s": _seconds("time_s", e.time_s),
                    "kind": _label("kind", e.kind, 64),
                    "cause": e.cause,
                    "detail": check_payload("detail", e.detail, optional=True),
                }
            )
        written: list[Path] = []
        try:
            with self._transaction(write=True) as s:
                patient = _patient(s, code, lock=True)
                lease = s.get(LeaseRow, code)
                if (
                    lease is not None
                    and lease.owner != self._owner
                    and self._live(lease, self._db_now(s))
                ):
                    raise PatientBusyError(
                        f"a session of patient {code} cannot be recorded: another process "
                        "leases the patient now"
                    )
                now = _now()
                session = SessionRow(
                    patient_code=code, started_at=now, ended_at=now, status=status,
                    manifest=checked,
                )  # fmt: skip
                s.add(session)
                s.flush()
                # a new id names no committed trial: files under it are what a write killed
                # before its commit left (SQLite gives the rolled-back id to the next session)
                stale = self._ticks_dir / tick_relpath(session.id, 0)
                if stale.parent.is_dir():
                    for leftover in stale.parent.iterdir():
                        self._remove_quietly(leftover)
                trial_rows = []
                for index, dof, kind, started_s, ended_s, summary, state, table in rows:
                    relpath = None
                    if table is not None:
                        relpath = tick_relpath(session.id, index)
                        write_ticks_atomic(self._ticks_dir / relpath, table, sync=False)
                        written.append(self._ticks_dir / relpath)
                    trial_rows.append(
                        {
                            "session_id": session.id, "trial_index": index, "dof": dof,
                            "kind": kind, "started_s": started_s, "ended_s": ended_s,
                            "summary": summary, "controller_state": state,
                            "ticks_path": relpath,
                            "n_ticks": None if table is None else table.num_rows,
                            "ticks_lost": None,
                        }
                    )  # fmt: skip
                if trial_rows:  # one executemany: some 1,400 rows for a 90-minute session
                    s.execute(insert(TrialRow), trial_rows)
                if event_rows:  # one executemany as well: thousands of clamps in 90 minutes
                    for e in event_rows:
                        e["session_id"] = session.id
                    s.execute(insert(EventRow), event_rows)
                if attrs is not None:
                    merged = copy.deepcopy(patient.attributes or {})
                    merged.update(attrs)
                    patient.attributes = _attributes(merged)
                session_id = session.id
                if written:
                    os.sync()  # every tick file on disk before the rows that name them commit
        except BaseException as exc:
            uncommitted = not isinstance(exc, StoreDatabaseError) or isinstance(
                exc, StoreConflictError | StoreReadOnlyError | StoreLockedError
            )
            if uncommitted:
                for path in written:
                    self._remove_quietly(path)
            raise
        return session_id

    # -- virtual trials --------------------------------------------------------------------

    def create_trial(self, design: str, definition: Mapping[str, Any]) -> int:
        """Store a new virtual trial ("running") of ``design`` with its JSON ``definition``
        (codes only: identifier-like keys are refused); return its id."""
        design = _label("design", design, 32)
        checked = cast(dict[str, Any], check_payload("definition", definition, identifiers=True))
        with self._transaction(write=True) as s:
            now = _now()
            row = VirtualTrialRow(
                design=design, status="running", created_at=now, updated_at=now,
                definition=checked,
            )  # fmt: skip
            s.add(row)
            s.flush()
            return int(row.id)

    def update_trial(
        self,
        trial_id: int,
        definition: Mapping[str, Any] | None = None,
        status: Literal["running", "completed"] | None = None,
    ) -> None:
        """Replace a virtual trial's definition and/or set its status."""
        trial_id = _whole("trial_id", trial_id)
        if status is not None and status not in ("running", "completed"):
            raise StoreError('a virtual trial is "running" or "completed"')
        checked = None
        if definition is not None:
            checked = check_payload("definition", definition, identifiers=True)
        with self._transaction(write=True) as s:
            row = s.get(VirtualTrialRow, trial_id)
            if row is None:
                raise StoreError(f"no virtual trial {trial_id} in {self._where}")
            if checked is not None:
                row.definition = checked
            if status is not None:
                row.status = status
            row.updated_at = _now()

    def get_trial(self, trial_id: int) -> VirtualTrialInfo:
        """The virtual trial with this id; StoreError when there is none."""
        trial_id = _whole("trial_id", trial_id)
        with self._transaction() as s:
            row = s.get(VirtualTrialRow, trial_id)
            if row is None:
                raise StoreError(f"no virtual trial {trial_id} in {self._where}")
            return _trial_info(row)

    def list_trials(self) -> list[VirtualTrialInfo]:
        """Every virtual trial, oldest first."""
        with self._transaction() as s:
            rows = s.scalars(select(VirtualTrialRow).order_by(VirtualTrialRow.id))
            return [_trial_info(r) for r in rows]

    # -- studies (many tasks: replications, sweep points) --------------------------------

    def create_study(self, kind: str, spec: Mapping[str, Any]) -> int:
        """Store a new study ("running") of ``kind`` with its JSON ``spec``; return its id."""
        kind = _label("kind", kind, 32)
        checked = cast(dict[str, Any], check_payload("spec", spec, identifiers=True))
        with self._transaction(write=True) as s:
            now = _now()
            row = StudyRow(kind=kind, status="running", created_at=now, updated_at=now,
                           spec=checked)  # fmt: skip
            s.add(row)
            s.flush()
            return int(row.id)

    def update_study(
        self, study_id: int, status: Literal["running", "stopped", "completed", "failed"]
    ) -> None:
        """Set a study's status."""
        study_id = _whole("study_id", study_id)
        if status not in ("running", "stopped", "completed", "failed"):
            raise StoreError('a study is "running", "stopped", "completed" or "failed"')
        with self._transaction(write=True) as s:
            row = s.get(StudyRow, study_id)
            if row is None:
                raise StoreError(f"no study {study_id} in {self._where}")
            row.status = status
            row.updated_at = _now()

    def get_study(self, study_id: int) -> StudyInfo:
        """The study with this id; StoreError when there is none."""
        study_id = _whole("study_id", study_id)
        with self._transaction() as s:
            row = s.get(StudyRow, study_id)
            if row is None:
                raise StoreError(f"no study {study_id} in {self._where}")
            return _study_info(s, row)

    def list_studies(self) -> list[StudyInfo]:
        """Every study, oldest first."""
        with self._transaction() as s:
            rows = s.scalars(select(StudyRow).order_by(StudyRow.id)).all()
            return [_study_info(s, r) for r in rows]

    def study_results(self, study_id: int) -> dict[str, dict[str, Any]]:
        """The stored results of a study's tasks: task key -> result (with ``trial_id``, the
        virtual trial kept with it, or None)."""
        study_id = _whole("study_id", study_id)
        with self._transaction() as s:
            rows = s.execute(
                select(StudyResultRow.key, StudyResultRow.result, StudyResultRow.trial_id)
                .where(StudyResultRow.study_id == study_id)
                .order_by(StudyResultRow.key)
            ).all()
            return {k: {**copy.deepcopy(r), "trial_id": t} for k, r, t in rows}

    def record_study_result(
        self,
        study_id: int,
        key: str,
        result: Mapping[str, Any],
        bundle: Mapping[str, Any] | None = None,
    ) -> bool:
        """Store one task's ``result`` (JSON) under ``key``, and the trial ``bundle`` of its
        sessions if given (:mod:`asneeded.store.bundles`), in one transaction. A key already
        stored is left as it is (a task that ran twice is stored once): returns whether this
        call stored it."""
        study_id = _whole("study_id", study_id)
        key = _label("key", key, 64)
        checked = cast(dict[str, Any], check_payload("result", result, identifiers=True))
        written: list[Path] = []
        try:
            with self._transaction(write=True) as s:
                if s.get(StudyRow, study_id, with_for_update=True) is None:
                    raise StoreError(f"no study {study_id} in {self._where}")
                have = s.scalar(
                    select(StudyResultRow.id).where(
                        StudyResultRow.study_id == study_id, StudyResultRow.key == key
                    )
                )
                if have is not None:
                    return False
                now = _now()
                trial_id = None
                if bundle is not None:
                    trial_id = _bundles.import_trial(s, self._ticks_dir, dict(bundle), now,
                                                     written)  # fmt: skip
                s.add(StudyResultRow(study_id=study_id, key=key, created_at=now,
                                     trial_id=trial_id, result=checked))  # fmt: skip
                row = s.get(StudyRow, study_id)
                assert row is not None
                row.updated_at = now
        except BaseException as exc:
            uncommitted = not isinstance(exc, StoreDatabaseError) or isinstance(
                exc, StoreConflictError | StoreReadOnlyError | StoreLockedError
            )
            if uncommitted:
                for path in written:
                    self._remove_quietly(path)
            raise
        return True

    def export_trial(self, trial_id: int) -> dict[str, Any]:
        """Virtual trial ``trial_id`` whole, as a bundle for :meth:`record_study_result`."""
        trial_id = _whole("trial_id", trial_id)
        with self._transaction() as s:
            return _bundles.export_trial(s, self._ticks_dir, trial_id)

    def open_journal(
        self, session_id: int, index: int, *, dof: str, kind: str, started_s: float
    ) -> TrialJournal:
        """A journal for trial ``index`` of a running session while it is recorded (append its
        ticks at least every 0.1 s); :meth:`record_trial` of the same index deletes it."""
        session_id = _whole("session_id", session_id)
        index = _whole("index", index)
        meta = {
            "session_id": session_id,
            "trial_index": index,
            "dof": _label("dof", dof, 64),
            "kind": _label("kind", kind, 32),
            "started_s": _seconds("started_s", started_s),
        }
        with self._transaction() as s:
            row = _running(s, session_id, "journal a trial")
            self._check_lease(s, session_id, row.patient_code)
            _trial_free(s, session_id, index)
        return TrialJournal(self._ticks_dir / journal_relpath(session_id, index), meta)

    def record_event(
        self,
        session_id: int,
        time_s: float,
        kind: str,
        cause: str,
        detail: Mapping[str, Any] | None = None,
        trial_index: int | None = None,
    ) -> None:
        """Record an event of a running session at ``time_s`` (s of session time).

        ``kind`` is short (e.g. "safety_trip", "operator_stop"), ``cause`` says why in words,
        ``detail`` is an optional JSON dict, ``trial_index`` the trial in progress if any.
        """
        session_id = _whole("session_id", session_id)
        time_s = _seconds("time_s", time_s)
        kind = _label("kind", kind, 64)
        if not isinstance(cause, str):
            raise StoreError("cause must be a string")
        checked = check_payload("detail", detail, optional=True)
        if trial_index is not None:
            trial_index = _whole("trial_index", trial_index)
        with self._transaction(write=True) as s:
            row = _running(s, session_id, "record an event")
            self._check_lease(s, session_id, row.patient_code)
            s.add(
                EventRow(
                    session_id=session_id,
                    trial_index=trial_index,
                    time_s=time_s,
                    kind=kind,
                    cause=cause,
                    detail=checked,
                )
            )

    def last_controller_state(self, patient_code: str, dof: str) -> dict[str, Any] | None:
        """The controller state of the patient's most recent trial of ``dof`` that has one.

        Most recent is by session start, then trial index, over all sessions (aborted ones
        too: their recorded trials were completed). None when no trial of ``dof`` has a state.
        This is how a patient's gains carry from one session to the next.
        """
        code = validate_code(patient_code)
        dof = _label("dof", dof, 64)
        query = (
            select(TrialRow.controller_state)
            .join(SessionRow, TrialRow.session_id == SessionRow.id)
            .where(
                SessionRow.patient_code == code,
                TrialRow.dof == dof,
                TrialRow.controller_state.is_not(None),
            )
            .order_by(SessionRow.started_at.desc(), SessionRow.id.desc())
            .order_by(TrialRow.trial_index.desc())
            .limit(1)
        )
        with self._transaction() as s:
            _patient(s, code)
            return s.scalars(query).first()

    # -- ticks -----------------------------------------------------------------------------

    @overload
    def load_ticks(
        self, session_id: int, trial_index: int, *, as_frame: Literal[False] = False
    ) -> dict[str, NDArray[np.generic]]: ...

    @overload
    def load_ticks(
        self, session_id: int, trial_index: int, *, as_frame: Literal[True]
    ) -> pd.DataFrame: ...

    def load_ticks(
        self, session_id: int, trial_index: int, *, as_frame: bool = False
    ) -> dict[str, NDArray[np.generic]] | pd.DataFrame:
        """A trial's tick stream: a dict of 1-D arrays (columns as recorded), or a DataFrame."""
        session_id = _whole("session_id", session_id)
        trial_index = _whole("trial_index", trial_index)
        with self._transaction() as s:
            _session(s, session_id)
            found = s.execute(
                select(TrialRow.ticks_path, TrialRow.ticks_lost).where(
                    TrialRow.session_id == session_id, TrialRow.trial_index == trial_index
                )
            ).first()
        if found is None:
            raise StoreError(f"session {session_id} has no trial {trial_index}")
        relpath = found.ticks_path
        if relpath is None:
            if found.ticks_lost:
                raise StoreError(
                    f"trial {trial_index} of session {session_id}: its ticks are lost "
                    f"({found.ticks_lost})"
                )
            raise StoreError(f"trial {trial_index} of session {session_id} has no tick stream")
        table = read_ticks(self._ticks_dir / relpath)
        return table.to_pandas() if as_frame else table_arrays(table)

    # -- consistency -----------------------------------------------------------------------

    def check(self, repair: bool = False) -> CheckReport:
        """Verify the store, and repair what can be repaired when asked.

        Verifies: the database (SQLite's ``PRAGMA integrity_check``; PostgreSQL has none to run
        and keeps its own pages' checksums), sessions left "running" by a process that is gone,
        every tick file (readable, with the row count its trial recorded; older trials for
        readability only), tick files no row points at (and temporary files of an interrupted
        write), journals of interrupted trials. See :class:`CheckReport` for what each finding
        means and what ``repair`` does with it.

        A session whose patient lease is live is being recorded: it is reported as live and left
        alone (never marked aborted; its files and journals are not touched). A damaged database
        is never repaired (nothing is repaired then: rows read from it cannot be trusted to say
        which files are orphans); the report says so.
        """
        problems: list[str] = []
        if self._sqlite:
            try:
                with self._transaction() as s:
                    problems += integrity_problems(s.connection())
            except StoreDatabaseError as exc:
                problems.append(f"PRAGMA integrity_check stopped: {exc.reason}")
        try:
            found = self._check_rows(repair and not problems)
        except StoreDatabaseError as exc:
            problems.append(f"its tables cannot be read: {exc.reason}")
            return CheckReport(
                running_sessions=(),
                missing_ticks=(),
                orphan_files=(),
                repaired=repair,
                database_problems=tuple(problems),
                integrity_checked=self._sqlite,
                unrepaired=(_NOT_REPAIRED,) if repair else (),
            )
        live, crashed, rows, lost, empty = found
        live_dirs = {f"session-{sid}" for sid in live}

        missing, damaged = [], []
        for sid, idx, path, n in rows:
            what = tick_file_problem(self._ticks_dir / path, n)
            if what == "missing":
                missing.append((sid, idx))
            elif what is not None:
                damaged.append((sid, idx, what))
        referenced = {path for _, _, path, _ in rows}
        orphans = [
            p
            for p in self._tick_files()
            if p not in referenced and p.split("/")[0] not in live_dirs
        ]
        interrupted, bad_journals = [], []
        journals = []
        for rel in self._journal_files():
            if rel.split("/")[0] in live_dirs:
                continue  # a trial in progress
            sid, idx = (int(g) for g in cast(Any, JOURNAL_FILE.fullmatch(rel)).groups())
            try:
                meta, cols = read_journal(self._ticks_dir / rel)
            except StoreError:
                bad_journals.append(rel)
                continue
            n = len(next(iter(cols.values()))) if cols else 0
            interrupted.append((sid, idx, n))
            journals.append((rel, sid, idx, meta, cols))

        unrepaired: list[str] = []
        if repair and problems:
            unrepaired.append(_NOT_REPAIRED)
        elif repair:
            unrepaired += self._repair_files(
                live, missing, damaged, orphans, journals, bad_journals
            )
        return CheckReport(
            running_sessions=crashed,
            missing_ticks=tuple(missing),
            orphan_files=tuple(self._ticks_dir / rel for rel in orphans),
            repaired=repair,
            interrupted_trials=tuple(interrupted),
            live_sessions=live,
            damaged_ticks=tuple(damaged),
            damaged_journals=tuple(self._ticks_dir / rel for rel in bad_journals),
            database_problems=tuple(problems),
            integrity_checked=self._sqlite,
            lost_ticks=lost,
            empty_patients=empty,
            unrepaired=tuple(unrepaired),
        )

    def _check_rows(self, repair: bool) -> tuple[Any, ...]:
        """From the tables: (live sessions, sessions left running, trials with a tick file
        ``(sid, index, path, n_ticks)``, trials with lost ticks, empty patients); the sessions
        left running are marked aborted when ``repair``."""
        with self._transaction(write=repair) as s:
            now = self._db_now(s)
            leased = {
                lease.session_id
                for lease in s.scalars(select(LeaseRow))
                if lease.session_id is not None and self._live(lease, now)
            }
            running = tuple(
                s.scalars(
                    select(SessionRow.id)
                    .where(SessionRow.status == "running")
                    .order_by(SessionRow.id)
                )
            )
            live = tuple(sid for sid in running if sid in leased)
            crashed = tuple(sid for sid in running if sid not in leased)
            rows = [
                (r.session_id, r.trial_index, r.ticks_path, r.n_ticks)
                for r in s.execute(
                    select(
                        TrialRow.session_id,
                        TrialRow.trial_index,
                        TrialRow.ticks_path,
                        TrialRow.n_ticks,
                    )
                    .where(TrialRow.ticks_path.is_not(None))
                    .order_by(TrialRow.session_id, TrialRow.trial_index)
                )
            ]
            lost = tuple(
                (r.session_id, r.trial_index, r.ticks_lost)
                for r in s.execute(
                    select(TrialRow.session_id, TrialRow.trial_index, TrialRow.ticks_lost)
                    .where(TrialRow.ticks_lost.is_not(None))
                    .order_by(TrialRow.session_id, TrialRow.trial_index)
                )
            )
            with_sessions = select(SessionRow.id).where(SessionRow.patient_code == PatientRow.code)
            empty = tuple(
                row.code
                for row in s.scalars(
                    select(PatientRow).where(~with_sessions.exists()).order_by(PatientRow.code)
                )
                if not (row.attributes or {}).get("clinical_outcomes")
            )
            if repair and crashed:
                s.execute(
                    update(SessionRow)
                    .where(SessionRow.id.in_(crashed), SessionRow.status == "running")
                    .values(status="aborted")
                )
                for sid in crashed:
                    log.warning("session %d was left running: marked aborted", sid)
        return live, crashed, rows, lost, empty

    def _repair_files(
        self,
        live: tuple[int, ...],
        missing: list[tuple[int, int]],
        damaged: list[tuple[int, int, str]],
        orphans: list[str],
        journals: list[tuple[str, int, int, dict[str, Any], dict[str, np.ndarray]]],
        bad_journals: list[str],
    ) -> list[str]:
        """Repair what :meth:`check` found (outside live sessions); return what it could not."""
        failed: list[str] = []
        today = f"{_now():%Y-%m-%d}"
        for sid, idx in missing:
            if sid in live:
                failed.append(f"session {sid} is live: trial {idx}'s missing ticks left alone")
                continue
            self._mark_lost(sid, idx, f"tick file missing, found by store check on {today}")
        for sid, idx, what in damaged:
            if sid in live:
                failed.append(f"session {sid} is live: trial {idx}'s damaged ticks left alone")
                continue
            rel = tick_relpath(sid, idx)
            moved = self._move_aside(rel)
            if moved is None:
                failed.append(f"session {sid} trial {idx}: could not move {rel} aside")
                continue
            self._mark_lost(sid, idx, f"tick file damaged ({what}), moved to {moved} on {today}")
        for rel in orphans:
            self._remove_quietly(self._ticks_dir / rel)
            log.warning("removed orphan tick file %s", self._ticks_dir / rel)
        for rel, sid, idx, meta, cols in journals:
            try:
                self._recover_journal(sid, idx, meta, cols)
            except StoreError as exc:
                failed.append(f"session {sid} trial {idx}: journal not recovered ({exc})")
                continue
            self._remove_quietly(self._ticks_dir / rel)
        for rel in bad_journals:
            if self._move_aside(rel) is None:
                failed.append(f"could not move the damaged journal {rel} aside")
        return failed

    def _mark_lost(self, session_id: int, index: int, note: str) -> None:
        """The trial keeps its row (summary, controller state); its ticks are marked lost."""
        with self._transaction(write=True) as s:
            s.execute(
                update(TrialRow)
                .where(TrialRow.session_id == session_id, TrialRow.trial_index == index)
                .values(ticks_path=None, ticks_lost=note)
            )
        log.warning("session %d trial %d: %s", session_id, index, note)

    def _move_aside(self, rel: str) -> str | None:
        """Move a file of the ticks folder into ``damaged/`` (same relative path, a number added
        if taken); its new relative path, or None when it could not be moved."""
        target = Path(DAMAGED_DIR) / rel
        n = 1
        while (self._ticks_dir / target).exists():
            target = Path(DAMAGED_DIR) / f"{rel}.{n}"
            n += 1
        try:
            (self._ticks_dir / target).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(self._ticks_dir / rel, self._ticks_dir / target)
        except OSError as exc:
            log.warning("could not move %s aside: %s", self._ticks_dir / rel, exc)
            return None
        return target.as_posix()

    def _journal_files(self) -> list[str]:
        if not self._ticks_dir.is_dir():
            return []
        found = []
        for path in sorted(self._ticks_dir.glob("session-*/.trial-*.journal")):
            rel = path.relative_to(self._ticks_dir).as_posix()
            if JOURNAL_FILE.fullmatch(rel):
                found.append(rel)
        return found

    def _recover_journal(
        self, session_id: int, index: int, meta: dict[str, Any], cols: dict[str, np.ndarray]
    ) -> None:
        """A trial row (kind ``interrupted-<kind>``) with the journal's ticks; nothing when the
        trial was recorded after all, or when its session is gone."""
        with self._transaction() as s:
            if s.get(SessionRow, session_id) is None:
                log.warning("journal of session %d trial %d: no such session", session_id, index)
                return
            exists = s.scalar(
                select(func.count(TrialRow.id)).where(
                    TrialRow.session_id == session_id, TrialRow.trial_index == index
                )
            )
            if exists:
                return
        n = len(next(iter(cols.values()))) if cols else 0
        relpath = None
        if n:
            relpath = tick_relpath(session_id, index)
            write_ticks_atomic(self._ticks_dir / relpath, ticks_table(cols))
        started = float(meta.get("started_s", 0.0))
        times = cols.get("time_s")
        ended = float(times[-1]) if times is not None and n else started
        with self._transaction(write=True) as s:
            s.add(
                TrialRow(
                    session_id=session_id,
                    trial_index=index,
                    dof=str(meta.get("dof", "unknown")),
                    kind=f"interrupted-{meta.get('kind', 'trial')}"[:32],
                    started_s=started,
                    ended_s=max(ended, started),
                    summary={"interrupted": True, "recovered_ticks": n},
                    controller_state=None,
                    ticks_path=relpath,
                    n_ticks=n if relpath is not None else None,
                )
            )
        log.warning("session %d trial %d: %d journaled ticks recovered", session_id, index, n)

    # -- internals -------------------------------------------------------------------------

    @contextmanager
    def _transaction(self, write: bool = False) -> Iterator[Session]:
        """One transaction; ``write`` takes the write lock first (SQLite ``BEGIN IMMEDIATE``).
        Every database error inside becomes a one-line StoreError naming the store."""
        self._require_open()
        maker = self._writer if write else self._reader
        try:
            with maker.begin() as s:
                yield s
        except StoreError:
            raise
        except Exception as exc:
            if is_database_error(exc):
                raise database_error(exc, self._where) from exc
            raise

    def _require_open(self) -> None:
        if self._closed:
            raise StoreError(f"the store {self._where} is closed")

    def _tick_files(self) -> list[str]:
        """Relative paths of the tick and temporary files in the ticks folder."""
        if not self._ticks_dir.is_dir():
            return []
        found = []
        for path in sorted(self._ticks_dir.glob("session-*/*")):
            rel = path.relative_to(self._ticks_dir).as_posix()
            if path.is_file() and (TICK_FILE.fullmatch(rel) or TEMP_FILE.fullmatch(rel)):
                found.append(rel)
        return found

    @staticmethod
    def _remove_quietly(path: Path) -> None:
        try:
            path.unlink(missing_ok=True)
        except OSError as exc:
            log.warning("could not remove %s: %s", path, exc)


_NOT_REPAIRED = (
    "the database is damaged and was not repaired (nor anything else: its rows cannot be "
    "trusted); restore the store from a backup, after copying the damaged file aside"
)


# -- validation and lookups ---------------------------------------------------------------


def _usable_path(what: str, path: Path) -> None:
    """A path the file system can take (each name within NAME_MAX, the whole within PATH_MAX),
    else StoreError, so that an impossible ``--store`` is a message, not an OSError."""
    try:
        os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except OSError as exc:
        if exc.errno in (errno.ENAMETOOLONG, errno.ELOOP):
            shown = str(path) if len(str(path)) <= 120 else str(path)[:117] + "..."
            raise StoreError(f"the {what} path {shown} cannot be used: {exc.strerror}") from None


def _now() -> datetime:
    return datetime.now(UTC)


def _whole(name: str, value: object) -> int:
    if isinstance(value, bool):
        raise StoreError(f"{name} must be a whole number, got a bool")
    try:
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise StoreError(f"{name} must be a whole number, got a {type(value).__name__}") from None
    if number < 0:
        raise StoreError(f"{name} must be >= 0, got {number}")
    return number


def _seconds(name: str, value: object) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise StoreError(
            f"{name} must be a number of seconds, got a {type(value).__name__}"
        ) from None
    if not math.isfinite(number):
        raise StoreError(f"{name} must be a finite number of seconds")
    return number


def _label(name: str, value: object, max_len: int) -> str:
    if not isinstance(value, str) or not value:
        raise StoreError(f"{name} must be a non-empty string")
    if len(value) > max_len:
        raise StoreError(f"{name} must be at most {max_len} characters, got {len(value)}")
    return value


def _preset(preset: object) -> str | None:
    return None if preset is None else _label("preset", preset, 128)


def _attributes(attributes: Mapping[str, Any] | None) -> dict[str, Any]:
    checked = check_payload("attributes", attributes, optional=True, identifiers=True)
    return {} if checked is None else checked


def _patient_row(code: str, preset: str | None, attributes: dict[str, Any]) -> PatientRow:
    return PatientRow(code=code, preset=preset, created_at=_now(), attributes=attributes)


def _patient(s: Session, code: str, *, lock: bool = False) -> PatientRow:
    """The patient's row (locked for update, and read afresh, when ``lock``)."""
    row = (
        s.get(PatientRow, code, with_for_update=True, populate_existing=True)
        if lock
        else s.get(PatientRow, code)
    )
    if row is None:
        raise StoreError(f"unknown patient {code}")
    return row


def _session(s: Session, session_id: int) -> SessionRow:
    row = s.get(SessionRow, session_id)
    if row is None:
        raise StoreError(f"unknown session {session_id}")
    return row


def _running(s: Session, session_id: int, action: str) -> SessionRow:
    row = _session(s, session_id)
    if row.status != "running":
        raise StoreError(
            f"session {session_id} is {row.status}: cannot {action}; start a new session"
        )
    return row


def _trial_free(s: Session, session_id: int, index: int) -> None:
    taken = s.scalar(
        select(TrialRow.id).where(TrialRow.session_id == session_id, TrialRow.trial_index == index)
    )
    if taken is not None:
        raise StoreError(f"session {session_id} already has trial {index}")


def _patient_info(row: PatientRow) -> PatientInfo:
    return PatientInfo(
        code=row.code, preset=row.preset, created_at=row.created_at, attributes=row.attributes
    )


def _trial_record(row: TrialRow) -> TrialRecord:
    return TrialRecord(
        index=row.trial_index,
        dof=row.dof,
        kind=row.kind,
        started_s=row.started_s,
        ended_s=row.ended_s,
        summary=row.summary,
        controller_state=row.controller_state,
        ticks_path=row.ticks_path,
        n_ticks=row.n_ticks,
        ticks_lost=row.ticks_lost,
    )


def _trial_info(row: VirtualTrialRow) -> VirtualTrialInfo:
    return VirtualTrialInfo(
        id=int(row.id),
        design=row.design,
        status=cast(Literal["running", "completed"], row.status),
        created_at=row.created_at,
        updated_at=row.updated_at,
        definition=copy.deepcopy(row.definition or {}),
    )


def _study_info(s: Session, row: StudyRow) -> StudyInfo:
    done = s.scalar(
        select(func.count()).select_from(StudyResultRow).where(StudyResultRow.study_id == row.id)
    )
    return StudyInfo(
        id=int(row.id),
        kind=row.kind,
        status=cast(Literal["running", "stopped", "completed", "failed"], row.status),
        created_at=row.created_at,
        updated_at=row.updated_at,
        spec=copy.deepcopy(row.spec or {}),
        done=int(done or 0),
    )


def _event_record(row: EventRow) -> EventRecord:
    return EventRecord(
        time_s=row.time_s,
        kind=row.kind,
        cause=row.cause,
        detail=row.detail,
        trial_index=row.trial_index,
    )
