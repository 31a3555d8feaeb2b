"""Patient leases: at most one process records a session of a patient at a time.

A lease is a row of the ``leases`` table (one per patient) naming its holder (``owner``: a hash of
the host name, the process id and a random token of the holding Store object), the session it is
recording and when it expires. It is taken in one write transaction (refused while another
owner's lease is live), renewed by a daemon thread of the holding Store every
:data:`LEASE_RENEW_S` and released when the session ends or the Store closes. A lease is live
until its ``expires_at`` (:data:`LEASE_TTL_S` after its last renewal); on the holder's own host it
is dead as soon as the holding process is (so a crashed run frees its patient at once, and a
process on another host frees it within :data:`LEASE_TTL_S`).

Times are the database's clock on PostgreSQL (``now()``, one clock for every host) and the
machine's UTC clock on SQLite (one machine).
"""

from __future__ import annotations

import hashlib
import os
import secrets
import socket
from datetime import datetime

from asneeded.store.errors import PatientBusyError

LEASE_RENEW_S = 2.0
"""How often a holder renews its leases (s)."""

LEASE_TTL_S = 15.0
"""How long a lease lives without renewal (s): seven missed renewals, more than a writer waits for
a lock (``database.BUSY_TIMEOUT_S``); a holder on another host that died frees its patient after
at most this long."""

_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:12]


def new_owner() -> str:
    """A fresh owner id: ``<host hash>:<pid>:<random token>`` (no host or user name in clear)."""
    return f"{_HOST}:{os.getpid()}:{secrets.token_hex(8)}"


def _pid(owner: str) -> tuple[str, int | None]:
    host, _, rest = owner.partition(":")
    pid_text = rest.partition(":")[0]
    return host, int(pid_text) if pid_text.isdigit() else None


def holder_alive(owner: str) -> bool:
    """False when the owner's process is on this host and gone (True when unknown)."""
    host, pid = _pid(owner)
    if host != _HOST or pid is None or os.name != "posix":
        return True
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def is_live(owner: str, expires_at: datetime, now: datetime) -> bool:
    """Whether a lease of ``owner`` that expires at ``expires_at`` still holds at ``now``."""
    return expires_at > now and holder_alive(owner)


def busy_error(
    code: str,
    owner: str,
    acquired_at: datetime,
    expires_at: datetime,
    session: tuple[int, datetime] | None,
) -> PatientBusyError:
    """The one-line refusal for a patient whose lease another process holds.

    ``session`` is the (id, start time) of the session it records, if one is running.
    """
    host, pid = _pid(owner)
    where = f"process {pid} on this machine" if host == _HOST else "a process on another machine"
    if session is not None:
        what = f"in session {session[0]}, live since {_utc(session[1])}, recorded by {where}"
    else:
        what = f"leased since {_utc(acquired_at)} by {where} (no session started yet)"
    return PatientBusyError(
        f"patient {code} is {what}: wait until that session ends, or stop it (if that process "
        f"is gone, the lease expires by {_utc(expires_at)} at the latest); then run again"
    )


def _utc(when: datetime) -> str:
    return f"{when:%Y-%m-%d %H:%M:%S} UTC"
