"""``hil dashboard``: a live web dashboard of the Zenoh telemetry (or of a recording).

::

    hil dashboard --connect tcp/127.0.0.1:7447            # the page: http://127.0.0.1:8050/
    hil dashboard --zenoh-config FILE --listen 127.0.0.1:8051
    hil dashboard --replay run.jsonl [--events ev.jsonl] [--speed 10] [--paused]

A separate process and a subscriber like any other (docs/dashboard.md): it never slows the
controller. ``--listen`` is where the web page is served (loopback by default); the Zenoh
endpoints are ``--connect``/``--zenoh-connect``, ``--zenoh-listen`` and ``--zenoh-config``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.commands import lab
from hil.commands.args import (
    MACHINE_ID,
    SECONDS,
    add_zenoh_arguments,
    number,
    options_from_args,
)
from hil.commands.signals import StopSignals

#: where the page is served by default (loopback only)
DEFAULT_HTTP_LISTEN = "127.0.0.1:8050"


def _listen(text: str) -> tuple[str, int]:
    from hil.common.netaddr import parse_host_port

    try:
        return parse_host_port(text, example=DEFAULT_HTTP_LISTEN)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dashboard",
        help="live web dashboard of the telemetry (strip charts, state, events) in a browser",
        description="Serves a local web page with live strip charts of every machine's "
        "telemetry (Zenoh, server side; pushed over a WebSocket), the controller state with "
        "its events, counters and configuration. --replay plays a recording without Zenoh.",
    )
    add_zenoh_arguments(p)
    p.add_argument("--connect", dest="zenoh_connect", action="append", metavar="ENDPOINT",
                   help="same as --zenoh-connect: the controller's endpoint, e.g. "
                        "tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", dest="http_listen", type=_listen, default=DEFAULT_HTTP_LISTEN,
                   metavar="HOST:PORT",
                   help=f"serve the web page here (default {DEFAULT_HTTP_LISTEN}, loopback; "
                        "port 0 picks a free port, printed at start)")
    p.add_argument("--machine-id", type=MACHINE_ID, default=None, metavar="ID",
                   help="live: show only this machine (default: every swing-hil/*/ machine); "
                        "replay: the name shown (default: the file name)")
    r = p.add_argument_group("replay (no Zenoh)")
    r.add_argument("--replay", type=Path, default=None, metavar="FILE",
                   help="play a JSON Lines recording (hil telemetry record --out FILE)")
    r.add_argument("--events", type=Path, default=None, metavar="FILE",
                   help="its events (default: FILE's .events.jsonl beside it, as hil "
                        "telemetry record writes it, when it exists)")
    r.add_argument("--speed", type=number(0.0, 1000.0, lo_open=True), default=1.0,
                   metavar="X", help="playback speed, times real time (default 1; the page "
                                     "offers 1x and 10x)")
    r.add_argument("--paused", action="store_true",
                   help="start paused (step through it from the page)")
    r.add_argument("--start-now", action="store_true",
                   help="play from the start of the command (default: from when the first "
                        "page connects, so a page opened late sees the whole replay)")
    v = p.add_argument_group("view")
    v.add_argument("--window", type=number(1.0, 3600.0), default=30.0, metavar="S",
                   help="length of the charts' window [s] (default 30)")
    v.add_argument("--history", type=number(1.0, 3600.0), default=120.0, metavar="S",
                   help="raw rows kept for the CSV export [s of data] (default 120, at "
                        "least --window)")
    v.add_argument("--display-hz", type=number(1.0, 60.0), default=10.0, metavar="HZ",
                   help="push rate to the page [1/s] (default 10)")
    p.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.set_defaults(func=cmd_dashboard)


class DashboardUsageError(ValueError):
    """Options that do not go together."""

    user_error = True


def _check(args: argparse.Namespace) -> None:
    opts = options_from_args(args)
    zenoh_given = bool(opts.config_file or opts.connect or opts.listen or args.zenoh_mode)
    if args.replay is not None and zenoh_given:
        raise DashboardUsageError("--replay plays a file without Zenoh: leave out "
                                  "--connect/--zenoh-* (or drop --replay for live telemetry)")
    if args.replay is None:
        for flag, given in (("--events", args.events is not None),
                            ("--paused", args.paused), ("--speed", args.speed != 1.0),
                            ("--start-now", args.start_now)):
            if given:
                raise DashboardUsageError(f"{flag} goes with --replay FILE")
    if args.history < args.window:
        raise DashboardUsageError(f"--history {args.history:g} is shorter than --window "
                                  f"{args.window:g}: the export needs at least the window")


def cmd_dashboard(args: argparse.Namespace) -> int:
    lab.require(*lab.DASHBOARD)
    from hil.common.netaddr import is_loopback_host
    from hil.dashboard.hub import Hub
    from hil.dashboard.server import bind_socket, run_dashboard

    _check(args)
    hub = Hub(window_s=args.window, history_s=args.history)
    source: object
    if args.replay is not None:
        from hil.dashboard.recording import ReplayPlayer, load_replay
        from hil.telemetry.recorder import default_events_path

        events = args.events
        if events is None and default_events_path(args.replay).is_file():
            events = default_events_path(args.replay)  # hil telemetry record's events file
        recording = load_replay(args.replay, events, args.machine_id)
        source = ReplayPlayer(hub, recording, speed=args.speed, paused=args.paused,
                              wait_for_page=not args.start_now)
        what = (f"replay of {args.replay} ({len(recording.records)} records, "
                f"{recording.duration_s:.1f} s, {len(recording.events)} events)")
    else:
        from hil.dashboard.live import LiveSource

        live = LiveSource(hub, options_from_args(args), args.machine_id)
        source = live
        what = f"zenoh {live.where}"
    host, port = args.http_listen
    sock = bind_socket(host, port)
    if not is_loopback_host(host):
        print(f"hil dashboard: warning: serving on {host}, not a loopback address: anyone "
              "who reaches it sees the telemetry (the page has no login)", file=sys.stderr)

    def ready(url: str) -> None:
        print(f"dashboard: {url}  ({what}; Ctrl-C to stop)", flush=True)

    with StopSignals() as stop:
        run_dashboard(sock, hub, source, stop.event, display_hz=args.display_hz,
                      duration_s=args.duration, on_ready=ready, host_names=(host,))
    return 0
