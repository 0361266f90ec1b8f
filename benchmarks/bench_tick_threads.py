"""Where a real-time demo tick's compute time goes: the tick thread's own CPU time, its
context switches and the frames it sent, per tick, with the process's other threads
(telemetry, the tick log) on or off.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_tick_threads.py [--pairs 2] [--seconds 6]
        [--variants demo,no-telemetry] [--json F]

Each run is one real-time ``hil demo`` (plant in its own process, as ``hil bench`` runs
it) in a fresh process, with :meth:`ControllerService.tick` wrapped to read
``getrusage(RUSAGE_THREAD)`` (context switches) and ``time.thread_time()`` (the thread's
CPU time, to the nanosecond) before and after each tick. Variants, run interleaved:

- ``demo``: as ``hil bench`` runs it (telemetry published over Zenoh on loopback);
- ``no-telemetry``: ``--no-telemetry`` (no publisher thread, no Zenoh session);
- ``no-ticklog``: the tick log's writer thread never woken by the tick (the rows queue up
  and are written at the end; the demo's join still works);
- ``bare``: both of the above;
- ``zenoh-away``: as ``demo``, with Zenoh's runtime threads (no GIL) moved off the tick's
  CPU after the real-time set-up pinned them to it;
- ``parts``: as ``demo``, with the parts of the tick (:data:`PARTS`) timed apart (each
  timer ~0.3 us; the rest is the tick's own code and its records).

Per run, over the ticks after the first second: the compute p50/p99 [us] (``metrics.json``'s
figure, ``TickRecord.compute_s``), the same over the ACTIVE ticks and split by the frames
the tick sent (VALVE_CMD only; with CTRL_STATUS; with CTRL_HEALTH), the share of the
slowest 1 % of ticks that blocked (a voluntary context switch inside the tick: waiting for
the GIL or the bus) or were pre-empted (involuntary), the thread's CPU time per tick, and
the slowest 1 %'s median of wall time minus CPU time (time the tick was not running:
another thread held the GIL). The wrapper's clock and ``getrusage`` calls lie outside
``compute_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

VARIANTS = ("demo", "no-telemetry", "no-ticklog", "bare", "parts", "zenoh-away")
#: parts timed inside others (the sends'), left out of the rest
NESTED = ("encode", "encode_args", "bus_send")
#: the ``parts`` variant's timers: (name, class path, method), timed on the tick thread
PARTS = (("checks", "hil.service.service:ControllerService", "_check_inputs"),
         ("controller", "hil.service.service:ControllerService", "_run_controller"),
         ("delay", "hil.service.delay:DelayMonitor", "on_tick"),
         ("delay_set", "hil.service.delay:DelayMonitor", "on_set"),
         ("valve", "hil.service.service:ControllerService", "_send_valve"),
         ("status", "hil.service.service:ControllerService", "_send_status"),
         ("health", "hil.service.service:ControllerService", "_send_health"),
         ("encode", "hil.can.codec:Sender", "encode"),
         ("encode_args", "hil.can.codec:Sender", "encode_args"),
         ("bus_send", "hil.can.udsbus:SwingHilBus", "send"))
#: ticks of the first second left out (start-up: INIT, first calls)
SKIP_TICKS = 200


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))]


def child(variant: str, seconds: float, out: Path) -> None:
    """One demo in this process with the tick instrumented; the per-tick rows to ``out``."""
    from hil import cli
    from hil.runs import rowstream
    from hil.service.service import ControllerService, State

    rows: list[tuple[float, float, int, int, int, int, int]] = []
    orig = ControllerService.tick
    who = resource.RUSAGE_THREAD
    thread_time = time.thread_time  # (getrusage's CPU times advance by scheduler ticks)

    def tick(self: ControllerService, *args: Any) -> Any:
        sent = self.sent
        s0, h0 = sent.get("CTRL_STATUS", 0), sent.get("CTRL_HEALTH", 0)
        r0 = resource.getrusage(who)
        c0 = thread_time()
        rec = orig(self, *args)
        cpu = thread_time() - c0
        r1 = resource.getrusage(who)
        rows.append((rec.compute_s, cpu, r1.ru_nvcsw - r0.ru_nvcsw,
                     r1.ru_nivcsw - r0.ru_nivcsw, sent.get("CTRL_STATUS", 0) - s0,
                     sent.get("CTRL_HEALTH", 0) - h0, int(rec.state is State.ACTIVE)))
        return rec

    ControllerService.tick = tick  # type: ignore[method-assign]
    part_s = [0.0] * len(PARTS)  # this tick's time in each part [s]
    per_tick_parts: list[list[float]] = []
    if variant == "parts":
        import importlib

        def timed(k: int, fn: Any) -> Any:
            def wrapper(*a: Any, **kw: Any) -> Any:
                t0 = time.perf_counter()
                try:
                    return fn(*a, **kw)
                finally:
                    part_s[k] += time.perf_counter() - t0
            return wrapper

        for k, (_, where, meth) in enumerate(PARTS):
            mod, cls = where.split(":")
            owner = getattr(importlib.import_module(mod), cls)
            setattr(owner, meth, timed(k, getattr(owner, meth)))
        inner = ControllerService.tick

        def tick_parts(self: ControllerService, *args: Any) -> Any:
            part_s[:] = [0.0] * len(PARTS)
            rec = inner(self, *args)
            per_tick_parts.append(list(part_s))
            return rec

        ControllerService.tick = tick_parts  # type: ignore[method-assign]
    if variant in ("no-ticklog", "bare"):
        def append(self: rowstream.RowStream, row: Any) -> None:
            self._queue.append(row)  # no wake: the writer finds them at its 1 s flush or close

        rowstream.RowStream.append = append  # type: ignore[method-assign]
    if variant == "zenoh-away":
        from hil.service import service as service_mod
        from hil.telemetry.publisher import ZENOH_THREAD_PREFIXES

        setup = service_mod.realtime_setup

        def setup_then_move(*a: Any, **kw: Any) -> Any:
            rep = setup(*a, **kw)
            away = set(range(os.cpu_count() or 1)) - os.sched_getaffinity(0) or None
            for tid in os.listdir("/proc/self/task") if away else ():
                with open(f"/proc/self/task/{tid}/comm") as fh:
                    if fh.read().strip().startswith(ZENOH_THREAD_PREFIXES):
                        os.sched_setaffinity(int(tid), away)
            return rep

        service_mod.realtime_setup = setup_then_move  # type: ignore[assignment]
    from hil.bench.suite import _scenario_file
    from hil.telemetry.service import free_loopback_port

    with tempfile.TemporaryDirectory(prefix="bench-threads-") as d:
        sc = _scenario_file(Path(d), seconds)
        argv = ["demo", "--quiet", "--scenario", str(sc), "--sensors", "realistic",
                "--out", str(Path(d) / "run")]
        if variant in ("no-telemetry", "bare"):
            argv.append("--no-telemetry")
        else:
            argv += ["--zenoh-listen", f"tcp/127.0.0.1:{free_loopback_port()}"]
        code = cli.main(argv)
        metrics = json.loads((Path(d) / "run" / "metrics.json").read_text())
    out.write_text(json.dumps({"variant": variant, "code": code, "rows": rows,
                               "parts": per_tick_parts,
                               "active_fraction": metrics.get("active_fraction"),
                               "metrics_compute_p99_ms": metrics["bus"].get("compute_p99_ms")}))


def summarise(doc: dict[str, Any]) -> dict[str, Any]:
    rows = doc["rows"][SKIP_TICKS:]
    c = [r[0] * 1e6 for r in rows]
    only = [r[0] * 1e6 for r in rows if not r[4] and not r[5]]
    status = [r[0] * 1e6 for r in rows if r[4]]
    health = [r[0] * 1e6 for r in rows if r[5]]
    cpu = [r[1] * 1e6 for r in rows]
    cut = _pct(c, 99)
    top = [r for r in rows if r[0] * 1e6 >= cut]
    n = max(len(top), 1)
    parts: dict[str, Any] = {}
    if doc.get("parts"):
        pt = doc["parts"][SKIP_TICKS:]
        for k, (name, _, _) in enumerate(PARTS):
            xs = [p[k] * 1e6 for p in pt if p[k] > 0.0]
            parts[name] = (_pct(xs, 50), _pct(xs, 99))
        top_level = [k for k, (name, _, _) in enumerate(PARTS) if name not in NESTED]
        rest = [r[0] * 1e6 - sum(p[k] for k in top_level) * 1e6
                for r, p in zip(rows, pt, strict=False)]
        parts["rest"] = (_pct(rest, 50), _pct(rest, 99))
    active = [r[0] * 1e6 for r in rows if r[6]]
    return {"variant": doc["variant"], "ticks": len(rows), **parts,
            "p50_us": _pct(c, 50), "p99_us": cut,
            "active_p50_p99": (_pct(active, 50), _pct(active, 99)),
            "valve_only_p50_p99": (_pct(only, 50), _pct(only, 99)),
            "status_p50_p99": (_pct(status, 50), _pct(status, 99)),
            "health_p50_p99": (_pct(health, 50), _pct(health, 99)),
            "top1_blocked": sum(1 for r in top if r[2]) / n,
            "top1_preempted": sum(1 for r in top if r[3]) / n,
            "top1_status_or_health": sum(1 for r in top if r[4] or r[5]) / n,
            "cpu_p50_p99": (_pct(cpu, 50), _pct(cpu, 99)),
            "top1_not_running_p50_us": _pct([max(r[0] - r[1], 0.0) * 1e6 for r in top], 50),
            "all_blocked": sum(1 for r in rows if r[2]) / max(len(rows), 1),
            "active_fraction": doc["active_fraction"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2, help="rounds over the variants")
    ap.add_argument("--seconds", type=float, default=6.0, help="scenario length [s]")
    ap.add_argument("--variants", default="demo,no-telemetry",
                    help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--json", type=Path, help="write the summaries here")
    ap.add_argument("--child", nargs=2, metavar=("VARIANT", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0], args.seconds, Path(args.child[1]))
        return 0
    variants = args.variants.split(",")
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant {bad[0]!r}: one of {', '.join(VARIANTS)}")
    print(f"load average {os.getloadavg()[0]:.2f}", flush=True)
    out: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-threads-") as d:
        for k in range(args.pairs):
            for v in variants if k % 2 == 0 else variants[::-1]:
                path = Path(d) / f"{v}-{k}.json"
                proc = subprocess.run([sys.executable, __file__, "--seconds", str(args.seconds),
                                       "--child", v, str(path)], capture_output=True,
                                      text=True, check=False)
                if proc.returncode != 0 or not path.exists():
                    print(proc.stderr[-2000:], file=sys.stderr)
                    return 1
                s = summarise(json.loads(path.read_text()))
                out.append(s)
                print("  ".join(f"{key} {_fmt(val)}" for key, val in s.items()), flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, tuple | list):
        return "/".join(f"{x:.0f}" for x in v)
    return str(v)


if __name__ == "__main__":
    sys.exit(main())
