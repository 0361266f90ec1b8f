"""Can *any* program keep a 5 ms deadline on this machine? A C loop that does nothing but
sleep to a 5 ms grid (``clock_nanosleep`` to absolute deadlines; pinned to the last CPU,
SCHED_FIFO 50 and ``mlockall`` where permitted, as the demo's tick thread), for a while,
with the host's CPU steal read once a second beside it.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_sleeper.py [--seconds 600] [--json F]

It prints the wake-up lateness p50 / p99 / max, the wake-ups more than one period late
(what the service counts as an overrun), and how those split between the seconds in which
the host took CPU time from this machine (>= 10 ms on a CPU, as ``hil bench`` splits the
demo's ticks, hil/bench/hostsplit.py) and the seconds it did not. If a C loop with no work
misses deadlines only while the host steals, then so will the demo, whatever its code
(docs/realtime.md, the floor under the one-tick goal).

Needs a C compiler (``cc``); without one it says so and exits 2.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.bench.hostsplit import STOLEN_MS
from hil.bench.suite import host_steal_ms

#: argv = period [s], seconds, cpu (-1: no pinning); prints one JSON document at the end:
#: every wake-up's lateness would be 120 000 numbers for 10 min, so it keeps per-second
#: counts (> 1 period late), per-second maxima, and a lateness histogram of 1 us bins
C_SOURCE = r"""
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <sys/mman.h>
#define BINS 100000
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
                          return t.tv_sec + t.tv_nsec * 1e-9; }
int main(int argc, char **argv) {
  double period = atof(argv[1]); int seconds = atoi(argv[2]), cpu = atoi(argv[3]);
  int fifo = 0, pinned = 0, locked = 0;
  if (cpu >= 0) { cpu_set_t set; CPU_ZERO(&set); CPU_SET(cpu, &set);
                  pinned = sched_setaffinity(0, sizeof set, &set) == 0; }
  struct sched_param sp = {.sched_priority = 50};
  fifo = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
  locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
  static long hist[BINS]; int *late = calloc(seconds, sizeof(int));
  double *worst = calloc(seconds, sizeof(double));
  struct timespec next; clock_gettime(CLOCK_MONOTONIC, &next);
  double start = next.tv_sec + next.tv_nsec * 1e-9, t_next = start;
  long n = 0, period_ns = (long)(period * 1e9);
  for (;;) {
    next.tv_nsec += period_ns;
    while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
    t_next = next.tv_sec + next.tv_nsec * 1e-9;
    if (t_next - start >= seconds) break;
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, 0);
    double lat = now() - t_next; int s = (int)(t_next - start);
    long b = (long)(lat * 1e6); if (b < 0) b = 0; if (b >= BINS) b = BINS - 1;
    hist[b]++; n++;
    if (lat > worst[s]) worst[s] = lat;
    if (lat > period) {
      late[s]++;
      clock_gettime(CLOCK_MONOTONIC, &next);  /* as the service: no burst of catch-up ticks */
    }
  }
  long acc = 0; double p50 = -1, p99 = -1;
  for (long b = 0; b < BINS; b++) { acc += hist[b];
    if (p50 < 0 && acc >= n * 0.5) p50 = b * 1e-6;
    if (p99 < 0 && acc >= n * 0.99) p99 = b * 1e-6; }
  printf("{\"start_mono\": %.6f, \"wakeups\": %ld, \"fifo\": %d, \"pinned\": %d, "
         "\"locked\": %d, \"p50_s\": %.7f, \"p99_s\": %.7f, \"late\": [", start, n, fifo,
         pinned, locked, p50, p99);
  for (int s = 0; s < seconds; s++) printf("%s%d", s ? "," : "", late[s]);
  printf("], \"worst_s\": [");
  for (int s = 0; s < seconds; s++) printf("%s%.6f", s ? "," : "", worst[s]);
  printf("]}\n");
  return 0;
}
"""


def _steal_per_second(stop: threading.Event, out: list[tuple[float, list[float]]]) -> None:
    while not stop.is_set():
        out.append((time.monotonic(), host_steal_ms()))
        stop.wait(1.0)
    out.append((time.monotonic(), host_steal_ms()))


def measure(seconds: int, period_s: float = 0.005) -> dict[str, Any]:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        raise SystemExit("bench_sleeper: no C compiler (cc, gcc or clang) on PATH")
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "sleeper.c", Path(tmp) / "sleeper"
        src.write_text(C_SOURCE)
        subprocess.run([cc, "-O2", "-o", str(exe), str(src)], check=True)
        samples: list[tuple[float, list[float]]] = []
        stop = threading.Event()
        th = threading.Thread(target=_steal_per_second, args=(stop, samples), daemon=True)
        th.start()
        cpu = (os.cpu_count() or 1) - 1
        done = subprocess.run([str(exe), repr(period_s), str(seconds), str(cpu)],
                              capture_output=True, text=True, check=True)
        stop.set()
        th.join()
    res = json.loads(done.stdout)
    # each second of the loop against the steal of the readings around it
    t0 = res["start_mono"]
    stolen_s = []
    for s in range(seconds):
        lo, hi = t0 + s, t0 + s + 1
        before = [r for t, r in samples if t <= lo]
        # (the loop's last wake-up is one period before its last second ends: the reading
        # taken after it exited closes that second)
        after = [r for t, r in samples if t >= hi] or [samples[-1][1]]
        if not before or not after or not before[-1] or not after[0]:
            stolen_s.append(None)
            continue
        stolen_s.append(max(a - b for a, b in zip(after[0], before[-1], strict=True)))
    late = res["late"]
    quiet = [s for s in range(seconds) if stolen_s[s] is not None and stolen_s[s] < STOLEN_MS]
    busy = [s for s in range(seconds) if stolen_s[s] is not None and stolen_s[s] >= STOLEN_MS]
    return {
        "seconds": seconds, "period_s": period_s, "wakeups": res["wakeups"],
        "applied": {"sched_fifo_50": bool(res["fifo"]), "pinned_cpu": cpu if res["pinned"]
                    else None, "mlockall": bool(res["locked"])},
        "lateness_p50_ms": res["p50_s"] * 1e3, "lateness_p99_ms": res["p99_s"] * 1e3,
        "lateness_max_ms": max(res["worst_s"]) * 1e3,
        "late_wakeups": sum(late),
        "quiet_seconds": len(quiet), "busy_seconds": len(busy),
        "late_wakeups_quiet": sum(late[s] for s in quiet),
        "late_wakeups_busy": sum(late[s] for s in busy),
        "worst_quiet_ms": max((res["worst_s"][s] for s in quiet), default=0.0) * 1e3,
        "host_steal_ms": sum(x for x in stolen_s if x is not None),
        "per_second": [{"late": late[s], "worst_ms": res["worst_s"][s] * 1e3,
                        "steal_ms": stolen_s[s]} for s in range(seconds)],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=600)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.seconds < 1:
        ap.error(f"--seconds must be at least 1, got {args.seconds}")
    r = measure(args.seconds)
    print(f"a C loop sleeping to a 5 ms grid for {args.seconds} s ({r['wakeups']} wake-ups; "
          f"applied: {r['applied']})")
    print(f"  lateness p50 {r['lateness_p50_ms']:.3f} ms, p99 {r['lateness_p99_ms']:.3f} ms, "
          f"max {r['lateness_max_ms']:.2f} ms")
    print(f"  wake-ups > 1 period late: {r['late_wakeups']}; in the {r['quiet_seconds']} s the "
          f"host left alone: {r['late_wakeups_quiet']} (worst lateness "
          f"{r['worst_quiet_ms']:.3f} ms), in the {r['busy_seconds']} s it took CPU time: "
          f"{r['late_wakeups_busy']}; host steal in all {r['host_steal_ms']:.0f} ms")
    if args.json is not None:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
