"""A run's rows, in bounded memory: exact metrics over every row, the full-resolution
``timeseries.csv`` streamed to disk, and columns in memory for plots and callers.

The columns keep every row up to ``max_rows`` (default 20 000: 100 s at 200 Hz, 5 MB for 32
columns, and what the PNG figures can show anyway); past that the kept rows are thinned to
every 2nd, then every 4th, ... so memory stays at ``max_rows`` rows whatever the run length
(an eight-hour run is 5.8 M rows). The metrics (:class:`Metrics`) are accumulated block by
block over *all* rows, so they are exact; the CSV, when asked for, holds all rows too (written as
they come to a temporary name, renamed into place by :meth:`RunCollector.close`).

Metrics (units: rad/s, bar, s, fraction): RMS and max |e_w|, max/min p1 and p2, max |P_L|,
the fraction of rows with the spool command saturated (|u| = 1), the number of sign changes
of u (ignoring |u| <= 1e-9), the final beta_hat. With ``active`` given, only rows where
``omega_d`` is finite (the controller ran) count, and ``active_fraction`` says how many.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from hil.common.outputs import keep_whole_lines, write_failure

#: rows kept in memory before thinning starts (measured: plotting 100 000 rows took ~190 MB)
DEFAULT_MAX_ROWS = 20_000

NAN = math.nan

#: rows queued before they are processed as one block (a block of 32 columns is 128 kB)
BLOCK_ROWS = 512


def _max_abs(prev: float, x: np.ndarray, first: bool) -> float:
    """Running max of |x|: NaN once a NaN was seen (``first``: no rows before)."""
    m = float(np.max(np.abs(x)))
    if first:
        return m
    return m if m != m or prev != prev else max(prev, m)


def _fmax(x: np.ndarray) -> float:
    """Max ignoring NaN (NaN only if all are)."""
    return float(np.fmax.reduce(x))


def _fmin(x: np.ndarray) -> float:
    """Min ignoring NaN (NaN only if all are)."""
    return float(np.fmin.reduce(x))


class Metrics:
    """Streaming accumulators of the run metrics (see the module docstring).

    Rows arrive in blocks (:meth:`add_block`, columns as arrays: numpy does the per-row
    work). The result does not depend on how the rows were cut into blocks (the sum of
    squares behind the RMS is summed left to right, as row by row).
    """

    def __init__(self) -> None:
        self.active = 0
        self._sq = 0.0
        self.max_abs_e_w = NAN
        self.max_p1 = self.max_p2 = -math.inf
        self.min_p1 = self.min_p2 = math.inf
        self.max_abs_P_L = NAN
        self._saturated = 0
        self._sign = 0.0
        self.sign_changes = 0
        self.beta_final: list[float | None] = [None] * 6

    def add_block(self, e_w: np.ndarray, p1: np.ndarray, p2: np.ndarray, P_L: np.ndarray,
                  u: np.ndarray, beta_last: Sequence[float]) -> None:
        """Rows as columns: e_w [rad/s], p1, p2, P_L [bar], spool command u [-1, 1];
        ``beta_last``: the last row's beta_hat. A NaN e_w or P_L makes its maximum NaN (a
        broken run shows as broken); NaN pressures are ignored in the extremes; |u| <= 1e-9
        carries no sign."""
        n = int(e_w.shape[0])
        if n == 0:
            return
        first = self.active == 0
        self.active += n
        sq = np.empty(n + 1)
        sq[0] = self._sq
        np.multiply(e_w, e_w, out=sq[1:])
        self._sq = float(np.cumsum(sq)[-1])  # left to right, as row by row: the same bits
        self.max_abs_e_w = _max_abs(self.max_abs_e_w, e_w, first)
        self.max_abs_P_L = _max_abs(self.max_abs_P_L, P_L, first)
        self.max_p1 = max(self.max_p1, _fmax(p1))
        self.min_p1 = min(self.min_p1, _fmin(p1))
        self.max_p2 = max(self.max_p2, _fmax(p2))
        self.min_p2 = min(self.min_p2, _fmin(p2))
        au = np.abs(u)
        self._saturated += int(np.count_nonzero(au >= 1.0 - 1e-9))
        signs = np.sign(u[au > 1e-9])
        if signs.size:
            self.sign_changes += int(np.count_nonzero(signs[1:] != signs[:-1]))
            if self._sign and signs[0] != self._sign:
                self.sign_changes += 1
            self._sign = float(signs[-1])
        self.beta_final = [None if math.isnan(b) else float(b) for b in beta_last]

    def as_dict(self, relief_open_s: float) -> dict[str, object]:
        if self.active == 0:  # the controller never ran (e.g. inputs never arrived)
            keys = ("rms_e_w", "max_abs_e_w", "max_p1", "max_p2", "min_p1", "min_p2",
                    "max_abs_P_L", "spool_saturated_fraction")
            return {**dict.fromkeys(keys, NAN), "relief_open_s": float(relief_open_s),
                    "spool_sign_changes": 0, "beta_hat_final": [None] * 6}
        n = self.active
        return {
            "rms_e_w": math.sqrt(self._sq / n),
            "max_abs_e_w": self.max_abs_e_w,
            "max_p1": self.max_p1, "max_p2": self.max_p2,
            "min_p1": self.min_p1, "min_p2": self.min_p2,
            "max_abs_P_L": self.max_abs_P_L,
            "relief_open_s": float(relief_open_s),
            "spool_saturated_fraction": self._saturated / n,
            "spool_sign_changes": self.sign_changes,
            "beta_hat_final": list(self.beta_final),
        }


class RunCollector:
    """Collects rows of ``names`` (see the module docstring).

    :meth:`add` only queues the row; every :data:`BLOCK_ROWS` rows (and before anything is
    read: :attr:`metrics`, :attr:`rows`, :meth:`columns`, :meth:`close`) the queued rows are
    processed as one array (metrics, CSV, kept rows): per row that costs a list append instead
    of ~30 us of Python per row (the batch loop's largest cost; docs/tuning.md §4).
    """

    def __init__(self, names: Sequence[str], csv_path: Path | None = None,
                 max_rows: int = DEFAULT_MAX_ROWS, active_only: bool = False) -> None:
        if max_rows < 2:
            raise ValueError(f"max_rows must be >= 2, got {max_rows}")
        self.names = tuple(names)
        self._col = {n: i for i, n in enumerate(self.names)}
        self.max_rows = max_rows
        self.active_only = active_only
        self._metrics = Metrics()
        self._buf = np.empty((min(1024, max_rows), len(self.names)))
        self._n = 0  #: rows kept
        self._stride = 1  #: every stride-th row is kept
        self._rows = 0  #: rows processed
        self._queue: list[Sequence[float]] = []
        self.csv_path = Path(csv_path) if csv_path is not None else None
        self._fh: IO[str] | None = None
        self._tmp: str | None = None
        self._writer = None
        #: why the CSV could not be written (one line naming it; None: no failure). The run's
        #: metrics and kept columns go on; the CSV keeps the whole rows written before.
        self.error: str | None = None
        self._failure: OSError | None = None
        if self.csv_path is not None:
            self.csv_path.parent.mkdir(parents=True, exist_ok=True)
            fd, self._tmp = tempfile.mkstemp(prefix=f".{self.csv_path.name}.", suffix=".part",
                                             dir=self.csv_path.parent)
            self._fh = os.fdopen(fd, "w", newline="")
            self._writer = csv.writer(self._fh)
            self._writer.writerow(self.names)
        c = self._col
        self._i = (c["e_w"], c["p1"], c["p2"], c["P_L"], c["u"], c["omega_d"])
        self._state = c.get("state")
        self._last_state = NAN
        self._safe_episodes = 0
        self._beta = [c[f"beta_hat_{k}"] for k in range(1, 7)]

    def add(self, row: Sequence[float]) -> None:
        """One row in ``names`` order (queued; processed in blocks)."""
        q = self._queue
        q.append(row)
        if len(q) >= BLOCK_ROWS:
            self._flush()

    @property
    def rows(self) -> int:
        """Rows seen."""
        return self._rows + len(self._queue)

    @property
    def metrics(self) -> Metrics:
        """The metrics over every row added so far."""
        self._flush()
        return self._metrics

    @property
    def safe_episodes(self) -> int:
        """ACTIVE (1) -> SAFE (2) transitions among the rows (with a ``state`` column)."""
        self._flush()
        return self._safe_episodes

    def add_rows(self, block: np.ndarray) -> None:
        """Many rows at once, an array of shape ``(n, len(names))`` (what the compiled batch
        loop gives); the same processing as :meth:`add` row by row."""
        self._flush()
        block = np.asarray(block, dtype=float)
        for i in range(0, block.shape[0], BLOCK_ROWS):  # _process checks the shape
            self._process(block[i:i + BLOCK_ROWS])

    def _flush(self) -> None:
        """Process the queued rows as one block."""
        q = self._queue
        if not q:
            return
        self._queue = []
        self._process(np.array(q, dtype=float))

    def _process(self, block: np.ndarray) -> None:
        """Metrics, CSV and kept rows of one block of rows."""
        if block.ndim != 2 or block.shape[1] != len(self.names):
            raise ValueError(f"rows must have {len(self.names)} values ({', '.join(self.names)})")
        if self._state is not None:
            st = block[:, self._state]
            prev = np.empty_like(st)
            prev[0] = self._last_state
            prev[1:] = st[:-1]
            self._safe_episodes += int(np.count_nonzero((st == 2.0) & (prev == 1.0)))
            self._last_state = float(st[-1])
        ie, i1, i2, ipl, iu, iwd = self._i
        act = block
        if self.active_only:  # omega_d finite: the controller ran
            w_d = block[:, iwd]
            act = block[w_d == w_d]
        if act.shape[0]:
            self._metrics.add_block(act[:, ie], act[:, i1], act[:, i2], act[:, ipl],
                                    act[:, iu], act[-1, self._beta].tolist())
        if self._writer is not None:
            try:
                self._writer.writerows(["" if x != x else repr(x) for x in r]
                                       for r in block.tolist())
            except OSError as exc:
                self._write_failed(exc)
        self._keep(block)
        self._rows += block.shape[0]

    def _keep(self, block: np.ndarray) -> None:
        """Keep every stride-th row (by its index in the run), thinning when full."""
        n = block.shape[0]
        i = 0
        while True:
            i += (-(self._rows + i)) % self._stride  # next row to keep
            if i >= n:
                return
            if self._n == self._buf.shape[0]:
                if self._n < self.max_rows:  # grow up to max_rows
                    grown = np.empty((min(2 * self._n, self.max_rows), len(self.names)))
                    grown[: self._n] = self._buf[: self._n]
                    self._buf = grown
                else:  # thin: keep every other kept row, and from now on every 2x stride-th
                    half = self._buf[::2].copy()
                    self._n = half.shape[0]
                    self._buf[: self._n] = half
                    self._stride *= 2
                continue
            room = self._buf.shape[0] - self._n
            take = block[i::self._stride][:room]
            self._buf[self._n : self._n + take.shape[0]] = take
            self._n += take.shape[0]
            i += take.shape[0] * self._stride

    def columns(self) -> dict[str, np.ndarray]:
        """The kept rows as columns (every row of a short run; thinned for a long one)."""
        self._flush()
        arr = self._buf[: self._n]
        return {name: arr[:, k].copy() for k, name in enumerate(self.names)}

    @property
    def stride(self) -> int:
        """1: the columns hold every row; n: every n-th."""
        self._flush()
        return self._stride

    def _write_failed(self, exc: OSError) -> None:
        """The CSV cannot be written (e.g. the disk is full): stop writing it, say why
        (:attr:`error`); :meth:`close` keeps the whole rows that reached it."""
        if self._failure is None:
            self._failure = exc
            self.error = write_failure(self.csv_path, exc)
        self._writer = None
        if self._fh is not None:
            with contextlib.suppress(OSError):  # its buffer cannot be written either
                self._fh.close()
            self._fh = None

    def close(self) -> Path | None:
        """Process what is queued, finish the CSV (flush, sync, rename into place); returns
        its path. After a failed write (:attr:`error`) the file keeps the whole rows that
        were written, renamed into place all the same: recorded data is never dropped."""
        self._flush()
        if self._fh is not None:
            try:
                self._fh.flush()
                os.fsync(self._fh.fileno())
                self._fh.close()
                self._fh = None
            except OSError as exc:
                self._write_failed(exc)
        elif self._failure is None or self._tmp is None:
            return self.csv_path
        assert self._tmp is not None and self.csv_path is not None
        if self._failure is not None:
            lines = keep_whole_lines(self._tmp)
            if lines == 0:  # not even the header: no file rather than an empty one
                self.error = write_failure(self.csv_path, self._failure, "nothing of it is kept")
                with contextlib.suppress(OSError):
                    os.unlink(self._tmp)
                self._tmp = None
                return None
            self.error = write_failure(self.csv_path, self._failure,
                                       f"its first {lines - 1} rows are kept there")
        os.replace(self._tmp, self.csv_path)
        self._tmp = None
        return self.csv_path

    def abort(self) -> None:
        """Drop the unfinished CSV."""
        self._queue = []
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)  # type: ignore[arg-type]
