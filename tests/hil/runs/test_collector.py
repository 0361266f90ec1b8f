"""The run collector processes rows in blocks: its metrics, kept rows and CSV must be those of
the rows one by one, however the rows fall into blocks (oracle: a plain loop per row)."""

from __future__ import annotations

import csv
import itertools
import math

import numpy as np
import pytest

from hil.runs import collector as col
from hil.runs.collector import RunCollector

NAMES = ("t", "omega_d", "e_w", "p1", "p2", "P_L", "u", "state",
         *(f"beta_hat_{k}" for k in range(1, 7)))


def _rows(n: int, seed: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        u = float(rng.choice([0.0, 1.0, -1.0, 5e-10, rng.uniform(-1, 1)]))
        w_d = math.nan if rng.random() < 0.1 else float(rng.normal())
        p1 = math.nan if rng.random() < 0.02 else float(rng.uniform(0, 300))
        state = float(rng.choice([0.0, 1.0, 2.0]))
        rows.append((i * 0.005, w_d, float(rng.normal(0, 1e-3)), p1,
                     float(rng.uniform(0, 300)), float(rng.normal(0, 50)), u, state,
                     *(float(b) for b in rng.normal(size=6))))
    return rows


def _oracle(rows: list[tuple[float, ...]], active_only: bool) -> dict[str, object]:
    """The metrics row by row, written the plain way."""
    act = [r for r in rows if not active_only or r[1] == r[1]]
    e = [r[2] for r in act]
    u = [r[6] for r in act]
    signs = [1 if x > 0 else -1 for x in u if abs(x) > 1e-9]
    states = [r[7] for r in rows]
    return {
        "rms_e_w": math.sqrt(sum(x * x for x in e) / len(e)),
        "max_abs_e_w": max(abs(x) for x in e),
        "max_p1": max(r[3] for r in act if r[3] == r[3]),
        "min_p1": min(r[3] for r in act if r[3] == r[3]),
        "max_p2": max(r[4] for r in act), "min_p2": min(r[4] for r in act),
        "max_abs_P_L": max(abs(r[5]) for r in act),
        "spool_saturated_fraction": sum(abs(x) >= 1 - 1e-9 for x in u) / len(u),
        "spool_sign_changes": sum(a != b for a, b in itertools.pairwise(signs)),
        "beta_hat_final": list(act[-1][8:]),
        "safe": sum(b == 2.0 and a == 1.0 for a, b in itertools.pairwise(states)),
        "active": len(act),
    }


@pytest.mark.parametrize("block", [1, 7, 512])
@pytest.mark.parametrize("active_only", [False, True])
def test_block_metrics_equal_row_by_row(monkeypatch, tmp_path, block, active_only) -> None:
    monkeypatch.setattr(col, "BLOCK_ROWS", block)
    rows = _rows(1500, seed=block)
    out = RunCollector(NAMES, tmp_path / "ts.csv", max_rows=400, active_only=active_only)
    for r in rows:
        out.add(r)
    assert out.rows == len(rows)
    out.close()
    got = out.metrics.as_dict(0.25)
    want = _oracle(rows, active_only)
    for key in ("rms_e_w", "max_abs_e_w", "max_p1", "min_p1", "max_p2", "min_p2", "max_abs_P_L",
                "spool_saturated_fraction", "spool_sign_changes", "beta_hat_final"):
        assert got[key] == want[key], key
    assert got["relief_open_s"] == 0.25
    assert out.safe_episodes == want["safe"]
    assert out.metrics.active == want["active"]
    # the CSV holds every row, NaN as an empty field
    with open(tmp_path / "ts.csv", newline="") as fh:
        lines = list(csv.reader(fh))
    assert tuple(lines[0]) == NAMES and len(lines) == len(rows) + 1
    assert lines[1 + 3] == ["" if x != x else repr(x) for x in rows[3]]


@pytest.mark.parametrize("sizes", [(1500,), (1, 700, 13, 786), (600, 1, 899)])
def test_add_rows_equals_add_row_by_row(tmp_path, sizes) -> None:
    """Blocks of rows (the compiled batch loop's) give the rows' own metrics, CSV and kept
    rows, mixed with single rows too."""
    rows = _rows(sum(sizes), seed=len(sizes))
    one = RunCollector(NAMES, tmp_path / "a.csv", max_rows=300)
    many = RunCollector(NAMES, tmp_path / "b.csv", max_rows=300)
    for r in rows:
        one.add(r)
    at = 0
    for i, n in enumerate(sizes):
        if i % 2 and n == 1:
            many.add(rows[at])  # a single row between blocks
        else:
            many.add_rows(np.array(rows[at:at + n]))
        at += n
    one.close()
    many.close()
    assert many.rows == one.rows == len(rows)
    assert many.metrics.as_dict(0.0) == one.metrics.as_dict(0.0)
    assert many.safe_episodes == one.safe_episodes
    assert many.stride == one.stride
    for k, v in one.columns().items():
        np.testing.assert_array_equal(many.columns()[k], v)
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    with pytest.raises(ValueError, match="values"):
        many.add_rows(np.zeros(5))


@pytest.mark.parametrize("block", [1, 5, 512])
@pytest.mark.parametrize("max_rows", [2, 3, 10, 1000])
def test_kept_rows_are_every_stride_th(monkeypatch, block, max_rows) -> None:
    monkeypatch.setattr(col, "BLOCK_ROWS", block)
    out = RunCollector(NAMES, max_rows=max_rows)
    n = 777
    for r in _rows(n, seed=1):
        out.add(r)
    t = out.columns()["t"]
    stride = out.stride
    # every stride-th row from the first, as many as fit, nothing else
    want = np.arange(0, n, stride) * 0.005
    assert len(t) <= max_rows
    assert stride == 1 or len(t) > max_rows // 2 - 1
    np.testing.assert_array_equal(t, want[: len(t)])
    assert len(t) == len(want)


def test_nan_error_shows_in_the_maximum() -> None:
    out = RunCollector(NAMES)
    rows = _rows(10, seed=2)
    bad = list(rows[4])
    bad[2] = math.nan
    rows[4] = tuple(bad)
    for r in rows:
        out.add(r)
    m = out.metrics.as_dict(0.0)
    assert math.isnan(m["rms_e_w"]) and math.isnan(m["max_abs_e_w"])


def test_bad_rows_and_max_rows_are_refused() -> None:
    with pytest.raises(ValueError, match="max_rows"):
        RunCollector(NAMES, max_rows=1)
    out = RunCollector(NAMES)
    out.add((1.0, 2.0))
    with pytest.raises(ValueError, match="values"):
        out.close()


def test_abort_removes_the_partial_csv(tmp_path) -> None:
    out = RunCollector(NAMES, tmp_path / "ts.csv")
    for r in _rows(1200, seed=3):
        out.add(r)
    out.abort()
    assert list(tmp_path.iterdir()) == []
