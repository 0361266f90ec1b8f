"""``hil bench``: the real-time figures (demo series, loaded demo, one tick, long run) with
their goals, in one table, and the whole measurement as JSON (hil/bench/suite.py)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from controller.params import DEFAULT_SET, load_controller_params
from hil.commands import lab
from hil.commands.args import number
from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, check_output_file
from hil.common.progress import print_table, summary_table

#: figure -> what the table calls it
LABELS = {
    "active_fraction": "ticks ACTIVE (fraction)",
    "overruns": "overruns per 10 s run",
    "plant_clock_slips": "plant clock slips or stalls caught up",
    "safe_episodes": "SAFE episodes",
    "lateness_p99_ms": "tick lateness p99 [ms]",
    "sample_to_command_p99_ms": "set received -> VALVE_CMD sent p99 [ms]",
    "rms_vs_lockstep": "RMS e_w / lockstep's (same seed)",
    "compute_p50_ms": "tick compute in the demo p50 [ms]",
    "compute_p99_ms": "tick compute in the demo p99 [ms]",
    "host_steal_ms": "host CPU steal in a run, busiest CPU [ms]",
    "quiet_fraction": "ticks in intervals the host left alone (fraction)",
    "quiet_lateness_p99_ms": "  their tick lateness p99 [ms]",
    "quiet_late_ticks": "  their ticks woken > 1 period late",
    "stolen_late_ticks": "ticks woken > 1 period late, host busy",
    "quiet_safe_entries": "SAFE episodes begun, host quiet",
    "stolen_safe_entries": "SAFE episodes begun, host busy",
    "ticks_without_new_set": "ticks that sent a command from the previous set",
    "sets_unused": "sensor sets no tick used",
    "long_delay_switches": "switches to/from the long-delay gains",
    "loop_delay_estimate_p50_ms": "loop delay ARC-N is told, p50 [ms]",
    "applied_after_sample_ms": "sample -> the plant step its command acts from, mean [ms]",
    "loaded_safe_episodes": "loaded: SAFE episodes",
    "loaded_lateness_p99_ms": "loaded: tick lateness p99 [ms]",
    "loaded_overruns": "loaded: overruns",
    "loaded_host_steal_ms": "loaded: host CPU steal [ms]",
    "tick_p50_us": "controller alone: one tick p50 [us]",
    "tick_p99_us": "controller alone: one tick p99 [us]",
    "tick_host_steal_ms": "controller alone: host CPU steal [ms]",
    "floor_back_to_back_p50_us": "  its floor, bare system calls, back to back p50 [us]",
    "floor_back_to_back_p99_us": "  its floor, bare system calls, back to back p99 [us]",
    "floor_periodic_p50_us": "  its floor, bare system calls, every period p50 [us]",
    "floor_periodic_p99_us": "  its floor, bare system calls, every period p99 [us]",
    "long_overruns": "long run: overruns",
    "long_quiet_fraction": "long run: ticks in intervals the host left alone",
    "long_quiet_late_ticks": "long run: ticks > 1 period late, host quiet",
    "long_stolen_late_ticks": "long run: ticks > 1 period late, host busy",
    "long_quiet_safe_entries": "long run: SAFE episodes begun, host quiet",
    "long_stolen_safe_entries": "long run: SAFE episodes begun, host busy",
    "long_host_steal_ms": "long run: host CPU steal [ms]",
    "long_rss_growth_mb": "long run: RSS growth after 1 min [MB]",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure the real-time figures on this machine",
                       description="Runs the real-time benchmark (docs/performance.md): a "
                       "series of real-time demos (each against a lockstep run with the same "
                       "seed), demos with the other core loaded, the cost of one controller tick, "
                       "and a long run; prints a table with the goals and writes JSON.")
    p.add_argument("--runs", type=number(1, 1000, integer=True), default=20,
                   help="real-time demos in the series (default 20)")
    p.add_argument("--loaded-runs", type=number(0, 100, integer=True), default=3,
                   help="demos with the other core busy (default 3)")
    p.add_argument("--long-s", type=number(0.0, 86400.0), default=600.0, metavar="S",
                   help="length of the long run [s] (default 600; 0 = skip)")
    p.add_argument("--quick", action="store_true",
                   help="3 demos, 1 loaded, a 90 s long run (a first look, ~3 min)")
    p.add_argument("--json", type=Path, default=Path("bench.json"), metavar="FILE",
                   help="where to write the measurement (default bench.json)")
    p.add_argument("--j1939", action="store_true",
                   help="with the J1939 layer on: every demo and the tick's cost with both "
                   "sides as J1939 nodes (hil demo --j1939)")
    p.add_argument("--params", default=DEFAULT_SET, metavar="SET",
                   help="controller parameter set name or TOML file for every demo and the "
                   f"tick's cost (default: {DEFAULT_SET}; e.g. arc-paper, the paper's ARC, "
                   "to compare it with ARC-N on the same host)")
    p.set_defaults(func=cmd_bench)


def _fmt(v: float) -> str:
    if v != v:
        return "-"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def attribution_lines(host: dict | None) -> list[str]:
    """The series' misses against the host's steal, in words (hil.bench.suite.attribution)."""
    if not host or not host.get("runs"):
        return []
    rho = host["spearman_steal"]
    lines = [
        f"runs meeting every goal: {host['runs_meeting_every_goal']} of {host['runs']}; "
        f"runs in which no CPU lost {host['quiet_run_ms']:g} ms or more to the host: "
        f"{host['quiet_runs']}, of them meeting every goal: "
        f"{host['quiet_runs_meeting_every_goal']}",
        "rank correlation of a run's host steal with its lateness p99 "
        f"{_fmt(rho['lateness_p99_ms'])}, set -> VALVE_CMD p99 "
        f"{_fmt(rho['sample_to_command_p99_ms'])}, RMS / lockstep {_fmt(rho['rms_vs_lockstep'])}",
    ]
    if not math.isnan(host.get("late_ticks_quiet", math.nan)):
        lines.append("ticks woken more than a period late over the series: "
                     f"{host['late_ticks_quiet']:g} while the host "
                     f"left the machine alone, {host['late_ticks_stolen']:g} while it took "
                     "CPU time (docs/realtime.md, host steal and late ticks)")
    for miss in host.get("misses", []):
        what = ", ".join(f"{k} {_fmt(float(v))}" for k, v in miss["missed"].items())
        lines.append(f"  missed: seed {miss['seed']} ({_fmt(float(miss['host_steal_ms']))} ms "
                     f"of steal): {what}")
    if not math.isnan(host.get("safe_entries_quiet", math.nan)):
        lines.append(f"SAFE episodes over the series: {host['safe_entries_quiet']:g} begun while "
                     f"the host left the machine alone, {host['safe_entries_stolen']:g} while "
                     "it took CPU time")
    return lines


def cmd_bench(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)  # each demo of the series writes its figures
    from hil.bench.suite import GOALS, meets, run_bench

    check_output_file(args.json, "--json")
    params = load_controller_params(args.params)  # (a bad name: one line, the sets there are)
    runs, loaded, long_s = args.runs, args.loaded_runs, args.long_s
    if args.quick:
        runs, loaded, long_s = 3, 1, 90.0
    doc = run_bench(runs=runs, loaded_runs=loaded, long_s=long_s, j1939=args.j1939,
                    params=params,
                    progress=lambda msg: print(f"hil bench: {msg}", file=sys.stderr,
                                               flush=True))
    doc["params"] = {"set": params.name, "source": params.source}
    rows = []
    for name, label in LABELS.items():
        fig = doc["figures"].get(name)
        if fig is None:
            continue
        goal = GOALS.get(name)
        ok = meets(name, fig["worst"])
        rows.append((label, _fmt(fig["worst"]), _fmt(fig["median"]),
                     f"{goal[0]} {goal[1]:g}" if goal else "",
                     "" if ok is None else ("yes" if ok else "NO")))
    m = doc["machine"]
    title = (f"hil bench: params {params.name}, {runs} demos, {loaded} loaded, long run "
             f"{long_s:g} s | {m['cpu']} "
             f"x{m['cpus']}, Linux {m['kernel']}, Python {m['python']}, "
             f"load {m['load_average'][0]:.2f}")
    print_table(summary_table(title, ("figure", "worst", "median", "goal", "met"), rows))
    for line in attribution_lines(doc.get("host")):
        print(line)
    atomic_text(args.json, json.dumps(json_safe(doc), indent=2) + "\n")
    print(args.json)
    return 0
