"""hil.rt.phaselock: acquisition jumps to the lock point, tracking slews; every sensor set is
used by exactly one tick from the first regular pair on, whatever the starting phase."""

from __future__ import annotations

import math
from itertools import pairwise

import pytest

from hil.rt.phaselock import PhaseLock

DT = 0.005
OFFSET = 0.0005


def lock(**kw: float) -> PhaseLock:
    return PhaseLock(DT, OFFSET, gain=0.2, max_step_s=0.0005, **kw)  # ServiceConfig defaults


def simulate(pll: PhaseLock, first_set_s: float, ticks: int = 60,
             jitter: float = 0.0) -> tuple[list[int], list[float]]:
    """Sets arrive at ``first_set_s + n DT`` (+ an alternating jitter), ticks at the lock's
    deadlines from 0; a tick uses the newest set that arrived by its deadline. Returns the set
    index each tick used (-1: none yet) and the deadlines."""
    used, deadlines = [], []
    for k in range(ticks):
        deadline = pll.phase + k * DT
        n = math.floor((deadline - first_set_s) / DT)
        while n >= 0 and first_set_s + n * DT + (jitter if n % 2 else 0.0) > deadline:
            n -= 1
        arrival = first_set_s + n * DT + (jitter if n % 2 else 0.0) if n >= 0 else None
        used.append(n)
        deadlines.append(deadline)
        pll.after_tick(deadline, arrival, deadline + 0.0002)  # a 0.2 ms tick
    return used, deadlines


@pytest.mark.parametrize("first_set_ms", [0.1 * i for i in range(1, 50)])
def test_every_set_is_used_once_from_the_lock_on_whatever_the_starting_phase(
        first_set_ms: float) -> None:
    pll = lock()
    used, deadlines = simulate(pll, first_set_ms * 1e-3)
    start = next(i for i, n in enumerate(used) if n >= 1)  # the first regular pair is seen
    steps = [b - a for a, b in pairwise(used[start:])]
    assert steps == [1] * len(steps), (first_set_ms, used[:12])  # no set skipped, none reused
    assert pll.locked and pll.acquisitions == 1
    # and the grid sits at the lock point: each tick OFFSET after its set
    for d, n in zip(deadlines[-5:], used[-5:], strict=True):
        assert d - (first_set_ms * 1e-3 + n * DT) == pytest.approx(OFFSET, abs=1e-9)


def test_slewing_from_the_start_skipped_a_set_where_the_jump_does_not() -> None:
    # the old behaviour, for contrast: a tick 3.1 ms after its set slewed across the next set
    class SlewOnly(PhaseLock):
        def after_tick(self, deadline: float, arrival: float | None, now: float) -> None:
            self.locked = True  # as if acquired already: only the tracking rule runs
            super().after_tick(deadline, arrival, now)

    slew = SlewOnly(DT, OFFSET, 0.2, 0.0005)
    slew._last_arrival = -DT - 0.0031  # a regular predecessor
    used, _ = simulate(slew, first_set_s=-0.0031)
    assert any(b - a != 1 for a, b in pairwise(used[1:]))
    used, _ = simulate(lock(), first_set_s=-0.0031)
    assert all(b - a == 1 for a, b in pairwise(used[2:]))


def test_tracking_is_bounded_per_tick_and_jitter_does_not_make_it_jump() -> None:
    # (gain 0.5: with the default 0.2 the wrapped error, at most dt/2, never reaches the bound)
    pll = PhaseLock(DT, OFFSET, gain=0.5, max_step_s=0.0005)
    simulate(pll, first_set_s=0.0021, ticks=20)
    assert pll.acquisitions == 1 and pll.locked
    last = pll._last_arrival
    assert last is not None
    # the next set on time, but a tick 2 ms late: 0.5 x 2 ms is more than the 0.5 ms bound
    before = pll.phase
    pll.after_tick(last + DT + OFFSET + 0.002, last + DT, 0.2)
    assert pll.phase == pytest.approx(before - 0.0005, abs=1e-12)
    # a set 0.4 ms late (within the 20 % band) with the tick on time: a fraction of the error
    before = pll.phase
    pll.after_tick(last + 2 * DT + OFFSET, last + 2 * DT + 0.0004, 0.2)
    assert pll.phase == pytest.approx(before + 0.5 * 0.0004, abs=1e-12)
    assert pll.locked and pll.acquisitions == 1  # tracked, not re-acquired
    jittery = lock()
    used, _ = simulate(jittery, first_set_s=0.0021, ticks=80, jitter=0.0004)
    assert used[-1] - used[20] == 59  # still one set per tick with a jittery sender
    assert jittery.acquisitions == 1


def test_an_irregular_sender_leaves_the_grid_free_and_a_new_schedule_is_acquired_again() -> None:
    pll = lock()
    for i, a in enumerate([0.001, 0.013, 0.016, 0.030]):  # 12, 3, 14 ms apart: irregular
        pll.after_tick(i * DT, a, i * DT + 0.0002)
    assert not pll.locked and pll.phase == 0.0 and pll.acquisitions == 0
    pll.after_tick(4 * DT, 0.035, 4 * DT + 0.0002)  # 5 ms after the last: regular again
    assert pll.locked and pll.acquisitions == 1
    assert pll.phase + 5 * DT == pytest.approx(0.035 + DT + OFFSET)  # the next deadline


def test_disabled_or_no_sets_never_moves_the_grid() -> None:
    off = lock(enabled=False)
    simulate(off, first_set_s=0.0031)
    assert off.phase == 0.0 and not off.locked
    idle = lock()
    for k in range(5):
        idle.after_tick(k * DT, None, k * DT)
    assert idle.phase == 0.0 and not idle.locked


def test_a_set_older_than_a_period_aims_at_the_first_set_still_ahead() -> None:
    pll = lock()
    pll.after_tick(0.0, 0.000, 0.0002)
    pll.after_tick(DT, DT, 0.011)  # a long tick: it ends after the next set's lock point
    assert pll.locked
    assert pll.phase + 2 * DT == pytest.approx(3 * DT + OFFSET)  # set 3 + offset, not set 2
