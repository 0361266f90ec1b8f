"""Min/max decimation per pixel column: 200 Hz in, a few points per screen column out.

The time axis is cut into buckets of ``bucket_s`` seconds (one bucket = one pixel column of
the chart: ``bucket_s = window_s / plot_width_px``). Bucket ``k`` holds the samples with
``floor(x / bucket_s) == k``. Each bucket becomes

- one point when it holds one sample (the sample itself: no loss at low density);
- two points otherwise, at the times of its first and last sample, carrying for every series
  the bucket's minimum and maximum **in the order they occurred**. The line drawn through them
  spans exactly the range of the samples in that column, so no peak is hidden;
- one all-null point before it when the bucket before it is empty (a gap in the data: the
  chart breaks the line instead of drawing a straight segment across missing records).

Non-finite values (NaN, a JSON null) are ignored inside a bucket; a bucket whose values are
all non-finite gives null for that series. Buckets are aligned on absolute multiples of
``bucket_s``, so a stream can be decimated incrementally: :func:`minmax_decimate` reports the
last (still filling) bucket, and the next call starts again at that bucket and replaces its
points (``tail_points``), which gives exactly what one call over all the data would give.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np


def bucket_of(x: float, bucket_s: float) -> int:
    """The index of the bucket (pixel column) that holds time ``x`` [s]."""
    return math.floor(x / bucket_s)


@dataclass
class Decimated:
    """The points of some buckets, ready for a chart (``None`` is a null point)."""

    x: list[float] = field(default_factory=list)  #: point times [s], non-decreasing
    y: dict[str, list[float | None]] = field(default_factory=dict)  #: per series
    buckets: int = 0  #: buckets with at least one sample
    first_k: int | None = None  #: index of the first bucket with samples
    last_k: int | None = None  #: index of the last bucket with samples (maybe still filling)
    final_k: int | None = None  #: the last bucket before ``last_k`` (or the ``prev_k`` given)
    tail_points: int = 0  #: points that belong to bucket ``last_k`` (its gap null included)


def _finite_float(a: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(v) else v for v in a.tolist()]


def minmax_decimate(x: Sequence[float] | np.ndarray,
                    ys: Mapping[str, Sequence[float] | np.ndarray],
                    bucket_s: float, *, prev_k: int | None = None) -> Decimated:
    """Decimate the samples ``(x, ys)`` to min/max points per bucket (see module doc).

    ``x``: sample times [s], non-decreasing; ``ys``: series name -> values (same length as
    ``x``, any unit; NaN for missing); ``bucket_s``: bucket width [s], > 0; ``prev_k``: the
    bucket index of the point emitted before these samples (a gap null is inserted when the
    first bucket here does not follow it directly).
    """
    if not bucket_s > 0 or not math.isfinite(bucket_s):
        raise ValueError(f"bucket_s must be a positive finite number, got {bucket_s!r}")
    xa = np.asarray(x, dtype=float)
    n = xa.size
    out = Decimated(y={name: [] for name in ys}, final_k=prev_k)
    if n == 0:
        return out
    if np.any(np.diff(xa) < 0):
        raise ValueError("x must be non-decreasing")
    ks = np.floor(xa / bucket_s).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    ends = np.r_[starts[1:], n]
    bk = ks[starts]
    nb = starts.size
    counts = np.where(ends - starts > 1, 2, 1)
    before = np.r_[prev_k if prev_k is not None else bk[0] - 1, bk[:-1]]
    gap = (bk > before + 1).astype(np.int64)
    # position of each bucket's first point in the output (after its gap null, if any)
    first_pos = np.cumsum(gap + counts) - counts
    total = int(first_pos[-1] + counts[-1])
    two = counts == 2

    xo = np.full(total, np.nan)
    xo[first_pos] = xa[starts]
    xo[first_pos[two] + 1] = xa[ends[two] - 1]
    gap_pos = first_pos[gap == 1] - 1
    xo[gap_pos] = (bk[gap == 1] - 0.5) * bucket_s  # inside the empty bucket before
    out.x = xo.tolist()

    pos = np.arange(n)
    for name, values in ys.items():
        ya = np.asarray(values, dtype=float)
        if ya.shape != xa.shape:
            raise ValueError(f"series {name!r} has {ya.size} values for {n} times")
        fin = np.isfinite(ya)
        lo = np.minimum.reduceat(np.where(fin, ya, np.inf), starts)
        hi = np.maximum.reduceat(np.where(fin, ya, -np.inf), starts)
        bucket_idx = np.repeat(np.arange(nb), ends - starts)
        at_lo = fin & (ya == lo[bucket_idx])
        at_hi = fin & (ya == hi[bucket_idx])
        i_lo = np.minimum.reduceat(np.where(at_lo, pos, n), starts)
        i_hi = np.minimum.reduceat(np.where(at_hi, pos, n), starts)
        lo_first = i_lo <= i_hi
        first = np.where(lo_first, lo, hi)
        second = np.where(lo_first, hi, lo)
        empty = ~np.isfinite(lo)  # no finite value in the bucket
        first[empty] = np.nan
        second[empty] = np.nan
        single = ~two
        first[single] = np.where(fin[starts[single]], ya[starts[single]], np.nan)
        yo = np.full(total, np.nan)
        yo[first_pos] = first
        yo[first_pos[two] + 1] = second[two]
        out.y[name] = _finite_float(yo)

    out.buckets = nb
    out.first_k = int(bk[0])
    out.last_k = int(bk[-1])
    out.final_k = int(bk[-2]) if nb > 1 else prev_k
    out.tail_points = int(counts[-1] + gap[-1])
    return out
