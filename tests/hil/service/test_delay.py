"""hil.service.delay: the loop-delay estimate from the sensor schedule, and the long-delay
switch."""

from __future__ import annotations

import math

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
