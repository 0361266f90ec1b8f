"""What the diagnostics cost the 200 Hz tick: ``hil bench``'s "controller alone" tick
(:func:`hil.bench.suite.tick_cost`: the demo's ``swinghil`` bus, virtual time, telemetry to a
real Zenoh publisher) without and with the diagnostics sidecar (hil/diag: the fault feed's
tick sink, its thread running beside, polling the counters and the memory every 0.1 s),
alternated A/B/A/B so that load drifts hit both; and the sink's own time per tick.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_diag_feed.py [--ticks 4000] [--rounds 3] [--json F]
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.params import load_controller_params
from hil.app import assembly
from hil.bench import suite as bench
from hil.diag import feed as feed_mod
from hil.diag.memory import FaultMemory
from hil.diag.sidecar import diag_sidecar


def _with_diag() -> Any:
    """build_service for tick_cost with the diagnostics sidecar made and started (its
    thread runs beside the ticks; tick_cost closes the service, which closes it)."""
    build = assembly.build_service

    def build_with(setup: assembly.ServiceSetup, *a: Any, **kw: Any) -> Any:
        import dataclasses

        setup = dataclasses.replace(setup, sidecars=(diag_sidecar(FaultMemory(None)),))
        running = build(setup, *a, **kw)
        for side in running.sidecars:
            side.start()
        return running

    return build_with


def _timed_sink(samples: list[float]) -> Any:
    on_tick = feed_mod.FaultFeed.on_tick

    def timed(self: Any, rec: Any) -> None:
        t0 = time.perf_counter()
        on_tick(self, rec)
        samples.append(time.perf_counter() - t0)

    return timed


def _hist(h: Any) -> dict[str, float]:
    return {"p50_us": h.percentile(50) * 1e6, "p99_us": h.percentile(99) * 1e6}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    params = load_controller_params()
    load0 = os.getloadavg()[0]
    runs: dict[str, list[dict[str, float]]] = {"off": [], "on": []}
    sink: list[float] = []
    plain, sink_fn = bench.build_service, feed_mod.FaultFeed.on_tick
    for _ in range(args.rounds):
        for kind in ("off", "on"):
            if kind == "on":
                bench.build_service = _with_diag()
                feed_mod.FaultFeed.on_tick = _timed_sink(sink)  # type: ignore[method-assign]
            try:
                runs[kind].append(_hist(bench.tick_cost(params, ticks=args.ticks)))
            finally:
                bench.build_service = plain
                feed_mod.FaultFeed.on_tick = sink_fn  # type: ignore[method-assign]
    out: dict[str, Any] = {"load_avg_1min": [load0, os.getloadavg()[0]],
                           "ticks": args.ticks, "rounds": args.rounds}
    for kind, rows in runs.items():
        out[kind] = {k: statistics.median(r[k] for r in rows) for k in ("p50_us", "p99_us")}
        out[kind]["rounds"] = rows
    sink_sorted = sorted(sink)
    out["sink"] = {"p50_us": statistics.median(sink) * 1e6,
                   "p99_us": sink_sorted[int(0.99 * len(sink_sorted))] * 1e6,
                   "count": len(sink)}
    print(f"one controller tick, {args.ticks} ticks x {args.rounds} rounds each, load "
          f"{load0:.2f} -> {os.getloadavg()[0]:.2f}")
    for kind in ("off", "on"):
        r = out[kind]
        print(f"  diagnostics {kind:3s}: tick p50 {r['p50_us']:7.1f} us  p99 "
              f"{r['p99_us']:7.1f} us  (rounds: "
              + ", ".join(f"{x['p50_us']:.0f}/{x['p99_us']:.0f}" for x in r["rounds"]) + ")")
    s = out["sink"]
    print(f"  the feed's tick sink: p50 {s['p50_us']:.2f} us  p99 {s['p99_us']:.2f} us "
          f"({s['count']} calls)")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
