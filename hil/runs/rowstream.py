"""Rows to a CSV file as they come, written by a background thread (never by the caller).

The caller (a 200 Hz tick thread) only appends a tuple to a bounded deque; a daemon thread
formats and writes the rows and flushes about once a second, so a crash or SIGKILL leaves a
valid CSV up to the last flushed row and nothing is ever held in memory beyond the queue.
If the writer falls more than ``max_queue`` rows behind (a stalled disk), rows are dropped
and counted (:attr:`RowStream.dropped`) instead of blocking the caller or growing memory.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from hil.common.outputs import keep_whole_lines, write_failure

log = logging.getLogger("hil.runs.rowstream")

#: default queue bound: one minute of 200 Hz rows
DEFAULT_MAX_QUEUE = 12_000
#: the writer flushes the file at least this often [s]
FLUSH_EVERY_S = 1.0
#: the caller wakes the writer when this many rows are queued (one second of 200 Hz rows);
#: otherwise the writer wakes on its own every FLUSH_EVERY_S: a wake per row made the writer
#: thread take the GIL once per row, as often as the caller runs (a lockstep run: about a
#: quarter of its wall time on a loaded host)
NOTIFY_EVERY_ROWS = 200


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
        #: the caller wakes the writer when this many rows are queued (NOTIFY_EVERY_ROWS; 1:
        #: at every row into an empty queue, for a real-time loop: hil/emulator/node.py)
        self.notify_every = NOTIFY_EVERY_ROWS
        #: why the file could not be written (one line naming it; None: no failure): rows
        #: after it are counted in :attr:`dropped`, the whole rows before it are kept
        self.error: str | None = None
        self._failure: OSError | None = None
        #: called once (from the writer thread) when a write fails, with :attr:`error`
        self.on_error: Callable[[str], None] | None = None
        self._thread = threading.Thread(target=self._run, name="rowstream", daemon=True)
        self._thread.start()

    def append(self, row: Sequence[object]) -> None:
        """Queue one row (O(1), no I/O); dropped and counted if the queue is full."""
        q = self._queue
        if len(q) >= self._max:
            self.dropped += 1
            return
        q.append(row)
        if len(q) == self.notify_every:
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
            try:
                if rows and self._failure is None:
                    self._writer.writerows([_cell(x) for x in r] for r in rows)
                    self.written += len(rows)
                    dirty = True
                elif rows:  # the file cannot be written: counted, never blocking the caller
                    self.dropped += len(rows)
                now = time.monotonic()
                if dirty and (not rows or now - last_flush >= FLUSH_EVERY_S):
                    self._fh.flush()  # at least once a second, and whenever the queue runs dry
                    last_flush, dirty = now, False
            except OSError as exc:  # e.g. the disk is full
                self._failed(exc)
                dirty = False
            if closing and not q:
                return

    def _failed(self, exc: OSError) -> None:
        """A write failed: stop writing, say why (:attr:`error`, :attr:`on_error`)."""
        if self._failure is not None:
            return
        self._failure = exc
        self.error = write_failure(self.path, exc)
        log.info("%s", self.error)  # the command reports it once, in its one-line error
        if self.on_error is not None:
            self.on_error(self.error)

    def close(self) -> Path:
        """Write what is queued, flush and close; returns the path. Idempotent."""
        if self._fh.closed:
            return self.path
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join()
        try:
            if self._failure is None:
                self._fh.flush()
        except OSError as exc:
            self._failed(exc)
        with contextlib.suppress(OSError):  # a buffer that cannot be written is lost
            self._fh.close()
        if self._failure is not None:
            # rows written before the failure stay; a line cut part-way is not a row
            rows = max(0, keep_whole_lines(self.path) - 1)
            self.written = rows
            self.error = write_failure(self.path, self._failure,
                                       f"its first {rows} rows are kept there")
        if self.dropped and self._failure is None:
            log.warning("%s: %d rows dropped (the disk did not keep up)", self.path,
                        self.dropped)
        return self.path
