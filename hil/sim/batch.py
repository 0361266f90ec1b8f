"""Batch simulation: controller and plant in one loop, no bus, no clock, as fast as possible.

The plant integrates with fixed-step RK4 (``plant_dt``, 0.5 ms by default); the controller runs
once per control period (``params.dt_s``, 5 ms) and its valve currents are held (zero-order
hold) until the next period. Sensors are whatever the scenario asks for (ideal by default).
Every control period one row is recorded: the controller's inputs and diagnostics beside the
plant's ground truth (true spool opening and port flows).

This is the reference the CAN loop is checked against (``hil demo --lockstep``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.factory import make_controller
from controller.limits import CommandLimiter
from controller.params import ControllerParams
from controller.types import Command, Measurement
from hil.runs.collector import DEFAULT_MAX_ROWS, RunCollector
from hil.sim.loop import Delay, closed_loop
from plant_emulator.plant import Plant, PlantTruth
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorModel

#: timeseries.csv columns, in order (units: docs/spec/arc.md / Table 1)
COLUMNS: tuple[str, ...] = (
    "t", "omega_input", "omega_d", "omega", "e_w", "omega_meas", "p1", "p2", "P_L", "P_Ld",
    "e_p", "Q_Ld", "u", "x_v", "Q1", "Q2", "q1", "q2", "q3", "theta", "T_g", "i_a_mA", "i_b_mA",
    "robust_gain",
    "beta_hat_1", "beta_hat_2", "beta_hat_3", "beta_hat_4", "beta_hat_5", "beta_hat_6",
)


@dataclass
class RunResult:
    """One closed-loop run: per-period columns plus its summary metrics.

    ``columns`` holds every row of a short run; a long one is thinned to every
    ``stride``-th row (bounded memory, :mod:`hil.runs.collector`); the metrics and the
    ``timeseries`` CSV (when one was streamed) cover every row.
    """

    scenario: str
    controller: str
    params: str
    columns: dict[str, np.ndarray]
    metrics: dict[str, object] = field(default_factory=dict)
    timeseries: Path | None = None  #: the full-resolution timeseries.csv, if streamed
    stride: int = 1


def row_of(t: float, m: Measurement, cmd: Command, truth: PlantTruth) -> tuple[float, ...]:
    """One timeseries row in :data:`COLUMNS` order (truth for plant columns)."""
    d = cmd.diag
    return (
        t, m.omega_input, d.omega_d, truth.omega, truth.omega - d.omega_d, m.omega,
        truth.p1, truth.p2, truth.P_L, d.P_Ld, d.e_p, d.Q_Ld, d.u, truth.x_v, truth.Q1, truth.Q2,
        truth.q[0], truth.q[1], truth.q[2], truth.theta, truth.T_g, cmd.i_a_mA, cmd.i_b_mA,
        d.robust_gain, *d.beta_hat,
    )


def run_batch(
    scenario: Scenario,
    controller: str,
    params: ControllerParams,
    plant_dt: float = 0.0005,
    seed: int = 0,
    on_progress: Callable[[float], None] | None = None,
    delay_s: Delay = 0.0,
    stop: threading.Event | None = None,
    limits: bool = True,
    timeseries: Path | None = None,
    max_rows: int = DEFAULT_MAX_ROWS,
) -> RunResult:
    """Run ``controller`` ("arc", "drc", "pi") on ``scenario`` and return the recorded run.

    ``delay_s`` (>= 0 s, or a function of the period index) holds each new valve command back
    by that long after its sample: the sample-to-actuation delay of a real loop (bus
    transfer, tick phase, valve driver), for delay-margin studies (:mod:`hil.sim.loop`).
    ``stop`` (set by a signal handler) ends the run early; ``metrics["complete"]`` says
    whether the whole scenario ran. ``limits`` applies the supervisory limits after the
    control law, as the service does (:mod:`controller.limits`); the count of limited
    commands is ``metrics["pressure_limited"]``. ``timeseries``: stream every row to this
    CSV as the run goes (memory stays bounded for any duration: ``max_rows``).
    """
    plant = Plant.from_scenario(scenario, dt=plant_dt)
    sensors = SensorModel(scenario.sensors, seed=seed)
    ctrl = make_controller(controller, params)
    dt = params.dt_s
    n_steps = round(scenario.duration_s / dt)
    out = RunCollector(COLUMNS, timeseries, max_rows=max_rows)
    wall0 = time.perf_counter()
    limiter = CommandLimiter(params) if limits else None
    for step in closed_loop(scenario, plant, sensors, ctrl, dt, delay=delay_s, limiter=limiter):
        out.add(row_of(step.t, step.m, step.cmd, step.truth))
        k = step.k
        if on_progress is not None and k % 50 == 0:
            on_progress(k / n_steps)
        if stop is not None and stop.is_set():
            break
    wall = time.perf_counter() - wall0
    path = out.close()
    metrics = out.metrics.as_dict(plant.relief_open_time_s)
    n = out.rows
    metrics.update(
        complete=n == n_steps + 1,
        pressure_limited=limiter.active if limiter is not None else 0,
        sim_seconds=(n - 1) * dt,
        wall_seconds=wall,
        realtime_factor=((n - 1) * dt) / wall if wall > 0 else float("inf"),
    )
    if on_progress is not None:
        on_progress(1.0)
    return RunResult(scenario.name, controller, params.name, out.columns(), metrics,
                     timeseries=path, stride=out.stride)
