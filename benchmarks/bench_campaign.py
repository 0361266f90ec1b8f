"""Campaign throughput: the whole ``hil campaign`` command on N variants of paper-flat.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_campaign.py [--samples 1000] [--workers 2]
        [--controller arc,drc,pi] [--params SET] [--seed 12] [--repeat N] [--no-maps]
        [--out DIR] [--json FILE]

Runs ``hil campaign --samples N --seed S --workers K --controller ... [--params SET] --out
DIR`` in a fresh process (the default box of :data:`hil.sim.campaign_spec.DEFAULT_BOX`, 10 s of
paper-flat per run), times it from start to exit (imports, worker start-up, runs, merge,
summary, maps) and prints the wall time, runs per second, the CPU time of the command and its
workers (user + sys: on a host shared with other jobs the wall time follows their load, the
CPU time much less), the load average before and after, and the summary's fractions;
``--repeat N`` runs it N times (each in a fresh output folder) and prints the medians.
``--params`` is the command's own default when not given (the default set: ARC-N for arc and
drc). Target: 1000 variants x 3 controllers in <= 20 s with
``--workers 2`` (the first goal was 60 s, for the paper's ARC; ARC-N runs compiled as fast).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.common.child import hil_command

TARGET_S = 20.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--controller", default="arc,drc,pi")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--params", default=None,
                    help="controller parameter set (default: the campaign command's default)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scenario", default="paper-flat")
    ap.add_argument("--no-maps", action="store_true", help="the command's --no-maps")
    ap.add_argument("--out", type=Path, default=None, help="keep the campaign here")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        print("--repeat must be >= 1", file=sys.stderr)
        return 2
    if args.out is not None and (args.out / "campaign.json").exists():
        print(f"{args.out} already holds a campaign: it would resume, not run", file=sys.stderr)
        return 2
    docs = []
    for k in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = args.out if args.out is not None and k == 0 else Path(tmp) / "campaign"
            docs.append(_once(args, out))
    doc = docs[-1]
    if args.repeat > 1:
        walls = [d["wall_s"] for d in docs]
        doc = {**doc, "repeat": args.repeat, "wall_s_each": walls,
               "load_before_each": [d["load_before"] for d in docs],
               "cpu_s_each": [d["cpu_s"] for d in docs],
               "wall_s": statistics.median(walls),
               "cpu_s": statistics.median(d["cpu_s"] for d in docs)}
        print(f"median of {args.repeat}: {doc['wall_s']:.1f} s (each: "
              f"{', '.join(f'{w:.1f}' for w in walls)} s; target <= {TARGET_S:g} s); CPU "
              f"{doc['cpu_s']:.1f} s (each: {', '.join(f'{d:.1f}' for d in doc['cpu_s_each'])} s)")
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _once(args: argparse.Namespace, out: Path) -> dict:
    """One run of the command into ``out``; its figures (printed too)."""
    cmd = [*hil_command("campaign"), "--samples", str(args.samples),
           "--seed", str(args.seed), "--workers", str(args.workers), "--controller",
           args.controller, "--scenario", args.scenario, "--quiet", "--out", str(out)]
    if args.params is not None:
        cmd += ["--params", args.params]
    if args.no_maps:
        cmd.append("--no-maps")
    load0 = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its workers
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    load1 = os.getloadavg()[0]
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["counts"]["rows"]
    doc = {"samples": args.samples, "workers": args.workers, "controllers": args.controller,
           "params": args.params or "(default)", "wall_s": wall, "cpu_s": cpu, "runs": runs,
           "runs_per_s": runs / wall, "load_before": load0, "load_after": load1,
           "within_bound_fraction": summary["within_bound_fraction"],
           "pass_fraction": summary["pass_fraction"],
           "campaign_wall_s": summary["wall_seconds"]}
    print(f"hil campaign --samples {args.samples} --workers {args.workers} --controller "
          f"{args.controller} --params {doc['params']}: {wall:.1f} s for the whole command "
          f"({runs} runs of {args.scenario}, {runs / wall:.1f} runs/s; target "
          f"{args.samples} variants in <= {TARGET_S:g} s); CPU {cpu:.1f} s with its workers "
          f"({cpu / runs * 1e3:.2f} ms per run); load average {load0:.2f} -> {load1:.2f}")
    for c in summary["pass_fraction"]:
        print(f"  {c}: RMS e_w <= {summary['bound_rms_e_w']:g} in "
              f"{summary['within_bound_fraction'][c]:.1%} of the box, pass (also no chatter, "
              f"not unstable) {summary['pass_fraction'][c]:.1%}")
    return doc


if __name__ == "__main__":
    sys.exit(main())
