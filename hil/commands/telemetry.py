"""``hil telemetry watch|record|plot|status|router``: watch, record and replot Zenoh telemetry.

Every subcommand that talks to Zenoh takes ``--connect ENDPOINT`` / ``--listen ENDPOINT``
(also spelled ``--zenoh-connect`` / ``--zenoh-listen``), ``--zenoh-config FILE``, ``--mode``
and ``--machine-id``. Multicast scouting is always off: give the endpoint explicitly, e.g.
``hil telemetry watch --connect tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.commands import lab
from hil.commands.args import (
    COUNT,
    DEFAULT_MACHINE_ID,
    MACHINE_ID,
    SECONDS,
    add_zenoh_arguments,
    options_from_args,
)
from hil.commands.signals import StopSignals
from hil.common.outputs import OutputPathError, check_output_dir, check_output_file


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--machine-id", type=MACHINE_ID, default=DEFAULT_MACHINE_ID,
                   help=f"machine id in the key swing-hil/<id>/... (default {DEFAULT_MACHINE_ID})")
    add_zenoh_arguments(p, short_aliases=True)


def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("telemetry", help="watch, record, replot and query Zenoh telemetry")
    tsub = t.add_subparsers(dest="telemetry_command", metavar="TOOL")
    t.set_defaults(func=lambda args: (t.print_help(), 0)[1])

    w = tsub.add_parser("watch", help="live view of the newest telemetry values")
    _common(w)
    w.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    w.set_defaults(func=cmd_watch)

    r = tsub.add_parser("record", help="write every telemetry record to a JSON Lines file")
    _common(r)
    r.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="JSON Lines file to write (one record per line, written as they "
                   "arrive; an existing FILE is replaced only when the recording stops, by a "
                   "recording that holds something: until then the new one is FILE.*.part)")
    ev = r.add_mutually_exclusive_group()
    ev.add_argument("--events", type=Path, default=None, metavar="FILE",
                    help="write the controller's events to this JSON Lines file (default: "
                    "OUT's name with .events.jsonl, e.g. run.events.jsonl)")
    ev.add_argument("--no-events", action="store_true",
                    help="do not write the events (the stop event still ends the recording)")
    r.add_argument("--keep-recording", action="store_true",
                   help="go on after the controller's stop event (default: the recording "
                   "ends once the controller has stopped and its last record is in)")
    r.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="stop after S seconds")
    r.add_argument("--count", type=COUNT, default=None, metavar="N",
                   help="stop after N records")
    r.add_argument("--json", action="store_true",
                   help="print the summary as JSON on stdout (for scripts)")
    src = r.add_mutually_exclusive_group()
    src.add_argument("--source", default=None, metavar="ZID",
                     help="write only records of this Zenoh session (default: the session "
                     "that answers the machine's status queryable; others are refused)")
    src.add_argument("--any-source", action="store_true",
                     help="write records from every session (sources are still counted)")
    r.add_argument("--foreign-out", type=Path, default=None, metavar="FILE",
                   help="keep refused records (other sessions') in this JSON Lines file")
    r.set_defaults(func=cmd_record)

    pl = tsub.add_parser("plot", help="the hil simulate figures from a recording")
    pl.add_argument("file", type=Path, metavar="FILE", help="JSON Lines recording")
    pl.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="output folder (default: FILE's name + '-plots' beside it)")
    pl.add_argument("--title", default="", help="figure title prefix")
    pl.set_defaults(func=cmd_plot)

    s = tsub.add_parser("status", help="query the controller's status and pretty-print it",
                        description="Asks every status queryable of the machine and reports "
                        "each answer with the Zenoh session that sent it; more than one "
                        "answer is an error (exit 2): someone else claims to be the "
                        "controller.")
    _common(s)
    s.add_argument("--timeout", type=SECONDS, default=3.0, metavar="S",
                   help="give up after S seconds without an answer (default 3)")
    s.add_argument("--json", action="store_true", help="print the raw JSON document")
    s.set_defaults(func=cmd_status)

    ro = tsub.add_parser("router", help="run a Zenoh router (mode router) for many machines")
    add_zenoh_arguments(ro, short_aliases=True)
    ro.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                    help="stop after S seconds (default: until Ctrl-C)")
    ro.set_defaults(func=cmd_router)


def cmd_watch(args: argparse.Namespace) -> int:
    from hil.telemetry.watch import watch

    with StopSignals() as stop:
        watch(options_from_args(args), args.machine_id, duration_s=args.duration,
              stop=stop.event)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from rich.console import Console

    from hil.telemetry.recorder import default_events_path, print_record_summary, record

    check_output_file(args.out)
    if args.events is None and not args.no_events:
        args.events = default_events_path(args.out)
    if args.events is not None:
        check_output_file(args.events, "--events")
    if args.foreign_out is not None:
        check_output_file(args.foreign_out, "--foreign-out")
    named = [("--out", args.out), ("--events", args.events), ("--foreign-out", args.foreign_out)]
    given = [(opt, path.resolve()) for opt, path in named if path is not None]
    for i, (opt, path) in enumerate(given):
        for other, path2 in given[:i]:
            if path == path2:
                raise OutputPathError(f"{opt} {path}: the same file as {other}; give each "
                                      "its own file")
    con = Console(stderr=True)
    with StopSignals() as stop:
        summary = record(options_from_args(args), args.machine_id, args.out,
                         duration_s=args.duration, count=args.count, events_out=args.events,
                         console=con, stop=stop.event, source=args.source,
                         any_source=args.any_source, foreign_out=args.foreign_out,
                         stop_on_controller_stop=not args.keep_recording)
    print_record_summary(summary, con)
    if args.json:
        print(json.dumps(summary.as_dict()), flush=True)
    return 1 if summary.ambiguous else 0  # two sessions claimed to be the controller


def cmd_plot(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    from hil.telemetry.plot import default_plot_dir, plot_recording

    check_output_dir(args.out or default_plot_dir(args.file))
    for p in plot_recording(args.file, args.out, title=args.title):
        print(p)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from rich.console import Console

    from hil.telemetry.status import query_status, render_status

    doc = query_status(options_from_args(args), args.machine_id, timeout_s=args.timeout)
    source = (doc.get("session") or {}).get("replier_zid")
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        Console().print(render_status(doc))
    print(f"one answer, from Zenoh session {source or 'unknown'}", file=sys.stderr)
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from hil.telemetry.router import run_router

    with StopSignals() as stop:
        return run_router(options_from_args(args), duration_s=args.duration, stop=stop.event)
