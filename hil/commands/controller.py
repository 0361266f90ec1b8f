"""``hil controller``: the 200 Hz ARC controller service on a CAN interface."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from controller.factory import make_controller
from controller.params import load_controller_params
from hil.can import frames
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.commands.args import (
    SECONDS,
    SECONDS0,
    add_bus_args,
    add_controller_args,
    add_telemetry_arguments,
    telemetry_from_args,
)
from hil.commands.signals import StopSignals
from hil.logs import setup_logging
from hil.rt.clock import MonotonicClock, VirtualClock
from hil.rt.config import load_service_config
from hil.rt.service import ControllerService
from hil.runs.outputs import check_output_file
from hil.runs.ticklog import TickRecorder, fanout
from hil.telemetry.service import DEMO_LISTEN, print_endpoint

log = logging.getLogger("hil.controller")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("controller", help="run the controller service on a CAN bus")
    add_bus_args(p)
    p.add_argument("--config", type=Path, default=None, help="service settings TOML")
    add_controller_args(p)
    p.add_argument("--lockstep", action="store_true",
                   help="one step per received sensor set (virtual time) instead of a wall clock")
    p.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="stop after S seconds (default: run until SIGTERM/SIGINT)")
    p.add_argument("--idle-timeout", type=SECONDS, default=None, metavar="S",
                   help="lockstep: stop when no sensor frames arrive for S seconds")
    p.add_argument("--record", type=Path, default=None, metavar="FILE",
                   help="stream every tick (state, w_d, e_w, P_Ld, Q_Ld, currents, beta_hat, "
                   "timing) to this CSV while the service runs (flushed about once a second)")
    add_telemetry_arguments(p, default_on=True)
    p.add_argument("--wait-for-subscriber", type=SECONDS0, default=0.0, metavar="S",
                   help="before starting, wait up to S seconds for a telemetry subscriber "
                   "(so a recorder sees record 0)")
    p.set_defaults(func=cmd_controller)


def cmd_controller(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    if args.record is not None:
        check_output_file(args.record, "--record")
    config = load_service_config(args.config)
    params = load_controller_params(args.params)
    codec = Codec(args.dbc)
    input_ids = [codec.frame_id(n) for n in frames.INPUTS]
    bus = open_bus(args.interface, args.channel, can_filters=id_filters(input_ids))
    clock = VirtualClock() if args.lockstep else MonotonicClock()
    ticklog = TickRecorder(args.record) if args.record is not None else None
    telemetry, where = telemetry_from_args(args, args.telemetry, fallback_listen=DEMO_LISTEN)
    service = ControllerService(
        bus, codec, make_controller(args.controller, params), params.dt_s, clock, config=config,
        on_tick=fanout(ticklog, telemetry.on_tick), on_event=telemetry.on_event, params=params,
    )
    telemetry.attach(service, params, args.controller, codec.path)
    if args.telemetry:
        print_endpoint(where, args.machine_id)
        if args.wait_for_subscriber > 0:
            matched = telemetry.publisher.wait_for_subscriber(timeout_s=args.wait_for_subscriber)
            log.info("telemetry subscriber %s", "matched" if matched else "not seen, going on")
    log.info("controller=%s params=%s interface=%s channel=%s mode=%s inputs=%s",
             args.controller, params.name, args.interface, args.channel,
             "lockstep" if args.lockstep else "realtime",
             ",".join(f"{n}:0x{i:08X}" for n, i in zip(frames.INPUTS, input_ids, strict=True)))
    service.start()
    try:
        with StopSignals(service.stop_event):  # SIGTERM/SIGINT end the loop cleanly: exit 0
            if args.lockstep:
                service.run_lockstep(idle_timeout_s=args.idle_timeout)
            else:
                service.run_realtime(duration_s=args.duration)
    finally:
        service.close()
        st = service.stats
        log.info("stopped state=%s ticks=%d overruns=%d max_lateness_ms=%.3f "
                 "max_compute_ms=%.3f accepted=%s rejected=%s", service.state.name, st.ticks,
                 st.overruns, st.max_lateness_s * 1e3, st.max_compute_s * 1e3,
                 dict(codec.accepted), codec.reject_totals())
        bus.shutdown()
        telemetry.close()
        if ticklog is not None:
            path = ticklog.close()
            log.info("wrote %s (%d ticks)", path, ticklog.rows_written)
    return 0
