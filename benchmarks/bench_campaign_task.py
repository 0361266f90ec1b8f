"""Campaign runs in process: the milliseconds of one run of :func:`hil.sim.campaign_task.run_task`.

A script, not a test (timings vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_campaign_task.py [--variants 30] [--seed 12]
        [--controller arc,drc,pi] [--repeat 3] [--profile N]

Runs one task of ``--variants`` variants of the default box (:data:`DEFAULT_BOX`, 10 s of
paper-flat each; every controller on each, as a campaign worker runs them) after one warm-up
variant (the compiled kernels loaded), ``--repeat`` times, and prints the wall and CPU
milliseconds per run of each repeat and the smallest (the CPU figure moves less with the
host's load). ``--profile N`` then prints cProfile's N most expensive functions of one more
task (their own time). What a run spends outside the compiled loop kernel is what this
measures best; the whole command (worker start-up, files, summary) is
``benchmarks/bench_campaign.py``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time

from hil.sim.campaign_spec import DEFAULT_BOX, make_spec, parse_controllers, spec_json
from hil.sim.campaign_task import run_task


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, default=30)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--controller", default="arc,drc,pi")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", type=int, default=0, metavar="N")
    args = ap.parse_args(argv)
    if args.variants < 1 or args.repeat < 1:
        print("--variants and --repeat must be >= 1", file=sys.stderr)
        return 2
    spec = make_spec(args.variants, args.seed, DEFAULT_BOX,
                     controllers=parse_controllers(args.controller))
    text = spec_json(spec)
    run_task(text, [0])  # the kernels loaded (or compiled) and the context built
    variants = list(range(args.variants))
    wall, cpu = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        n = len(run_task(text, variants))
        wall.append((time.perf_counter() - t0) / n * 1e3)
        cpu.append((time.process_time() - c0) / n * 1e3)
    print(f"{n} runs of 10 s per task ({args.variants} variants x {args.controller}): "
          f"wall {' '.join(f'{w:.2f}' for w in wall)} ms per run (min {min(wall):.2f}), "
          f"CPU {' '.join(f'{c:.2f}' for c in cpu)} ms per run (min {min(cpu):.2f})")
    if args.profile > 0:
        prof = cProfile.Profile()
        prof.enable()
        run_task(text, variants)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
