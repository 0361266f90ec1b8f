"""The real-time demo's loop, reproduced in the batch loop: its commands act 1.0 ms after
their sample and ARC-N is told the horizon the real-time service's estimate gives
(docs/performance.md, "Real time against lockstep"; benchmarks/bench_rt_vs_lockstep.py).

Deterministic: the same closed loop, plant and noise stream as the run without delay (what
the lockstep demo equals), only the command held back and the horizon told. With the
estimate as it was (no unobserved part: 0.5 ms told) the run lost 4.6 % RMS e_w (seed 0;
1.039-1.046 over seeds 0-2), the real-time series' 1.040-1.064; told what the service now
tells (1.0 ms), 1.5 %."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from controller.factory import make_controller
from controller.limits import CommandLimiter
from controller.params import load_controller_params
from hil.service.config import ServiceConfig
from hil.service.delay import DelayMonitor
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorModel, sensor_preset

#: the real-time demo's commands act from the plant step this long after their sample [s]
#: (the plant's actuation counts: 1990 of 2002)
APPLIED_AFTER_SAMPLE_S = 0.0010
#: the sets' fastest arrival after their sample, the jitter above it [s] (measured likewise)
FASTEST_ARRIVAL_S = 0.00019
JITTER_S = 0.0001
#: the largest RMS cost against the run without delay that the real-time loop may have here
#: [-] (hil bench's goal is 5 % on the real loop, with its timing jitter on top)
MAX_COST = 0.03


def told_horizon_s(unobserved_s: float) -> float:
    """The estimate a real-time service settles on for the measured schedule [s] (the
    median after the 1 s baseline), as the law is told it."""
    mon = DelayMonitor(0.005, 0.0045, unobserved_s=unobserved_s)
    rng = np.random.default_rng(0)
    est = []
    for k in range(400):
        a = 10.0 + k * 0.005 + FASTEST_ARRIVAL_S + JITTER_S * rng.random()
        mon.on_set(a, k % 16)
        est.append(mon.on_tick(a + ServiceConfig().sync_offset_s))
    return float(np.median(est[200:]))


def rms(delay_s: float, horizon_s: float, seed: int = 0) -> float:
    sc = dataclasses.replace(load_scenario("paper-flat"), sensors=sensor_preset("realistic"))
    p = load_controller_params()
    plant = Plant.from_scenario(sc, dt=0.0005)
    law = make_controller("arc", p)
    law.set_loop_delay(horizon_s)
    # a callable delay: the loop does not tell the law (it was told above)
    e = [s.truth.omega - s.cmd.diag.omega_d
         for s in closed_loop(sc, plant, SensorModel(sc.sensors, seed=seed), law, p.dt_s,
                              delay=lambda _k: delay_s, limiter=CommandLimiter(p))]
    return math.sqrt(float(np.mean(np.square(e))))


def test_the_real_time_loop_as_told_now_stays_close_to_lockstep() -> None:
    base = rms(0.0, 0.0)
    now = told_horizon_s(ServiceConfig().delay_unobserved_ms * 1e-3)
    before = told_horizon_s(0.0)
    assert rms(APPLIED_AFTER_SAMPLE_S, now) / base - 1.0 <= MAX_COST
    # the estimate without the part it cannot observe: the law predicted over 0.5 ms
    assert rms(APPLIED_AFTER_SAMPLE_S, before) / base - 1.0 > MAX_COST
