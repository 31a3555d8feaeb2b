"""Journals of trials in progress: the ticks so far, appended every 100 ms, so a crash loses little.

A real-time trial keeps its ticks in memory and writes them, when it completes, as one atomic
Parquet file (:mod:`asneeded.store.ticks`). While it runs, a :class:`TrialJournal` appends the
new ticks at least every ``flush_s`` (0.1 s) to ``session-<id>/.trial-<index>.journal`` in the
ticks folder, as an Arrow IPC stream: one record batch per flush, each written and flushed to
the operating system at once. A process killed mid-trial (``kill -9``) leaves the journal with
every batch written before the kill; a batch cut short by the kill is dropped when the journal is
read, so at most the last ``flush_s`` of samples is lost. (The journal is not fsynced: it
survives the death of the process, not of the machine's power.)

When the trial completes, the store writes its tick file and row and deletes the journal.
:meth:`Store.check` lists journals left behind; with ``repair=True`` each becomes a trial row of
kind ``interrupted-<kind>`` with its recovered ticks.
"""

from __future__ import annotations

import contextlib
import json
import re
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import ArrayLike

from asneeded.store.errors import StoreError
from asneeded.store.ticks import ticks_table

__all__ = ["JOURNAL_FILE", "TrialJournal", "journal_relpath", "read_journal"]

JOURNAL_FILE = re.compile(r"session-([0-9]+)/\.trial-([0-9]+)\.journal")
"""Relative path of a trial journal inside the ticks folder (groups: session id, trial index)."""

_META = b"asneeded.journal"
_CONTINUATION = b"\xff\xff\xff\xff"  # every message of an Arrow IPC stream starts with it


def journal_relpath(session_id: int, trial_index: int) -> str:
    """Path of a trial's journal relative to the ticks folder."""
    return f"session-{session_id}/.trial-{trial_index}.journal"


class TrialJournal:
    """Appends a trial's ticks to its journal; thread-safe (the tick thread appends, a writer
    thread may flush)."""

    def __init__(self, path: Path, meta: Mapping[str, Any]) -> None:
        self.path = Path(path)
        self.meta = dict(meta)
        self._lock = threading.Lock()
        self._writer: pa.ipc.RecordBatchStreamWriter | None = None
        self._sink: Any = None
        self.rows = 0
        self.closed = False

    def append(self, ticks: Mapping[str, ArrayLike]) -> None:
        """Append equal-length 1-D numeric columns (the same columns every time) and flush."""
        table = ticks_table(ticks)
        if table.num_rows == 0:
            return
        with self._lock:
            if self.closed:
                raise StoreError(f"the journal {self.path} is closed")
            try:
                if self._writer is None:
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                    self._schema = table.schema.with_metadata({_META: json.dumps(self.meta)})
                    self._sink = open(self.path, "wb")  # noqa: SIM115 - kept open across appends
                    self._writer = pa.ipc.new_stream(self._sink, self._schema)
                if table.schema.names != self._schema.names:
                    raise StoreError(
                        f"journal {self.path}: columns {table.schema.names} differ from the "
                        f"first append's {self._schema.names}"
                    )
                table = table.cast(self._schema)
                for batch in table.to_batches():
                    self._writer.write_batch(batch)
                self._sink.flush()
            except (OSError, pa.ArrowException) as exc:
                raise StoreError(f"cannot append to the journal {self.path}: {exc}") from exc
            self.rows += table.num_rows

    def close(self, remove: bool = False) -> None:
        """Close the file; ``remove`` deletes it (the trial was recorded in full)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            with contextlib.suppress(OSError, pa.ArrowException):
                if self._writer is not None:
                    self._writer.close()
                if self._sink is not None:
                    self._sink.close()
            if remove:
                with contextlib.suppress(OSError):
                    self.path.unlink(missing_ok=True)


def read_journal(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(metadata, columns) of a journal: every complete batch, a torn last batch dropped.

    Raises StoreError when the file cannot be read or is not an Arrow stream at all (a file cut
    before its first batch holds no ticks: its columns are then empty).
    """
    columns: dict[str, list[np.ndarray]] = {}
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise StoreError(f"cannot read the journal {path}: {exc}") from exc
    if data[:4] != _CONTINUATION[: len(data[:4])]:
        raise StoreError(f"the journal {path} is damaged: it is not an Arrow stream")
    try:
        reader = pa.ipc.open_stream(pa.BufferReader(data))
    except (OSError, pa.ArrowException):
        return {}, {}  # killed before the first batch was complete: nothing to recover
    raw = (reader.schema.metadata or {}).get(_META, b"{}")
    try:
        meta = json.loads(raw)
    except ValueError:
        meta = {}
    names = reader.schema.names
    for name in names:
        columns[name] = []
    while True:
        try:
            batch = reader.read_next_batch()
        except StopIteration:
            break
        except (OSError, pa.ArrowException):
            break  # the batch the kill cut short
        for name in names:
            columns[name].append(batch.column(name).to_numpy(zero_copy_only=False))
    return meta, {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in columns.items()}
