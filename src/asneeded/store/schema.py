"""The store's tables as SQLAlchemy 2.0 ORM models, and the schema version they make up.

Portable SQL only (SQLite and PostgreSQL): JSON columns are ``sqlalchemy.JSON``, times of day are
timezone-aware UTC, times within a session are float seconds of session time.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    CheckConstraint,
    DateTime,
    Dialect,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

SCHEMA_VERSION = 4
"""Version of the tables below; bump it (and add a migration in ``store.py``) whenever they change.

- 1: meta, patients, sessions, trials, events.
- 2: ``trials.n_ticks`` (rows of the tick file, so that a check can verify it; NULL for trials
  recorded under version 1) and ``trials.ticks_lost`` (why a trial's tick file is gone, set by
  ``Store.check(repair=True)``); the ``leases`` table (which process records a patient now).
- 3: the ``virtual_trials`` table (a virtual clinical trial: its design, status and definition;
  its patients carry the trial's id and their group in their attributes).
- 4: the ``studies`` and ``study_results`` tables (a study of many replications, e.g. a power
  analysis or a parameter sweep: its specification, status, and one result per task).
"""

SCHEMA_VERSION_KEY = "schema_version"
SESSION_STATUSES = ("running", "completed", "aborted")
TRIAL_STATUSES = ("running", "completed")
STUDY_STATUSES = ("running", "stopped", "completed", "failed")

# Named constraints, so that later migrations (e.g. Alembic) can refer to them on every backend.
_NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

_JSON = JSON(none_as_null=True)  # Python None is SQL NULL, so "IS NULL" finds it


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite keeps no zone: it is added back)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("store times must be timezone-aware (UTC)")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class Base(DeclarativeBase):
    """Declarative base of the store's tables."""

    metadata = MetaData(naming_convention=_NAMING)


class MetaEntry(Base):
    """Key/value facts about the store itself (the schema version)."""

    __tablename__ = "meta"

    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(String(255))


class PatientRow(Base):
    """A patient, real or virtual, known only by a pseudonymous code."""

    __tablename__ = "patients"

    code: Mapped[str] = mapped_column(String(20), primary_key=True)
    preset: Mapped[str | None] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    attributes: Mapped[dict[str, Any]] = mapped_column(_JSON)


class SessionRow(Base):
    """One therapy session of one patient, with the manifest that makes it reproducible."""

    __tablename__ = "sessions"
    __table_args__ = (
        CheckConstraint("status IN ('running', 'completed', 'aborted')", name="status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    patient_code: Mapped[str] = mapped_column(ForeignKey("patients.code"), index=True)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime())
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    status: Mapped[str] = mapped_column(String(16))
    manifest: Mapped[dict[str, Any]] = mapped_column(_JSON)


class TrialRow(Base):
    """One completed trial (movement) of a session: its summary, controller state and ticks."""

    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("session_id", "trial_index"),
        Index("ix_trials_dof", "dof"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    trial_index: Mapped[int] = mapped_column(Integer)
    dof: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(32))
    started_s: Mapped[float] = mapped_column(Double)
    ended_s: Mapped[float] = mapped_column(Double)
    summary: Mapped[dict[str, Any]] = mapped_column(_JSON)
    controller_state: Mapped[dict[str, Any] | None] = mapped_column(_JSON, nullable=True)
    ticks_path: Mapped[str | None] = mapped_column(String(255))
    n_ticks: Mapped[int | None] = mapped_column(Integer, nullable=True)
    ticks_lost: Mapped[str | None] = mapped_column(Text, nullable=True)


class LeaseRow(Base):
    """A patient's lease: the one process allowed to record a session of the patient now.

    ``owner`` identifies the holding Store object (a hash of the host name, the process id and a
    random token; no user or host name in clear); ``session_id`` is its current session, if any.
    The holder renews ``expires_at`` every few seconds; a lease past ``expires_at`` (or whose
    process is gone, on the same host) is free.
    """

    __tablename__ = "leases"

    patient_code: Mapped[str] = mapped_column(ForeignKey("patients.code"), primary_key=True)
    owner: Mapped[str] = mapped_column(String(64))
    session_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    acquired_at: Mapped[datetime] = mapped_column(UTCDateTime())
    renewed_at: Mapped[datetime] = mapped_column(UTCDateTime())
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime())


class EventRow(Base):
    """Something that happened in a session (a safety trip, an operator action), with its cause."""

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    trial_index: Mapped[int | None] = mapped_column(Integer)
    time_s: Mapped[float] = mapped_column(Double)
    kind: Mapped[str] = mapped_column(String(64))
    cause: Mapped[str] = mapped_column(Text)
    detail: Mapped[dict[str, Any] | None] = mapped_column(_JSON, nullable=True)


class VirtualTrialRow(Base):
    """A virtual clinical trial: the design it follows, whether it ran to its end, and its
    definition (JSON: configuration, cohort, assignment, balance, drop-outs; codes only)."""

    __tablename__ = "virtual_trials"
    __table_args__ = (CheckConstraint("status IN ('running', 'completed')", name="status"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    design: Mapped[str] = mapped_column(String(32))
    status: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())
    definition: Mapped[dict[str, Any]] = mapped_column(_JSON)


class StudyRow(Base):
    """A study of many tasks (replications of trials, points of a sweep): what kind it is, its
    specification (JSON, codes only) and whether it ran to its end."""

    __tablename__ = "studies"
    __table_args__ = (
        CheckConstraint("status IN ('running', 'stopped', 'completed', 'failed')", name="status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(32))
    status: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())
    spec: Mapped[dict[str, Any]] = mapped_column(_JSON)


class StudyResultRow(Base):
    """One task's result of a study, stored once: the (study, key) pair is unique, so a task that
    ran twice (its worker died after it finished) cannot be stored twice. ``trial_id`` names the
    virtual trial whose sessions were kept with it, if any (stored in the same transaction)."""

    __tablename__ = "study_results"
    __table_args__ = (UniqueConstraint("study_id", "key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    key: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    trial_id: Mapped[int | None] = mapped_column(ForeignKey("virtual_trials.id"), nullable=True)
    result: Mapped[dict[str, Any]] = mapped_column(_JSON)
