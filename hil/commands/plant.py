"""``hil plant step``: an open-loop valve step on the plant alone (numbers, PNG, JSON)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.commands import lab
from hil.commands.args import PLANT_DT, number
from hil.common.outputs import check_output_dir
from hil.sim.plant_step import default_out_dir, run_plant_step, summary_lines, write_step
from plant_emulator.scenario import builtin_scenarios, load_scenario


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plant", help="the plant model alone (no controller, no bus)")
    psub = p.add_subparsers(dest="plant_command", metavar="PLANT_COMMAND", required=True)
    s = psub.add_parser(
        "step", help="open-loop valve step: print numbers, write a PNG and a JSON",
        description="Apply a constant valve opening at t = 0 and record the plant's response "
                    "(swing velocity, chamber pressures, spool).",
    )
    s.add_argument("--scenario", default="paper-flat", metavar="NAME|FILE",
                   help="built-in scenario (" + ", ".join(builtin_scenarios())
                   + ") or a scenario TOML file; its link motion, slope and payload are used "
                   "(default: paper-flat)")
    s.add_argument("--opening", type=number(-1.0, 1.0), default=0.3, metavar="U",
                   help="spool opening in [-1, 1]; > 0 drives omega > 0 (default 0.3)")
    s.add_argument("--duration", type=number(0.0, 3600.0, lo_open=True), default=3.0, metavar="S",
                   help="simulated time [s] (default 3)")
    s.add_argument("--dt", type=PLANT_DT, default=0.0005, metavar="S",
                   help="plant RK4 step [s] (default 0.0005)")
    s.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default ./runs/plant-step-<timestamp>/)")
    s.set_defaults(func=cmd_step)


def cmd_step(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    scenario = load_scenario(args.scenario)
    out = check_output_dir(args.out if args.out is not None else default_out_dir())
    result = run_plant_step(scenario, args.opening, args.duration, dt=args.dt)
    png, js = write_step(result, out)
    for line in summary_lines(result.numbers):
        print(line)
    print(png)
    print(js)
    return 0
