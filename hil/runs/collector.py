"""A run's rows, in bounded memory: exact metrics over every row, the full-resolution
``timeseries.csv`` streamed to disk, and columns in memory for plots and callers.

The columns keep every row up to ``max_rows`` (default 20 000: 100 s at 200 Hz, 5 MB for 32
columns, and what the PNG figures can show anyway); past that the kept rows are thinned to
every 2nd, then every 4th, ... so memory stays at ``max_rows`` rows whatever the run length
(an eight-hour run is 5.8 M rows). The metrics (:class:`Metrics`) are accumulated row by row
over *all* rows, so they are exact; the CSV, when asked for, holds all rows too (written as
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

#: rows kept in memory before thinning starts (measured: plotting 100 000 rows took ~190 MB)
DEFAULT_MAX_ROWS = 20_000

NAN = math.nan


class Metrics:
    """Streaming accumulators of the run metrics (see the module docstring)."""

    def __init__(self) -> None:
        self.rows = 0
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

    def add(self, e_w: float, p1: float, p2: float, P_L: float, u: float,
            beta: Sequence[float]) -> None:
        self.active += 1
        self._sq += e_w * e_w
        a = abs(e_w)
        if not a <= self.max_abs_e_w:
            self.max_abs_e_w = a
        self.max_p1, self.min_p1 = max(self.max_p1, p1), min(self.min_p1, p1)
        self.max_p2, self.min_p2 = max(self.max_p2, p2), min(self.min_p2, p2)
        ap = abs(P_L)
        if not ap <= self.max_abs_P_L:
            self.max_abs_P_L = ap
        if abs(u) >= 1.0 - 1e-9:
            self._saturated += 1
        if abs(u) > 1e-9:
            s = 1.0 if u > 0 else -1.0
            if self._sign and s != self._sign:
                self.sign_changes += 1
            self._sign = s
        self.beta_final = [None if math.isnan(b) else float(b) for b in beta]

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
    """Collects rows of ``names`` (see the module docstring)."""

    def __init__(self, names: Sequence[str], csv_path: Path | None = None,
                 max_rows: int = DEFAULT_MAX_ROWS, active_only: bool = False) -> None:
        self.names = tuple(names)
        self._col = {n: i for i, n in enumerate(self.names)}
        self.max_rows = max_rows
        self.active_only = active_only
        self.metrics = Metrics()
        self._buf = np.empty((min(1024, max_rows), len(self.names)))
        self._n = 0  #: rows kept
        self._stride = 1  #: every stride-th row is kept
        self.rows = 0  #: rows seen
        self.csv_path = Path(csv_path) if csv_path is not None else None
        self._fh: IO[str] | None = None
        self._tmp: str | None = None
        self._writer = None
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
        self.safe_episodes = 0  #: ACTIVE (1) -> SAFE (2) transitions among the rows
        self._beta = tuple(c[f"beta_hat_{k}"] for k in range(1, 7))

    def add(self, row: Sequence[float]) -> None:
        """One row in ``names`` order."""
        self.rows += 1
        if self._state is not None:
            st = row[self._state]
            if st == 2.0 and self._last_state == 1.0:
                self.safe_episodes += 1
            self._last_state = st
        ie, i1, i2, ipl, iu, iwd = self._i
        if not self.active_only or row[iwd] == row[iwd]:  # omega_d finite: the controller ran
            self.metrics.add(row[ie], row[i1], row[i2], row[ipl], row[iu],
                             [row[i] for i in self._beta])
        if self._writer is not None:
            self._writer.writerow(["" if x != x else repr(float(x)) for x in row])
        if (self.rows - 1) % self._stride:
            return
        if self._n == self._buf.shape[0]:
            if self._n < self.max_rows:  # grow up to max_rows
                grown = np.empty((min(2 * self._n, self.max_rows), len(self.names)))
                grown[: self._n] = self._buf
                self._buf = grown
            else:  # thin: keep every other kept row, and from now on every 2x stride-th
                half = self._buf[::2].copy()
                self._n = half.shape[0]
                self._buf[: self._n] = half
                self._stride *= 2
                if (self.rows - 1) % self._stride:
                    return
        self._buf[self._n] = row
        self._n += 1

    def columns(self) -> dict[str, np.ndarray]:
        """The kept rows as columns (every row of a short run; thinned for a long one)."""
        arr = self._buf[: self._n]
        return {name: arr[:, k].copy() for k, name in enumerate(self.names)}

    @property
    def stride(self) -> int:
        """1: the columns hold every row; n: every n-th."""
        return self._stride

    def close(self) -> Path | None:
        """Finish the CSV (flush, sync, rename into place); returns its path."""
        if self._fh is None:
            return self.csv_path
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        self._fh = None
        assert self._tmp is not None and self.csv_path is not None
        os.replace(self._tmp, self.csv_path)
        return self.csv_path

    def abort(self) -> None:
        """Drop the unfinished CSV."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)  # type: ignore[arg-type]
