"""Speed of the pytest plugin's lockstep rig (hil/testing): one rig made, run and closed.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_rig.py [--runs 5] [--duration 10] [--scenario S]
        [--fault drop:SWING_STATE@2+0.1] [--interface swinghil] [--json FILE]

In one process, as a test session would: the first rig (imports, the compiled kernels from
numba's cache, the DBC) is timed and reported apart, then ``--runs`` more, each a fresh
:class:`~hil.testing.rig.Rig` on its own bus channel (the plugin's fixture makes one per
test): construction, the run of ``--duration`` seconds of the scenario on the plant's clock,
an ``expect_signal`` on e_w and ``close``. Prints the wall time and the CPU time (less
sensitive to a busy host) per rig, the medians, the goal (a 10 s scenario in at most 2 s) and
the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

#: the issue's goal: a lockstep rig starts and runs a 10 s scenario in at most this long [s]
GOAL_S = 2.0
#: the scenario length the goal is stated for [s]
GOAL_SCENARIO_S = 10.0


def one_rig(duration_s: float, scenario: str, faults: list[str], interface: str
            ) -> tuple[float, float]:
    """(wall [s], CPU [s]) of one rig made, run, asserted on and closed."""
    from hil.testing.rig import Rig, RigConfig

    w0, c0 = time.perf_counter(), time.process_time()
    rig = Rig(RigConfig(scenario=scenario, duration_s=duration_s, interface=interface))
    try:
        for f in faults:
            rig.inject(f)
        rig.run()
        rig.expect_signal("e_w", abs_max=1.0)
    finally:
        rig.close()
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=GOAL_SCENARIO_S,
                    help="seconds of the scenario per rig (default 10)")
    ap.add_argument("--scenario", default="paper-flat")
    ap.add_argument("--fault", action="append", default=[])
    ap.add_argument("--interface", default="swinghil")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    first = one_rig(a.duration, a.scenario, a.fault, a.interface)
    runs = [one_rig(a.duration, a.scenario, a.fault, a.interface) for _ in range(a.runs)]
    load1 = os.getloadavg()
    walls = [w for w, _ in runs]
    cpus = [c for _, c in runs]
    med = statistics.median(walls)
    print(f"first rig (imports, kernels, DBC): {first[0]:.2f} s wall, {first[1]:.2f} s CPU")
    for i, (w, c) in enumerate(runs):
        print(f"rig {i + 1}: {w:.2f} s wall, {c:.2f} s CPU")
    goal = GOAL_S * a.duration / GOAL_SCENARIO_S
    print(f"median of {len(runs)}: {med:.2f} s wall (range {min(walls):.2f}-{max(walls):.2f}), "
          f"{statistics.median(cpus):.2f} s CPU for {a.duration:g} s of {a.scenario} "
          f"({a.duration / med:.1f}x real time); goal <= {goal:.2f} s: "
          f"{'met' if med <= goal else 'NOT met'}")
    print(f"load average before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, after "
          f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} on {os.cpu_count()} CPUs")
    if a.json is not None:
        out: dict[str, Any] = {"first_s": first, "runs": runs, "median_wall_s": med,
                               "median_cpu_s": statistics.median(cpus), "goal_s": goal,
                               "duration_s": a.duration, "scenario": a.scenario,
                               "faults": a.fault, "load_before": load0, "load_after": load1}
        a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
