"""``hil replay``: feed a controller CAN log's input frames through the controller in virtual
time and compare its VALVE_CMD currents with the recorded ones (hil/harness/replay.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.commands.args import add_controller_args, number


def register(sub: argparse._SubParsersAction) -> None:
    from hil.harness.replay import CURRENT_LSB_MA, REFERENCE_LOG

    p = sub.add_parser(
        "replay", help="replay a controller CAN log through the controller and compare "
        "the valve currents (regression)",
        description="Feeds the input frames of LOG (hil controller --log FILE) through a fresh "
        "controller service tick by tick at their recorded times (virtual time) and compares "
        "its VALVE_CMD currents with the recorded ones: max |Δi| per solenoid and the first "
        "tick beyond the tolerance, and writes replay_delta.csv (recorded and replayed "
        "currents per tick) and replay_currents.png. The replay is open-loop: the inputs are "
        "the recorded ones, the plant does not answer the new commands; a deliberate change "
        "of the controller or its parameters replays DIFFERENT, and hil compare or hil sweep "
        "judge it closed-loop. Exit 0 within the tolerance, 1 beyond it, 2 when LOG "
        "is not a whole controller log in its own order (empty, another format, cut short, "
        "time going backwards, no stop command at the end): no verdict then.")
    p.add_argument("log", type=Path, nargs="?", default=None, metavar="LOG",
                   help=f"controller CAN log (.blf .asc .log .trc .csv .mf4; default: the "
                   f"reference log {REFERENCE_LOG.relative_to(REFERENCE_LOG.parents[2])})")
    add_controller_args(p)
    p.add_argument("--tolerance-ma", type=number(0.0, 1000.0), default=CURRENT_LSB_MA,
                   metavar="X", help=f"largest accepted |Δi| [mA] (default {CURRENT_LSB_MA:g}, "
                   "one LSB of the DBC's current signal)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="service settings or gateway TOML the log was recorded with "
                   "(default: hil/configs/service.toml)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the shipped one)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for replay_delta.csv and replay_currents.png (default: a "
                   "fresh folder under ./runs/)")
    p.add_argument("--no-plot", dest="plot", action="store_false",
                   help="write replay_delta.csv only (no matplotlib import)")
    p.add_argument("--update-ref", action="store_true",
                   help="record LOG (default: the reference log) anew with a lockstep run of "
                   "hil controller and hil emulator (paper-flat, 10 s), then replay it")
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from hil.harness.replay import REFERENCE_LOG, format_result, make_reference, replay
    from hil.runs.results import default_run_dir

    path = args.log or REFERENCE_LOG
    config = None
    if args.config is not None:
        from hil.deploy.gateway import load_gateway_config

        config = load_gateway_config(args.config).service_config()
    if args.update_ref:
        from hil.can.logtap import check_log_path
        from hil.common.outputs import check_output_file

        check_output_file(check_log_path(path, "LOG"), "LOG")
        print(f"recording {path} (controller and emulator in lockstep, paper-flat) ...",
              file=sys.stderr)
        info = make_reference(path, controller=args.controller, params=args.params)
        print(f"rewrote the reference log {info['path']} ({info['ticks']} ticks, "
              f"{info['frames']} frames, {info['bytes']} bytes).", file=sys.stderr)
        print("The reason must go into the commit message: say what changed in the "
              "controller or the service and why the valve currents moved.", file=sys.stderr)
    from hil.common.outputs import check_output_dir

    # a given --out is checked before the replay; the default folder is made only once the
    # log proved whole (a refused log leaves nothing behind)
    out = (check_output_dir(args.out) if args.out is not None
           else default_run_dir(f"replay-{Path(path).stem}"))
    result = replay(path, args.controller, args.params, args.tolerance_ma, config, args.dbc,
                    delta_csv=out / "replay_delta.csv")
    figure = _plot(result, args.plot, out) if result.delta_csv is not None else None
    if args.json:
        print(json.dumps({**result.as_dict(), "plot": figure and str(figure)}, indent=2))
    else:
        print(format_result(result))
        for f in (result.delta_csv, figure):
            if f is not None:
                print(f)
    return 0 if result.ok else 1


def _plot(result: object, wanted: bool, out: Path) -> Path | None:
    """replay_currents.png, drawn after the replay (matplotlib is imported only here); None
    with --no-plot or on a core install without the lab extra (said on stderr)."""
    from hil.commands import lab
    from hil.harness.replay import ReplayResult, plot_delta

    assert isinstance(result, ReplayResult) and result.delta_csv is not None
    if not wanted:
        return None
    if not lab.installed("matplotlib"):
        print(f"no replay_currents.png: plots need the lab extra ({lab.LAB_INSTALL})",
              file=sys.stderr)
        return None
    title = (f"replay of {result.log.path.name}: {result.controller} ({result.params}), "
             "open-loop")
    return plot_delta(result.delta_csv, out / "replay_currents.png", title)
