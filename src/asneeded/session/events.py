"""Supervisor events into the store: one way of recording them for every session kind."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from asneeded.session.supervisor import SupervisorEvent

__all__ = ["record_supervisor_events"]


def record_supervisor_events(
    store: Any,
    session_id: int,
    events: Iterable[SupervisorEvent],
    trial_index: int | Callable[[float], int | None] | None,
) -> None:
    """Store each event (kind and cause in lower/upper-case names, the operator's message) with
    the trial it belongs to: a fixed index, or ``trial_index(time_s)``."""
    for e in events:
        index = trial_index(e.time_s) if callable(trial_index) else trial_index
        store.record_event(
            session_id,
            e.time_s,
            e.kind.name.lower(),
            e.cause.name,
            {"message": e.message},
            trial_index=index,
        )
