"""Real time against lockstep, reproduced deterministically in the batch loop.

``hil bench`` compares the RMS e_w of a real-time demo with a lockstep demo of the same seed.
Both use the same sensor noise stream and the same plant; what differs is when a command acts:
lockstep applies it at its own sample's instant, the real-time plant from the first RK4 step
at or after its arrival (the plant's summary, ``truth.json``'s ``actuation``, counts them by
the step), and ARC-N predicts over the horizon the service tells it (``ticks.csv``'s
``loop_delay_s``, rounded by the law to whole pressure sub-steps). This runs the batch closed
loop (:func:`hil.sim.loop.closed_loop`, the reference the lockstep demo equals) with those two
apart: the command held back by ``d`` and the law told ``tau``, and prints RMS / the run
without delay, per seed (docs/performance.md, "Real time against lockstep").

    python benchmarks/bench_rt_vs_lockstep.py                 # a table of (d, tau) pairs
    python benchmarks/bench_rt_vs_lockstep.py --run OUT       # a real-time demo's own d, tau

With ``--run`` (a ``hil demo --out OUT`` folder of a real-time run) the delays are that run's:
each period's command is held back by a delay drawn (seeded) from the plant's counts, and the
law is told each period what that run's tick was told (its ACTIVE ticks, by period index).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controller.factory import make_controller
from controller.limits import CommandLimiter
from controller.params import load_controller_params
from hil.runs.join import read_csv
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorModel, sensor_preset

#: the pairs (delay d, horizon tau) [ms] of the default table: what a real-time demo has (its
#: commands act from the plant step 1.0 ms after their sample, the law told ~1.0 ms), the law
#: told too little (0.5 ms), and a command a step later (1.5 ms: the plant's set left after
#: its sample before it went out at the instant, docs/realtime.md)
PAIRS_MS = ((0.5, 0.5), (1.0, 0.5), (1.0, 1.0), (1.5, 1.0), (1.5, 1.5))
#: the seed of the draw of per-period delays from a run's counts (``--run``)
DRAW_SEED = 12345
#: the tick log's state of an ACTIVE tick (hil.can.frames.State.ACTIVE)
ACTIVE = 1.0
#: the law's horizon step at 200 Hz: the pressure observer's sub-step [ms]
SUBSTEP_MS = 0.5


def rms_e_w(scenario: str, seed: int, delay_ms: float | Callable[[int], float],
            horizon_ms: float | Callable[[int], float], sensors: str = "realistic",
            plant_dt: float = 0.0005) -> float:
    """RMS of ``omega - omega_d`` [rad/s] of one batch run: each command held back by
    ``delay_ms`` (a constant, or a function of the period index) and the law told
    ``horizon_ms`` (likewise) before each period's step."""
    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, sensors=sensor_preset(sensors))
    params = load_controller_params()
    plant = Plant.from_scenario(sc, dt=plant_dt)
    ctrl = make_controller("arc", params)
    delay = delay_ms if callable(delay_ms) else (lambda _k, d=delay_ms: d)
    horizon = horizon_ms if callable(horizon_ms) else (lambda _k, h=horizon_ms: h)
    tell = getattr(ctrl, "set_loop_delay", None)
    if tell is not None:
        tell(horizon(0) * 1e-3)
    sq, n = 0.0, 0
    # a callable delay: closed_loop does not tell the law (it is told here, per period)
    for step in closed_loop(sc, plant, SensorModel(sc.sensors, seed=seed), ctrl, params.dt_s,
                            delay=lambda k: delay(k) * 1e-3, limiter=CommandLimiter(params)):
        e = step.truth.omega - step.cmd.diag.omega_d
        sq += e * e
        n += 1
        if tell is not None:
            tell(horizon(step.k + 1) * 1e-3)
    return math.sqrt(sq / n)


def run_delays(folder: Path) -> tuple[Callable[[int], float], Callable[[int], float], str]:
    """A real-time demo's delays: the per-period delay drawn from the plant's counts, the
    horizon its ACTIVE ticks were told, in their order (past them: the median), and a
    one-line description."""
    summary = json.loads((folder / "truth.json").read_text())
    act = summary.get("actuation") or {}
    counts = {float(k): int(v) for k, v in act.get("applied_after_sample_ms", {}).items()}
    if not counts:
        raise SystemExit(f"{folder / 'truth.json'}: no actuation counts (a plant older than "
                         "them, or a lockstep run): run a real-time hil demo --out again")
    values = np.array(sorted(counts))
    weights = np.array([counts[v] for v in values], dtype=float)
    draws = np.random.default_rng(DRAW_SEED).choice(values, size=1_000_000,
                                                    p=weights / weights.sum())
    ticks = read_csv(folder / "ticks.csv")
    told = ticks["loop_delay_s"][ticks["state"] == ACTIVE] * 1e3
    told = told[np.isfinite(told)]
    med = float(np.median(told))
    hist = Counter((np.round(told / SUBSTEP_MS) * SUBSTEP_MS).tolist())
    desc = (f"plant: commands applied this long after their sample [ms]: "
            f"{dict(zip(values.tolist(), weights.astype(int).tolist(), strict=True))}; "
            f"the law told (ACTIVE ticks, rounded to {SUBSTEP_MS} ms): "
            f"{dict(sorted(hist.most_common(4)))}")
    # the i-th ACTIVE tick's estimate is what the law used at the next one: period i + 1
    return (lambda k: float(draws[k % draws.size]),
            lambda k: float(told[k - 1]) if 0 < k <= told.size else med, desc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-flat")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--sensors", default="realistic")
    ap.add_argument("--run", type=Path, help="a real-time hil demo --out folder")
    ap.add_argument("--unobserved-ms", type=float, default=0.0,
                    help="with --run: add this to every horizon the run's ticks were told")
    args = ap.parse_args(argv)
    if args.run is not None:
        delay, horizon, desc = run_delays(args.run)
        print(desc)
        extra = args.unobserved_ms
        for seed in args.seeds:
            base = rms_e_w(args.scenario, seed, 0.0, 0.0, args.sensors)
            told = rms_e_w(args.scenario, seed, delay, horizon, args.sensors)
            line = (f"seed {seed}: lockstep {base:.4e}; the run's delays {told:.4e} "
                    f"({told / base:.4f} x)")
            if extra:
                more = rms_e_w(args.scenario, seed, delay, lambda k: horizon(k) + extra,
                               args.sensors)
                line += f"; told +{extra:g} ms {more / base:.4f} x"
            print(line, flush=True)
        return 0
    print("RMS e_w / the run without delay (lockstep), d = delay, tau = horizon told [ms]")
    print("seed | " + " | ".join(f"d {d:g} tau {t:g}" for d, t in PAIRS_MS))
    for seed in args.seeds:
        base = rms_e_w(args.scenario, seed, 0.0, 0.0, args.sensors)
        cells = [rms_e_w(args.scenario, seed, d, t, args.sensors) / base for d, t in PAIRS_MS]
        print(f"{seed} | " + " | ".join(f"{c:.4f}" for c in cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
