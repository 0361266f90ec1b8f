"""Deterministic co-simulation of the plant emulator and the controller service on one bus,
one thread, virtual time, with faults: the engine of the fault matrix and the soak.

Per control period ``k`` (the order of the lockstep protocol, without any waiting):

1. the emulator sends OPERATOR_CMD (when due) and the sensor set through its bus, after the
   sensor faults changed the reading and through a :class:`~hil.faults.inject.FaultInjectingBus`
   (frame and bus faults on the plant's frames, on plant time);
2. the service ticks: it drains its bus, checks, steps, sends VALVE_CMD and CTRL_STATUS
   through its own FaultInjectingBus (faults on the controller's frames, on its clock);
3. the emulator takes the newest VALVE_CMD that arrived (a dropped or delayed one leaves the
   previous command, and the valve's watchdog springs it to neutral after 20 ms), records the
   truth, and integrates one period.

Nothing waits on a wall clock, so a run is repeatable to the bit and a delayed frame is
released by the first send at or after its due time on the sending side's clock.
Everything is streamed to ``ticks.csv`` and ``truth.csv`` and joined like a demo.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from controller.nominal import NominalModel
from controller.params import ControllerParams
from hil.app import ServiceSetup, build_service
from hil.can.codec import Codec
from hil.can.memorybus import MemoryBus
from hil.emulator.node import Emulator, EmulatorResult
from hil.faults.inject import Fault, FaultInjectingBus
from hil.faults.plan import FaultPlan, SensorFault
from hil.rt.clock import Clock, VirtualClock
from hil.runs.join import join_files
from hil.runs.run import RunResult
from hil.service.service import ControllerService, ServiceConfig, TickRecord
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig

_channels = itertools.count()


@dataclass
class CosimResult:
    """One co-simulated run."""

    run: RunResult
    service: ControllerService
    folder: Path
    events: list[tuple[float, str, dict[str, Any]]] = field(default_factory=list)
    fault_log: list[tuple[float, str, str | None, str]] = field(default_factory=list)
    periods: int = 0  #: control periods run
    ticks_written: int = 0
    truth_written: int = 0
    complete: bool = True  #: ran the whole scenario (not stopped)
    emulator: EmulatorResult | None = None  #: the plant side's result (frames, faults)

    @property
    def lost_records(self) -> int:
        """Ticks or truth rows missing from what was streamed (0: nothing lost)."""
        return max(0, self.periods - self.ticks_written) + max(0, self.periods -
                                                               self.truth_written)


def run_cosim(
    scenario: Scenario,
    params: ControllerParams,
    controller: str = "arc",
    sensors: SensorConfig | None = None,
    seed: int = 0,
    plant_faults: Sequence[Fault] = (),
    controller_faults: Sequence[Fault] = (),
    sensor_faults: Sequence[SensorFault] = (),
    service_config: ServiceConfig | None = None,
    out_dir: Path | None = None,
    plant_hook: Callable[[Emulator, float], None] | None = None,
    on_period: Callable[[float], None] | None = None,
    timeseries: bool = True,
    stop: threading.Event | None = None,
    plan: FaultPlan | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
    on_service: Callable[[ControllerService], None] | None = None,
    buses: tuple[can.BusABC, can.BusABC] | None = None,
    model: NominalModel | None = None,
) -> CosimResult:
    """Run ``scenario`` with the faults (module docstring); ``plant_hook(emulator, t)`` is
    called before each period's integration (plant faults change the plant there),
    ``on_period(t)`` [s] once a simulated second (progress, memory samples);
    ``timeseries``: also write the joined ``timeseries.csv``; ``stop``: end early (checked
    once a simulated second; :attr:`CosimResult.complete` is then False); ``plan``: more
    faults of every kind (its plant faults change the plant at period boundaries);
    ``on_tick``, ``on_event``: also called with every tick record and service event
    (telemetry); ``on_service(service)`` before it starts; ``buses``: the (controller,
    plant) nodes of the bus to run on, opened by the caller on one channel of an interface
    whose receive returns at once what was sent (``swinghil``: a datagram is in the
    receiver's socket when ``sendto`` returns), shut down here (default: an in-memory
    channel, :mod:`hil.can.memorybus`); ``model``: the controller's nominal model
    (controller.nominal; None: Table 2), the plant keeps the scenario's machine."""
    if plan is not None:
        plant_faults = (*plant_faults, *plan.frame)
        controller_faults = (*controller_faults, *plan.controller)
        sensor_faults = (*sensor_faults, *plan.sensor)
    folder = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hil-cosim-"))
    folder.mkdir(parents=True, exist_ok=True)
    channel = f"cosim-{next(_channels)}-{id(folder)}"
    codec_p = Codec()
    # the receivers drop foreign identifiers themselves
    inner_c, inner_p = buses if buses is not None else (MemoryBus(channel), MemoryBus(channel))
    clock = VirtualClock()
    events: list[tuple[float, str, dict[str, Any]]] = []

    def faulty_bus(codec: Codec, clock: Clock) -> FaultInjectingBus:
        return FaultInjectingBus(inner_c, controller_faults, clock=clock.now, db=codec.db)

    def event(kind: str, fields_: dict[str, Any]) -> None:
        events.append((clock.now(), kind, fields_))
        if on_event is not None:
            on_event(kind, fields_)

    running = build_service(
        ServiceSetup(params, controller, service_config or ServiceConfig(), lockstep=True,
                     tick_log=folder / "ticks.csv", model=model),
        faulty_bus, on_tick=(on_tick,), on_event=(event,), clock=clock)
    service, ticklog = running.service, running.ticklog
    bus_c = running.bus
    assert isinstance(bus_c, FaultInjectingBus) and ticklog is not None
    plant_side = FaultPlan(frame=tuple(plant_faults), sensor=tuple(sensor_faults),
                           plant=plan.plant if plan is not None else ())
    emu = Emulator(inner_p, codec_p, scenario, sensors=sensors, seed=seed,
                   truth_path=folder / "truth.csv", faults=plant_side)
    bus_p = emu.bus  # the FaultInjectingBus when there are frame faults
    # a tick log or truth file that cannot be written (a full disk) ends the run
    emu.stop_event = halt = threading.Event()
    ticklog.stream.on_error = lambda _why: halt.set()
    n = round(scenario.duration_s / emu.period)
    per_second = max(1, round(1.0 / emu.period))
    if on_service is not None:
        on_service(service)
    service.start()
    inbox = emu.inbox
    periods = 0
    wall0 = time.perf_counter()
    try:
        for k in range(n + 1):
            emu._send_period(k)
            rec: TickRecord = service.tick(clock.now())
            service._finish_tick(rec, 0.0)
            clock.advance(params.dt_s)
            inbox.drain(bus_p)
            emu._apply(inbox.take())
            emu._record(inbox.accepted)
            periods = k + 1
            if k % per_second == 0:
                if on_period is not None:
                    on_period(k * emu.period)
                if (stop is not None and stop.is_set()) or halt.is_set():
                    break
            if k < n:
                if plant_hook is not None:
                    plant_hook(emu, emu.plant.t)
                emu.plant.advance(emu.period)
    finally:
        running.close()  # neutral, status; the service's bus; the tick log
        emu_result = emu._result(time.perf_counter() - wall0)
        inner_p.shutdown()
    run = join_files(folder / "ticks.csv", folder / "truth.csv", True,
                     emu.plant.relief_open_time_s, scenario.name, controller, params.name,
                     timeseries=folder / "timeseries.csv" if timeseries else None)
    log = sorted([*emu.fault_log, *bus_c.log], key=lambda x: x[0])
    write_fault_log(folder / "faults.csv", log)
    errors = [e for e in (ticklog.stream.error, emu_result.write_error,
                          run.metrics.get("write_error")) if e]
    complete = periods == n + 1 and not errors
    run.metrics["complete"] = complete
    if errors:
        run.metrics["write_error"] = errors[0]  # the first: the others follow from it
    return CosimResult(run, service, folder, events, log, periods=periods,
                       ticks_written=ticklog.rows_written, truth_written=emu_result.truth_rows,
                       complete=complete, emulator=emu_result)


def write_fault_log(path: Path, log: Sequence[tuple[float, str, str | None, str]]) -> None:
    """``faults.csv``: ``t`` [s], ``kind``, ``target`` (message or signal, empty: all),
    ``edge`` (begin/end) of every fault, in time order."""
    from hil.common.outputs import atomic_text

    lines = ["t,kind,target,edge"] + [f"{t:.6f},{k},{m or ''},{e}" for t, k, m, e in log]
    atomic_text(path, "\n".join(lines) + "\n")


def first_state_after(result: CosimResult, t0: float, state: str) -> float:
    """The first time >= ``t0`` [s] the service entered ``state`` (events), else NaN."""
    for t, kind, f in result.events:
        if kind == "state" and f.get("new") == state and t >= t0 - 1e-9:
            return t
    return math.nan
