"""Opening the store's database: URLs, SQLite's settings, write transactions, schema versions and
their migrations, and the one place where a driver's error becomes a one-line :class:`StoreError`.

Write transactions on SQLite begin with ``BEGIN IMMEDIATE``: the write lock is taken before the
first read, so a read-modify-write (patient attributes, a lease) cannot interleave with another
writer's (with the default deferred ``BEGIN`` two writers both read, and the second write either
waits and overwrites or fails). Read transactions begin deferred and never block a writer (WAL).
On PostgreSQL the same code locks the rows it modifies with ``SELECT ... FOR UPDATE``.
"""

from __future__ import annotations

import os
import re
import sqlite3
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, event, inspect, select, text
from sqlalchemy.engine import URL, Connection, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, IntegrityError, SQLAlchemyError

from asneeded.store.errors import (
    StoreConflictError,
    StoreDamagedError,
    StoreDatabaseError,
    StoreError,
    StoreLockedError,
    StoreReadOnlyError,
)
from asneeded.store.schema import SCHEMA_VERSION, SCHEMA_VERSION_KEY, Base, MetaEntry

BUSY_TIMEOUT_S = 10.0
"""How long a SQLite writer waits for another writer's lock before giving up (s); shorter than
the lease expiry (``leases.LEASE_TTL_S``), so that a lease renewal stuck behind a lock is retried
before the lease expires."""

WRITE = "asneeded_write"
"""Execution option of the engine that begins write transactions (``BEGIN IMMEDIATE``)."""

_PG_SCHEMA_LOCK = 0x61736E64  # "asnd": the advisory lock taken while creating or migrating
_VERSION = re.compile(r"[1-9][0-9]{0,8}")

# Driver messages, lower case, that say what went wrong (SQLite's and PostgreSQL's wording).
_READ_ONLY = ("readonly database", "read-only", "read only")
_LOCKED = ("database is locked", "database table is locked", "lock timeout")
_DAMAGED = (
    "malformed",
    "not a database",
    "disk i/o error",
    "database corrupt",
    "file is encrypted",
    "database disk image",
    "unsupported file format",
)

# -- URLs ---------------------------------------------------------------------------------------


def resolve_database(database: str | os.PathLike[str]) -> tuple[URL, Path | None]:
    """The SQLAlchemy URL of ``database`` and, for a SQLite file, the file's absolute path."""
    raw = os.fspath(database)
    if not isinstance(raw, str):
        raise StoreError("the store database must be a path or a URL string")
    if "://" not in raw:
        path = Path(raw).expanduser().absolute()
        return URL.create("sqlite", database=str(path)), path
    try:
        url = make_url(raw)
    except ArgumentError as exc:
        raise StoreError(f"cannot parse the store database URL: {exc}") from exc
    if url.get_backend_name() != "sqlite":
        return url, None
    name = url.database
    if not name or name == ":memory:" or name.startswith("file:") or "uri" in url.query:
        return url, None
    path = Path(name).expanduser().absolute()
    return url.set(database=str(path)), path


def shown(url: URL) -> str:
    """The URL to show a user: its password hidden."""
    return url.render_as_string(hide_password=True)


# -- SQLite settings ----------------------------------------------------------------------------


def configure_sqlite(engine: Engine) -> None:
    """Per connection: NORMAL sync (survives a process crash), foreign keys on, and the driver's
    own transaction handling off so that :func:`_begin` decides how a transaction begins."""
    event.listen(engine, "connect", _sqlite_connect)
    event.listen(engine, "begin", _sqlite_begin)


def _sqlite_connect(dbapi_connection: Any, connection_record: Any) -> None:
    dbapi_connection.isolation_level = None  # no implicit BEGIN: _sqlite_begin emits it
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute("PRAGMA foreign_keys=ON")
    finally:
        cursor.close()


def _sqlite_begin(conn: Connection) -> None:
    write = conn.get_execution_options().get(WRITE, False)
    conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")


def use_wal(engine: Engine) -> None:
    """Put a SQLite file in WAL mode (a property of the file; a no-op when it already is)."""
    raw = engine.raw_connection()
    try:
        cursor = raw.cursor()
        mode = cursor.execute("PRAGMA journal_mode").fetchone()[0]
        if str(mode).lower() != "wal":
            cursor.execute("PRAGMA journal_mode=WAL")
        cursor.close()
    finally:
        raw.close()


# -- errors -------------------------------------------------------------------------------------


def is_database_error(exc: BaseException) -> bool:
    """True for an error of SQLAlchemy or of a database driver."""
    return isinstance(exc, SQLAlchemyError | sqlite3.Error) or type(exc).__module__.startswith(
        "psycopg"
    )


def database_error(exc: BaseException, where: str) -> StoreDatabaseError:
    """One line that names the store, says what happened and what to do, for a driver's error.

    The SQL statement and its parameters are left out (they may hold a patient's data).
    """
    orig = exc.orig if isinstance(exc, DBAPIError) and exc.orig is not None else exc
    reason = (str(orig).strip().splitlines() or [type(orig).__name__])[0]
    low = reason.lower()
    if isinstance(exc, IntegrityError) or isinstance(orig, sqlite3.IntegrityError):
        return StoreConflictError(f"the store database {where} refused a write ({reason})", reason)
    if any(k in low for k in _READ_ONLY):
        return StoreReadOnlyError(
            f"the store database {where} is read-only ({reason}): nothing was written; use an "
            "account that may write the file and its folder, or work on a copy",
            reason,
        )
    if any(k in low for k in _LOCKED):
        return StoreLockedError(
            f"the store database {where} stayed locked by another process for more than "
            f"{BUSY_TIMEOUT_S:g} s ({reason}): nothing was written; try again",
            reason,
        )
    if any(k in low for k in _DAMAGED):
        return StoreDamagedError(
            f"the store database {where} is damaged or unreadable ({reason}): run `asneeded "
            "store check` to see what is damaged, and restore the store from a backup",
            reason,
        )
    return StoreDatabaseError(
        f"the store database {where} failed ({reason}); `asneeded store check` checks it",
        reason,
    )


# -- schema -------------------------------------------------------------------------------------


def prepare_schema(engine: Engine, where: str, *, create: bool) -> None:
    """Check the schema version; create the tables of an empty database when ``create``;
    migrate an older schema (each migration in one transaction).

    Refused with StoreError: a database with tables but no asneeded schema version (not a store;
    nothing is created in it), a version that is not a positive integer, a newer version, and
    (unless ``create``) an empty database.
    """
    with engine.connect() as conn:
        version = _read_version(conn, where)
        conn.rollback()
    if version is None and not create:
        raise StoreError(f"{where} is not an asneeded store (it holds no tables); nothing created")
    if version == SCHEMA_VERSION:
        return
    writer = engine.execution_options(**{WRITE: True})
    with writer.begin() as conn:  # the write lock first: a concurrent opener waits, then sees
        if conn.dialect.name == "postgresql":  # tables do not exist yet to lock a row of
            conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_SCHEMA_LOCK})
        version = _read_version(conn, where, lock=True)
        if version is None:
            Base.metadata.create_all(conn)
            conn.execute(
                MetaEntry.__table__.insert().values(
                    key=SCHEMA_VERSION_KEY, value=str(SCHEMA_VERSION)
                )
            )
            return
        for step in range(version, SCHEMA_VERSION):
            _MIGRATIONS[step](conn)
        if version < SCHEMA_VERSION:
            conn.execute(
                MetaEntry.__table__.update()
                .where(MetaEntry.key == SCHEMA_VERSION_KEY)
                .values(value=str(SCHEMA_VERSION))
            )


def _read_version(conn: Connection, where: str, *, lock: bool = False) -> int | None:
    """The schema version of the database; None for an empty one."""
    tables = set(inspect(conn).get_table_names())
    if not tables:
        return None
    if MetaEntry.__tablename__ not in tables:
        raise StoreError(
            f"{where} is not an asneeded store (it has tables but no asneeded schema version); "
            "nothing was created in it: give the path of an asneeded store"
        )
    query = select(MetaEntry.value).where(MetaEntry.key == SCHEMA_VERSION_KEY)
    if lock:
        query = query.with_for_update()
    value = conn.execute(query).scalar_one_or_none()
    if value is None:
        raise StoreError(f"{where} is not an asneeded store (its meta table has no schema version)")
    if not isinstance(value, str) or not _VERSION.fullmatch(value):
        raise StoreError(
            f"the store database {where} has an unreadable schema version (it must be a "
            "positive whole number): the file is damaged or not an asneeded store"
        )
    number = int(value)
    if number > SCHEMA_VERSION:
        raise StoreError(
            f"the store database {where} has schema version {number}, newer than the "
            f"{SCHEMA_VERSION} this asneeded knows: upgrade asneeded to open it"
        )
    return number


def _migrate_1_to_2(conn: Connection) -> None:
    """Version 2: ``trials.n_ticks`` and ``trials.ticks_lost`` (NULL for the older rows: their
    tick files are checked for readability only), and the ``leases`` table."""
    conn.execute(text("ALTER TABLE trials ADD COLUMN n_ticks INTEGER"))
    conn.execute(text("ALTER TABLE trials ADD COLUMN ticks_lost TEXT"))
    Base.metadata.tables["leases"].create(conn)


def _migrate_2_to_3(conn: Connection) -> None:
    """Version 3: the ``virtual_trials`` table."""
    Base.metadata.tables["virtual_trials"].create(conn)


def _migrate_3_to_4(conn: Connection) -> None:
    """Version 4: the ``studies`` and ``study_results`` tables."""
    Base.metadata.tables["studies"].create(conn)
    Base.metadata.tables["study_results"].create(conn)


_MIGRATIONS = {1: _migrate_1_to_2, 2: _migrate_2_to_3, 3: _migrate_3_to_4}
"""version -> the migration from it to the next version."""


def integrity_problems(conn: Connection) -> tuple[str, ...]:
    """SQLite's ``PRAGMA integrity_check`` findings (at most 20); empty when it says ok."""
    rows = conn.exec_driver_sql("PRAGMA integrity_check(20)").scalars().all()
    return tuple(str(r) for r in rows if str(r).lower() != "ok")
