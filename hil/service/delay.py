"""How late the samples are: an estimate of the loop's sample-to-command delay, and the
decision to run the long-delay gains (pure; the service feeds it clock times).

Why: ARC's pressure loop has a delay margin. With the shipped gains the batch loop tracks
within 10 % up to ~4.5 ms from sample to valve and chatters into the relief beyond ~5 ms;
halving k_w and k_p holds to ~10 ms (docs/tuning.md, "slow transports"). A transport with
more delay or jitter than that (python-can-remote's websocket under CPU load: 10-35 ms
spikes) must not silently drive the valve into a limit cycle.

What is measured, per complete sensor set ``k`` (counted by SWING_STATE's alive counter, so
lost sets keep the count) arriving at ``a_k`` on the controller's clock:

- the sender's grid: the plant sends a set every period, so ``a_k - k dt`` is constant for a
  perfect transport; its minimum over the last ``baseline_sets`` sets (1 s) is the fastest
  transfer seen, ``b``; ``excess_k = a_k - (b + k dt) >= 0`` is how much later than that set
  k came. A transport that is slow *all the time* (a constant latency) is invisible this
  way, and so is one that has been slow for longer than the baseline; jitter and a change for
  the worse are seen at once. The short baseline also forgets a sender whose clock slipped
  (the emulator after a stall) within a second;
- after a stall of the controller itself (its tick woke more than a period late: the host or
  the machine took the CPU, and a sender on the same machine stalled with it and re-anchored
  its grid), the baseline starts again from the first set that arrives after the stall began
  (:meth:`DelayMonitor.restart_after`). Kept instead, it judged every set after the
  emulator's slip late by the whole slip for a second: 10-30 ms, so ARC-N was told its
  largest horizon and the service switched to the long-delay gains for ~3 s, for a delay the
  loop did not have (docs/realtime.md, stalls of the host). Only the stall's own sets are
  then judged late (a tick that uses an old set still ages its estimate); a transport that
  becomes slow while the controller runs on time is seen as before. Likewise when the
  service enters ACTIVE (:meth:`DelayMonitor.restart`, from the newest set on): before it
  no tick counted, and a sender that fell silent past the stale limit, once or more during a
  SAFE episode, may have come back on another grid (the emulator slips its clock after a
  stall it does not catch up, hil/emulator/node.py), which judged the first second after
  the episode 200 ms late;
- at a tick at time ``t`` that uses set k: ``age = t - (b + k dt)`` (phase of the tick plus
  the excess), and the loop estimate ``age + excess_k``: the command's way back to the valve
  is assumed to be as late as the sample's way in (the same transport both ways). What the
  controller cannot observe is added as the constant ``unobserved_s``: the sensor's time from
  its sample to its frame, the fastest transfer both ways (``b`` minus the true send time),
  the tick's time to its command and the valve driver's update step. Left out, the estimate
  fell short of the real loop's delay and ARC-N predicted over too short a horizon: in the
  real-time demo the command acts 1.0 ms after its sample while the estimate was ~0.6 ms,
  which costs ~4 % RMS e_w against lockstep (docs/performance.md, "Real time against
  lockstep"). A loop on virtual time (lockstep: the plant acts at the sample) has none.

Decision: when at least ``trigger_fraction`` of the last ``window`` ticks estimate more than
``margin_s``, :attr:`DelayMonitor.long_delay` becomes True (the service switches to the
long-delay gains and sets CTRL_STATUS ``flt_input_delay``); it becomes False again once,
for ``recover_s``, fewer than half that fraction of the window is above ``0.8 * margin_s``
(hysteresis in both level and time, so it does not flicker). The margin of the gains was
measured for a constant delay; a few late sets are far less harmful than a steadily late
transport, hence a fraction (default a quarter of the ticks), not a single late tick.
"""

from __future__ import annotations

import collections
import math

from hil.rt.stats import Histogram

_QUIET = (False, False)  #: a tick's (over, high) below both levels


class DelayMonitor:
    """Loop-delay estimate and the long-delay decision (module docstring)."""

    def __init__(self, period_s: float, margin_s: float, window: int = 200,
                 trigger_fraction: float = 0.05, recover_s: float = 2.0,
                 baseline_sets: int = 200, unobserved_s: float = 0.0) -> None:
        self.period_s = period_s
        self.unobserved_s = unobserved_s  #: the loop's delay the estimate cannot see [s]
        self.margin_s = margin_s
        self.window = window
        self.baseline_sets = baseline_sets
        self.trigger = max(1, math.ceil(trigger_fraction * window))
        self._high_s = 0.8 * margin_s  #: the recovery's level [s]
        self.recover_s = recover_s
        self._k = -1  #: index of the newest set
        self._counter: int | None = None
        self._mins: collections.deque[tuple[int, float]] = collections.deque()
        #: the baseline starts again from the first set arriving after this [s]
        self._restart_after = math.inf
        self._arrival = math.nan  #: a_k of the newest set [s]
        self._over: collections.deque[tuple[bool, bool]] = collections.deque(maxlen=window)
        self._n_over = 0
        self._n_high = 0
        self._last_over = -math.inf
        self.long_delay = False
        self.switches = 0  #: times long_delay changed
        self.excess_s = math.nan  #: the newest set's excess [s]
        self.estimate_s = math.nan  #: the newest tick's loop estimate [s]
        self.hist = Histogram()  #: every tick's loop estimate [s]

    def on_set(self, arrival: float, counter: int) -> None:
        """A complete sensor set arrived at ``arrival`` [s] with SWING_STATE counter
        ``counter`` (0..15)."""
        last = self._counter
        k = self._k = self._k + (1 if last is None else (counter - last) % 16 or 16)
        self._counter = counter
        off = arrival - k * self.period_s
        mins = self._mins  # (k, off) with off increasing: its first is the minimum
        if arrival > self._restart_after:  # the first set after a stall: a new baseline
            mins.clear()
            self._restart_after = math.inf
        while mins and mins[-1][1] >= off:
            mins.pop()
        mins.append((k, off))
        first = mins[0]
        while first[0] <= k - self.baseline_sets:
            mins.popleft()
            first = mins[0]
        self._arrival = arrival
        self.excess_s = off - first[1]

    def restart_after(self, t: float) -> None:
        """The controller stalled from about ``t`` [s] (a tick woke more than a period late):
        the baseline starts again from the first set that arrives after ``t`` (module
        docstring), as a sender stalled with it may have moved its grid."""
        self._restart_after = t

    def restart(self) -> None:
        """The baseline starts again from the newest set (the service entered ACTIVE: module
        docstring); its excess is then 0."""
        if self._k < 0:
            return
        self._mins.clear()
        self._mins.append((self._k, self._arrival - self._k * self.period_s))
        self.excess_s = 0.0

    def on_tick(self, now: float, record: bool = True) -> float:
        """The loop estimate for a tick at ``now`` [s] using the newest set (NaN before the
        first set). ``record``: the tick counts, i.e. it is added to :attr:`hist` and to the
        decision window and may change :attr:`long_delay`. The service counts only ACTIVE
        ticks: while inputs are stale (a dropped frame, a silent bus, the plant stopped) the
        newest set only gets older, which is the stale check's business (SAFE), not a
        slow transport; counting those ticks switched to the long-delay gains for 2 s
        after every 100 ms dropout (found by the fault matrix, docs/faults.md)."""
        if self._k < 0:
            return math.nan
        base = self._mins[0][1] + self._k * self.period_s  # when set k would have come
        est = (now - base) + self.excess_s + self.unobserved_s
        self.estimate_s = est
        if not record:
            return est
        self.hist.add(est)
        over = est > self.margin_s
        high = est > self._high_s
        win = self._over
        if not (over or high or self._n_over or self._n_high or self.long_delay):
            # the common case: nothing late now, in the window or in the decision (the
            # flags leaving the window are (False, False) too; nothing can switch)
            win.append(_QUIET)
            return est
        if len(win) == win.maxlen:
            o, h = win[0]
            self._n_over -= o
            self._n_high -= h
        win.append((over, high))
        self._n_over += over
        self._n_high += high
        if not self.long_delay:
            if self._n_over >= self.trigger:
                self.long_delay = True
                self.switches += 1
        elif self._n_high * 2 >= self.trigger:  # still (nearly) as late: stay
            self._last_over = now
        elif now - self._last_over >= self.recover_s:
            self.long_delay = False
            self.switches += 1
        return est
