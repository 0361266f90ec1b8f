"""hil.bench.hostsplit: a run's ticks split by the host's steal, on synthetic readings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.bench.hostsplit import quiet_mask, spearman, split_ticks

DT = 0.005


def _readings(stolen_ms_per_interval: list[list[float]], t0: float = 100.0,
              step: float = 0.2) -> list[tuple[float, list[float]]]:
    """Cumulative per-CPU steal readings every ``step`` s from per-interval steal."""
    cum = np.zeros(len(stolen_ms_per_interval[0]))
    out = [(t0, list(cum + 1000.0))]  # steal since boot does not start at 0
    for k, per_cpu in enumerate(stolen_ms_per_interval):
        cum = cum + np.asarray(per_cpu)
        out.append((t0 + (k + 1) * step, list(cum + 1000.0)))
    return out


def test_a_stolen_interval_and_its_neighbours_are_not_quiet() -> None:
    # 6 intervals of 0.2 s; CPU 1 loses 20 ms in interval 3 only
    r = _readings([[0, 0], [0, 0], [0, 0], [0, 20], [0, 0], [0, 0]])
    t = 100.0 + 0.1 + 0.2 * np.arange(6)  # one tick in the middle of each interval
    assert quiet_mask(t, r).tolist() == [True, True, False, False, False, True]
    assert quiet_mask(t, r, guard=0).tolist() == [True, True, True, False, True, True]
    # below the threshold (one 10 ms timer tick is the least the kernel counts)
    assert quiet_mask(t, r, stolen_ms=30.0).all()


def test_ticks_outside_the_readings_are_not_known() -> None:
    r = _readings([[0], [0]])
    t = np.array([99.9, 100.1, 100.3, 100.5, math.nan])
    assert quiet_mask(t, r).tolist() == [False, True, True, False, False]
    assert not quiet_mask(t, []).any()  # no readings (not Linux, no steal accounting)
    assert not quiet_mask(t, [(100.0, []), (100.2, [])]).any()


def test_split_counts_late_ticks_on_each_side() -> None:
    r = _readings([[0, 0]] * 3 + [[30, 0]] + [[0, 0]] * 6)  # 10 intervals, interval 3 stolen
    t = 100.0 + DT * np.arange(400)  # 2 s of ticks
    lateness = np.full(400, 20e-6)
    lateness[150] = 6e-3  # more than a period late in interval 3 (stolen)
    lateness[300] = 5.5e-3  # more than a period late in interval 7 (quiet)
    lateness[350] = 1e-3  # late but still inside its period (quiet): not late
    s = split_ticks({"t_mono": t, "lateness_s": lateness}, r, DT)
    assert s["stolen_late_ticks"] == 1 and s["quiet_late_ticks"] == 1
    # intervals 2-4 are not quiet (a tick on an interval edge may fall either side)
    assert s["quiet_fraction"] == pytest.approx(1.0 - 120 / 400, abs=1.5 / 400)
    assert s["quiet_lateness_max_ms"] == pytest.approx(5.5)
    assert s["quiet_lateness_p99_ms"] < 0.03  # the quiet ticks' p99: not the stolen 6 ms


def test_split_without_quiet_ticks_is_nan() -> None:
    t = 100.0 + DT * np.arange(10)
    s = split_ticks({"t_mono": t, "lateness_s": np.zeros(10)}, [], DT)
    assert s["quiet_fraction"] == 0.0 and s["quiet_late_ticks"] == 0
    assert math.isnan(s["quiet_lateness_p99_ms"])


def test_spearman() -> None:
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3, 4], [1, 8, 27, 64]) == pytest.approx(1.0)  # ranks, not values
    # ties get their mean rank: equals the Pearson correlation of [1, 2.5, 2.5, 4] and y
    assert spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(
        float(np.corrcoef([1, 2.5, 2.5, 4], [1, 2, 3, 4])[0, 1]))
    assert math.isnan(spearman([1, 2], [1, 2]))  # too few pairs
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))  # constant
    assert spearman([1, 2, math.nan, 3], [1, 2, 5, 3]) == pytest.approx(1.0)  # NaN pair dropped


def test_safe_episodes_are_split_by_where_they_began() -> None:
    r = _readings([[0, 0]] * 3 + [[0, 40]] + [[0, 0]] * 6)  # interval 3 stolen (2-4 not quiet)
    t = 100.0 + DT * np.arange(400)
    state = np.full(400, 1.0)  # ACTIVE
    state[130:200] = 2.0  # SAFE from t = 100.65 s (interval 3: the host's)
    state[300:320] = 2.0  # SAFE from t = 101.5 s (interval 7: quiet)
    state[330:340] = 0.0  # INIT, then SAFE: not an ACTIVE -> SAFE entry
    state[340:350] = 2.0
    s = split_ticks({"t_mono": t, "lateness_s": np.zeros(400), "state": state}, r, DT)
    assert s["stolen_safe_entries"] == 1 and s["quiet_safe_entries"] == 1
    assert "quiet_safe_entries" not in split_ticks(
        {"t_mono": t, "lateness_s": np.zeros(400)}, r, DT)  # no state column: not counted


def test_ticks_after_the_plant_stopped_are_left_out() -> None:
    r = _readings([[0]] * 10)
    t = 100.0 + DT * np.arange(400)
    state = np.full(400, 1.0)
    state[390:] = 2.0  # SAFE after the plant's last frame (t = 101.9 s): by design
    lateness = np.zeros(400)
    lateness[395] = 0.02
    ticks = {"t_mono": t, "lateness_s": lateness, "state": state}
    s = split_ticks(ticks, r, DT, t_end=101.9)
    assert s["quiet_safe_entries"] == 0 and s["quiet_late_ticks"] == 0
    s = split_ticks(ticks, r, DT)
    assert s["quiet_safe_entries"] == 1 and s["quiet_late_ticks"] == 1
