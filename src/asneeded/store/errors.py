"""The store's exceptions: every failure of the store is a :class:`StoreError` with a one-line
message that names the record, file or database and says what to do."""

from __future__ import annotations


class StoreError(Exception):
    """A store operation failed or was refused; the message names the record or file and why."""


class PrivacyError(StoreError):
    """Input that could identify a person was refused.

    The message names the offending key or rule, never the rejected value, so that the value does
    not end up in a log or a traceback.
    """


class PatientBusyError(StoreError):
    """Another process holds the patient's lease: a session of the patient is being recorded."""


class StoreDatabaseError(StoreError):
    """The database itself failed (the driver's error, translated to one line naming the store).

    ``reason`` is the driver's own first line (e.g. ``database disk image is malformed``).
    """

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


class StoreDamagedError(StoreDatabaseError):
    """The database is damaged or unreadable (e.g. ``database disk image is malformed``)."""


class StoreReadOnlyError(StoreDatabaseError):
    """A write was refused because the database (file or folder) is read-only."""


class StoreLockedError(StoreDatabaseError):
    """The database stayed locked by another writer longer than the store waits."""


class StoreConflictError(StoreDatabaseError):
    """A write broke a constraint of the database (a duplicate key, a missing parent row)."""
