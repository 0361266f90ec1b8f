"""``hil emulator``: the plant emulator process on a CAN interface."""

from __future__ import annotations

import argparse
import json
import logging
import signal
from dataclasses import dataclass
from pathlib import Path

from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.commands.args import (
    PLANT_DT,
    add_bus_args,
    add_fault_args,
    add_plant_args,
    add_telemetry_arguments,
    load_checked_scenario,
    number,
    truth_publisher_from_args,
)
from hil.commands.signals import StopSignals
from hil.common.lifetime import die_with_parent_if_asked
from hil.common.logs import setup_logging
from hil.common.outputs import OutputWriteError, atomic_text, check_output_file, write_failure
from hil.emulator.node import Emulator
from hil.faults.plan import fault_record, plant_side_plan
from hil.telemetry.service import truth_record
from plant_emulator.sensors import sensor_preset

log = logging.getLogger("hil.emulator.node")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulator", help="run the plant emulator on a CAN bus")
    add_bus_args(p)
    add_plant_args(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", action="store_true", help="follow the wall clock (default)")
    mode.add_argument("--lockstep", action="store_true",
                      help="virtual time: advance one control period per accepted VALVE_CMD")
    p.add_argument("--plant-dt", type=PLANT_DT, default=0.0005, help="plant RK4 step [s]")
    p.add_argument("--out", type=Path, default=Path("emulator-truth.csv"),
                   help="ground-truth CSV, streamed while it runs (default emulator-truth.csv); "
                   "a summary JSON is written beside it at the end")
    rt = p.add_argument_group("real time (applied where permitted; what was applied is logged)")
    rt.add_argument("--realtime-priority", type=number(0, 99, integer=True), default=0,
                    metavar="N", help="SCHED_FIFO priority of the plant loop (0 = off)")
    rt.add_argument("--cpu", type=number(-1, 1023, integer=True), default=-1, metavar="N",
                    help="pin the plant loop to this CPU (-1 = off)")
    rt.add_argument("--lock-memory", action="store_true", help="mlockall the process")
    p.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="record every CAN frame received and sent into FILE (suffix picks "
                   "the format: .blf .asc .log .trc .csv .mf4)")
    p.add_argument("--j1939", action="store_true",
                   help="a J1939 node: claim the plant's address (0x11, J1939-81) before any "
                   "frame, follow the controller's claimed address (docs/spec/j1939.md)")
    p.add_argument("--plant-config", type=Path, default=None, metavar="FILE",
                   help="with --j1939: the plant node's NAME and addresses, a TOML file with a "
                   "[j1939] table like hil/configs/plant_j1939.toml (the default)")
    add_fault_args(p)
    add_telemetry_arguments(p, default_on=False)
    p.set_defaults(func=cmd_emulator)


@dataclass(frozen=True)
class PlantRealtime:
    """The plant loop's real-time settings (hil.rt.realtime.RealtimeSettings)."""

    realtime_priority: int = 0
    cpu: int = -1
    lock_memory: bool = False
    switch_interval_s: float = 2e-4  #: the truth writer thread must not hold the loop's GIL


def cmd_emulator(args: argparse.Namespace) -> int:
    # The demo's plant process ends when the demo is gone, with SIGKILL: nothing reads its
    # outputs any more, and its SIGTERM path (a graceful stop across its threads) could be
    # caught mid-lock and wait for ever (seen in about one of seven killed demos here).
    die_with_parent_if_asked(signal.SIGKILL)
    setup_logging(args.log_level)
    check_output_file(args.out)
    if args.log is not None:
        from hil.can.logtap import check_log_path

        check_output_file(check_log_path(args.log), "--log")
    scenario = load_checked_scenario(args.scenario, args.dbc)
    plant_cfg = None
    if args.j1939:  # the NAME's file checked before anything opens
        from hil.emulator.j1939 import load_plant_node_config

        plant_cfg = load_plant_node_config(args.plant_config)
    sensors = None if args.sensors == "scenario" else sensor_preset(args.sensors)
    codec = Codec(args.dbc)
    plan = plant_side_plan(scenario, args.fault, codec)
    bus = open_bus(args.interface, args.channel,
                   can_filters=id_filters([codec.frame_id("VALVE_CMD")]))
    if args.log is not None:  # a python-can bus wrapper: logged off the loop's thread
        from hil.can.logtap import LoggingBus

        bus = LoggingBus(bus, args.log, channel=args.channel)
    truth_pub = truth_publisher_from_args(args)
    sink = (lambda tr: truth_pub.publish(truth_record(tr, scenario.name))) if truth_pub else None
    rt = PlantRealtime(args.realtime_priority, args.cpu, args.lock_memory)
    emu = Emulator(bus, codec, scenario, sensors=sensors, plant_dt=args.plant_dt, seed=args.seed,
                   on_truth=sink, truth_path=args.out, realtime=rt, faults=plan)
    if truth_pub is not None and plan:  # fault edges on swing-hil/<id>/plant/faults
        emu.on_fault = lambda e: truth_pub.publish_to("plant/faults", fault_record(e))
    log.info("scenario=%s mode=%s interface=%s channel=%s sensors=%s", scenario.name,
             "lockstep" if args.lockstep else "realtime", args.interface, args.channel,
             args.sensors)
    plant_node = None
    if plant_cfg is not None:
        from hil.emulator.j1939 import PlantNode
        from hil.j1939.kernel import KernelLink, kernel_j1939_available

        # on SocketCAN the kernel's J1939 stack where it has one, as the controller does
        link = (KernelLink(args.channel, plant_cfg.name)
                if args.interface == "socketcan" and kernel_j1939_available() else None)
        plant_node = PlantNode(emu, bus, config=plant_cfg, link=link)
        plant_node.start()
    rc = 0
    try:
        with StopSignals(emu.stop_event):  # SIGTERM/SIGINT end the loop; the truth is written
            result = emu.run_lockstep() if args.lockstep else emu.run_realtime()
    except TimeoutError as exc:  # lockstep without a controller: keep what was recorded
        log.error("%s", exc)
        result, rc = emu.partial_result(), 1
    finally:
        if plant_node is not None:
            plant_node.close()
        bus.shutdown()
        if truth_pub is not None:
            truth_pub.close()
    path = args.out  # streamed while it ran
    # the truth file or the CAN log could not be written (a full disk)
    write_error = result.write_error or getattr(bus, "error", None) or ""
    summary = {
        "scenario": result.scenario, "sim_s": result.sim_s, "wall_s": result.wall_s,
        "frames_sent": result.frames_sent, "valve_cmds_accepted": result.valve_cmds,
        "relief_open_s": result.relief_open_s, "rejected": result.rejected,
        "discarded_at_start": result.discarded_at_start,
        "clipped": codec.clip_totals(),
        "clock_slips": result.slips, "clock_slipped_s": result.slipped_s,
        "clock_caught_up": result.caught_up, "clock_caught_up_s": result.caught_up_s,
        "stopped_early": emu.stop_event.is_set(), "truth_rows": result.truth_rows,
        "send_errors": emu.send_errors, "realtime": result.realtime,
        "faults": result.faults, "write_error": write_error or None,
        "actuation": result.actuation,
        "j1939": None if plant_node is None else {
            "address": plant_node.node.address, "state": plant_node.node.state,
            "frames_held": emu.held},
    }
    summary_path = path.with_suffix(".json")
    try:
        atomic_text(summary_path, json.dumps(summary, indent=2) + "\n")
    except OSError as exc:
        what = (f"{write_error}; {summary_path} could not be written either"
                if write_error else write_failure(summary_path, exc))
        raise OutputWriteError(what) from None
    if write_error:  # what was recorded is kept; the summary says what failed
        raise OutputWriteError(f"{write_error}; {summary_path} says so")
    log.info("wrote %s and %s (sim %.3f s in %.3f s wall, %d frames sent)", path, summary_path,
             result.sim_s, result.wall_s, result.frames_sent)
    return rc
