"""Batch-simulation speed: median realtime factor and microseconds per control step.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_sim.py [--repeat 5] [--controller arc ...]
        [--scenario paper-flat ...] [--plant-dt 0.0005] [--profile arc:paper-flat] [--json FILE]

For every controller x scenario it runs :func:`hil.sim.batch.run_batch` ``--repeat`` times and
reports the median realtime factor (simulated s / wall s) and the median wall time per control
step [us] (one step = one controller step plus ``dt_s / plant_dt`` plant RK4 steps, here 10).
``--profile KIND:SCENARIO`` runs that pair once more under cProfile and prints the top
functions by cumulative and by own time. ``--controller-only`` additionally times the
controller's ``step`` alone on recorded measurements (us per call).
Target (issue 3): the 10 s paper scenarios at >= 20x real time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import statistics
import sys
from pathlib import Path

from controller.factory import make_controller
from controller.params import load_controller_params
from hil.sim.batch import run_batch
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorModel

TARGET_REALTIME = 20.0


def bench(kind: str, scenario: str, params: str, repeat: int, plant_dt: float) -> dict:
    sc = load_scenario(scenario)
    p = load_controller_params(params)
    rts, walls = [], []
    for _ in range(repeat):
        m = run_batch(sc, kind, p, plant_dt=plant_dt).metrics
        rts.append(float(m["realtime_factor"]))  # type: ignore[arg-type]
        walls.append(float(m["wall_seconds"]))  # type: ignore[arg-type]
    n_steps = round(sc.duration_s / p.dt_s) + 1
    wall = statistics.median(walls)
    return {
        "controller": kind, "scenario": scenario, "params": params, "repeat": repeat,
        "plant_dt": plant_dt, "median_realtime_factor": statistics.median(rts),
        "min_realtime_factor": min(rts), "median_wall_s": wall,
        "us_per_control_step": wall / n_steps * 1e6,
    }


def controller_only(kind: str, scenario: str, params: str, plant_dt: float) -> float:
    """One closed-loop pass timing only ``reset``/``step`` of the controller [us per step]."""
    sc = load_scenario(scenario)
    p = load_controller_params(params)
    plant = Plant.from_scenario(sc, dt=plant_dt)
    sensors = SensorModel(sc.sensors, seed=0)
    steps = [s.step_s for s in closed_loop(sc, plant, sensors, make_controller(kind, p), p.dt_s)]
    spent, n = sum(steps), len(steps) - 1
    return spent / (n + 1) * 1e6


def profile(kind: str, scenario: str, params: str, plant_dt: float, top: int = 25) -> str:
    sc = load_scenario(scenario)
    p = load_controller_params(params)
    prof = cProfile.Profile()
    prof.enable()
    run_batch(sc, kind, p, plant_dt=plant_dt)
    prof.disable()
    buf = io.StringIO()
    for key in ("cumulative", "tottime"):
        pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(top)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--controller", action="append", default=None,
                    choices=("arc", "drc", "pi"))
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--params", default="swing-hil")
    ap.add_argument("--plant-dt", type=float, default=0.0005)
    ap.add_argument("--controller-only", action="store_true")
    ap.add_argument("--profile", default=None, metavar="KIND:SCENARIO")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    kinds = args.controller or ["arc", "drc", "pi"]
    scenarios = args.scenario or ["paper-flat", "paper-slope"]
    results = []
    print(f"{'controller':10s} {'scenario':12s} {'median RT':>10s} {'min RT':>8s}"
          f" {'us/step':>8s} {'ctrl us':>8s}")
    for kind in kinds:
        for sc in scenarios:
            r = bench(kind, sc, args.params, args.repeat, args.plant_dt)
            if args.controller_only:
                r["controller_us_per_step"] = controller_only(kind, sc, args.params,
                                                              args.plant_dt)
            results.append(r)
            ctrl = r.get("controller_us_per_step")
            ctrl_txt = "-" if ctrl is None else f"{ctrl:.0f}"
            print(f"{kind:10s} {sc:12s} {r['median_realtime_factor']:10.1f}"
                  f" {r['min_realtime_factor']:8.1f} {r['us_per_control_step']:8.0f}"
                  f" {ctrl_txt:>8s}", flush=True)
    worst = min(r["median_realtime_factor"] for r in results)
    print(f"worst median realtime factor {worst:.1f}x (target >= {TARGET_REALTIME:g}x): "
          f"{'OK' if worst >= TARGET_REALTIME else 'BELOW TARGET'}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    if args.profile:
        kind, _, sc = args.profile.partition(":")
        print(profile(kind, sc or "paper-flat", args.params, args.plant_dt))
    return 0


if __name__ == "__main__":
    sys.exit(main())
