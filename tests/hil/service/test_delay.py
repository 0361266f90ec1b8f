"""hil.service.delay: the loop-delay estimate from the sensor schedule, and the long-delay
switch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.service.delay import DelayMonitor

DT = 0.005


def feed(mon: DelayMonitor, arrivals: list[float], tick_after: float) -> list[float]:
    out = []
    for k, a in enumerate(arrivals):
        mon.on_set(a, k % 16)
        out.append(mon.on_tick(a + tick_after))
    return out


def test_a_regular_transport_estimates_the_tick_phase() -> None:
    mon = DelayMonitor(DT, margin_s=0.0045)
    est = feed(mon, [1.0 + k * DT + 0.0003 for k in range(400)], 0.0005)
    assert math.isnan(DelayMonitor(DT, 0.0045).on_tick(0.0))
    assert all(abs(e - 0.0005) < 1e-9 for e in est)
    assert not mon.long_delay and mon.switches == 0


def test_jitter_counts_twice_and_switches_to_the_long_delay_gains() -> None:
    mon = DelayMonitor(DT, margin_s=0.0045, window=200, trigger_fraction=0.25)
    arrivals = [1.0 + k * DT + (0.004 if k % 10 == 5 else 0.0) for k in range(400)]
    est = feed(mon, arrivals, 0.0005)
    late = est[205]  # a set 4 ms late: 0.5 ms phase + 4 ms in + 4 ms assumed back
    assert abs(late - 0.0085) < 1e-9
    assert not mon.long_delay  # 10 % of the ticks late: a few late sets are no reason
    mon = DelayMonitor(DT, margin_s=0.0045, window=200, trigger_fraction=0.25)
    arrivals = [1.0 + k * DT + (0.004 if k % 3 == 0 else 0.0) for k in range(400)]
    feed(mon, arrivals, 0.0005)
    assert mon.long_delay and mon.switches == 1  # a third of them: switch


def test_lost_sets_keep_the_count_and_back_to_nominal_after_recover_s() -> None:
    mon = DelayMonitor(DT, margin_s=0.0045, window=100, trigger_fraction=0.25, recover_s=1.0)
    t = 1.0
    k = 0
    for _ in range(50):  # on time: the baseline
        mon.on_set(t + k * DT, k % 16)
        mon.on_tick(t + k * DT + 0.0005)
        k += 1
    for _ in range(100):  # 6 ms late: switch
        mon.on_set(t + k * DT + 0.006, k % 16)
        mon.on_tick(t + k * DT + 0.0065)
        k += 3  # two of every three sets lost: the counter says so
    assert mon.long_delay
    for _ in range(400):  # then on time for 2 s
        mon.on_set(t + k * DT, k % 16)
        mon.on_tick(t + k * DT + 0.0005)
        k += 1
    assert not mon.long_delay and mon.switches == 2


def test_a_stalled_sender_ages_the_estimate() -> None:
    mon = DelayMonitor(DT, margin_s=0.0045)
    feed(mon, [1.0 + k * DT for k in range(50)], 0.0005)
    assert abs(mon.on_tick(1.0 + 49 * DT + 0.020) - 0.020) < 1e-9  # no new set for 20 ms


def test_ticks_that_do_not_count_never_switch() -> None:
    """Stale ticks (record=False, the service's non-ACTIVE ticks) only age the set: they
    must not switch to the long-delay gains; the same ticks counted do."""
    for record, want in ((False, False), (True, True)):
        mon = DelayMonitor(DT, 0.0045)
        t = 0.0
        for k in range(50):
            mon.on_set(t + k * DT, k % 16)
            mon.on_tick(t + k * DT + 0.0005)
        last = t + 49 * DT
        for j in range(1, 41):  # 200 ms without a set
            mon.on_tick(last + j * DT + 0.0005, record=record)
        assert mon.long_delay is want


class ReferenceMonitor:
    """The module docstring's estimate and decision the plain way (every set and every
    counted tick kept, the minimum and the window counts taken afresh each time)."""

    def __init__(self, margin_s: float, window: int, trigger: int, recover_s: float,
                 baseline_sets: int = 200) -> None:
        self.margin_s, self.window, self.trigger = margin_s, window, trigger
        self.recover_s, self.baseline_sets = recover_s, baseline_sets
        self.sets: list[tuple[int, float]] = []
        self.flags: list[tuple[bool, bool]] = []
        self.counter: int | None = None
        self.long_delay = False
        self.last_over = -math.inf
        self.switches = 0

    def on_set(self, arrival: float, counter: int) -> None:
        k = self.sets[-1][0] if self.sets else -1
        k += 1 if self.counter is None else (counter - self.counter) % 16 or 16
        self.counter = counter
        self.sets.append((k, arrival - k * DT))

    def on_tick(self, now: float) -> float:
        k, off = self.sets[-1]
        b = min(o for j, o in self.sets if j > k - self.baseline_sets)
        est = (now - (b + k * DT)) + (off - b)
        self.flags.append((est > self.margin_s, est > 0.8 * self.margin_s))
        recent = self.flags[-self.window:]
        n_over, n_high = sum(o for o, _ in recent), sum(h for _, h in recent)
        if not self.long_delay:
            if n_over >= self.trigger:
                self.long_delay, self.switches = True, self.switches + 1
        elif n_high * 2 >= self.trigger:
            self.last_over = now
        elif now - self.last_over >= self.recover_s:
            self.long_delay, self.switches = False, self.switches + 1
        return est


def test_the_monitor_decides_as_the_plain_reference() -> None:
    """Quiet stretches, bursts of late sets, lost sets and a sender that drifts: every
    estimate and every decision as the reference makes them (the monitor's quick path for
    a quiet tick and its running minimum included)."""
    rng = np.random.default_rng(8)
    mon = DelayMonitor(DT, 0.0045, window=100, trigger_fraction=0.25, recover_s=0.5)
    ref = ReferenceMonitor(0.0045, 100, mon.trigger, 0.5)
    k, t = 0, 1.0
    for block in range(40):
        late_s = (0.0, 0.0, 0.003, 0.006)[block % 4] * rng.uniform(0.5, 1.5)
        for _ in range(int(rng.integers(20, 120))):
            k += 1 if rng.random() > 0.05 else 2
            t_k = t + k * DT - 1e-6 * block + rng.uniform(0.0, late_s) * (rng.random() < 0.4)
            mon.on_set(t_k, k % 16)
            ref.on_set(t_k, k % 16)
            now = t_k + 0.0005
            assert mon.on_tick(now) == ref.on_tick(now)
            assert (mon.long_delay, mon.switches) == (ref.long_delay, ref.switches)
    assert ref.switches >= 4  # both ways, more than once


def _host_stall(restart: bool, stall_s: float = 0.020) -> tuple[list[float], DelayMonitor]:
    """1 s on the sender's grid, then a stall of the whole machine: no set and no tick for
    ``stall_s``, after which the sender (the emulator, which slipped its clock) sends on a
    grid ``stall_s`` later, the counter continuing. The controller's first tick after it
    woke ``stall_s`` late; ``restart``: it says so (as the service's real-time loop does).
    Returns the counted ticks' estimates after the stall."""
    mon = DelayMonitor(DT, margin_s=0.0045, window=200, trigger_fraction=0.25,
                       unobserved_s=0.0004)
    k = 0
    for _ in range(200):
        mon.on_set(1.0 + k * DT, k % 16)
        mon.on_tick(1.0 + k * DT + 0.0005)
        k += 1
    missed = 1.0 + k * DT + 0.0005  # the deadline the stall made late
    out = []
    for j in range(400):
        arrival = 1.0 + k * DT + stall_s
        if j == 0 and restart:
            mon.restart_after(missed)
        mon.on_set(arrival, k % 16)
        out.append(mon.on_tick(arrival + 0.0005))
        k += 1
    return out, mon


def test_after_the_controllers_own_stall_a_sender_that_slipped_is_not_a_slow_transport() -> None:
    """A 20 ms stall of the machine (the host took both processes; the emulator slipped
    its clock by the stall): told nothing, the monitor judged every set after it 20 ms
    late for a second (baseline_sets), estimated ~41 ms, and switched to the long-delay
    gains. Told the controller stalled, it starts the baseline again from the first set
    after the stall: the loop's own ~0.9 ms, no switch."""
    est, mon = _host_stall(restart=True)
    assert all(abs(e - 0.0009) < 1e-9 for e in est), est[:3]
    assert not mon.long_delay and mon.switches == 0
    est, mon = _host_stall(restart=False)  # before: a second of 41 ms estimates, a switch
    assert all(abs(e - 0.0409) < 1e-9 for e in est[:190]) and mon.long_delay


def test_a_restart_takes_only_a_set_that_arrived_after_the_stall_began() -> None:
    """The set that arrived before the stall (the one the late tick uses) is judged by the
    old baseline; the first set after the stall's start begins the new one."""
    mon = DelayMonitor(DT, margin_s=0.0045)
    for k in range(50):
        mon.on_set(1.0 + k * DT, k % 16)
        mon.on_tick(1.0 + k * DT + 0.0005)
    mon.restart_after(1.0 + 50 * DT + 0.001)
    mon.on_set(1.0 + 50 * DT + 0.0008, 50 % 16)  # arrived before the stall: no restart
    assert abs(mon.excess_s - 0.0008) < 1e-9
    mon.on_set(1.0 + 51 * DT + 0.015, 51 % 16)  # after it: the new baseline's first set
    assert mon.excess_s == 0.0
    mon.on_set(1.0 + 52 * DT + 0.017, 52 % 16)  # later ones are judged by it
    assert abs(mon.excess_s - 0.002) < 1e-9


def test_the_realtime_loop_restarts_the_baseline_after_a_tick_woke_a_period_late(
        monkeypatch) -> None:
    """The service's real-time loop tells the monitor when its own tick woke more than a
    period late (from that tick's deadline), and only then."""
    from hil.service.service import ControllerService, ServiceConfig
    from tests.hil.service.test_service import PARAMS, Rig, _SteppingClock

    class StallingClock(_SteppingClock):
        """Sleeps to each deadline, except the fourth wake, which comes 20 ms late."""

        def __init__(self) -> None:
            super().__init__()
            self.wakes = 0

        def sleep_until(self, deadline: float, stop: object = None) -> None:
            self.wakes += 1
            self.t = max(self.t, deadline + (0.020 if self.wakes == 4 else 0.0))

    calls: list[float] = []
    monkeypatch.setattr(DelayMonitor, "restart_after", lambda self, t: calls.append(t))
    rig = Rig()
    rig.svc.close()
    clock = StallingClock()
    svc = ControllerService(rig.bus_svc, rig.codec_svc, rig.ctrl, clock, PARAMS,
                            config=ServiceConfig(hold_time_s=0.1))
    svc.start()
    try:
        svc.run_realtime(duration_s=12.5 * PARAMS.dt_s)
    finally:
        svc.close()
        for b in (rig.bus_tx, rig.bus_mon):
            b.shutdown()
    assert len(calls) == 1, calls  # the one late wake, none of the others
    assert calls[0] == pytest.approx(3 * PARAMS.dt_s)  # its deadline (the fourth, k = 3)


def test_entering_active_restarts_the_baseline_from_the_newest_set(monkeypatch) -> None:
    """Each entry to ACTIVE (the start, and after a SAFE episode: here MOTOR_PRESSURES went
    stale) tells the monitor; the newest set starts a new baseline (a sender silent past
    the stale limit, once or more, may be back on another grid: 200 ms late by the old one
    after the emulator slipped)."""
    from hil.service.service import State
    from tests.hil.service.test_service import Rig

    calls: list[State] = []
    real = DelayMonitor.restart

    def spy(self: DelayMonitor) -> None:
        calls.append(rig.svc.state)
        real(self)

    monkeypatch.setattr(DelayMonitor, "restart", spy)
    rig = Rig()
    try:
        for _ in range(8):
            rig.tick()
        assert rig.svc.state == State.ACTIVE and len(calls) == 1  # INIT -> ACTIVE
        for _ in range(6):
            rig.tick(skip=("MOTOR_PRESSURES",))
        assert rig.svc.state == State.SAFE and len(calls) == 1
        for _ in range(60):
            rig.tick()
            if rig.svc.state == State.ACTIVE:
                break
        assert rig.svc.state == State.ACTIVE and len(calls) == 2
    finally:
        rig.close()
    mon = DelayMonitor(DT, margin_s=0.0045)
    for k in range(50):
        mon.on_set(1.0 + k * DT, k % 16)
    mon.on_set(1.0 + 50 * DT + 0.2, 50 % 16)  # back 200 ms later on the sender's grid
    assert abs(mon.excess_s - 0.2) < 1e-9
    mon.restart()
    assert mon.excess_s == 0.0 and abs(mon.on_tick(1.0 + 50 * DT + 0.2005) - 0.0005) < 1e-9
    mon.on_set(1.0 + 51 * DT + 0.2, 51 % 16)
    assert mon.excess_s == 0.0
