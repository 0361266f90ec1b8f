"""Clocks, injected into the service and the emulator: the only place that reads time.

:class:`MonotonicClock` is wall time for real-time runs; :class:`VirtualClock` is the lockstep
clock that only moves when the loop advances it. The control code paths are identical for both.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

#: a frame timestamp further than this from "now" is not trusted (another clock, garbage) [s]
MAX_TIMESTAMP_SKEW_S = 1.0


def wall_to_clock(ts: float, clock: Callable[[], float],
                  max_skew_s: float = MAX_TIMESTAMP_SKEW_S) -> float | None:
    """A frame's wall-clock receive timestamp ``ts`` (``time.time()`` base [s], as python-can
    gives it) on the monotonic ``clock`` [s]; None if ``ts`` is 0, in the future or older
    than ``max_skew_s``. Both clocks are read here, together: a "now" read earlier (say at the
    start of a drain) would move the arrival earlier by the time since (seen: sensor sets
    "arriving" up to ~0.1 ms before the plant had sent them)."""
    if not ts:
        return None
    wall, mono = time.time(), clock()
    age = wall - ts
    if 0.0 <= age <= max_skew_s:
        return mono - age
    return None


class Clock(Protocol):
    """Seconds on a monotonic time base."""

    def now(self) -> float: ...


class MonotonicClock:
    """``time.monotonic()`` with a deadline sleeper: sleep most of the way, then spin."""

    def __init__(self, spin_s: float = 0.0003) -> None:
        self.spin_s = spin_s  #: last part of a wait spent spinning [s]

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float, stop: threading.Event | None = None) -> None:
        """Return at ``deadline`` (or at once if it has passed, or when ``stop`` is set)."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or (stop is not None and stop.is_set()):
                return
            if remaining > self.spin_s:
                time.sleep(remaining - self.spin_s)


class VirtualClock:
    """Lockstep time [s]: starts at ``t0`` and moves only by :meth:`advance` / :meth:`set`."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = t0

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        self._t += dt

    def set(self, t: float) -> None:
        self._t = t
