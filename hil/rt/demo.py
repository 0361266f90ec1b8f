"""``hil demo``: the plant emulator and the controller service together on one bus.

Both run in this process on their own threads, each with its own bus handle and codec, so the
frames really go through the bus (python-can's ``virtual`` interface by default: no hardware,
no vcan). Real time by default; ``lockstep`` runs as fast as it can on virtual time.

The run is written like ``hil simulate``'s: one row per controller tick, the controller's
diagnostics beside the plant's ground truth at the sensor sample that tick used.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from controller.factory import make_controller
from controller.params import ControllerParams
from hil.can import frames
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.rt.clock import MonotonicClock, VirtualClock
from hil.rt.emulator import Emulator, EmulatorResult
from hil.rt.service import ControllerService, ServiceConfig, TickRecord
from hil.runs.ticklog import TickRecorder, fanout, join_files
from hil.sim.batch import RunResult
from hil.telemetry.service import ServiceTelemetry
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig


@dataclass
class DemoResult:
    run: RunResult
    emulator: EmulatorResult
    service: ControllerService
    folder: Path  #: where ticks.csv, truth.csv (and timeseries.csv) were written


def run_demo(
    scenario: Scenario,
    controller: str,
    params: ControllerParams,
    interface: str = "virtual",
    channel: str = "swing-hil-demo",
    lockstep: bool = False,
    sensors: SensorConfig | None = None,
    plant_dt: float = 0.0005,
    seed: int = 0,
    service_config: ServiceConfig | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    on_event: Callable[[str, dict], None] | None = None,
    on_status: Callable[[ControllerService, Emulator], None] | None = None,
    status_every_s: float = 0.25,
    telemetry: ServiceTelemetry | None = None,
    truth_sink: Callable[[object], None] | None = None,
    stop: threading.Event | None = None,
    out_dir: Path | None = None,
) -> DemoResult:
    """Run the emulator and the controller service on one bus; return the joined run.

    Both sides stream to disk as they run (``out_dir``, default a temporary folder):
    ``ticks.csv`` (every controller tick) and ``truth.csv`` (the plant each period); the
    joined ``timeseries.csv`` is written after the run, streaming as well, so memory stays
    bounded for any duration. ``stop`` (set by a signal handler) ends the run early; the
    result then holds what ran and ``run.metrics["complete"]`` is False.
    """
    folder = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hil-demo-"))
    folder.mkdir(parents=True, exist_ok=True)
    codec_c, codec_p = Codec(), Codec()
    input_ids = [codec_c.frame_id(n) for n in frames.INPUTS]
    bus_c = open_bus(interface, channel, can_filters=id_filters(input_ids))
    bus_p = open_bus(interface, channel, can_filters=id_filters([codec_p.frame_id("VALVE_CMD")]))
    ticklog = TickRecorder(folder / "ticks.csv")

    def collect(rec: TickRecord) -> None:
        ticklog(rec)
        if on_tick is not None:
            on_tick(rec)

    clock = VirtualClock() if lockstep else MonotonicClock()
    events = [e for e in (on_event, telemetry.on_event if telemetry else None) if e]

    def event(kind: str, fields: dict) -> None:
        for sink in events:
            sink(kind, fields)

    service = ControllerService(
        bus_c, codec_c, make_controller(controller, params), params.dt_s, clock,
        config=service_config, on_tick=fanout(collect, telemetry.on_tick if telemetry else None),
        on_event=event, params=params,
    )
    if telemetry is not None:
        telemetry.attach(service, params, controller, codec_c.path,
                         extra={"scenario": scenario.name, "mode": "lockstep" if lockstep
                                else "realtime", "interface": interface, "channel": channel})
    emulator = Emulator(bus_p, codec_p, scenario, sensors=sensors, plant_dt=plant_dt, seed=seed,
                        on_truth=truth_sink, truth_path=folder / "truth.csv")
    if stop is not None:
        emulator.stop_event = stop  # a signal ends the plant's loop, which ends the run
    service.start()
    runner = (lambda: service.run_lockstep()) if lockstep else (lambda: service.run_realtime())
    thread = threading.Thread(target=runner, name="controller-service", daemon=True)
    thread.start()
    service.ready.wait(timeout=10.0)  # start the plant's clock once the service ticks
    stop_status = threading.Event()
    status_thread = None
    if on_status is not None:
        def status_loop() -> None:
            while not stop_status.wait(status_every_s):
                on_status(service, emulator)
        status_thread = threading.Thread(target=status_loop, name="status", daemon=True)
        status_thread.start()
    try:
        emu = emulator.run_lockstep() if lockstep else emulator.run_realtime()
    finally:
        service.stop_event.set()
        emulator.stop_event.set()
        thread.join(timeout=5.0)
        stop_status.set()
        if status_thread is not None:
            status_thread.join(timeout=1.0)
        service.close()
        time.sleep(0.02)
        bus_c.shutdown()
        bus_p.shutdown()
        ticklog.close()
        emulator.close()
    run = join_files(folder / "ticks.csv", folder / "truth.csv", lockstep, emu.relief_open_s,
                     scenario.name, controller, params.name,
                     timeseries=folder / "timeseries.csv")
    run.metrics.update(
        complete=not (stop is not None and stop.is_set()) and emu.sim_s + 1e-9 >= (
            round(scenario.duration_s / emu_period(codec_p)) * emu_period(codec_p)),
        sim_seconds=emu.sim_s, wall_seconds=emu.wall_s,
        realtime_factor=emu.sim_s / emu.wall_s if emu.wall_s > 0 else float("inf"),
    )
    return DemoResult(run, emu, service, folder)


def emu_period(codec: Codec) -> float:
    """The emulator's sensor period [s] (SWING_STATE's cycle time)."""
    return codec.cycle_time_s("SWING_STATE")


def bus_metrics(result: DemoResult) -> dict[str, object]:
    """Frames, rejects and tick timing of a demo (for metrics.json and the summary)."""
    svc = result.service
    st = svc.stats
    wall = max(result.emulator.wall_s, 1e-9)
    sent_ctrl = sum(svc.sent.values())
    lat, comp, s2c = st.lateness, st.compute, st.set_to_send
    return {
        "ticks": st.ticks,
        "overruns": st.overruns,
        "missed_deadlines": st.missed_deadlines,
        "lateness_p50_ms": lat.percentile(50) * 1e3,
        "lateness_p99_ms": lat.percentile(99) * 1e3,
        "lateness_max_ms": lat.percentile(100) * 1e3,
        "compute_p50_ms": comp.percentile(50) * 1e3,
        "compute_p99_ms": comp.percentile(99) * 1e3,
        "sample_to_command_p50_ms": s2c.percentile(50) * 1e3,
        "sample_to_command_p99_ms": s2c.percentile(99) * 1e3,
        "loop_delay_estimate_p99_ms": svc.delay.hist.percentile(99) * 1e3,
        "long_delay_switches": svc.delay.switches,
        "pressure_limited": svc.limiter.active if svc.limiter is not None else 0,
        "frames_sent_controller": sent_ctrl,
        "frames_sent_emulator": result.emulator.frames_sent,
        "frames_per_s": (sent_ctrl + result.emulator.frames_sent) / wall,
        "frames_accepted_controller": dict(svc.codec.accepted),
        "frames_rejected_controller": svc.codec.reject_totals(),
        "frames_clipped_controller": svc.codec.clip_totals(),
        "frames_clipped_emulator": result.emulator.clipped,
        "valve_cmds_accepted_emulator": result.emulator.valve_cmds,
        "send_errors_controller": svc.send_errors,
        "final_state": svc.state.name,
        "realtime": svc.realtime.as_dict() if svc.realtime is not None else None,
    }
