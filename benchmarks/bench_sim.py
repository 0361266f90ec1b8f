"""Batch-simulation speed: realtime factor, microseconds per control step, start-up cost.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_sim.py [--repeat 5] [--controller arc ...]
        [--scenario paper-flat ...] [--plant-dt 0.0005] [--profile arc:paper-flat]
        [--loop] [--baseline DIR] [--plain] [--startup N] [--command N] [--json FILE]

For every controller x scenario it runs :func:`hil.sim.batch.run_batch` ``--repeat`` times
(the closed loop of :mod:`hil.sim.loop`: plant RK4 at 0.5 ms, the controller at 200 Hz,
valve dynamics, sensors) and reports the realtime factor (simulated s / wall s) as median and
best, the same on the process's CPU time (less sensitive to other jobs on the machine), and
the wall time per control step [us] (one controller step plus ``dt_s / plant_dt`` = 10 plant
RK4 steps). The load average is printed before and after: on a shared machine read the
numbers against it.

``--loop`` also times the closed loop alone (``closed_loop`` with the limits, its steps
consumed without recording: the cost of a campaign run; ``run_batch`` adds the recording of
every period by ``hil.runs.collector``). ``--baseline DIR``: also run the same benchmark on
another checkout (e.g. ``git archive`` of an older commit unpacked in DIR), alternating old
and new runs in fresh processes so both see the same load, and print the speed-up.
``--plain`` runs with ``SWING_HIL_JIT=0`` (the plain-Python path of the same code).
``--startup N``: N fresh processes, each timing the imports, the first construction of a
plant and an ARC controller of ``--params`` (numba loading its cached machine code) and a
first run of 0.05 s (the batch loop kernel's load). ``--command N``: N runs of
the whole ``hil simulate --scenario paper-flat --controller arc`` command (start-up, run,
CSV, figures). ``--profile KIND:SCENARIO`` prints a cProfile of one run. Targets
(docs/tuning.md §4): >= 200x real time on one core; ``hil simulate`` <= 2 s for the whole command.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_REALTIME = 200.0
TARGET_COMMAND_S = 2.0
REPO = Path(__file__).resolve().parents[1]


def load() -> float:
    return os.getloadavg()[0]


def bench(kind: str, scenario: str, params: str, repeat: int, plant_dt: float) -> dict:
    from controller.params import load_controller_params
    from hil.sim.batch import run_batch
    from plant_emulator.scenario import load_scenario

    sc = load_scenario(scenario)
    p = load_controller_params(params)
    run_batch(sc, kind, p, plant_dt=plant_dt)  # warm: kernels, caches, imports
    rts, cpu_rts, walls, rms = [], [], [], []
    for _ in range(repeat):
        c0 = time.process_time()
        m = run_batch(sc, kind, p, plant_dt=plant_dt).metrics
        cpu = time.process_time() - c0
        rts.append(float(m["realtime_factor"]))
        walls.append(float(m["wall_seconds"]))
        cpu_rts.append(float(m["sim_seconds"]) / cpu if cpu > 0 else float("inf"))
        rms.append(float(m["rms_e_w"]))
    n_steps = round(sc.duration_s / p.dt_s) + 1
    return {
        "controller": kind, "scenario": scenario, "params": params, "repeat": repeat,
        "plant_dt": plant_dt, "median_realtime_factor": statistics.median(rts),
        "best_realtime_factor": max(rts), "median_cpu_realtime_factor":
        statistics.median(cpu_rts), "best_cpu_realtime_factor": max(cpu_rts),
        "median_wall_s": statistics.median(walls),
        "us_per_control_step": statistics.median(walls) / n_steps * 1e6, "rms_e_w": rms[0],
    }


def loop_only(kind: str, scenario: str, params: str, repeat: int, plant_dt: float) -> dict:
    """The closed loop itself (hil.sim.loop.closed_loop with the limits, as run_batch runs
    it), its steps consumed without recording: what a campaign run costs."""
    from controller.factory import make_controller
    from controller.limits import CommandLimiter
    from controller.params import load_controller_params
    from hil.sim.loop import closed_loop
    from plant_emulator.plant import Plant
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sensors import SensorModel

    sc = load_scenario(scenario)
    p = load_controller_params(params)
    walls, cpus = [], []
    for _ in range(repeat + 1):  # the first warms
        plant = Plant.from_scenario(sc, dt=plant_dt)
        sensors = SensorModel(sc.sensors, seed=0)
        ctrl = make_controller(kind, p)
        t0, c0 = time.perf_counter(), time.process_time()
        for _step in closed_loop(sc, plant, sensors, ctrl, p.dt_s, limiter=CommandLimiter(p)):
            pass
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    w, c = statistics.median(walls[1:]), statistics.median(cpus[1:])
    return {"loop_realtime_factor": sc.duration_s / w, "loop_cpu_realtime_factor":
            sc.duration_s / c, "loop_best_realtime_factor": sc.duration_s / min(walls[1:])}


def controller_only(kind: str, scenario: str, params: str, plant_dt: float) -> float:
    """One closed-loop pass timing only ``reset``/``step`` of the controller [us per step]."""
    from controller.factory import make_controller
    from controller.params import load_controller_params
    from hil.sim.loop import closed_loop
    from plant_emulator.plant import Plant
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sensors import SensorModel

    sc = load_scenario(scenario)
    p = load_controller_params(params)
    plant = Plant.from_scenario(sc, dt=plant_dt)
    sensors = SensorModel(sc.sensors, seed=0)
    steps = [s.step_s for s in closed_loop(sc, plant, sensors, make_controller(kind, p), p.dt_s)]
    return sum(steps) / len(steps) * 1e6


def profile(kind: str, scenario: str, params: str, plant_dt: float, top: int = 25) -> str:
    from controller.params import load_controller_params
    from hil.sim.batch import run_batch
    from plant_emulator.scenario import load_scenario

    sc = load_scenario(scenario)
    p = load_controller_params(params)
    run_batch(sc, kind, p, plant_dt=plant_dt)
    prof = cProfile.Profile()
    prof.enable()
    run_batch(sc, kind, p, plant_dt=plant_dt)
    prof.disable()
    buf = io.StringIO()
    for key in ("cumulative", "tottime"):
        pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(top)
    return buf.getvalue()


STARTUP_CODE = """
import time, json
t0 = time.perf_counter()
from controller.factory import make_controller
from controller.params import load_controller_params
from hil.sim.batch import run_batch
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
t1 = time.perf_counter()
sc = load_scenario("paper-flat")
Plant.from_scenario(sc)
make_controller("arc", load_controller_params(PARAMS))
t2 = time.perf_counter()
import dataclasses
run_batch(dataclasses.replace(sc, duration_s=0.05), "arc", load_controller_params(PARAMS))
t3 = time.perf_counter()
print(json.dumps({"imports_s": t1 - t0, "first_construction_s": t2 - t1,
                  "loop_kernel_s": t3 - t2}))
"""


def startup(n: int, env: dict[str, str], params: str = "swing-hil") -> dict:
    """Median import time, first-construction time (plant and an ARC controller of
    ``params``: the controller kernels loaded from numba's cache, or compiled) and the batch
    loop kernel's load (or compile) time, as the rest of a first run of 0.05 s, over n fresh
    processes."""
    imports, first, loop = [], [], []
    code = STARTUP_CODE.replace("PARAMS", repr(params))
    for _ in range(n):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True,
                             text=True, check=True, env=env).stdout
        d = json.loads(out.strip().splitlines()[-1])
        imports.append(d["imports_s"])
        first.append(d["first_construction_s"])
        loop.append(d["loop_kernel_s"])
    return {"imports_s": statistics.median(imports),
            "first_construction_s": statistics.median(first),
            "loop_kernel_s": statistics.median(loop)}


def command(n: int, env: dict[str, str]) -> dict:
    """Median wall time of the whole ``hil simulate`` command over n runs."""
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "hil.cli", "simulate", "--scenario",
                            "paper-flat", "--controller", "arc", "--out", f"{tmp}/run{i}"],
                           check=True, capture_output=True, env=env)
            walls.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(walls), "best_s": min(walls)}


def run_child(tree: Path | None, args: list[str], plain: bool = False) -> list[dict]:
    """This script with ``args`` in a fresh process on ``tree`` (None: this checkout)."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    if plain:
        env["SWING_HIL_JIT"] = "0"
    with tempfile.NamedTemporaryFile(suffix=".json") as fh:
        subprocess.run([sys.executable, __file__, *args, "--json", fh.name, "--quiet"],
                       check=True, env=env, cwd=tree or REPO)
        return json.loads(Path(fh.name).read_text())["results"]


def print_rows(results: list[dict], label: str = "") -> None:
    for r in results:
        ctrl = r.get("controller_us_per_step")
        print(f"{label}{r['controller']:5s} {r['scenario']:12s} "
              f"{r['median_realtime_factor']:8.1f} {r['best_realtime_factor']:8.1f} "
              f"{r['median_cpu_realtime_factor']:9.1f} {r['us_per_control_step']:8.0f} "
              f"{'-' if ctrl is None else f'{ctrl:.0f}':>6s}  {r['rms_e_w']:.6e}", flush=True)


HEADER = (f"{'ctrl':5s} {'scenario':12s} {'RT med':>8s} {'RT best':>8s} {'RT(cpu)':>9s} "
          f"{'us/step':>8s} {'ctl us':>6s}  RMS e_w")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--controller", action="append", default=None, choices=("arc", "drc", "pi"))
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--params", default="swing-hil")
    ap.add_argument("--plant-dt", type=float, default=0.0005)
    ap.add_argument("--controller-only", action="store_true")
    ap.add_argument("--loop", action="store_true",
                    help="also time the closed loop alone (no recording)")
    ap.add_argument("--profile", default=None, metavar="KIND:SCENARIO")
    ap.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                    help="another checkout to compare with (alternating fresh processes)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="with --baseline: alternations of old and new (default 3)")
    ap.add_argument("--plain", action="store_true", help="SWING_HIL_JIT=0 (plain Python)")
    ap.add_argument("--startup", type=int, default=0, metavar="N")
    ap.add_argument("--command", type=int, default=0, metavar="N")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--quiet", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    kinds = args.controller or ["arc", "drc", "pi"]
    scenarios = args.scenario or ["paper-flat", "paper-slope"]
    if args.plain:
        os.environ["SWING_HIL_JIT"] = "0"
    load0 = load()
    doc: dict = {"load_before": load0}
    if args.baseline is not None:
        child = ["--repeat", str(args.repeat), "--params", args.params,
                 "--plant-dt", str(args.plant_dt)]
        for k in kinds:
            child += ["--controller", k]
        for s in scenarios:
            child += ["--scenario", s]
        old: list[list[dict]] = []
        new: list[list[dict]] = []
        for _ in range(args.rounds):
            old.append(run_child(args.baseline.resolve(), child))
            new.append(run_child(None, child, plain=args.plain))
        print(f"load average {load0:.2f} -> {load():.2f}; {args.rounds} alternations, "
              f"{args.repeat} runs each")
        print(f"{'':6s}{HEADER}")
        rows = []
        for i, key in enumerate((r["controller"], r["scenario"]) for r in new[0]):
            o_rt = statistics.median(r[i]["median_cpu_realtime_factor"] for r in old)
            n_rt = statistics.median(r[i]["median_cpu_realtime_factor"] for r in new)
            o_w = statistics.median(r[i]["median_realtime_factor"] for r in old)
            n_w = statistics.median(r[i]["median_realtime_factor"] for r in new)
            same = old[0][i]["rms_e_w"], new[0][i]["rms_e_w"]
            rows.append({"controller": key[0], "scenario": key[1], "old_rt": o_w,
                         "new_rt": n_w, "old_cpu_rt": o_rt, "new_cpu_rt": n_rt,
                         "speedup_cpu": n_rt / o_rt, "speedup_wall": n_w / o_w,
                         "old_rms_e_w": same[0], "new_rms_e_w": same[1]})
            print_rows([old[0][i]], "old   ")
            print_rows([new[0][i]], "new   ")
            print(f"      speed-up x{n_w / o_w:.2f} (wall), x{n_rt / o_rt:.2f} (cpu); "
                  f"RMS e_w relative difference {abs(same[1] - same[0]) / same[0]:.1e}")
        doc["comparison"] = rows
    else:
        results = []
        if not args.quiet:
            print(HEADER)
        for kind in kinds:
            for sc in scenarios:
                r = bench(kind, sc, args.params, args.repeat, args.plant_dt)
                if args.controller_only:
                    r["controller_us_per_step"] = controller_only(kind, sc, args.params,
                                                                  args.plant_dt)
                if args.loop:
                    r.update(loop_only(kind, sc, args.params, args.repeat, args.plant_dt))
                results.append(r)
                if not args.quiet:
                    print_rows([r])
                    if args.loop:
                        print(f"      the loop alone: {r['loop_realtime_factor']:.1f}x real "
                              f"time (best {r['loop_best_realtime_factor']:.1f}x, on CPU time "
                              f"{r['loop_cpu_realtime_factor']:.1f}x)")
        doc["results"] = results
        if not args.quiet:
            worst = min(r["median_cpu_realtime_factor"] for r in results)
            print(f"load average {load0:.2f} -> {load():.2f}; worst median realtime factor "
                  f"on CPU time {worst:.1f}x (target >= {TARGET_REALTIME:g}x): "
                  f"{'OK' if worst >= TARGET_REALTIME else 'BELOW TARGET'}")
    env = dict(os.environ)
    if args.startup:
        doc["startup"] = st = startup(args.startup, env, args.params)
        print(f"start-up (median of {args.startup} fresh processes): imports "
              f"{st['imports_s']:.2f} s, first plant + controller construction (compiled "
              f"kernels from numba's cache) {st['first_construction_s']:.2f} s, a first run "
              f"of 0.05 s (the batch loop kernel from the cache) {st['loop_kernel_s']:.2f} s")
    if args.command:
        doc["command"] = cm = command(args.command, env)
        print(f"hil simulate --scenario paper-flat --controller arc, whole command: median "
              f"{cm['median_s']:.2f} s, best {cm['best_s']:.2f} s (target <= "
              f"{TARGET_COMMAND_S:g} s)")
    doc["load_after"] = load()
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    if args.profile:
        kind, _, sc = args.profile.partition(":")
        print(profile(kind, sc or "paper-flat", args.params, args.plant_dt))
    return 0


if __name__ == "__main__":
    sys.exit(main())
