"""The dashboard's CSV export: a machine's raw rows of a time range as CSV text.

One line per record as the hub stored it (no decimation): ``x_s`` (the machine's time axis
[s]), ``seq``, ``t_mono`` and ``t_wall`` [s], the state's name, then the stored columns in
the hub's order. Numbers are written with ``repr`` (they read back bit-equal); a missing or
non-finite value is an empty field.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

#: the columns before the stored ones
LEADING_COLUMNS = ("x_s", "seq", "t_mono", "t_wall", "state")
#: the state column of a state code this version does not know
UNKNOWN_STATE = "?"


def row_range(x: Sequence[float], x0: float | None, x1: float | None) -> tuple[int, int]:
    """The rows ``i0:i1`` with ``x0 <= x <= x1`` [s] of an ascending ``x`` (all of them for
    None bounds)."""
    i0 = 0 if x0 is None else bisect.bisect_left(x, x0)
    i1 = len(x) if x1 is None else bisect.bisect_right(x, x1)
    return i0, i1


def csv_number(v: float) -> str:
    """A stored value as a CSV field: ``repr`` (exact), empty for NaN or infinity."""
    return "" if not math.isfinite(v) else repr(v)


def export_rows(x: Sequence[float], seq: Sequence[int], t_mono: Sequence[float],
                t_wall: Sequence[float], state: Sequence[int], state_names: Mapping[int, str],
                columns: Sequence[Sequence[float]], i0: int, i1: int) -> list[tuple[Any, ...]]:
    """Rows ``i0:i1`` as CSV fields: the leading columns (``state`` coded, named by
    ``state_names``) and then ``columns`` in order."""
    out = []
    for i in range(i0, i1):
        vals = [csv_number(c[i]) for c in columns]
        out.append((repr(x[i]), seq[i], repr(t_mono[i]), csv_number(t_wall[i]),
                    state_names.get(state[i], UNKNOWN_STATE), *vals))
    return out


def to_csv(stored: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """CSV text: the header (:data:`LEADING_COLUMNS`, then ``stored``) and ``rows``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow((*LEADING_COLUMNS, *stored))
    w.writerows(rows)
    return buf.getvalue()
