"""hil.bench.iofloor: the tick's bare system calls are run and counted as asked (the times
themselves are measurements for ``hil bench``, never asserted here)."""

from __future__ import annotations

import socket

import pytest

from hil.bench import iofloor


def test_times_every_tick_after_the_warmup() -> None:
    h = iofloor.io_floor(ticks=50, warmup=5)
    assert h.count == 50
    assert h.max > 0.0


def test_periodic_ticks_wait_for_the_period(monkeypatch: pytest.MonkeyPatch) -> None:
    slept: list[float] = []
    real_sleep = iofloor.time.sleep

    def sleep(s: float) -> None:
        slept.append(s)
        real_sleep(s)

    monkeypatch.setattr(iofloor.time, "sleep", sleep)
    h = iofloor.io_floor(period_s=0.002, ticks=10, warmup=0)
    assert h.count == 10
    assert slept and all(0.0 < s <= 0.002 for s in slept)
    slept.clear()
    iofloor.io_floor(period_s=0.002, ticks=10, warmup=0, spin=True)
    assert slept == []  # spinning, never asleep


def test_each_tick_reads_every_queued_frame_and_sends_one(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    calls = {"recv": 0, "sendto": 0}
    real = socket.socket

    class Counting(real):  # type: ignore[misc, valid-type]
        def recv(self, *a: object) -> bytes:
            calls["recv"] += 1
            return super().recv(*a)

        def sendto(self, *a: object) -> int:
            calls["sendto"] += 1
            return super().sendto(*a)

    monkeypatch.setattr(iofloor.socket, "socket", Counting)
    iofloor.io_floor(ticks=4, warmup=0, frames_per_tick=3)
    # per tick: the tick's 3 frames + 1 empty read, the plant's 1 command + 1 empty read;
    # sends: 3 frames from the sensor side, 1 command from the tick
    assert calls == {"recv": 4 * 6, "sendto": 4 * 4}


def test_a_negative_or_nan_period_is_refused() -> None:
    with pytest.raises(ValueError, match="period_s"):
        iofloor.io_floor(period_s=-0.001, ticks=1)
    with pytest.raises(ValueError, match="period_s"):
        iofloor.io_floor(period_s=float("nan"), ticks=1)
