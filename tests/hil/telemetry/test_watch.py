"""hil telemetry watch: the live view's state (rate, gaps) on a fake clock."""

from __future__ import annotations

import pytest

from hil.telemetry.watch import WatchState


def test_watch_state_rate_and_gaps() -> None:
    now = [0.0]
    w = WatchState(clock=lambda: now[0])
    for k in range(400):
        now[0] = k * 0.005
        if k != 100:
            w.on_record({"seq": k, "state": "ACTIVE", "omega": 0.1})
    snap = w.snapshot()
    assert snap["latest"]["seq"] == 399 and snap["seq"]["missing"] == 1
    assert w.rate_hz() == pytest.approx(200.0, rel=0.02)
    now[0] += 10.0
    assert w.rate_hz() == 0.0
