"""``hil campaign``: robustness of ARC, DRC and PI over a sampled box of plant truths.

::

    hil campaign --samples N --seed S [--payload-1000kg LO:HI] [--beta-e-scale LO:HI]
        [--slope-deg LO:HI] [--inertia-scale LO:HI] [--sigma-omega LO:HI]
        [--sigma-p-bar LO:HI] [--delay-ms LO:HI] [--grid A,B] [--controller arc,drc,pi]
        [--scenario paper-flat] [--workers K] [--scheduler tcp://HOST:PORT] --out DIR

Writes ``DIR/results.parquet`` (one row per variant and controller), ``DIR/summary.json``
and ``DIR/map_*.png``; resumable (the same command again skips what finished; SIGINT/SIGTERM
stop cleanly). Everything else: :mod:`hil.sim.campaign_spec`, docs/campaign.md.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from controller.params import DEFAULT_SET
from hil.commands import lab
from hil.commands.signals import StopSignals
from hil.sim.campaign_spec import (
    DEFAULT_BOUND,
    DEFAULT_BOX,
    DIMENSIONS,
    CampaignError,
    make_spec,
    parse_controllers,
    parse_range,
)


def _int(option: str, text: str, lo: int, hi: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise CampaignError(f"{option} {text!r}: expected an integer {lo} .. {hi}") from None
    if not lo <= v <= hi:
        raise CampaignError(f"{option} {text!r}: expected an integer {lo} .. {hi}")
    return v


def _float(option: str, text: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (lo < v <= hi):
        raise CampaignError(f"{option} {text!r}: expected a number > {lo:g} and <= {hi:g}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign", help="robustness campaign: the batch loop over a sampled box of truths",
        description="Run ARC, DRC and PI (the nominal controller model) on many variants of "
                    "the emulated machine's truth: seeded Latin-hypercube samples (or a grid "
                    "over two dimensions) of the given ranges; write results.parquet, "
                    "summary.json and PNG maps into --out. Resumable: the same command again "
                    "skips finished variants. Without any range option the default box "
                    "is sampled: " + ", ".join(f"{DIMENSIONS[k].option} {lo:g}:{hi:g}"
                                               for k, (lo, hi) in DEFAULT_BOX.items()) + ".",
    )
    p.add_argument("--samples", required=True, metavar="N",
                   help="number of variants (with --grid: points per grid axis)")
    p.add_argument("--seed", required=True, metavar="S",
                   help="seed of the sampling and of the sensor noise (integer >= 0)")
    for d in DIMENSIONS.values():
        p.add_argument(d.option, dest=d.name, default=None, metavar="LO:HI",
                       help=f"{d.help} [{d.unit}], within {d.allowed()}")
    p.add_argument("--grid", default=None, metavar="A,B",
                   help="a full N x N grid over two of the given ranges (their names, e.g. "
                        "payload-1000kg,delay-ms); the other given ranges at their middle")
    p.add_argument("--controller", default="arc,drc,pi", metavar="LIST",
                   help="controllers, comma-separated (default arc,drc,pi)")
    p.add_argument("--scenario", default="paper-flat",
                   help="built-in scenario name or scenario TOML file (default paper-flat)")
    p.add_argument("--params", default=DEFAULT_SET,
                   help=f"controller parameter set name or TOML file (default {DEFAULT_SET})")
    p.add_argument("--bound", default=str(DEFAULT_BOUND), metavar="RAD_S",
                   help=f"tracking bound on RMS e_w for the pass fraction (default "
                        f"{DEFAULT_BOUND:g} rad/s)")
    p.add_argument("--workers", default=None, metavar="K",
                   help="local worker processes (default: the number of CPUs; 1 = in this "
                        "process); ignored with --scheduler")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the variants on this running Dask scheduler instead")
    p.add_argument("--scheduler-timeout", default="10", metavar="S",
                   help="seconds to wait for the Dask scheduler (default 10)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="output folder (resumed when it holds the same campaign over the same "
                        "inputs)")
    p.add_argument("--fresh", action="store_true",
                   help="discard the rows of an earlier campaign in --out and start again "
                        "(needed when its arguments, parameter or scenario values, or the "
                        "code changed)")
    p.add_argument("--no-maps", dest="maps", action="store_false",
                   help="write results.parquet and summary.json only (no PNG maps)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_campaign)
    # "--slope-deg -10:10": argparse takes only plain negative numbers for values, so a range
    # with a negative LO would read as an option; let it see "-<number>:" as a value too
    # ("--slope-deg=-10:10" works either way)
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(
            r"^-\d+$|^-\d*\.\d+$|^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?:")


def _grid(text: str | None, ranges: dict[str, tuple[float, float]]) -> tuple[str, str] | None:
    if text is None:
        return None
    names = [s.strip().replace("-", "_").lstrip("_") for s in text.split(",")]
    if len(names) != 2 or not all(names):
        raise CampaignError(f"--grid {text!r}: name two dimensions, e.g. "
                            "--grid payload-1000kg,delay-ms")
    for n in names:
        if n not in DIMENSIONS:
            raise CampaignError(f"--grid {text!r}: unknown dimension {n!r}; allowed: "
                                + ", ".join(d.option[2:] for d in DIMENSIONS.values()))
        if n not in ranges:
            raise CampaignError(f"--grid {text!r}: give {DIMENSIONS[n].option} LO:HI as well")
    return names[0], names[1]


def cmd_campaign(args: argparse.Namespace) -> int:
    lab.require(*lab.CAMPAIGN, *(lab.PLOTS if args.maps else ()),
                *(lab.CLUSTER if args.scheduler is not None else ()))
    from hil.common.outputs import check_output_dir
    from hil.common.progress import console, print_table, summary_table
    from hil.sim.campaign_run import run_campaign

    samples = _int("--samples", args.samples, 1, 1_000_000)
    seed = _int("--seed", args.seed, 0, 2**32 - 1)
    ranges = {name: parse_range(name, getattr(args, name)) for name in DIMENSIONS
              if getattr(args, name) is not None}
    grid = _grid(args.grid, ranges)
    controllers = parse_controllers(args.controller)
    bound = _float("--bound", args.bound, 0.0, 1.0)
    workers = (os.cpu_count() or 1) if args.workers is None else _int("--workers", args.workers,
                                                                        1, 1024)
    scheduler_timeout = _float("--scheduler-timeout", args.scheduler_timeout, 0.0, 3600.0)
    if args.scheduler is not None:
        from hil.sim.campaign_dask import check_address

        check_address(args.scheduler)
    from plant_emulator.scenario import load_scenario

    load_scenario(args.scenario)  # a bad name or file: one line now, not in every worker
    from controller.params import load_controller_params

    load_controller_params(args.params)
    spec = make_spec(samples, seed, ranges, controllers, args.scenario, args.params, grid,
                     bound=bound)
    out = check_output_dir(args.out)
    with StopSignals() as stop:
        progress = None
        if not args.quiet and console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            progress = Progress(TextColumn("campaign {task.description}"), BarColumn(),
                                MofNCompleteColumn(), TextColumn("runs"),
                                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                console=console, transient=True)
        task = None

        def update(done: int, total: int) -> None:
            nonlocal task
            if progress is None:
                return
            if task is None:
                progress.start()
                task = progress.add_task(f"{spec.n_variants} variants x "
                                         f"{len(controllers)}", total=total, completed=done)
            progress.update(task, completed=done)

        try:
            def say(message: str) -> None:
                (progress.console if progress is not None else console).print(
                    f"hil campaign: {message}", highlight=False, markup=False,
                    soft_wrap=True)

            result = run_campaign(spec, out, workers=workers, scheduler=args.scheduler,
                                  stop=stop.event, on_progress=update,
                                  scheduler_timeout_s=scheduler_timeout, maps=args.maps,
                                  fresh=args.fresh, on_notice=say)
        finally:
            if progress is not None:
                progress.stop()
    import json

    from hil.sim.campaign_report import TABLE_COLUMNS, ranking_lines, table_rows

    summary = json.loads((out / "summary.json").read_text())
    title = (f"hil campaign: {spec.n_variants} variants on {spec.scenario} "
             f"(bound {bound:g} rad/s){'' if result.complete else ' - INCOMPLETE'}")
    print_table(summary_table(title, TABLE_COLUMNS, table_rows(summary)))
    for line in ranking_lines(summary):
        print(line)
    print(f"{result.ran} runs now, {result.skipped} found finished, {result.wall_s:.1f} s")
    for path in result.files:
        print(path)
    if stop.signum is not None:
        print(f"stopped by a signal; {len(result.rows)} of "
              f"{spec.n_variants * len(controllers)} rows are in {out}; the same command "
              "resumes", file=sys.stderr)
        return stop.exit_code
    if not result.complete:  # summary.json says complete: false; so does the exit status
        print(f"hil campaign: error: {len(result.rows)} of "
              f"{spec.n_variants * len(controllers)} rows are in {out} (complete: false); the "
              "same command runs the missing ones", file=sys.stderr)
        return 1
    return 0
