"""The horizon a real-time service tells ARC-N covers the loop's delay to the valve.

In the real-time demo the plant's sensor set leaves ~0.16 ms after its sample, the tick starts
0.5 ms after the set arrives (the phase lock's offset), and the command acts from the plant's
RK4 step 1.0 ms after the sample (the plant's ``actuation`` counts). The estimate the service
measures sees the tick's phase and the jitter only; without the part it cannot observe it
came to ~0.6 ms and the law predicted over 0.5 ms, which costs ~4 % RMS e_w against lockstep
(docs/performance.md, "Real time against lockstep"). Lockstep, on virtual time, adds nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.factory import make_controller
from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service
from hil.can.memorybus import MemoryBus
from hil.rt.clock import MonotonicClock
from hil.service.config import ServiceConfig, load_service_config
from hil.service.delay import DelayMonitor

DT = 0.005
#: what a real-time demo measured (the plant's truth.json "actuation"): the set's arrival
#: after its sample at the fastest, the arrival jitter above that, and the plant step the
#: command acts from after its sample [s]
FASTEST_ARRIVAL_S = 0.00019
JITTER_S = 0.0001
APPLIED_AFTER_SAMPLE_S = 0.0010
LOCK_OFFSET_S = ServiceConfig().sync_offset_s


def horizons(unobserved_s: float, seed: int = 0) -> np.ndarray:
    """The horizons [s] ARC-N predicts over after each of 400 ticks of the measured
    schedule, told the estimates of a DelayMonitor with ``unobserved_s``."""
    rng = np.random.default_rng(seed)
    mon = DelayMonitor(DT, margin_s=0.0045, unobserved_s=unobserved_s)
    law = make_controller("arc", load_controller_params())
    out = []
    for k in range(400):
        arrival = 10.0 + k * DT + FASTEST_ARRIVAL_S + JITTER_S * rng.random()
        mon.on_set(arrival, k % 16)
        law.set_loop_delay(mon.on_tick(arrival + LOCK_OFFSET_S))
        out.append(law.delay_prediction_s)
    return np.array(out[200:])  # after the 1 s baseline


def test_the_real_time_horizon_is_the_delay_at_the_valve() -> None:
    told = horizons(ServiceConfig().delay_unobserved_ms * 1e-3)
    assert told == pytest.approx(APPLIED_AFTER_SAMPLE_S, abs=1e-12)
    # without the part it cannot observe the service told half of it
    assert horizons(0.0) == pytest.approx(0.5 * APPLIED_AFTER_SAMPLE_S, abs=1e-12)


def test_the_estimate_adds_the_unobserved_part_once() -> None:
    plain, more = DelayMonitor(DT, 0.0045), DelayMonitor(DT, 0.0045, unobserved_s=0.0004)
    for k in range(10):
        for mon in (plain, more):
            mon.on_set(1.0 + k * DT, k % 16)
        assert more.on_tick(1.0 + k * DT + 0.0005) == pytest.approx(
            plain.on_tick(1.0 + k * DT + 0.0005) + 0.0004)


def test_the_shipped_file_sets_it_and_lockstep_adds_nothing() -> None:
    assert load_service_config().delay_unobserved_ms == ServiceConfig().delay_unobserved_ms > 0
    params = load_controller_params()
    for lockstep, clock, want in ((True, None, 0.0),
                                  (False, MonotonicClock(), ServiceConfig().delay_unobserved_ms
                                   * 1e-3)):
        running = build_service(ServiceSetup(params, "arc", ServiceConfig(), lockstep=lockstep),
                                MemoryBus(f"delay-horizon-{lockstep}"), clock=clock)
        try:
            assert running.service.delay.unobserved_s == want
        finally:
            running.close()
