"""Rows to a CSV file as they come, written by a background thread (never by the caller).

The caller (a 200 Hz tick thread) only appends a tuple to a bounded deque; a daemon thread
formats and writes the rows and flushes about once a second, so a crash or SIGKILL leaves a
valid CSV up to the last flushed row and nothing is ever held in memory beyond the queue.
If the writer falls more than ``max_queue`` rows behind (a stalled disk), rows are dropped
and counted (:attr:`RowStream.dropped`) instead of blocking the caller or growing memory.
"""

from __future__ import annotations

import collections
import csv
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

log = logging.getLogger("hil.runs.rowstream")

#: default queue bound: one minute of 200 Hz rows
DEFAULT_MAX_QUEUE = 12_000
#: the writer flushes the file at least this often [s]
FLUSH_EVERY_S = 1.0


def _cell(x: object) -> str:
    return repr(float(x)) if isinstance(x, (int, float)) and not isinstance(x, bool) else str(x)


class RowStream:
    """A CSV file written row by row off the caller's thread (see the module docstring)."""

    def __init__(self, path: Path | str, header: Sequence[str],
                 max_queue: int = DEFAULT_MAX_QUEUE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(header)
        self._fh.flush()
        self._queue: collections.deque[Sequence[object]] = collections.deque()
        self._max = max_queue
        self._cond = threading.Condition()
        self._closing = False
        self.written = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="rowstream", daemon=True)
        self._thread.start()

    def append(self, row: Sequence[object]) -> None:
        """Queue one row (O(1), no I/O); dropped and counted if the queue is full."""
        q = self._queue
        if len(q) >= self._max:
            self.dropped += 1
            return
        q.append(row)
        if len(q) == 1:
            with self._cond:
                self._cond.notify()

    def _run(self) -> None:
        last_flush = time.monotonic()
        dirty = False
        while True:
            with self._cond:
                if not self._queue and not self._closing:
                    self._cond.wait(timeout=FLUSH_EVERY_S)
                closing = self._closing
            rows = []
            q = self._queue
            while q:
                rows.append(q.popleft())
            if rows:
                self._writer.writerows([_cell(x) for x in r] for r in rows)
                self.written += len(rows)
                dirty = True
            now = time.monotonic()
            if dirty and (not rows or now - last_flush >= FLUSH_EVERY_S):
                self._fh.flush()  # at least once a second, and whenever the queue runs dry
                last_flush, dirty = now, False
            if closing and not q:
                return

    def close(self) -> Path:
        """Write what is queued, flush and close; returns the path. Idempotent."""
        if self._fh.closed:
            return self.path
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join()
        self._fh.flush()
        self._fh.close()
        if self.dropped:
            log.warning("%s: %d rows dropped (the disk did not keep up)", self.path,
                        self.dropped)
        return self.path
