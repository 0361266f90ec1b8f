"""``hil xcp``: the XCP slave's A2L (``a2l``) and the working page frozen as a parameter file
(``freeze``), docs/calibration.md."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
from pathlib import Path

from hil.commands.args import add_bus_args, add_controller_args
from hil.common.outputs import atomic_text, check_output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("xcp", help="XCP on CAN calibration: the A2L, freeze the working page",
                       description="The A2L of the controller's XCP slave (hil controller "
                       "--xcp), and the working page of a running slave written as a "
                       "parameter file (docs/calibration.md).")
    xs = p.add_subparsers(dest="xcp_command", required=True)
    a = xs.add_parser("a2l", help="write the A2L (ASAM MCD-2 MC 1.71) of the slave",
                      description="The A2L a controller with these parameters, controller "
                      "kind and [xcp] settings serves: CHARACTERISTICs of every parameter, "
                      "MEASUREMENTs of the tick's signals, the XCP IF_DATA.")
    a.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="the A2L file to write (e.g. swing-hil.a2l)")
    a.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="gateway configuration: its parameters, controller and [xcp] ids")
    add_controller_args(a)
    a.set_defaults(func=cmd_a2l, controller=None, params=None)
    f = xs.add_parser("freeze", help="write a running slave's working page as a parameter "
                      "file",
                      description="Reads the working page of a running controller's XCP "
                      "slave over the bus and writes it as a complete parameter TOML that "
                      "hil controller --params FILE loads.")
    f.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="the parameter file to write")
    f.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="gateway configuration: its interface, channel and [xcp] ids")
    add_bus_args(f)
    add_controller_args(f)
    f.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="seconds to wait for each answer (default 1)")
    f.set_defaults(func=cmd_freeze, interface=None, channel=None, controller=None,
                   params=None)


def _setup(args: argparse.Namespace):
    from hil.deploy.gateway import GatewayConfig, apply_param_overrides, load_gateway_config

    cfg = load_gateway_config(args.config) if args.config is not None else GatewayConfig()
    params = apply_param_overrides(args.params or cfg.params, cfg.param_overrides,
                                   str(cfg.path or "--params"))
    return cfg, params, args.controller or cfg.controller


def _live(kind: str, params) -> frozenset[str]:
    from controller.factory import make_controller

    return frozenset(getattr(make_controller(kind, params), "live_fields", frozenset()))


def cmd_a2l(args: argparse.Namespace) -> int:
    from hil.xcp.sidecar import write_a2l

    check_output_file(args.out, "--out")
    cfg, params, kind = _setup(args)
    sha = write_a2l(args.out, params, _live(kind, params), cfg.xcp, kind)
    print(f"wrote {args.out} (controller {kind}, parameters {params.name}, sha256 {sha})")
    return 0


def cmd_freeze(args: argparse.Namespace) -> int:
    from controller.params import check_consistency
    from hil.can.bus import open_bus
    from hil.xcp.client import XcpClient
    from hil.xcp.memory import CAL_BASE, CalPage, cal_objects, params_toml

    check_output_file(args.out, "--out")
    cfg, base, kind = _setup(args)
    interface = args.interface or cfg.interface
    channel = args.channel or cfg.channel
    objs = cal_objects(_live(kind, base))
    size = CalPage(base, objs).end - CAL_BASE
    bus = open_bus(interface, channel)
    try:
        client = XcpClient(bus, cfg.xcp.master_id, cfg.xcp.slave_id, args.timeout)
        client.connect()
        image = client.upload(CAL_BASE, size)
        client.disconnect()
    finally:
        bus.shutdown()
    values = {}
    for o in objs:
        if not o.writable:
            # read-only on the slave: the set's own value (a service on --model FILE shows
            # the model's nominal values there; the file keeps the set, the model apart)
            continue
        off = o.address - CAL_BASE
        values[o.field] = o.decode(image[off:off + o.size])
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    frozen = dataclasses.replace(
        base, **values, name=f"{base.name}-xcp",
        description=f"{base.name} as calibrated over XCP on {interface}:{channel}, {when}")
    check_consistency(frozen, args.out)
    header = (f"Controller parameters frozen from the XCP working page of the controller on "
              f"{interface}:{channel}\nat {when} (hil xcp freeze); complete, no base: load it "
              f"with\n  hil controller --params {args.out}")
    atomic_text(args.out, params_toml(frozen, header))
    print(f"wrote {args.out} (parameters {frozen.name})")
    return 0
