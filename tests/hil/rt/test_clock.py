"""hil.rt.clock: the wall-to-monotonic mapping of frame timestamps, and the virtual clock."""

from __future__ import annotations

import time

import pytest

from hil.rt.clock import MAX_TIMESTAMP_SKEW_S, VirtualClock, wall_to_clock


def test_a_recent_timestamp_keeps_its_age_on_the_other_clock() -> None:
    clock = VirtualClock(100.0)
    t = wall_to_clock(time.time() - 0.25, clock.now)
    assert t is not None
    assert t == pytest.approx(100.0 - 0.25, abs=0.05)


@pytest.mark.parametrize("offset_s", [+0.5, -(MAX_TIMESTAMP_SKEW_S + 0.5), -1e6])
def test_a_timestamp_in_the_future_or_too_old_is_not_used(offset_s: float) -> None:
    assert wall_to_clock(time.time() + offset_s, VirtualClock(5.0).now) is None


@pytest.mark.parametrize("ts", [0.0, float("nan"), float("inf"), -float("inf")])
def test_no_or_a_garbage_timestamp_is_not_used(ts: float) -> None:
    assert wall_to_clock(ts, VirtualClock(5.0).now) is None


def test_the_two_clocks_are_read_together_at_the_call(monkeypatch: pytest.MonkeyPatch) -> None:
    # a frame stamped at wall time 1000.0 and mapped 3 ms later (wall 1000.003, monotonic
    # 50.003) arrived at monotonic 50.000, whenever the caller last read its own clock
    import hil.rt.clock as clock_module

    monkeypatch.setattr(clock_module.time, "time", lambda: 1000.003)
    reads: list[float] = []

    def mono() -> float:
        reads.append(50.003)
        return 50.003

    assert wall_to_clock(1000.0, mono) == pytest.approx(50.0, abs=1e-9)
    assert reads == [50.003]
