"""The store: every therapy session, real or simulated, kept so that no completed trial is lost.

Patients are pseudonymous codes (``sub-0001``); sessions carry a manifest; trials carry a summary,
the controller's learned state and a tick stream (one Parquet file per trial, written atomically);
events record what happened and why. SQLite (WAL) is the embedded default, any SQLAlchemy URL
(e.g. PostgreSQL) works too::

    from asneeded.store import Store

    with Store("study.db") as store:
        code = store.new_patient(preset="mild-impairment")
        sid = store.start_session(code, {"software": "asneeded 0.1.0", "seed": 1})
        store.record_trial(sid, 0, dof="elbow", kind="training", started_s=0.0, ended_s=2.5,
                           summary={"rmse_rad": 0.04}, controller_state={"gain": 12.0},
                           ticks={"t_s": t, "angle_rad": angle})
        store.end_session(sid)

Writes are serialized per transaction (see :mod:`asneeded.store.store`); a patient is recorded by
one process at a time (``with store.lease_patient(code): ...``, taken implicitly by
``start_session``); ``Store(path, create=False)`` opens an existing store without creating
anything; ``store.check()`` verifies the database, tick files and journals.
"""

from asneeded.store.codes import CODE_PATTERN, is_valid_code
from asneeded.store.errors import (
    PatientBusyError,
    PrivacyError,
    StoreConflictError,
    StoreDamagedError,
    StoreDatabaseError,
    StoreError,
    StoreLockedError,
    StoreReadOnlyError,
)
from asneeded.store.leases import LEASE_RENEW_S, LEASE_TTL_S
from asneeded.store.payloads import IDENTIFIER_KEYS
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
from asneeded.store.schema import SCHEMA_VERSION
from asneeded.store.store import RUN_ATTRIBUTE_KEYS, Store

__all__ = [
    "CODE_PATTERN",
    "IDENTIFIER_KEYS",
    "LEASE_RENEW_S",
    "LEASE_TTL_S",
    "RUN_ATTRIBUTE_KEYS",
    "SCHEMA_VERSION",
    "CheckReport",
    "EventRecord",
    "NewEvent",
    "NewTrial",
    "PatientBusyError",
    "PatientInfo",
    "PrivacyError",
    "SessionDetail",
    "SessionInfo",
    "SessionStatus",
    "Store",
    "StoreConflictError",
    "StoreDamagedError",
    "StoreDatabaseError",
    "StoreError",
    "StoreLockedError",
    "StoreReadOnlyError",
    "StudyInfo",
    "TrialRecord",
    "VirtualTrialInfo",
    "is_valid_code",
]
