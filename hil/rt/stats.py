"""Bounded-memory timing statistics for long runs: a log-binned histogram (percentiles to ~1 %
of the value, any run length, fixed memory) and a fixed-size ring of recent values.

An eight-hour run at 200 Hz is 5.8 M ticks; keeping every lateness in a list grows without
bound. :class:`Histogram` keeps counts in ``BINS_PER_DECADE`` log-spaced bins from ``lo`` to
``hi`` (values below ``lo`` count in the first bin, above ``hi`` in the last) plus the exact
minimum, maximum, count and sum; :meth:`Histogram.percentile` interpolates inside a bin, so the
error is at most one bin width (~1.2 % at 200 bins per decade).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

BINS_PER_DECADE = 200
_log10 = math.log10  #: (a module name: Histogram.add runs several times a tick)


class Histogram:
    """Counts of positive values [s] in log bins (see the module docstring). O(1) per value."""

    __slots__ = ("_counts", "_k", "_last", "_lo", "_log_lo", "count", "max", "min", "total")

    def __init__(self, lo: float = 1e-7, hi: float = 10.0) -> None:
        self._lo = lo
        self._log_lo = math.log10(lo)
        self._k = BINS_PER_DECADE
        n = math.ceil((math.log10(hi) - self._log_lo) * self._k) + 1
        self._counts = [0] * n
        self._last = n - 1  #: the last bin (values above ``hi``)
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float) -> None:
        if x > self._lo:  # the bin of x (several every tick: the fewest steps first)
            i = int((_log10(x) - self._log_lo) * self._k) + 1
            if i > self._last:
                i = self._last
        elif x <= self._lo:
            i = 0
        else:  # NaN: not a time
            return
        self._counts[i] += 1
        self.count += 1
        self.total += x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def extend(self, xs: Iterable[float]) -> None:
        for x in xs:
            self.add(x)

    def _edge(self, i: int) -> float:
        return 10.0 ** (self._log_lo + (i - 1) / self._k) if i > 0 else 0.0

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) [s]; NaN when empty. Exact at 0 and 100."""
        if self.count == 0:
            return math.nan
        if q <= 0.0:
            return self.min
        if q >= 100.0:
            return self.max
        rank = q / 100.0 * self.count
        acc = 0
        for i, c in enumerate(self._counts):
            if c and acc + c >= rank:
                lo = max(self._edge(i), self.min)
                hi = min(self._edge(i + 1), self.max)
                frac = (rank - acc) / c
                return lo + frac * (hi - lo)
            acc += c
        return self.max

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def summary_ms(self) -> dict[str, float]:
        """p50, p99, max and mean in milliseconds (for metrics.json and status)."""
        return {"p50_ms": self.percentile(50) * 1e3, "p99_ms": self.percentile(99) * 1e3,
                "max_ms": (self.max if self.count else math.nan) * 1e3,
                "mean_ms": self.mean * 1e3, "count": self.count}


class Ring:
    """The newest ``size`` values (a fixed list, overwritten in place)."""

    __slots__ = ("_buf", "_i", "count")

    def __init__(self, size: int) -> None:
        self._buf = [math.nan] * size
        self._i = 0
        self.count = 0

    def add(self, x: float) -> None:
        self._buf[self._i] = x
        self._i = (self._i + 1) % len(self._buf)
        self.count += 1

    def values(self) -> list[float]:
        """The stored values, oldest first."""
        n = min(self.count, len(self._buf))
        if n < len(self._buf):
            return self._buf[:n]
        return self._buf[self._i:] + self._buf[:self._i]
