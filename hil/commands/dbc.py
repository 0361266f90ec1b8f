"""``hil dbc busload`` and ``hil dbc show``: look at the frames defined by the DBC."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.can.busload import LOAD_LIMIT, busload, format_report
from hil.can.codec import Codec, EncodeError
from hil.commands.args import number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dbc", help="inspect the DBC: bus load, messages and signals")
    dsub = p.add_subparsers(dest="dbc_command", metavar="SUBCOMMAND")

    b = dsub.add_parser("busload", help="worst-case bus load per message and in total")
    b.add_argument("--dbc", type=Path, default=None, metavar="FILE",
                   help="DBC file (default: the shipped dbc/excavator_swing.dbc)")
    b.add_argument("--bitrate", type=number(1000, 10_000_000, integer=True), default=None,
                   metavar="BPS",
                   help="bit rate [bit/s] (default: the DBC's Baudrate attribute)")
    b.add_argument("--limit", type=number(0.0, 100.0, lo_open=True), default=LOAD_LIMIT * 100,
                   metavar="PCT", help="exit 1 when the total reaches this load [%%] "
                   f"(default {LOAD_LIMIT * 100:g} %%)")
    b.add_argument("--xcp-daq", default=None, metavar="all|NAME,...",
                   help="add XCP DAQ of these measurement objects of the controller's slave "
                   "(docs/calibration.md; 'all': every one) at --xcp-rate-hz, and say which "
                   "prescaler keeps the total under the limit")
    b.add_argument("--xcp-rate-hz", type=number(0.0, 10_000.0, lo_open=True), default=200.0,
                   metavar="HZ", help="the DAQ list's event rate [Hz] (default 200: the tick)")
    b.add_argument("--xcp-no-timestamps", action="store_true",
                   help="DAQ without the 4-byte DTO timestamp")
    b.set_defaults(func=cmd_busload)

    s = dsub.add_parser("show", help="list messages and signals (ids, scaling, ranges, E2E)")
    s.add_argument("--dbc", type=Path, default=None, metavar="FILE",
                   help="DBC file (default: the shipped dbc/excavator_swing.dbc)")
    s.add_argument("--comments", action="store_true", help="also print the DBC comments")
    s.add_argument("messages", nargs="*", metavar="MESSAGE", help="only these messages")
    s.set_defaults(func=cmd_show)

    p.set_defaults(func=lambda _args: (p.print_help(), 0)[1])


def cmd_busload(args: argparse.Namespace) -> int:
    report = busload(args.dbc, bitrate=args.bitrate)
    limit = args.limit / 100.0
    if args.xcp_daq is None:
        print(format_report(report, limit=limit))
        return 0 if report.total_load < limit else 1
    from hil.can.busload import dto_load, fitting_prescaler, with_rows
    from hil.xcp.memory import dto_layout, meas_objects

    objs = {m.name: m for m in meas_objects()}
    names = list(objs) if args.xcp_daq == "all" else [n.strip() for n in
                                                      args.xcp_daq.split(",") if n.strip()]
    unknown = [n for n in names if n not in objs]
    if unknown or not names:
        raise EncodeError(f"--xcp-daq: no measurement object {', '.join(unknown) or '(none)'};"
                          f" the slave has: all, {', '.join(objs)}")
    dlcs = dto_layout([objs[n] for n in names], timestamps=not args.xcp_no_timestamps)
    rate = args.xcp_rate_hz
    row = dto_load(dlcs, rate, report.bitrate,
                   name=f"XCP DAQ {len(names)} obj" if len(names) > 1 else f"XCP {names[0]}")
    total = with_rows(report, row)
    print(format_report(total, limit=limit))
    print(f"XCP DAQ: {len(names)} measurement object(s) in {len(dlcs)} DTO frames per "
          f"sample at {rate:g} Hz")
    if total.total_load < limit:
        return 0
    n = fitting_prescaler(report, dlcs, rate, limit)
    if n is None:
        print(f"no DAQ rate of these objects keeps the bus under {limit * 100:g} %: measure "
              "fewer")
    else:
        fit = with_rows(report, dto_load(dlcs, rate / n, report.bitrate))
        print(f"fits: prescaler {n} ({rate / n:g} Hz), total {fit.total_load * 100:.2f} %")
    return 1


def show_text(codec: Codec, names: list[str] | None = None, comments: bool = False) -> str:
    """Messages and signals of ``codec``'s DBC as plain text."""
    names = names or codec.message_names
    unknown = [n for n in names if n not in codec.message_names]
    if unknown:
        raise EncodeError(f"{codec.path} has no message {', '.join(unknown)}; it has "
                          f"{', '.join(codec.message_names)}")
    out: list[str] = [f"{codec.path}"]
    for name in names:
        m = codec.db.cantools.get_message_by_name(name)  # type: ignore[attr-defined]
        fid = codec.frame_id(name)
        e2e = (f"E2E data ID 0x{codec.data_id(name):04X}" if codec.is_protected(name)
               else "no E2E")
        out.append("")
        out.append(f"{name}  id 0x{fid:08X}{' (29-bit)' if codec.is_extended(name) else ''}  "
                   f"DLC {codec.length(name)}  cycle {codec.cycle_time_s(name) * 1000:g} ms  "
                   f"from {','.join(m.senders) or '-'}  {e2e}")
        if comments and m.comment:
            out.append(f"  {m.comment}")
        out.append(f"  {'signal':<28} {'start':>5} {'len':>3} {'sign':>4} {'scale':>8} "
                   f"{'offset':>7} {'min':>9} {'max':>9} unit")
        for s in m.signals:
            out.append(f"  {s.name:<28} {s.start:>5} {s.length:>3} "
                       f"{'s' if s.is_signed else 'u':>4} {s.scale:>8g} {s.offset:>7g} "
                       f"{s.minimum if s.minimum is not None else '':>9} "
                       f"{s.maximum if s.maximum is not None else '':>9} {s.unit or ''}")
            if s.choices:
                out.append("      " + ", ".join(f"{k} {v}" for k, v in s.choices.items()))
            if comments and s.comment:
                out.append(f"      {s.comment}")
    return "\n".join(out)


def cmd_show(args: argparse.Namespace) -> int:
    print(show_text(Codec(args.dbc, required={}), list(args.messages), comments=args.comments))
    return 0
