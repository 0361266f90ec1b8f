"""Resident memory of long runs: ``hil demo --lockstep`` (and ``hil simulate``) on a 1-minute
and a 1-hour scenario, peak RSS of each process.

A script, not a test (it takes minutes)::

    .venv/bin/python benchmarks/bench_memory.py [--long-s 3600] [--short-s 60] [--json FILE]

The scenario swings back and forth (+0.5, 0, -0.5, 0 rad/s, 5 s each) with the paper's link
motion. Goal: the 1-hour lockstep run ends within 50 MB of the 1-minute one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.common.child import code_command, hil_command
from tests.tomlwrite import dumps

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def scenario(folder: Path, duration_s: float) -> Path:
    from plant_emulator.scenario import SCENARIO_DIR

    data = tomllib.loads((SCENARIO_DIR / "paper-flat.toml").read_text())
    data["name"] = f"swings-{duration_s:g}s"
    data["duration_s"] = duration_s
    pts, t, k = [], 0.0, 0
    while t < duration_s:
        pts.append([t, (0.5, 0.0, -0.5, 0.0)[k % 4]])
        t, k = t + 5.0, k + 1
    data["operator"]["points"] = pts
    path = folder / f"{data['name']}.toml"
    path.write_text(dumps(data))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short-s", type=float, default=60.0)
    ap.add_argument("--long-s", type=float, default=3600.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for kind in ("demo", "simulate"):
            for dur in (args.short_s, args.long_s):
                sc = scenario(folder, dur)
                extra = ["--lockstep", "--no-telemetry", "--quiet"] if kind == "demo" else []
                # RUSAGE_CHILDREN is the max over children so far: measure each in a fresh
                # python that runs one command and reports its own peak
                code = ("import resource, subprocess, sys; "
                        "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
                        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
                t0 = time.perf_counter()
                out = subprocess.run(
                    [*code_command(code), *hil_command(kind),
                     *extra, "--scenario", str(sc), "--out", str(folder / f"{kind}-{dur:g}")],
                    capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if out.returncode != 0:
                    print(out.stderr[-3000:])
                    return 1
                rss = int(out.stdout.split()[-1]) / 1024.0
                rows.append({"command": kind, "duration_s": dur, "peak_rss_mb": rss,
                             "wall_s": wall})
                print(f"{kind:9s} {dur:7.0f} s simulated: peak RSS {rss:7.1f} MB, "
                      f"{wall:6.1f} s wall", flush=True)
    for kind in ("demo", "simulate"):
        short, long_ = (r["peak_rss_mb"] for r in rows if r["command"] == kind)
        print(f"{kind}: long - short = {long_ - short:+.1f} MB (goal: within 50 MB)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
