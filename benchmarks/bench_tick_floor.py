"""The floor under one controller tick: the tick's bare system calls (three frames received,
the empty queue found, one frame sent, on the ``swinghil`` bus's Unix datagram sockets),
timed in CPython (:func:`hil.bench.iofloor.io_floor`) and in C (the same calls, compiled here
with the system's C compiler when there is one), back to back and once per 5 ms period.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_tick_floor.py [--ticks 2000] [--json F]

What it shows (docs/realtime.md, the floor under the one-tick goal): whether the goal for
one controller tick alone (p50 50 us, p99 150 us) is reachable at all in CPython on this
machine. If the system calls alone,
with nothing decoded and nothing computed, cost more than the goal in CPython and less in
C, the rest of the tick cannot be written fast enough in Python, whatever its code.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.bench.iofloor import FRAMES_PER_TICK, io_floor

#: the same tick in C: argv = period [s], ticks, frames per tick, spin (0/1); prints JSON
C_SOURCE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <sys/socket.h>
#include <sys/un.h>
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
                          return t.tv_sec + t.tv_nsec * 1e-9; }
static int cmp(const void *a, const void *b) { double x = *(const double *)a,
                                               y = *(const double *)b;
                                               return x < y ? -1 : x > y; }
int main(int argc, char **argv) {
  double period = atof(argv[1]); int ticks = atoi(argv[2]), per = atoi(argv[3]);
  int spin = atoi(argv[4]), warm = 100;
  char dir[] = "/tmp/swinghil-floor-c-XXXXXX"; if (!mkdtemp(dir)) return 2;
  struct sockaddr_un ta = {.sun_family = AF_UNIX}, ia = {.sun_family = AF_UNIX};
  snprintf(ta.sun_path, sizeof ta.sun_path, "%s/tick.sock", dir);
  snprintf(ia.sun_path, sizeof ia.sun_path, "%s/io.sock", dir);
  int ts = socket(AF_UNIX, SOCK_DGRAM | SOCK_NONBLOCK, 0);
  int is = socket(AF_UNIX, SOCK_DGRAM | SOCK_NONBLOCK, 0);
  if (bind(ts, (void *)&ta, sizeof ta) || bind(is, (void *)&ia, sizeof ia)) return 3;
  char frame[22] = {0}, buf[4096]; double *dt = malloc(ticks * sizeof(double));
  double next = now();
  for (int k = 0; k < warm + ticks; k++) {
    for (int i = 0; i < per; i++) sendto(is, frame, sizeof frame, 0, (void *)&ta, sizeof ta);
    if (period > 0) {
      next += period;
      if (spin) { while (now() < next) {} }
      else { double r = next - now();
             if (r > 0) { struct timespec s = {(time_t)r, (long)((r - (time_t)r) * 1e9)};
                          nanosleep(&s, 0); } }
    }
    double t0 = now();
    while (recv(ts, buf, sizeof buf, 0) >= 0) {}
    sendto(ts, frame, sizeof frame, 0, (void *)&ia, sizeof ia);
    double t1 = now();
    if (k >= warm) dt[k - warm] = t1 - t0;
    while (recv(is, buf, sizeof buf, 0) >= 0) {}
  }
  qsort(dt, ticks, sizeof(double), cmp);
  printf("{\"p50_us\": %.3f, \"p99_us\": %.3f, \"max_us\": %.3f}\n", dt[ticks / 2] * 1e6,
         dt[(int)(ticks * 0.99)] * 1e6, dt[ticks - 1] * 1e6);
  close(ts); close(is); unlink(ta.sun_path); unlink(ia.sun_path); rmdir(dir);
  return 0;
}
"""

REGIMES = (("back to back", 0.0, False), ("every 5 ms, asleep between", 0.005, False),
           ("every 5 ms, spinning between", 0.005, True))


def _compile_c(folder: Path) -> Path | None:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    src, exe = folder / "floor.c", folder / "floor"
    src.write_text(C_SOURCE)
    done = subprocess.run([cc, "-O2", "-o", str(exe), str(src)], capture_output=True,
                          text=True, check=False)
    return exe if done.returncode == 0 else None


def measure(ticks: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        exe = _compile_c(Path(tmp))
        for label, period, spin in REGIMES:
            h = io_floor(period_s=period, ticks=ticks, spin=spin)
            row: dict[str, Any] = {"python": {"p50_us": h.percentile(50) * 1e6,
                                              "p99_us": h.percentile(99) * 1e6,
                                              "max_us": h.max * 1e6}}
            if exe is not None:
                done = subprocess.run([str(exe), repr(period), str(ticks),
                                       str(FRAMES_PER_TICK), str(int(spin))],
                                      capture_output=True, text=True, check=False)
                row["c"] = json.loads(done.stdout) if done.returncode == 0 else None
            out[label] = row
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.ticks < 1:
        ap.error(f"--ticks must be at least 1, got {args.ticks}")
    load0 = os.getloadavg()[0]
    res = measure(args.ticks)
    doc = {"load_avg_1min": [load0, os.getloadavg()[0]], "python": platform.python_version(),
           "frames_per_tick": FRAMES_PER_TICK, "ticks": args.ticks, "regimes": res}
    print(f"a tick's bare system calls ({FRAMES_PER_TICK} recv + 1 empty recv + 1 sendto), "
          f"{args.ticks} ticks, load {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    for label, row in res.items():
        py = row["python"]
        line = f"  {label:30s} CPython p50 {py['p50_us']:7.1f} p99 {py['p99_us']:7.1f} us"
        c = row.get("c")
        if c:
            line += f"   C p50 {c['p50_us']:7.1f} p99 {c['p99_us']:7.1f} us"
        print(line)
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
