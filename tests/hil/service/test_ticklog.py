"""The tick log's join with the plant's truth (hil.service.ticklog): each tick is paired with
the truth at the sensor sample it used."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.emulator.node import TRUTH_COLUMNS
from hil.runs.join import join_run
from hil.service.ticklog import TICK_COLUMNS

P = 0.005  #: the sensor period [s]


def _truth(n: int, t0: float = 100.0) -> dict[str, np.ndarray]:
    """n truth rows, one per period: set k stamped at t0 + k*P, omega = k (to tell rows apart)."""
    cols = {c: np.zeros(n) for c in TRUTH_COLUMNS}
    cols["t"] = np.arange(n) * P
    cols["t_mono"] = t0 + np.arange(n) * P
    cols["omega"] = np.arange(n, dtype=float)
    return cols


def _ticks(starts: list[float], samples: list[float] | None) -> dict[str, np.ndarray]:
    n = len(starts)
    cols = {c: np.zeros(n) for c in TICK_COLUMNS}
    cols["t_mono"] = np.asarray(starts)
    cols["t"] = cols["t_mono"] - 100.0
    cols["state"] = np.ones(n)
    cols["omega_d"] = np.zeros(n)  # the controller ran: e_w = the paired row's omega
    if samples is None:
        del cols["sample_t_mono"]  # a tick log written before the column existed
    else:
        cols["sample_t_mono"] = np.asarray(samples)
    return cols


def _paired(ticks: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> list[float]:
    res = join_run(ticks, truth, False, 0.0, "s", "arc", "p")
    return [float(w) for w in res.columns["omega"]]


def test_a_tick_that_starts_while_the_next_set_goes_out_is_paired_with_its_own_sample() -> None:
    """Tick 2 starts 30 us after set 3's stamp but used set 2 (its SWING_STATE arrived
    40 us after set 2's stamp): it is set 2's truth, not set 3's."""
    truth = _truth(8)
    starts = [100.0 + 0.0006, 100.005 + 0.0006, 100.015 + 0.00003, 100.020 + 0.0006]
    samples = [100.0 + 0.00004, 100.005 + 0.00004, 100.010 + 0.00004, 100.020 + 0.00004]
    assert _paired(_ticks(starts, samples), truth) == [0.0, 1.0, 2.0, 4.0]
    # by the start alone, tick 2 would have been paired with set 3
    assert _paired(_ticks(starts, None), truth) == [0.0, 1.0, 3.0, 4.0]


def test_a_sample_mapped_a_few_microseconds_before_its_stamp_is_still_its_own() -> None:
    truth = _truth(4)
    starts = [100.0006, 100.0056]
    samples = [100.0 - 4e-6, 100.005 - 4e-6]  # the two clocks' mapping: microseconds
    assert _paired(_ticks(starts, samples), truth) == [0.0, 1.0]


def test_ticks_without_a_sample_fall_back_to_their_start_and_the_next_one_looks_back() -> None:
    """A tick with no measurement (NaN sample) is paired by its start; the next tick's sample
    is older than that start and is still paired with its own row."""
    truth = _truth(6)
    starts = [100.0006, 100.0106, 100.0156]
    samples = [100.00004, math.nan, 100.01004]  # tick 1 had no measurement
    assert _paired(_ticks(starts, samples), truth) == [0.0, 2.0, 2.0]
    starts = [100.0006, 100.0156, 100.0160]
    samples = [100.00004, math.nan, 100.01004]  # the NaN tick moved past set 2's row
    assert _paired(_ticks(starts, samples), truth) == [0.0, 3.0, 2.0]


def test_ticks_after_the_plant_stopped_are_not_part_of_the_run() -> None:
    """The stop is judged by the tick's start: a stale sample keeps its old time."""
    truth = _truth(3)
    starts = [100.0006, 100.0056, 100.0106, 100.0156, 100.0206, 100.0306]
    samples = [100.00004, 100.00504, 100.01004, 100.01004, 100.01004, 100.01004]
    # the last row went out at 100.010: a tick more than 1.5 periods after it is not counted
    res = join_run(_ticks(starts, samples), truth, False, 0.0, "s", "arc", "p")
    assert [float(w) for w in res.columns["omega"]] == [0.0, 1.0, 2.0, 2.0]
    assert res.metrics["active_fraction"] == pytest.approx(1.0)


def test_start_up_ticks_in_init_are_not_part_of_the_run_but_a_run_stuck_in_init_is() -> None:
    """A real-time tick can start after the plant's first stamp but before that set is
    complete: it is still INIT, start-up, not a tick the service failed to be ACTIVE in
    (lockstep's first tick never sees it). A later INIT-free drop (SAFE) still counts."""
    truth = _truth(6)
    starts = [100.0002, 100.0006, 100.0056, 100.0106, 100.0156]
    samples = [math.nan, 100.00004, 100.00504, 100.01004, 100.01504]
    ticks = _ticks(starts, samples)
    ticks["state"][0] = 0.0  # INIT: the first set was not complete yet
    ticks["omega_d"][0] = math.nan
    ticks["state"][3] = 2.0  # SAFE later in the run: the controller did not run
    ticks["omega_d"][3] = math.nan
    res = join_run(ticks, truth, False, 0.0, "s", "arc", "p")
    assert res.metrics["active_fraction"] == pytest.approx(3 / 4)
    stuck = _ticks(starts, [math.nan] * len(starts))
    stuck["state"][:] = 0.0
    stuck["omega_d"][:] = math.nan
    res = join_run(stuck, truth, False, 0.0, "s", "arc", "p")
    assert res.metrics["active_fraction"] == 0.0


def test_a_run_that_stays_in_init_past_the_start_up_keeps_its_init_rows() -> None:
    n = 260  # more than START_UP_ROWS ticks in INIT, then ACTIVE
    truth = _truth(n + 2)
    starts = [100.0006 + k * P for k in range(n)]
    ticks = _ticks(starts, [100.00004 + k * P for k in range(n)])
    ticks["state"][:250] = 0.0
    ticks["omega_d"][:250] = math.nan
    res = join_run(ticks, truth, False, 0.0, "s", "arc", "p")
    assert res.metrics["active_fraction"] == pytest.approx(10 / n)
