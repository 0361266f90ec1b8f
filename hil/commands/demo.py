"""``hil demo``: emulator + controller service on one bus, real time, with a live status."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from controller.nominal import NominalModel, table2_model
from controller.params import ControllerParams, load_controller_params
from hil.can.codec import Codec
from hil.commands import lab
from hil.commands.args import (
    SECONDS0,
    add_controller_args,
    add_fault_args,
    add_model_arg,
    add_plant_args,
    add_telemetry_arguments,
    load_checked_scenario,
    load_model,
    model_text,
    params_text,
    sensors_label,
    telemetry_from_args,
)
from hil.commands.signals import StopSignals
from hil.common.outputs import check_output_dir
from hil.common.progress import print_table, summary_table
from hil.emulator.node import Emulator
from hil.faults.plan import plant_side_plan
from hil.harness.demo import DemoResult, bus_metrics, run_demo
from hil.runs.results import default_run_dir, write_run
from hil.runs.verdict import load_bounds, verdict_line
from hil.service.service import ControllerService
from hil.telemetry.publisher import PlantTruthPublisher
from hil.telemetry.service import DEMO_LISTEN, print_endpoint, truth_record
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig, sensor_preset


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the full closed loop on a CAN bus (real time: the plant in its own process)",
        description="Runs the plant emulator and the ARC controller service together on one "
        "CAN bus and writes metrics.json, timeseries.csv and the paper's figures. Real time "
        "runs the plant as a separate process on the 'swinghil' interface (processes on one "
        "machine on one bus) with CPU pinning, SCHED_FIFO and locked memory where permitted; "
        "--lockstep runs both on python-can's virtual bus in this process.",
    )
    add_plant_args(p)
    add_controller_args(p)
    add_model_arg(p)
    p.add_argument("--interface", default=None,
                   help="python-can interface (default: swinghil in real time, virtual with "
                   "--lockstep; 'virtual' in real time runs the plant in this process)")
    p.add_argument("--channel", default=None,
                   help="python-can channel (default: one of its own per run)")
    p.add_argument("--no-realtime-setup", dest="realtime_setup", action="store_false",
                   help="do not pin CPUs, use SCHED_FIFO or lock memory")
    p.add_argument("--lockstep", action="store_true",
                   help="virtual time: one plant period per VALVE_CMD, as fast as possible")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a fresh folder under ./runs/)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--j1939", action="store_true",
                   help="both sides are J1939 nodes: each claims its address (J1939-81) before "
                   "its first frame (docs/spec/j1939.md)")
    add_fault_args(p)
    p.add_argument("--wait-for-subscriber", type=SECONDS0, default=0.0, metavar="S",
                   help="wait up to S seconds for a telemetry subscriber before starting "
                   "(so a recorder sees record 0)")
    add_telemetry_arguments(p, default_on=True)
    p.set_defaults(func=cmd_demo)


def _status_line(service: ControllerService, emulator: Emulator | None) -> None:
    """One line: the plant's truth when it runs in this process, else what the controller
    measured."""
    rec_cmd = service.last_command
    st = service.stats
    d = rec_cmd.diag if rec_cmd is not None else None
    if emulator is not None:
        ps = emulator.plant.state
        t, w, p1, p2, src = emulator.plant.t, ps.omega, ps.p1, ps.p2, ""
    else:
        latest = service.inputs.latest
        s_, p_ = latest.get("SWING_STATE"), latest.get("MOTOR_PRESSURES")
        t = st.ticks * service.dt_s
        w = s_.values["omega"] if s_ else float("nan")
        p1 = p_.values["p1"] if p_ else float("nan")
        p2 = p_.values["p2"] if p_ else float("nan")
        src = " (measured)"
        if s_ is None and p_ is None:  # the plant process has not sent a frame yet
            _write_status(f"t={t:5.2f}s {service.state.name:<6} waiting for the plant "
                          "emulator's first frames (its first start on this machine compiles "
                          "the plant: up to ~15 s)")
            return
    line = (
        f"t={t:5.2f}s {service.state.name:<6} "
        + (f"w_d={d.omega_d:+.4f} " if d else "w_d=   --   ")
        + f"w={w:+.4f} rad/s p1={p1:6.1f} p2={p2:6.1f} bar{src} "
        f"overruns={st.overruns} sent={sum(service.sent.values())} "
        f"rejected={sum(service.codec.reject_totals().values())}"
    )
    _write_status(line)


def _write_status(line: str) -> None:
    """The status line: rewritten in place on a terminal, one line each otherwise."""
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line[:160] + "\x1b[K")  # erase what a longer line left
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _rejects(counts: dict[str, int]) -> str:
    total = sum(counts.values())
    detail = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    return f"{total}" + (f" ({detail})" if detail else "")


def cmd_demo(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)  # the paper's figures in the run folder
    scenario = load_checked_scenario(args.scenario)
    plant_side_plan(scenario, args.fault, Codec())  # a bad --fault stops here, not mid-run
    params = load_controller_params(args.params)
    model = load_model(args.model)
    sensors = None if args.sensors == "scenario" else sensor_preset(args.sensors)
    out = check_output_dir(args.out or default_run_dir(f"demo-{scenario.name}-{args.controller}"))
    mode = "lockstep" if args.lockstep else "real time"
    bus = args.interface or ("virtual" if args.lockstep else "swinghil (plant in its own process)")
    law = args.controller.upper() + ("-N" if params.conditioned and args.controller == "arc"
                                     else "")
    used = sensors_label(args.sensors, scenario)
    print(f"hil demo: {law} (parameter set {params_text(args.params, params.name)}) on "
          f"{scenario.name}, {mode}, {bus}, "
          f"sensors {used}, {model_text(model)}", file=sys.stderr)
    status = None if args.quiet or (args.lockstep and not sys.stderr.isatty()) else _status_line
    with StopSignals() as stop:
        result, extra = _run(args, scenario, params, sensors, status, mode, stop, out, model)
        extra["sensors_used"] = used
        extra["model"] = (model or table2_model()).record()
        complete = bool(result.run.metrics.get("complete", True))
        bounds = load_bounds(scenario.name)
        paths = write_run(result.run, out, extra=extra, complete=complete, bounds=bounds)
    _summary(result, extra, scenario.name, paths, out,
             verdict_line(result.run.metrics["verdict"], bounds))  # type: ignore[arg-type]
    if stop.signum is not None:
        print(f"stopped by a signal at t = {result.emulator.sim_s:.2f} s: wrote what ran "
              "(complete: false)", file=sys.stderr)
        return stop.exit_code
    if result.emulator.failed:
        print(f"hil demo: error: {result.emulator.failed} at t = {result.emulator.sim_s:.2f} s; "
              f"wrote what ran (complete: false) to {out}; see {out / 'emulator.log'}",
              file=sys.stderr)
        return 1
    if not complete:  # the plant stopped short of the scenario's end without saying why
        print(f"hil demo: error: the run ended at t = {result.emulator.sim_s:.2f} s, before "
              f"the scenario's end; wrote what ran (complete: false) to {out}; see "
              f"{out / 'emulator.log'}", file=sys.stderr)
        return 1
    return 0


def _run(args: argparse.Namespace, scenario: Scenario, params: ControllerParams,
         sensors: SensorConfig | None, status: Callable | None, mode: str,
         stop: StopSignals, out: Path, model: NominalModel | None = None
         ) -> tuple[DemoResult, dict]:
    """Run the demo (telemetry opened and closed here); return the result and the extras."""
    telemetry, where = telemetry_from_args(args, args.telemetry, fallback_listen=DEMO_LISTEN)
    truth_pub = None
    try:
        if args.telemetry:
            print_endpoint(where, args.machine_id)
            truth_pub = PlantTruthPublisher(telemetry.publisher.session, args.machine_id)
            if args.wait_for_subscriber > 0 and not telemetry.publisher.wait_for_subscriber(
                    timeout_s=args.wait_for_subscriber):
                print("telemetry: no subscriber yet, starting anyway", file=sys.stderr)
        name = scenario.name
        truth_sink = (lambda tr: truth_pub.publish(truth_record(tr, name))) if truth_pub else None
        connect = where.split()[-1] if args.telemetry and where.startswith("listen") else None
        result = run_demo(
            scenario, args.controller, params, interface=args.interface, channel=args.channel,
            lockstep=args.lockstep, sensors=sensors, seed=args.seed, on_status=status,
            status_every_s=0.25 if sys.stderr.isatty() else 2.0, telemetry=telemetry,
            truth_sink=truth_sink, stop=stop.event, out_dir=out, sensors_name=args.sensors,
            realtime_defaults=args.realtime_setup, truth_connect=connect,
            machine_id=args.machine_id, faults=args.fault, j1939=args.j1939, model=model,
        )
    finally:
        if truth_pub is not None:
            truth_pub.close()
        telemetry.close()
    if status is not None and sys.stderr.isatty():
        sys.stderr.write("\n")
    extra = {"mode": mode, "interface": args.interface, "sensors": args.sensors,
             "bus": bus_metrics(result), "telemetry": {
                 "endpoint": where, "published": telemetry.publisher.counters()}}
    return result, extra


#: the summary's last row: what the service did when it was stopped (ControllerService.close)
STOPPED = "neutral valve command and final status sent"


def state_rows(b: dict) -> list[tuple[str, str]]:
    """The summary's state rows from :func:`~hil.harness.demo.bus_metrics`: the state at the
    plant's end (what judges the run), then what the service did at its stop. A service
    that went SAFE only after the plant's end is no alarm: the plant stops first, then its
    inputs go stale and the service goes SAFE by design, outside every figure; at its stop it
    sends the neutral valve command and a final status (the state stays as it was)."""
    end, final = b.get("state_at_plant_end"), b["final_state"]
    rows: list[tuple[str, str]] = []
    if end is not None:
        rows.append(("state at the plant's end", end))
    if end is not None and final == "SAFE" and end != "SAFE":
        rows.append(("stopped", f"{STOPPED} (SAFE once the plant stopped: its inputs went "
                     "stale, by design)"))
    else:
        rows.append(("stopped", f"{STOPPED} (state {final})"))
    return rows


def tick_rows(b: dict) -> list[tuple[str, str]]:
    """``ticks / overruns`` and why the ticks outnumber the valve commands the plant applied:
    the service ticks from its start (INIT, before the plant's first frames) until it is
    stopped, the plant accepts about one VALVE_CMD per period while it runs (exactly one in
    lockstep)."""
    ticks, applied = b["ticks"], b.get("valve_cmds_accepted_emulator")
    rows = [("controller ticks / overruns", f"{ticks} / {b['overruns']}")]
    if isinstance(applied, int):
        more = max(ticks - applied, 0)
        rows.append(("VALVE_CMDs the plant applied",
                     f"{applied} (about one per plant period while it ran)" + (
                         f"; {more} ticks before its first frames or after its end"
                         if more else "")))
    return rows


def _frames_sent(b: dict) -> str:
    """``ctrl + plant`` frames sent; the plant's count is only known from its summary (a plant
    process stopped or dead before it wrote one: said so, not a number)."""
    plant = b["frames_sent_emulator"]
    return (f"{b['frames_sent_controller']} + "
            + ("? (the plant process left no summary)" if plant is None else f"{plant}"))


def _summary(result: DemoResult, extra: dict, name: str, paths: list[Path], out: Path,
             verdict: str = "") -> None:
    m = result.run.metrics
    b = extra["bus"]
    rows = [
        ("RMS e_w [rad/s]", f"{m['rms_e_w']:.3e}"),
        ("max |e_w| [rad/s]", f"{m['max_abs_e_w']:.3e}"),
        ("max p1 / p2 [bar]", f"{m['max_p1']:.1f} / {m['max_p2']:.1f}"),
        ("relief open [s]", f"{m['relief_open_s']:.3f}"),
        ("sensors", str(extra.get("sensors_used", extra.get("sensors", "")))),
        *tick_rows(b),
        ("tick lateness p50 / p99 [ms]",
         f"{b['lateness_p50_ms']:.3f} / {b['lateness_p99_ms']:.3f}"),
        ("frames sent (ctrl + plant)", _frames_sent(b)),
        ("frames rejected", _rejects(b["frames_rejected_controller"])),
        ("ticks ACTIVE", f"{m.get('active_fraction', 0.0):.1%}"),
        *state_rows(b),
    ]
    print_table(summary_table(f"hil demo: {name}", ("figure", "value"), rows))
    if verdict:
        print(verdict)
    for p in paths:
        print(p)
    print(f"results in {out}")
