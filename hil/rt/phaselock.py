"""The tick grid's lock to the sensor schedule (pure: the service feeds it clock times).

The service ticks at ``t0 + phase + k dt``. After each tick that used a new sensor set,
:meth:`PhaseLock.after_tick` moves ``phase`` so that ticks come ``offset_s`` after the sets
arrive (docs/realtime.md, findings 2 and 11):

- *tracking* (locked): the error between the deadline and ``arrival + offset_s``, wrapped into
  ``[-dt/2, dt/2)``, is corrected by a fraction ``gain`` per tick, at most ``max_step_s``;
- *acquisition* (the first regular pair of sets, at start-up or after the schedule was lost):
  the grid jumps to the lock point at once, so that the next deadline is ``offset_s`` after
  the *next* set's expected arrival. Slewing there instead moved the grid later, across the
  next set's arrival, whenever the first tick came more than ``dt/2 + offset_s`` after its
  set (about 40 % of the starts): that set was used by no tick, and the controller's
  trajectory (eq. 7, one step per tick) stayed one period behind the plant's for the rest of
  the ramp (docs/realtime.md, the phase lock's start). The jump
  makes one tick interval shorter or longer than ``dt`` (between ``offset_s`` and
  ``dt + offset_s`` after the previous set's arrival), and every set is used by one tick.

Sets count as regular when they arrive ``dt`` +- 20 % apart; a slow or irregular sender
leaves the grid free-running at exactly ``dt`` (no lock, no jump).
"""

from __future__ import annotations

from dataclasses import dataclass

#: sets arriving dt * (1 +- this) apart count as one regular schedule
REGULAR_TOLERANCE = 0.2


@dataclass
class PhaseLock:
    """Phase of the tick grid [s] and its lock to the set arrivals (module docstring)."""

    dt: float  #: tick period [s]
    offset_s: float  #: tick this long after a set arrives [s]
    gain: float  #: fraction of the phase error corrected per tick while locked
    max_step_s: float  #: largest correction per tick while locked [s]
    enabled: bool = True
    phase: float = 0.0  #: added to every deadline [s]
    locked: bool = False
    acquisitions: int = 0  #: jumps to the lock point (start-up, and after the lock was lost)
    _last_arrival: float | None = None

    def after_tick(self, deadline: float, arrival: float | None, now: float) -> None:
        """After the tick of ``deadline`` [s] that saw the newest set arrive at ``arrival``
        (None: no set yet), at clock time ``now`` [s]: update :attr:`locked` and
        :attr:`phase` for the next deadline (``deadline + dt`` before the update)."""
        if not self.enabled or arrival is None or arrival == self._last_arrival:
            return
        last, self._last_arrival = self._last_arrival, arrival
        regular = last is not None and abs(arrival - last - self.dt) <= REGULAR_TOLERANCE * self.dt
        was_locked, self.locked = self.locked, regular
        if not regular:
            return
        if not was_locked:  # acquisition: the next deadline at the next set + offset
            target = arrival + self.dt + self.offset_s
            while target <= now:  # a set older than a period: the first one still ahead
                target += self.dt
            self.phase += target - (deadline + self.dt)
            self.acquisitions += 1
            return
        err = deadline - arrival - self.offset_s
        err = (err + 0.5 * self.dt) % self.dt - 0.5 * self.dt  # wrapped into [-dt/2, dt/2)
        self.phase -= max(-self.max_step_s, min(self.max_step_s, self.gain * err))
