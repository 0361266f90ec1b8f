"""``hil demo``: the plant emulator and the controller service together on one bus.

In real time (the default) the plant emulator runs in a process of its own on the
``swinghil`` interface (processes on one machine on one bus, no hardware, no vcan) and the
service in this one; ``lockstep`` runs both in this process on python-can's ``virtual`` bus
as fast as it can on virtual time. Either way the frames really go through a bus.

The run is written like ``hil simulate``'s: one row per controller tick, the controller's
diagnostics beside the plant's ground truth at the sensor sample that tick used.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.nominal import NominalModel, table2_model
from controller.params import ControllerParams
from controller.types import Measurement
from hil.app import ServiceSetup, build_service, input_bus
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.common.child import hil_command
from hil.common.lifetime import child_env
from hil.emulator.node import Emulator, EmulatorResult
from hil.faults.plan import FaultPlan, plant_side_plan
from hil.runs.join import join_files
from hil.runs.run import RunResult
from hil.service.service import ControllerService, ServiceConfig, TickRecord
from hil.service.state import State
from hil.service.ticklog import fanout
from hil.telemetry.service import ServiceTelemetry
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig

log = logging.getLogger("hil.harness.demo")


@dataclass
class DemoResult:
    run: RunResult
    emulator: EmulatorResult
    service: ControllerService
    folder: Path  #: where ticks.csv, truth.csv (and timeseries.csv) were written


#: real-time settings of the demo's two processes where the machine permits them: the tick
#: thread on the last CPU with SCHED_FIFO 50, the plant on the first with SCHED_FIFO 40, memory
#: locked (both processes also shorten the GIL switch interval to 200 us: see ServiceConfig)
DEMO_CONTROLLER_RT: dict[str, Any] = {"realtime_priority": 50, "lock_memory": True}
DEMO_PLANT_RT = {"priority": 40}


def demo_cpus() -> tuple[int, int]:
    """(plant CPU, controller CPU), or (-1, -1) on a single-CPU machine (no pinning)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return (cpus[0], cpus[-1]) if len(cpus) >= 2 else (-1, -1)


#: after the service's neutral command and final status, this long before its bus is shut
#: down [s] (the frames leave the socket first)
CLOSE_SETTLE_S = 0.02

#: the measurement a warm-up step is given: at rest, no pressure, no command (its result
#: is thrown away; only the code paths matter)
WARM_UP_MEASUREMENT = Measurement(t=0.0, omega=0.0, p1=0.0, p2=0.0, Ps=0.0, q=(0.0, 0.0, 0.0),
                                  omega_input=0.0)


def warm_up(controller: Any) -> None:
    """One ``reset`` and one ``step`` of a copy of ``controller`` (its own state untouched:
    the service resets it when it first goes ACTIVE): the first call of the control law's
    compiled kernels and Python paths costs ~0.3 ms more than the next (measured here: reset
    0.25 -> 0.09 ms, step 0.20 -> 0.06 ms), paid now instead of in the first ACTIVE tick. A
    controller that cannot be copied or fails on this input is simply not warmed up."""
    try:
        twin = copy.deepcopy(controller)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. a division by the zero pressures
            twin.reset(WARM_UP_MEASUREMENT)
            twin.step(WARM_UP_MEASUREMENT)
    except Exception as exc:  # noqa: BLE001 - a warm-up never stops a run
        log.debug("controller warm-up skipped: %s", exc)


@contextlib.contextmanager
def spawn_affinity(cpu: int) -> Iterator[None]:
    """Within: this thread runs on ``cpu`` only (< 0, or no affinity calls: unchanged), so a
    process spawned here starts there. The service's real-time set-up pins this thread to
    the controller's CPU; the plant process would otherwise inherit that and spend its
    start-up (imports, the plant's compilation: seconds in a fresh install) on the tick
    thread's CPU, competing with the threads that must hand the tick thread the GIL, while
    the first ticks run (a tick 18 ms late in INIT was seen). It pins itself to ``cpu``
    only once its loop starts."""
    if cpu < 0 or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)  # pid 0: this thread
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:  # a CPU not allowed here: spawn as before
        log.info("plant process not started on CPU %d: %s", cpu, exc)
        yield
        return
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def run_demo(
    scenario: Scenario,
    controller: str,
    params: ControllerParams,
    interface: str | None = None,
    channel: str | None = None,
    lockstep: bool = False,
    sensors: SensorConfig | None = None,
    plant_dt: float = 0.0005,
    seed: int = 0,
    service_config: ServiceConfig | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    on_event: Callable[[str, dict], None] | None = None,
    on_status: Callable[[ControllerService, Emulator | None], None] | None = None,
    status_every_s: float = 0.25,
    telemetry: ServiceTelemetry | None = None,
    truth_sink: Callable[[object], None] | None = None,
    stop: threading.Event | None = None,
    out_dir: Path | None = None,
    sensors_name: str = "scenario",
    realtime_defaults: bool = True,
    truth_connect: str | None = None,
    machine_id: str = "excavator-1",
    faults: Sequence[str] = (),
    j1939: bool = False,
    model: NominalModel | None = None,
    sidecars: Sequence[Callable[[ControllerService], Any]] = (),
) -> DemoResult:
    """Run the emulator and the controller service on one bus; return the joined run.

    Real time (the default) runs the plant emulator in its **own process** (``hil emulator``
    on the ``swinghil`` interface, :mod:`hil.can.udsbus`) and the service in this one, so the
    plant's RK4 never holds the tick thread's GIL; with ``realtime_defaults`` both get CPU
    pinning, SCHED_FIFO and locked memory where permitted (what was applied is logged and in
    ``metrics.json``). Lockstep, or ``interface="virtual"``, runs both in this process on
    their own threads.

    Both sides stream to disk as they run (``out_dir``, default a temporary folder):
    ``ticks.csv`` (every controller tick) and ``truth.csv`` (the plant each period); the
    joined ``timeseries.csv`` is written after the run, streaming as well, so memory stays
    bounded for any duration. ``stop`` (set by a signal handler) ends the run early; the
    result then holds what ran and ``run.metrics["complete"]`` is False. ``j1939``: both
    sides are J1939 nodes and claim their addresses first (docs/spec/j1939.md; not in the
    lockstep co-simulation with faults). ``model``: the controller's nominal model
    (controller.nominal; None: Table 2); the plant keeps the scenario's machine.
    ``sidecars``: more sidecar factories for the service (hil.app.assembly.SidecarFactory;
    not in the lockstep co-simulation with faults), e.g. a test rig's fault memory feed.
    """
    folder = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hil-demo-"))
    folder.mkdir(parents=True, exist_ok=True)
    plan = plant_side_plan(scenario, faults, Codec())
    if lockstep and plan:
        # a lockstep controller ticks on each complete sensor set: a fault that drops one
        # would stop both sides for good; the co-simulation runs the same service, emulator
        # and faults in one thread on one virtual clock instead (hil/harness/cosim.py)
        return _cosim_demo(scenario, controller, params, sensors, seed, service_config,
                           on_tick, on_event, telemetry, stop, folder, plan, model)
    if interface is None:
        interface = "virtual" if lockstep else "swinghil"
    if channel is None:
        channel = f"swing-hil-demo-{os.getpid()}"
    in_process = lockstep or interface == "virtual"
    # ends the run: a signal (the caller's ``stop``), or a record that cannot be written
    stop = stop if stop is not None else threading.Event()
    plant_cpu, ctrl_cpu = demo_cpus()
    if service_config is None:
        service_config = ServiceConfig()
    if realtime_defaults and not lockstep:
        service_config = dataclasses.replace(service_config, cpu=ctrl_cpu, **DEMO_CONTROLLER_RT)
    sidecars = tuple(sidecars)
    if j1939:
        from hil.app.j1939 import j1939_sidecar

        service_config = dataclasses.replace(service_config, j1939_enabled=True)
        sidecars = (j1939_sidecar(service_config, machine_id, params.name), *sidecars)
    running = build_service(
        ServiceSetup(params, controller, service_config, lockstep=lockstep,
                     tick_log=folder / "ticks.csv", sidecars=sidecars, model=model),
        input_bus(interface, channel), on_tick=(on_tick,), on_event=(on_event,),
        telemetry=telemetry,
        telemetry_extra={"scenario": scenario.name, "mode": "lockstep" if lockstep
                         else "realtime", "interface": interface, "channel": channel})
    service, codec_c, ticklog = running.service, running.codec, running.ticklog
    assert ticklog is not None  # setup.tick_log
    ticklog.stream.on_error = lambda _why: stop.set()  # a full disk: stop, keep what is there
    warm_up(service.controller)  # first-call costs before the loop's first deadline
    running.start()
    thread = threading.Thread(target=running.run, name="controller-service", daemon=True)
    thread.start()
    service.ready.wait(timeout=10.0)  # start the plant's clock once the service ticks
    try:
        if in_process:
            emu = _plant_in_thread(service, scenario, sensors, plant_dt, seed, truth_sink, stop,
                                   folder, lockstep, interface, channel, on_status,
                                   status_every_s, plan, j1939)
        else:
            plant_rt = ({**DEMO_PLANT_RT, "cpu": plant_cpu} if realtime_defaults else {})
            emu = _plant_in_process(service, scenario, sensors_name, plant_dt, seed, stop,
                                    folder, interface, channel, on_status, status_every_s,
                                    plant_rt, truth_connect, machine_id, faults, j1939)
    finally:
        running.stop()
        thread.join(timeout=5.0)
        running.close(settle_s=CLOSE_SETTLE_S)  # neutral, status; the bus; the tick log
    run = join_files(folder / "ticks.csv", folder / "truth.csv", lockstep, emu.relief_open_s,
                     scenario.name, controller, params.name,
                     timeseries=folder / "timeseries.csv")
    period = codec_c.cycle_time_s("SWING_STATE")
    errors = [e for e in (ticklog.stream.error, emu.write_error, run.metrics.get("write_error"))
              if e]
    if errors:
        run.metrics["write_error"] = errors[0]  # the first: the others follow from it
    run.metrics.update(
        complete=not stop.is_set() and not errors and emu.sim_s + 1e-9 >= (
            round(scenario.duration_s / period) * period),
        sim_seconds=emu.sim_s, wall_seconds=emu.wall_s,
        realtime_factor=emu.sim_s / emu.wall_s if emu.wall_s > 0 else float("inf"),
        plant_clock_slips=emu.slips,
        plant_stalls_caught_up=emu.caught_up,
        plant_in_own_process=not in_process,
    )
    if emu.failed:
        run.metrics.update(complete=False, plant_error=emu.failed)
    if emu.faults:
        run.metrics["faults"] = emu.faults
    return DemoResult(run, emu, service, folder)


def _cosim_demo(scenario: Scenario, controller: str, params: ControllerParams,
                sensors: SensorConfig | None, seed: int, service_config: ServiceConfig | None,
                on_tick: Callable[[TickRecord], None] | None,
                on_event: Callable[[str, dict], None] | None,
                telemetry: ServiceTelemetry | None, stop: threading.Event | None,
                folder: Path, plan: FaultPlan, model: NominalModel | None = None
                ) -> DemoResult:
    """The lockstep demo with faults (see :func:`run_demo`)."""
    from hil.harness.cosim import run_cosim

    def attach(service: ControllerService) -> None:
        if telemetry is not None:
            telemetry.attach(service, service.params, controller, service.codec.path,
                             extra={"scenario": scenario.name, "mode": "lockstep",
                                    "interface": "memory (co-simulation)",
                                    "model": (model or table2_model()).record()})

    ticks = fanout(on_tick, telemetry.on_tick if telemetry else None)
    sinks = [e for e in (on_event, telemetry.on_event if telemetry else None) if e]

    def event(kind: str, fields: dict) -> None:
        for sink in sinks:
            sink(kind, fields)

    res = run_cosim(scenario, params, controller, sensors=sensors, seed=seed,
                    service_config=service_config, out_dir=folder, stop=stop, plan=plan,
                    on_tick=ticks, on_event=event, on_service=attach, model=model)
    assert res.emulator is not None
    res.run.metrics.update(sim_seconds=res.emulator.sim_s, wall_seconds=res.emulator.wall_s,
                           plant_clock_slips=0, plant_in_own_process=False,
                           co_simulation=True)
    if res.emulator.faults:
        res.run.metrics["faults"] = res.emulator.faults
    return DemoResult(res.run, res.emulator, res.service, folder)


def _status_loop(service: ControllerService, emulator: Emulator | None,
                 on_status: Callable[[ControllerService, Emulator | None], None] | None,
                 every_s: float) -> tuple[threading.Event, threading.Thread | None]:
    stop_status = threading.Event()
    if on_status is None:
        return stop_status, None

    def loop() -> None:
        while not stop_status.wait(every_s):
            on_status(service, emulator)

    th = threading.Thread(target=loop, name="status", daemon=True)
    th.start()
    return stop_status, th


def _plant_in_thread(service: ControllerService, scenario: Scenario,
                     sensors: SensorConfig | None, plant_dt: float, seed: int,
                     truth_sink: Callable[[object], None] | None,
                     stop: threading.Event | None, folder: Path, lockstep: bool,
                     interface: str, channel: str,
                     on_status: Callable[[ControllerService, Emulator | None], None] | None,
                     status_every_s: float, plan: FaultPlan | None = None,
                     j1939: bool = False) -> EmulatorResult:
    codec_p = Codec()
    bus_p = open_bus(interface, channel, can_filters=id_filters([codec_p.frame_id("VALVE_CMD")]))
    emulator = Emulator(bus_p, codec_p, scenario, sensors=sensors, plant_dt=plant_dt, seed=seed,
                        on_truth=truth_sink, truth_path=folder / "truth.csv", faults=plan)
    if stop is not None:
        emulator.stop_event = stop  # a signal ends the plant's loop, which ends the run
    plant_node = None
    if j1939:
        from hil.emulator.j1939 import PlantNode

        plant_node = PlantNode(emulator, bus_p)
        plant_node.start()
    stop_status, status_thread = _status_loop(service, emulator, on_status, status_every_s)
    try:
        return emulator.run_lockstep() if lockstep else emulator.run_realtime()
    except TimeoutError as exc:  # lockstep: the controller stopped answering
        res = emulator.partial_result()
        res.failed = str(exc)
        return res
    finally:
        if emulator.stop_event is not stop:
            # ends this emulator only: the caller's ``stop`` says whether a signal stopped
            # the run, so setting it here would mark every finished run incomplete
            emulator.stop_event.set()
        stop_status.set()
        if status_thread is not None:
            status_thread.join(timeout=1.0)
        if plant_node is not None:
            plant_node.close()
        bus_p.shutdown()
        emulator.close()


def _plant_in_process(service: ControllerService, scenario: Scenario, sensors_name: str,
                      plant_dt: float, seed: int, stop: threading.Event | None, folder: Path,
                      interface: str, channel: str,
                      on_status: Callable[[ControllerService, Emulator | None], None] | None,
                      status_every_s: float, plant_rt: dict[str, int],
                      truth_connect: str | None, machine_id: str,
                      faults: Sequence[str] = (), j1939: bool = False) -> EmulatorResult:
    """``hil emulator`` as a child process on the same bus; its summary JSON is the result."""
    truth = folder / "truth.csv"
    cmd = [*hil_command("emulator"), "--interface", interface,
           "--channel", channel, "--scenario", scenario.source or scenario.name,
           "--sensors", sensors_name, "--seed", str(seed), "--plant-dt", repr(plant_dt),
           "--out", str(truth), "--log-level", "WARNING"]
    if plant_rt.get("priority"):
        cmd += ["--realtime-priority", str(plant_rt["priority"])]
    if plant_rt.get("cpu", -1) >= 0:
        cmd += ["--cpu", str(plant_rt["cpu"])]
    if truth_connect:
        cmd += ["--zenoh-connect", truth_connect, "--machine-id", machine_id]
    for f in faults:
        cmd += ["--fault", f]
    if j1939:
        cmd.append("--j1939")
    log_path = folder / "emulator.log"
    stop_status, status_thread = _status_loop(service, None, on_status, status_every_s)
    with log_path.open("w") as logf:
        with spawn_affinity(plant_rt.get("cpu", -1)):
            # child_env: the plant process ends with this one, even if this one is killed
            proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=child_env())
        stopped = False
        try:
            while proc.poll() is None:
                if stop is not None and stop.wait(0.05):
                    stopped = True
                    proc.terminate()  # it writes its truth and summary, then exits 0
                    proc.wait(timeout=30)
                    break
                if stop is None:
                    time.sleep(0.05)
        finally:
            if proc.poll() is None:
                proc.kill()
            # reaped here, also after a failure or Ctrl-C: a killed child nobody waits for
            # stays a zombie until this process exits (SIGKILL cannot be ignored: at once)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=REAP_TIMEOUT_S)
            stop_status.set()
            if status_thread is not None:
                status_thread.join(timeout=1.0)
    summary_path = truth.with_suffix(".json")
    if stopped and not summary_path.is_file():
        # stopped before the plant had installed its signal handler (still importing)
        return _partial_plant_result(scenario, truth, None)
    sm = _plant_summary(summary_path)
    wrote_error = sm is not None and bool(sm.get("write_error"))  # its summary says what failed
    if (proc.returncode not in (0, -signal.SIGTERM) and not wrote_error) or sm is None:
        # the plant died: keep what it streamed (truth.csv up to its last flush)
        if _disk_full(folder):  # it could not write its truth, summary or log: say that once
            res = _partial_plant_result(scenario, truth, proc.returncode)
            res.write_error = (f"writing {truth} failed: no space left on the disk (the plant "
                               f"process exited with {proc.returncode})")
            return res
        log.error("the plant emulator process failed (exit %s); its log %s: %s",
                  proc.returncode, log_path, _tail(log_path))
        return _partial_plant_result(scenario, truth, proc.returncode)
    return EmulatorResult(
        rows=[], scenario=sm["scenario"], frames_sent=sm["frames_sent"],
        valve_cmds=sm["valve_cmds_accepted"], relief_open_s=sm["relief_open_s"],
        wall_s=sm["wall_s"], sim_s=sm["sim_s"], slips=sm.get("clock_slips", 0),
        slipped_s=sm.get("clock_slipped_s", 0.0), caught_up=sm.get("clock_caught_up", 0),
        caught_up_s=sm.get("clock_caught_up_s", 0.0), clipped=sm.get("clipped"), truth_path=truth,
        truth_rows=sm.get("truth_rows", 0), realtime=sm.get("realtime"),
        faults=sm.get("faults", []), rejected=sm.get("rejected"),
        discarded_at_start=sm.get("discarded_at_start", 0),
        write_error=sm.get("write_error") or "", actuation=sm.get("actuation"),
    )


#: how long the teardown waits for a killed plant process to be reaped [s] (SIGKILL acts at
#: once; the bound only keeps a stuck kernel from hanging the teardown)
REAP_TIMEOUT_S = 5.0

#: free space below which a folder's disk counts as full [bytes] (a few file-system blocks)
DISK_FULL_BYTES = 64 * 1024


def _disk_full(folder: Path) -> bool:
    """True when the disk of ``folder`` has (almost) no space left for unprivileged writes."""
    try:
        return shutil.disk_usage(folder).free < DISK_FULL_BYTES
    except OSError:
        return False


def _plant_summary(path: Path) -> dict[str, Any] | None:
    """The plant process's summary JSON (None: missing or unreadable, e.g. cut short)."""
    try:
        return json.loads(path.read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return None


def _tail(path: Path, chars: int = 400) -> str:
    """The end of a log file (empty when it cannot be read)."""
    try:
        return path.read_text(errors="replace")[-chars:].strip()
    except OSError:
        return ""


def _partial_plant_result(scenario: Scenario, truth: Path, code: int | None
                          ) -> EmulatorResult:
    """What a plant process that died (or was stopped, ``code`` None) left: its streamed
    truth rows."""
    rows, sim_s, relief_rows, period, valve_cmds = 0, 0.0, 0, 0.005, 0
    if not truth.is_file():  # stopped or died before its first row: an empty table
        from hil.common.outputs import atomic_text
        from hil.emulator.node import TRUTH_COLUMNS

        with contextlib.suppress(OSError):  # a full disk: the join then has no truth file
            atomic_text(truth, ",".join(TRUTH_COLUMNS) + "\n")
    if truth.is_file():
        from hil.runs.join import iter_csv

        header, it = iter_csv(truth)
        ti, ri = header.index("t"), header.index("relief_open")
        vi = header.index("valve_cmds")  # VALVE_CMDs accepted so far, in every row
        prev = None
        for r in it:
            rows += 1
            valve_cmds = int(r[vi])
            if prev is not None:
                period = r[ti] - prev
            prev = r[ti]
            sim_s = r[ti]
            relief_rows += r[ri] > 0.0
    # the frames it sent are only counted in its summary: not known here (None), never a
    # number that was not measured
    return EmulatorResult(rows=[], scenario=scenario.name, frames_sent=None,
                          valve_cmds=valve_cmds,
                          relief_open_s=relief_rows * period, wall_s=sim_s, sim_s=sim_s,
                          truth_path=truth if truth.is_file() else None, truth_rows=rows,
                          failed="" if code is None else
                          f"plant emulator process exited with {code}")


def emu_period(codec: Codec) -> float:
    """The emulator's sensor period [s] (SWING_STATE's cycle time)."""
    return codec.cycle_time_s("SWING_STATE")


def state_at_plant_end(run: RunResult) -> str | None:
    """The controller's state in the run's last row, the plant's end (None: no such row).
    The service itself ends SAFE in real time, by design: once the plant has stopped, its
    inputs go stale."""
    st = run.columns.get("state")
    if st is None or len(st) == 0 or not math.isfinite(float(st[-1])):
        return None
    return State(int(st[-1])).name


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
        # how the ticks used the sensor sets (docs/realtime.md, the lock offset)
        "ticks_without_new_set": st.ticks_without_new_set,
        "sets_unused": st.sets_unused,
        "late_sets": st.late_sets,
        "late_sets_caught": st.late_sets_caught,
        "late_set_wait_p99_ms": st.waited.percentile(99) * 1e3,
        # jumps of the tick grid to the sensor schedule: 1 at start-up, +1 per lost lock
        "phase_lock_acquisitions": svc.lock.acquisitions if svc.lock is not None else 0,
        # the estimate ARC-N is told (its horizon: rounded to 0.5 ms sub-steps)
        "loop_delay_estimate_p50_ms": svc.delay.hist.percentile(50) * 1e3,
        "loop_delay_estimate_p99_ms": svc.delay.hist.percentile(99) * 1e3,
        "long_delay_switches": svc.delay.switches,
        "pressure_limited": svc.limiter.active,
        "current_limited": svc.limiter.current_limited,
        "frames_sent_controller": sent_ctrl,
        "frames_sent_emulator": result.emulator.frames_sent,  # None: not known
        "frames_per_s": (None if result.emulator.frames_sent is None
                         else (sent_ctrl + result.emulator.frames_sent) / wall),
        "frames_accepted_controller": dict(svc.codec.accepted),
        "frames_rejected_controller": svc.codec.reject_totals(),
        "frames_clipped_controller": svc.codec.clip_totals(),
        "frames_clipped_emulator": result.emulator.clipped,
        "valve_cmds_accepted_emulator": result.emulator.valve_cmds,
        # the plant's side of E2E: VALVE_CMDs it rejected (per reason), and the stale frames
        # it dropped undecoded when its real-time loop began (docs/realtime.md, the plant
        # rejecting the first commands)
        "frames_rejected_emulator": result.emulator.rejected,
        "frames_discarded_at_start_emulator": result.emulator.discarded_at_start,
        # where the loop's delay went on the plant's side: its sets' send after the sample,
        # the commands' arrival, the plant step they act from (docs/performance.md, real
        # time against lockstep)
        "actuation_emulator": result.emulator.actuation,
        "send_errors_controller": svc.send_errors,
        "final_state": svc.state.name,
        "state_at_plant_end": state_at_plant_end(result.run),
        "realtime": svc.realtime.as_dict() if svc.realtime is not None else None,
    }
