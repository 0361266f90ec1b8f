"""Min/max decimation per pixel column: every peak survives, nothing is invented, and an
incremental stream (the hub's way) gives exactly what one pass over all the data gives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.dashboard.decimate import bucket_of, minmax_decimate


def _points_by_bucket(x: list[float], y: list[float | None], bucket_s: float,
                      ) -> dict[int, list[float]]:
    """The non-null output values grouped by the bucket their time falls into."""
    out: dict[int, list[float]] = {}
    for xi, yi in zip(x, y, strict=True):
        if yi is not None:
            out.setdefault(bucket_of(xi, bucket_s), []).append(yi)
    return out


def test_one_spike_in_six_thousand_samples_survives_a_thousand_columns() -> None:
    x = np.arange(6000) * 0.005  # 30 s at 200 Hz
    y = np.sin(x)
    y[4321] = 7.5  # one tick
    y[1234] = -3.0
    dec = minmax_decimate(x, {"e": y}, bucket_s=30.0 / 1000)
    assert len(dec.x) <= 2 * 1000 + 2
    assert max(v for v in dec.y["e"] if v is not None) == 7.5
    assert min(v for v in dec.y["e"] if v is not None) == -3.0
    # and the spike is drawn in its own column, at its own time
    i = dec.y["e"].index(7.5)
    assert bucket_of(dec.x[i], 0.03) == bucket_of(x[4321], 0.03)


def test_sparse_data_is_passed_through_unchanged() -> None:
    x = [0.0, 1.0, 2.0, 3.0]
    dec = minmax_decimate(x, {"a": [1.0, 2.0, 3.0, 4.0]}, bucket_s=0.5)
    # one point per sample, and a null inside the empty column before each (a break)
    assert dec.x == [0.0, 0.75, 1.0, 1.75, 2.0, 2.75, 3.0]
    assert dec.y["a"] == [1.0, None, 2.0, None, 3.0, None, 4.0]
    assert (dec.first_k, dec.last_k, dec.final_k, dec.tail_points) == (0, 6, 4, 2)


def test_min_and_max_come_in_the_order_they_happened() -> None:
    dec = minmax_decimate([0.0, 0.1, 0.2, 0.3], {"up": [0, 5, 1, 2], "down": [3, -4, 9, 0]},
                          bucket_s=1.0)
    assert dec.x == [0.0, 0.3]
    assert dec.y["up"] == [0.0, 5.0]  # min (t=0) before max (t=0.1)
    assert dec.y["down"] == [-4.0, 9.0]  # min at t=0.1, max at t=0.2


def test_nulls_are_ignored_and_an_all_null_column_stays_null() -> None:
    nan = math.nan
    dec = minmax_decimate([0.0, 0.1, 1.0, 1.1], {"a": [nan, 2.0, nan, nan]}, bucket_s=1.0)
    assert dec.y["a"] == [2.0, 2.0, None, None]


def test_a_hole_in_the_data_breaks_the_line() -> None:
    x = [0.0, 0.01, 0.02, 5.0, 5.01]
    dec = minmax_decimate(x, {"a": [1, 2, 3, 4, 5]}, bucket_s=0.1)
    i = dec.y["a"].index(None)
    assert 0.02 < dec.x[i] < 5.0
    assert dec.y["a"].count(None) == 1


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="bucket_s"):
        minmax_decimate([0.0], {"a": [1.0]}, bucket_s=0.0)
    with pytest.raises(ValueError, match="non-decreasing"):
        minmax_decimate([1.0, 0.0], {"a": [1.0, 2.0]}, bucket_s=1.0)
    with pytest.raises(ValueError, match="values for"):
        minmax_decimate([0.0, 1.0], {"a": [1.0]}, bucket_s=1.0)
    assert minmax_decimate([], {"a": []}, bucket_s=1.0).x == []


finite = st.floats(-1e6, 1e6, allow_nan=False)
values = st.one_of(finite, st.just(math.nan))


@st.composite
def streams(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, float]:
    n = draw(st.integers(1, 150))
    steps = draw(st.lists(st.floats(0.0, 0.05), min_size=n, max_size=n))
    x = np.cumsum(steps) + draw(st.floats(-10.0, 10.0))
    y = np.array(draw(st.lists(values, min_size=n, max_size=n)))
    bucket_s = draw(st.floats(0.001, 0.5))
    return x, y, bucket_s


@settings(max_examples=150, deadline=None)
@given(streams())
def test_every_column_keeps_exactly_its_min_and_max(data: tuple) -> None:
    x, y, bucket_s = data
    dec = minmax_decimate(x, {"y": y}, bucket_s)
    assert all(a <= b for a, b in zip(dec.x, dec.x[1:], strict=False))
    raw: dict[int, list[float]] = {}
    for xi, yi in zip(x, y, strict=True):
        raw.setdefault(bucket_of(xi, bucket_s), []).append(yi)
    assert dec.buckets == len(raw)
    assert len(dec.x) <= 2 * len(raw) + len(raw)  # two points and at most one gap null each
    out = _points_by_bucket(dec.x, dec.y["y"], bucket_s)
    for k, vals in raw.items():
        fin = [v for v in vals if math.isfinite(v)]
        if not fin:
            assert k not in out  # nothing invented
            continue
        assert min(out[k]) == min(fin)  # the lowest dip of the column is drawn
        assert max(out[k]) == max(fin)  # and its highest peak
        assert set(out[k]) <= set(fin)  # only values that were there


@settings(max_examples=100, deadline=None)
@given(streams(), st.lists(st.integers(0, 150), max_size=6))
def test_incremental_decimation_equals_one_pass(data: tuple, cuts: list[int]) -> None:
    """The hub's protocol: re-send the last (still filling) column each time."""
    x, y, bucket_s = data
    whole = minmax_decimate(x, {"y": y}, bucket_s)
    got_x: list[float] = []
    got_y: list[float | None] = []
    next_k = final_k = None
    tail = 0
    n_seen = 0
    for cut in [*sorted(c for c in cuts if c <= len(x)), len(x)]:
        if cut <= n_seen:
            continue
        n_seen = cut
        xs = x[:cut]
        start = 0 if next_k is None else int(np.searchsorted(
            [bucket_of(v, bucket_s) for v in xs], next_k, side="left"))
        part = minmax_decimate(xs[start:], {"y": y[:cut][start:]}, bucket_s, prev_k=final_k)
        if tail:
            del got_x[-tail:]
            del got_y[-tail:]
        got_x += part.x
        got_y += part.y["y"]
        next_k, final_k, tail = part.last_k, part.final_k, part.tail_points
    assert got_x == whole.x
    assert got_y == whole.y["y"]
