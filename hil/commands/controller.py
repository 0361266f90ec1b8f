"""``hil controller``: the 200 Hz ARC controller service on a CAN interface.

Settings come from the command line, then ``--config FILE`` (a gateway configuration,
``deploy/gateway.toml``, or just the service settings of ``hil/configs/service.toml``), then
the defaults: an option given on the command line wins over the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path

import can

from hil.app import CanLog, ServiceSetup, TelemetrySetup, build_service, input_bus
from hil.can import frames
from hil.can.codec import Codec
from hil.commands.args import (
    SECONDS,
    SECONDS0,
    add_bus_args,
    add_controller_args,
    add_model_arg,
    add_telemetry_arguments,
    load_model,
    model_text,
)
from hil.commands.signals import StopSignals
from hil.common.logs import setup_logging
from hil.common.outputs import OutputWriteError, check_output_file
from hil.deploy.gateway import (
    GatewayConfig,
    GatewayConfigError,
    StartupMonitor,
    apply_param_overrides,
    check_can_interface,
    check_dbc,
    load_gateway_config,
)
from hil.deploy.sdnotify import ServiceNotifier
from hil.rt.clock import Clock
from hil.telemetry.service import DEMO_LISTEN, print_endpoint
from hil.telemetry.zenoh_config import PROFILES, ZenohOptions, profile_config

log = logging.getLogger("hil.controller")

#: the exit code of a diagnostic hard reset (UDS ECUReset 0x11 0x01): non-zero, so the gateway
#: unit's Restart=on-failure (deploy/swing-hil-controller.service) starts the service again;
#: 75 is EX_TEMPFAIL of sysexits.h, "try again"
RESET_EXIT_CODE = 75


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "controller", help="run the controller service on a CAN bus",
        description="The 200 Hz controller service. Options given here win over --config "
        "FILE, which wins over the defaults. Under systemd (Type=notify) it sends READY=1 "
        "once it ticks and WATCHDOG=1 while the tick counter advances (deploy/).")
    add_bus_args(p)
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="gateway configuration TOML (deploy/gateway.toml: interface, DBC and "
                   "its sha256, parameters, limits, timeouts, machine id, Zenoh, logging, CAN "
                   "log) or only the service settings (hil/configs/service.toml); check it "
                   "with: hil config check FILE")
    add_controller_args(p)
    add_model_arg(p, " (or the configuration's controller.model)")
    p.add_argument("--lockstep", action="store_true",
                   help="one step per received sensor set (virtual time) instead of a wall clock")
    p.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="stop after S seconds of wall time, also with --lockstep (default: "
                   "run until SIGTERM/SIGINT)")
    p.add_argument("--test-slow-fault-reaction", action="store_true",
                   help="TEST BENCHES ONLY (a slow VM): allow a fault reaction time beyond the "
                   "safety limit (hil/configs/safety.toml), e.g. stale_cycles = 1000; logs a "
                   "WARNING at every start and sets CTRL_STATUS test_slow_fault_reaction; "
                   "refused with a gateway configuration")
    p.add_argument("--idle-timeout", type=SECONDS, default=None, metavar="S",
                   help="lockstep: stop when no sensor frames arrive for S seconds")
    p.add_argument("--startup-window", type=SECONDS, default=None, metavar="S",
                   help="if an input frame has not arrived after S seconds, say which ones "
                   "are missing (log and status; the service stays in INIT) (default 2)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE",
                   help="stream every tick (state, w_d, e_w, P_Ld, Q_Ld, currents, beta_hat, "
                   "timing) to this CSV while the service runs (flushed about once a second)")
    p.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="record every CAN frame received and sent into FILE; the suffix picks "
                   "the format: .blf .asc .log .trc .csv .mf4 (MF4 needs asammdf); replay it "
                   "with: hil replay FILE")
    add_telemetry_arguments(p, default_on=True)
    p.add_argument("--zenoh-profile", choices=tuple(PROFILES), default=None,
                   help="secure: the controller is a Zenoh router on loopback whose access "
                   "control lets other sessions only subscribe and query; open: a loopback "
                   "peer any local session may publish into (default: open, or what the "
                   "config file says; a gateway file defaults to secure)")
    p.add_argument("--no-uds", dest="uds", action="store_false",
                   help="answer no diagnostic requests (UDS over ISO-TP, docs/spec/uds.md; "
                   "the configuration's [uds] sets the addresses and the SecurityAccess key "
                   "file)")
    p.add_argument("--fault-memory", type=Path, default=None, metavar="FILE",
                   help="keep the fault memory (the DTCs UDS and J1939 report) in FILE across "
                   "restarts (default: the configuration's diagnostics.fault_memory_file, "
                   "else in memory only)")
    p.add_argument("--xcp", action="store_true", default=None,
                   help="run the XCP on CAN slave beside the loop: measurement (DAQ at the "
                   "tick) and calibration of the controller's gains with CANape, INCA or "
                   "pyxcp against the A2L of 'hil xcp a2l' (docs/calibration.md; the "
                   "configuration's [xcp] sets the CAN ids, timeouts and the key file)")
    p.add_argument("--xcp-key-file", type=Path, default=None, metavar="FILE",
                   help="the XCP seed & key file (hil/xcp/seedkey.py) that protects "
                   "calibration and DAQ (default: the configuration's xcp.key_file)")
    p.add_argument("--wait-for-subscriber", type=SECONDS0, default=None, metavar="S",
                   help="before starting, wait up to S seconds for a telemetry subscriber "
                   "(so a recorder sees record 0)")
    # None = not given: the config file (or the built-in default) decides
    p.set_defaults(func=cmd_controller, interface=None, channel=None, controller=None,
                   params=None, machine_id=None, log_level=None)


def zenoh_options(args: argparse.Namespace, cfg: GatewayConfig) -> ZenohOptions:
    """The Zenoh options: the command line's, else the file's, else the profile's file."""
    profile = args.zenoh_profile or cfg.zenoh_profile
    config_file = args.zenoh_config or cfg.zenoh_config or profile_config(profile)
    return ZenohOptions(
        config_file=config_file, mode=args.zenoh_mode or cfg.zenoh_mode or None,
        connect=tuple(args.zenoh_connect or cfg.zenoh_connect),
        listen=tuple(args.zenoh_listen or cfg.zenoh_listen))


def cmd_controller(args: argparse.Namespace) -> int:
    cfg = load_gateway_config(args.config) if args.config is not None else GatewayConfig()
    setup_logging(args.log_level or cfg.log_level)
    interface = args.interface or cfg.interface
    channel = args.channel or cfg.channel
    dbc_path = args.dbc or cfg.dbc_path
    machine_id = args.machine_id or cfg.machine_id
    if args.record is not None:
        check_output_file(args.record, "--record")
    can_log = args.log or cfg.can_log_path()
    if can_log is not None:
        from hil.can.logtap import check_log_path

        check_log_path(can_log, "--log" if args.log else f"{cfg.path}: can_log.file")
        check_output_file(can_log, "--log")
    where = str(cfg.path or "--dbc")
    dbc_sha = check_dbc(dbc_path, cfg.dbc_sha256, where)  # refuses a mismatch
    config = cfg.service_config()
    if args.test_slow_fault_reaction:
        if cfg.is_gateway:
            raise GatewayConfigError(
                f"{cfg.path}: --test-slow-fault-reaction is a test-bench switch and is refused "
                "with a gateway configuration: remove it (a machine keeps the fault reaction "
                "time within the safety limit)")
        config = dataclasses.replace(config, test_slow_fault_reaction=True)
    params = apply_param_overrides(args.params or cfg.params, cfg.param_overrides,
                                   str(cfg.path or "--params"))
    # the command line's model, else the configuration's controller.model (errors name it)
    model = (load_model(args.model) if args.model is not None
             else cfg.nominal_model() if cfg.model is not None else None)
    kind = args.controller or cfg.controller
    profile = args.zenoh_profile or cfg.zenoh_profile
    enabled = args.telemetry and cfg.zenoh_enabled
    # the one fault memory: the UDS server reads and clears it (and the J1939 DM1/DM2 side
    # with its feed, hil/diag); kept across restarts when it has a file
    from hil.diag.dtc import dtc_table
    from hil.diag.memory import FaultMemory
    from hil.diag.sidecar import diag_sidecar

    fault_memory = FaultMemory(args.fault_memory or cfg.fault_memory_path())
    fault_memory.new_operation_cycle()
    # its feed from the ticks, and DM1/DM2/DM3/DM11 on the J1939 node when one runs
    from hil.app.j1939 import node_of

    sidecars = [diag_sidecar(fault_memory, node_of=node_of)]
    # the controller as a J1939 node ([j1939] enabled, docs/spec/j1939.md): the address claim
    # before any application frame, identification, the node the DMs go on; on SocketCAN
    # the kernel's J1939 socket where the kernel has it
    if config.j1939_enabled:
        from hil.app.j1939 import j1939_sidecar

        sidecars.append(j1939_sidecar(
            config, machine_id, params.name, dbc_path, interface=interface, channel=channel,
            where=f"{cfg.path or 'the service settings'}: [j1939]"))
    # the CAN interface's own state (up/down, CAN state, TEC/REC): docs/faults.md, "Bus failures"
    from hil.service.linkpoll import link_poller

    sidecars.append(link_poller(interface, channel))
    reset = {"requested": False}
    uds_made: list = []
    if args.uds and cfg.uds.enabled:
        from hil.uds.sidecar import uds_sidecar

        def hard_reset() -> None:  # the UDS thread, after the positive response left
            reset["requested"] = True
            running.stop()

        def claimed(service):  # the J1939 node's claimed address, when one runs
            node = node_of(service)
            return (lambda: node.address) if node is not None else None

        sidecars.append(uds_sidecar(
            cfg.uds, machine_id=machine_id, dbc_sha256=dbc_sha, interface=interface,
            channel=channel, memory=fault_memory,
            dtc_numbers=[d.uds_dtc for d in dtc_table()], on_reset=hard_reset,
            address_of=claimed, made=uds_made))
    xcp_cfg = cfg.xcp
    if args.xcp or args.xcp_key_file is not None or xcp_cfg.enabled:
        from hil.xcp.sidecar import xcp_sidecar

        if args.xcp_key_file is not None:
            xcp_cfg = dataclasses.replace(xcp_cfg, key_file=str(args.xcp_key_file))
        sidecars.append(xcp_sidecar(xcp_cfg, kind))
    setup = ServiceSetup(
        params, kind, config, dbc=dbc_path, lockstep=args.lockstep, tick_log=args.record,
        can_log=(CanLog(can_log, cfg.can_log_queue_frames, channel)
                 if can_log is not None else None),
        telemetry=TelemetrySetup(zenoh_options(args, cfg), machine_id, enabled,
                                 fallback_listen=DEMO_LISTEN),
        config_source=str(cfg.path or "the default service settings "
                          "(hil/configs/service.toml)"),
        sidecars=tuple(sidecars), model=model)

    def open_bus(codec: Codec, clock: Clock) -> can.BusABC:
        # after the settings were checked (the builder refuses a slow fault reaction first)
        check_can_interface(interface, channel)
        return input_bus(interface, channel)(codec, clock)

    running = build_service(setup, open_bus, telemetry_extra={
        "machine_id": machine_id, "interface": interface, "channel": channel,
        "zenoh_profile": profile if enabled else "off",
        "config_file": str(cfg.path) if cfg.path else None,
        "can_log": str(can_log) if can_log is not None else None,
        "dbc_sha256_expected": cfg.dbc_sha256 or None,
    })
    service, codec, telemetry = running.service, running.codec, running.telemetry
    assert telemetry is not None  # setup.telemetry: opened (or a null publisher)
    window = args.startup_window or cfg.startup_window_s
    startup = StartupMonitor(service, window)
    telemetry.extras.append(startup.status)
    if enabled:
        print_endpoint(running.endpoint, machine_id)
        wait = args.wait_for_subscriber
        wait = cfg.wait_for_subscriber_s if wait is None else wait
        if wait > 0:
            matched = telemetry.publisher.wait_for_subscriber(timeout_s=wait)
            log.info("telemetry subscriber %s", "matched" if matched else "not seen, going on")
    log.info("controller=%s params=%s %s interface=%s channel=%s mode=%s machine=%s dbc=%s "
             "sha256=%s telemetry=%s can_log=%s inputs=%s", kind, params.name,
             model_text(model).replace(" ", "=", 1), interface,
             channel, "lockstep" if args.lockstep else "realtime", machine_id, codec.path,
             dbc_sha[:12], profile if enabled else "off", can_log or "-",
             ",".join(f"{n}:0x{codec.frame_id(n):08X}" for n in frames.INPUTS))
    notifier = ServiceNotifier(service, state=lambda: service.state.name,
                               hooks=[startup.check], idle_ok=args.lockstep).start()
    idle = args.idle_timeout or (cfg.idle_timeout_s or None)
    running.start()
    try:
        with StopSignals(service.stop_event):  # SIGTERM/SIGINT end the loop cleanly: exit 0
            running.run(duration_s=args.duration, idle_timeout_s=idle)
    finally:
        notifier.stop()
        # neutral valve command and a final status (logged too), then the bus (with --log:
        # every queued frame written, the file finalised), the telemetry, the tick log
        running.close()
        st = service.stats
        log.info("stopped state=%s ticks=%d overruns=%d max_lateness_ms=%.3f "
                 "max_compute_ms=%.3f accepted=%s rejected=%s", service.state.name, st.ticks,
                 st.overruns, st.max_lateness_s * 1e3, st.max_compute_s * 1e3,
                 dict(codec.accepted), codec.reject_totals())
        if running.ticklog is not None:
            log.info("wrote %s (%d ticks)", args.record, running.ticklog.rows_written)
        for uds in uds_made:
            log.info("uds %s", " ".join(f"{k}={v}" for k, v in uds.counters.items()))
        fault_memory.flush()
    # a record that could not be written (a full disk) is not a clean exit: say which file
    failed = running.write_error
    if failed:
        raise OutputWriteError(failed)
    if reset["requested"]:
        log.warning("diagnostic hard reset: exit %d for the service manager to start the "
                    "service again", RESET_EXIT_CODE)
        return RESET_EXIT_CODE
    return 0
