"""``hil tune``: search ARC-N's design parameters under a sensor noise model (docs/tuning.md §5).

Runs the batch simulation of every grid point on every scenario x seed with the named sensor
preset and loop delay (plus once with ideal sensors), keeps the candidates that never saturate
the spool, never open the relief and stay within 5 % of the paper's ARC (arc-paper) with ideal
sensors, and writes into ``--out``: ``pareto.md`` (every candidate, the Pareto front of
tracking against valve activity first), ``tune.json`` (request, reference, every
candidate's figures), ``pareto.png`` and ``chosen.toml`` (the chosen candidate as a
parameter file, ``base = "arc-paper"``). Example (the search behind ``arc-n``, docs/tuning.md §5)::

    hil tune --sensors machine --objective rms,valve_activity --out runs/tune
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.params import DEFAULT_SET, load_controller_params
from hil.commands import lab
from hil.commands.args import PLANT_DT, load_checked_scenario, number
from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import print_table, progress_bar, summary_table
from hil.runs.results import default_run_dir
from hil.sim.sweep import parse_value
from hil.sim.tune import (
    DEFAULT_GOALS,
    DEFAULT_GRID,
    TuneError,
    grid_points,
    parameter_file,
    pareto_markdown,
    parse_objectives,
    plot_pareto,
    tune,
)
from plant_emulator.sensors import PRESETS, SensorConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tune", help="search ARC-N's design parameters under a sensor noise model",
        description="Grid search of ARC-N's design parameters with the batch simulation over "
                    "seeds and scenarios; Pareto front of tracking vs valve activity (table, "
                    "PNG, JSON) and the chosen set as a parameter file.")
    p.add_argument("--sensors", default="machine", choices=tuple(PRESETS),
                   help="sensor preset of the noisy runs (default machine)")
    p.add_argument("--objective", default="rms,valve_activity",
                   help="objectives, comma-separated: rms[,valve_activity] (default both)")
    p.add_argument("--scenario", action="append", default=None, metavar="NAME|FILE",
                   help="scenario (repeatable; default paper-flat and paper-slope); its "
                        "sensors are replaced by --sensors")
    p.add_argument("--seeds", default="0,1,2", metavar="N,N,...",
                   help="sensor noise seeds (default 0,1,2)")
    p.add_argument("--delay-ms", type=number(0.0, 1000.0), default=2.0, metavar="MS",
                   help="loop delay of every run [ms] (default 2, the issue's bus)")
    p.add_argument("--margin-ms", type=number(0.0, 1000.0), default=2.5, metavar="MS",
                   help="phase budget: a candidate must also stay out of saturation and "
                        "relief with MS ms more delay (default 2.5: 4.5 ms in all, where the "
                        "service switches to its long-delay gains)")
    p.add_argument("--goal", action="append", default=None, metavar="SCENARIO=RMS",
                   help="largest RMS e_w [rad/s] of a scenario for 'goals met' (repeatable; "
                        "default paper-flat=3.5e-4, paper-slope=4.5e-4)")
    p.add_argument("--params", default=DEFAULT_SET,
                   help=f"base parameter set the grid is applied on (default {DEFAULT_SET})")
    p.add_argument("--grid", action="append", default=None, metavar="NAME=V1,V2,...",
                   help="replace the values of one design parameter, or add one (repeatable; "
                        "default grid: " + "; ".join(
                            f"{k}={','.join(str(v) for v in vs)}"
                            for k, vs in DEFAULT_GRID.items()) + ")")
    p.add_argument("--plant-dt", type=PLANT_DT, default=0.0005, metavar="S",
                   help="plant RK4 step [s] (default 0.0005)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a fresh folder under ./runs/)")
    p.set_defaults(func=cmd_tune)


def parse_grid(items: list[str] | None) -> dict[str, tuple[object, ...]]:
    """The default grid with ``--grid NAME=V1,V2`` entries replacing or adding rows."""
    grid: dict[str, tuple[object, ...]] = dict(DEFAULT_GRID)
    for item in items or []:
        name, sep, text = item.partition("=")
        name = name.strip()
        vals = [s for s in text.split(",") if s.strip()]
        if not sep or not name or not vals:
            raise TuneError(f"--grid {item!r}: expected NAME=V1,V2,..., e.g. "
                            "observer_f_Hz=1.5,2")
        grid[name] = tuple(parse_value(name, v) for v in vals)
    return grid


def parse_goals(items: list[str] | None) -> dict[str, float]:
    """``["paper-flat=3.5e-4", ...]`` -> ``{"paper-flat": 3.5e-4}``; the default goals."""
    if not items:
        return dict(DEFAULT_GOALS)
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = -1.0
        if not sep or not name.strip() or not value > 0.0:
            raise TuneError(f"--goal {item!r}: expected SCENARIO=RMS, e.g. paper-flat=3.5e-4")
        out[name.strip()] = value
    return out


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        seeds = []
    if not seeds or any(s < 0 for s in seeds):
        raise TuneError(f"--seeds {text!r}: expected integers >= 0, comma-separated")
    return seeds


def cmd_tune(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    objectives = parse_objectives(args.objective)
    seeds = parse_seeds(args.seeds)
    goals = parse_goals(args.goal)
    grid = parse_grid(args.grid)
    scenarios = [load_checked_scenario(s) for s in (args.scenario or ["paper-flat",
                                                                     "paper-slope"])]
    base = load_controller_params(args.params)
    sensors = SensorConfig.preset(args.sensors)
    out: Path = check_output_dir(args.out or default_run_dir(f"tune-{args.sensors}"))
    delay_s = args.delay_ms * 1e-3
    with progress_bar(f"tune: {len(grid_points(grid))} candidates") as update:
        cands, chosen, ref = tune(base, grid, scenarios, sensors, seeds, delay_s, objectives,
                                  plant_dt=args.plant_dt, on_progress=update,
                                  margin_s=args.margin_ms * 1e-3, goals=goals)
    keys = list(grid)
    doc = {"sensors": args.sensors, "objectives": list(objectives), "seeds": seeds,
           "delay_s": delay_s, "scenarios": [s.name for s in scenarios],
           "base_params": base.name, "grid": {k: list(v) for k, v in grid.items()},
           "margin_s": args.margin_ms * 1e-3, "goals": goals,
           "reference_ideal": ref, "chosen": chosen,
           "candidates": [c.as_dict() for c in cands]}
    atomic_text(out / "tune.json", json.dumps(json_safe(doc), indent=2) + "\n")
    atomic_text(out / "pareto.md", pareto_markdown(cands, chosen, keys))
    plot_pareto(cands, chosen, out / "pareto.png",
                f"hil tune: {args.sensors} sensors, {args.delay_ms:g} ms, seeds "
                f"{','.join(map(str, seeds))}")
    rows = [[c.index, *[c.values[k] for k in keys], f"{c.rms:.3f}", f"{c.valve_activity:.1f}",
             "yes" if c.meets_goals else "", "*" if c.index == chosen else ""]
            for c in sorted(cands, key=lambda c: c.rms) if c.pareto or c.index == chosen]
    print_table(summary_table("hil tune: Pareto front", ("#", *keys, "RMS/goal", "sign ch.",
                                                           "goals", "chosen"), rows))
    if chosen is None:
        print("no candidate is feasible (pareto.md says why); no chosen.toml written")
        print(out)
        return 1
    c = cands[chosen]
    header = (f"Chosen by: hil tune --sensors {args.sensors} --objective {args.objective} "
              f"--seeds {args.seeds} --delay-ms {args.delay_ms:g}\n"
              f"candidate {chosen}: RMS e_w / goal {c.rms:.3f} (worst scenario, mean over "
              f"seeds), {c.valve_activity:.1f} valve sign changes per run\n"
              "docs/tuning.md §5 has the Pareto front and the measured table.")
    atomic_text(out / "chosen.toml", parameter_file(base, c.values, DEFAULT_SET,
                                                    header))
    print(out / "chosen.toml")
    print(out)
    return 0
