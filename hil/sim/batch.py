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
from pathlib import Path

from controller.factory import make_controller
from controller.limits import CommandLimiter
from controller.nominal import NominalModel, apply_model, table2_model
from controller.params import ControllerParams
from controller.types import SwingController
from hil.runs.collector import DEFAULT_MAX_ROWS, RunCollector
from hil.runs.run import COLUMNS, RunResult
from hil.sim.compiled_loop import loop_rows
from hil.sim.loop import Delay
from plant_emulator.plant import Plant
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorModel

#: periods between progress reports and stop checks (a block of the compiled loop)
PROGRESS_PERIODS = 2000

#: the kinds of run whose compiled loop this process has loaded: (controller, ARC-N or not)
_LOADED: set[tuple[str, bool]] = set()


def load_loop(scenario: Scenario, controller: str, params: ControllerParams,
              plant_dt: float, model: NominalModel | None = None) -> float:
    """Load (from numba's cache, or compile) the compiled loop this kind of run calls, by one
    period of a throw-away run of it (numba loads the machine code at the first call:
    ~0.1 s from the cache, seconds to compile), once per process and kind (``model``, the
    controller's nominal model, is data to the compiled loop: it compiles nothing new).
    Returns the seconds it took (0 when loaded before)."""
    key = (controller.strip().lower(), params.conditioned)
    if key in _LOADED:
        return 0.0
    t0 = time.perf_counter()
    plant = Plant.from_scenario(scenario, dt=plant_dt)
    for _ in loop_rows(scenario, plant, SensorModel(scenario.sensors, seed=0),
                       _controller(controller, params, model), params.dt_s,
                       limiter=CommandLimiter(params), periods=1):
        pass
    _LOADED.add(key)
    return time.perf_counter() - t0


def _controller(kind: str, params: ControllerParams, model: NominalModel | None
                ) -> SwingController:
    """The controller of a run on ``model``'s inertia polynomials (None: Table 2)."""
    if model is None:
        return make_controller(kind, params)
    return make_controller(kind, params, model.machine)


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
    model: NominalModel | None = None,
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

    ``metrics["realtime_factor"]`` is simulated time over the wall time of the whole run
    (the loop, recording every row, streaming ``timeseries``: formatting 30 exact floats a
    row costs more than the compiled loop); ``metrics["loop_realtime_factor"]`` over the
    wall time inside the closed loop alone (``loop_wall_seconds``). Neither includes loading
    (or compiling) the compiled loop, once per process and kind of controller, before the
    run (:func:`load_loop`; ``metrics["loop_load_seconds"]``, 0 when it was loaded before).

    ``model``: the controller's nominal model (``--model FILE``, controller.nominal; None:
    Table 2), applied to ``params``; the plant keeps the scenario's machine.
    ``metrics["model"]`` says which ran.
    """
    params = apply_model(params, model)
    load_s = load_loop(scenario, controller, params, plant_dt, model)
    plant = Plant.from_scenario(scenario, dt=plant_dt)
    sensors = SensorModel(scenario.sensors, seed=seed)
    ctrl = _controller(controller, params, model)
    dt = params.dt_s
    n_steps = round(scenario.duration_s / dt)
    out = RunCollector(COLUMNS, timeseries, max_rows=max_rows)
    wall0 = time.perf_counter()
    limiter = CommandLimiter(params) if limits else None
    done = 0
    blocks = loop_rows(scenario, plant, sensors, ctrl, dt, delay=delay_s, limiter=limiter,
                       max_periods=PROGRESS_PERIODS)
    loop_wall = 0.0  # in the closed loop itself, without recording and streaming its rows
    while True:
        t0 = time.perf_counter()
        block = next(blocks, None)
        loop_wall += time.perf_counter() - t0
        if block is None:
            break
        out.add_rows(block)
        done += block.shape[0]
        if on_progress is not None:
            on_progress((done - 1) / n_steps)
        if (stop is not None and stop.is_set()) or out.error is not None:
            break  # a signal, or the timeseries cannot be written (a full disk)
    wall = time.perf_counter() - wall0
    path = out.close()
    metrics = out.metrics.as_dict(plant.relief_open_time_s)
    n = out.rows
    if out.error is not None:
        metrics["write_error"] = out.error  # what was written is kept (RunCollector.close)
    metrics.update(
        complete=n == n_steps + 1 and out.error is None,
        pressure_limited=limiter.active if limiter is not None else 0,
        sim_seconds=(n - 1) * dt,
        wall_seconds=wall,
        realtime_factor=((n - 1) * dt) / wall if wall > 0 else float("inf"),
        loop_wall_seconds=loop_wall,
        loop_load_seconds=load_s,
        loop_realtime_factor=((n - 1) * dt) / loop_wall if loop_wall > 0 else float("inf"),
        model=(model or table2_model()).record(),
    )
    if on_progress is not None:
        on_progress(1.0)
    return RunResult(scenario.name, controller, params.name, out.columns(), metrics,
                     timeseries=path, stride=out.stride)
