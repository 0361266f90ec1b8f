"""Deterministic co-simulation of the plant emulator and the controller service on one bus,
one thread, virtual time, with faults: the engine of the fault matrix and the soak.

Per control period ``k`` (the order of the lockstep protocol, without any waiting):

1. the emulator sends OPERATOR_CMD (when due) and the sensor set through its bus, after the
   sensor faults changed the reading and through a :class:`~hil.can.faults.FaultInjectingBus`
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.factory import make_controller
from controller.params import ControllerParams
from hil.can.codec import Codec
from hil.can.faults import Fault, FaultInjectingBus
from hil.can.memorybus import MemoryBus
from hil.rt.clock import VirtualClock
from hil.rt.emulator import Emulator
from hil.rt.service import ControllerService, ServiceConfig, TickRecord
from hil.runs.ticklog import TickRecorder, fanout, join_files
from hil.sim.batch import RunResult
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig, SensorReading

SENSOR_FAULTS = ("stuck", "bias", "noise", "spike")
#: sensor signal -> SensorReading field (q1..q3 index the link angles)
SENSOR_SIGNALS = ("omega", "p1", "p2", "Ps", "q1", "q2", "q3")

_channels = itertools.count()


@dataclass(frozen=True)
class SensorFault:
    """A sensor that goes wrong while ``start_s <= t < start_s + duration_s`` (plant time):
    ``stuck`` (holds its value at the fault's start), ``bias`` (+``param``), ``noise``
    (+ N(0, ``param``), seeded), ``spike`` (+``param`` for one sample at the start). Units of
    the signal (rad/s, bar, rad)."""

    kind: str
    signal: str
    start_s: float
    duration_s: float
    param: float = 0.0

    def __post_init__(self) -> None:
        from hil.can.faults import FaultError

        if self.kind not in SENSOR_FAULTS:
            raise FaultError(f"sensor fault {self.kind!r}: allowed {', '.join(SENSOR_FAULTS)}")
        if self.signal not in SENSOR_SIGNALS:
            raise FaultError(f"sensor fault {self.kind}: signal {self.signal!r}: allowed "
                             f"{', '.join(SENSOR_SIGNALS)}")


class SensorFaults:
    """A ``reading_filter`` for the emulator applying :class:`SensorFault` s."""

    def __init__(self, faults: Sequence[SensorFault], seed: int = 0) -> None:
        self.faults = tuple(faults)
        self._held: dict[int, float] = {}
        self._spiked: set[int] = set()
        self._rng = np.random.default_rng(seed)
        self.log: list[tuple[float, str, str, str]] = []
        self._was: list[bool] = [False] * len(self.faults)

    def __call__(self, r: SensorReading, t: float) -> SensorReading:
        for i, f in enumerate(self.faults):
            on = f.start_s <= t < f.start_s + f.duration_s
            if on != self._was[i]:
                self.log.append((t, f.kind, f.signal, "begin" if on else "end"))
                self._was[i] = on
            if not on:
                continue
            v = _get(r, f.signal)
            if f.kind == "stuck":
                v = self._held.setdefault(i, v)
            elif f.kind == "bias":
                v += f.param
            elif f.kind == "noise":
                v += f.param * float(self._rng.standard_normal())
            elif f.kind == "spike" and i not in self._spiked:
                self._spiked.add(i)
                v += f.param
            r = _set(r, f.signal, v)
        return r


def _get(r: SensorReading, name: str) -> float:
    if name.startswith("q"):
        return r.q[int(name[1]) - 1]
    return float(getattr(r, name))


def _set(r: SensorReading, name: str, v: float) -> SensorReading:
    if name.startswith("q"):
        q = list(r.q)
        q[int(name[1]) - 1] = v
        return replace(r, q=(q[0], q[1], q[2]))
    changes: dict[str, Any] = {name: v}
    return replace(r, **changes)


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
) -> CosimResult:
    """Run ``scenario`` with the faults (module docstring); ``plant_hook(emulator, t)`` is
    called before each period's integration (plant faults change the plant there),
    ``on_period(t)`` [s] once a simulated second (progress, memory samples);
    ``timeseries``: also write the joined ``timeseries.csv``; ``stop``: end early (checked
    once a simulated second; :attr:`CosimResult.complete` is then False)."""
    folder = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hil-cosim-"))
    folder.mkdir(parents=True, exist_ok=True)
    channel = f"cosim-{next(_channels)}-{id(folder)}"
    codec_c, codec_p = Codec(), Codec()
    inner_c = MemoryBus(channel)  # the receivers drop foreign identifiers themselves
    inner_p = MemoryBus(channel)
    clock = VirtualClock()
    emulator_ref: list[Emulator] = []
    bus_p = FaultInjectingBus(inner_p, plant_faults, clock=lambda: emulator_ref[0].plant.t,
                              db=codec_p.db)
    bus_c = FaultInjectingBus(inner_c, controller_faults, clock=clock.now, db=codec_c.db)
    events: list[tuple[float, str, dict[str, Any]]] = []
    ticklog = TickRecorder(folder / "ticks.csv")

    def on_event(kind: str, fields_: dict[str, Any]) -> None:
        events.append((clock.now(), kind, fields_))

    service = ControllerService(bus_c, codec_c, make_controller(controller, params),
                                params.dt_s, clock, config=service_config,
                                on_tick=fanout(ticklog), on_event=on_event, params=params)
    emu = Emulator(bus_p, codec_p, scenario, sensors=sensors, seed=seed,
                   truth_path=folder / "truth.csv")
    emulator_ref.append(emu)
    sf = SensorFaults(sensor_faults, seed=seed) if sensor_faults else None
    emu.reading_filter = sf
    n = round(scenario.duration_s / emu.period)
    per_second = max(1, round(1.0 / emu.period))
    service.start()
    inbox = emu.inbox
    periods = 0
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
                if stop is not None and stop.is_set():
                    break
            if k < n:
                if plant_hook is not None:
                    plant_hook(emu, emu.plant.t)
                emu.plant.advance(emu.period)
    finally:
        service.close()
        ticklog.close()
        emu.close()
        bus_c.shutdown()
        bus_p.shutdown()
    run = join_files(folder / "ticks.csv", folder / "truth.csv", True,
                     emu.plant.relief_open_time_s, scenario.name, controller, params.name,
                     timeseries=folder / "timeseries.csv" if timeseries else None)
    log = sorted([*bus_p.log, *bus_c.log, *((t, k, s, e) for t, k, s, e in
                                            (sf.log if sf else []))], key=lambda x: x[0])
    write_fault_log(folder / "faults.csv", log)
    run.metrics["complete"] = periods == n + 1
    return CosimResult(run, service, folder, events, log, periods=periods,
                       ticks_written=ticklog.rows_written, truth_written=emu.truth_rows,
                       complete=periods == n + 1)


def write_fault_log(path: Path, log: Sequence[tuple[float, str, str | None, str]]) -> None:
    """``faults.csv``: ``t`` [s], ``kind``, ``target`` (message or signal, empty: all),
    ``edge`` (begin/end) of every fault, in time order."""
    from hil.runs.outputs import atomic_text

    lines = ["t,kind,target,edge"] + [f"{t:.6f},{k},{m or ''},{e}" for t, k, m, e in log]
    atomic_text(path, "\n".join(lines) + "\n")


def first_state_after(result: CosimResult, t0: float, state: str) -> float:
    """The first time >= ``t0`` [s] the service entered ``state`` (events), else NaN."""
    for t, kind, f in result.events:
        if kind == "state" and f.get("new") == state and t >= t0 - 1e-9:
            return t
    return math.nan
