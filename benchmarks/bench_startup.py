"""Start-up of the gateway's process: ``hil controller`` from exec to its first tick.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_startup.py [--runs 5] [--duration 0.5]
        [--python PYTHON] [--src DIR] [--telemetry] [--json FILE]

Starts ``hil controller --interface virtual --channel CH --duration D`` ``--runs`` times in a
fresh interpreter and plays systemd for it: ``$NOTIFY_SOCKET`` names a datagram socket of this
script and ``$WATCHDOG_USEC`` is short, so the service's notifier looks at its tick counter
every few milliseconds and sends ``READY=1`` right after the first tick (deploy/README.md,
"systemd"). Per run it records the time from ``Popen`` to ``READY=1`` [s] (imports, DBC,
parameters, the compiled step loaded from numba's cache, bus, first tick), the time to the
process's exit [s], its CPU time [s] (less sensitive to a busy host than the wall times) and
the child's peak resident memory [MB] (``os.wait4``'s ``ru_maxrss``),
and prints the medians and ranges. The first run (cold caches) is run and reported apart,
not in the medians.

``--python`` picks the interpreter (e.g. a fresh core install's ``/tmp/vcore/bin/python``
against the lab install), ``--src DIR`` puts a source tree first on its ``PYTHONPATH`` (an
older checkout, ``git worktree add``, measured with this venv's packages). Telemetry is off
unless ``--telemetry`` (a Zenoh session listening on loopback).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

#: the child's systemd watchdog timeout [us]: the notifier looks every quarter of it
WATCHDOG_USEC = 20_000
#: how long one run may take before it counts as hung [s]
TIMEOUT_S = 120.0
#: ru_maxrss is in KiB on Linux
KIB_PER_MB = 1024.0
#: how often the script looks for the datagram and the exit (the times's resolution) [s]
POLL_S = 0.002


@dataclass(frozen=True)
class Run:
    """One start of the controller."""

    ready_s: float | None  #: Popen to READY=1 [s] (None: never ticked)
    exit_s: float  #: Popen to the process's exit [s]
    cpu_s: float  #: the child's user + system CPU time, the whole run [s]
    peak_rss_mb: float  #: the child's peak resident memory [MB]
    returncode: int


def _child_env(src: Path | None, notify_path: str) -> dict[str, str]:
    env = dict(os.environ)
    env["NOTIFY_SOCKET"] = notify_path
    env["WATCHDOG_USEC"] = str(WATCHDOG_USEC)
    env.pop("WATCHDOG_PID", None)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join(
            [str(src), *filter(None, [env.get("PYTHONPATH", "")])])
    return env


def _once(args: argparse.Namespace, channel: str, tmp: Path) -> Run:
    notify_path = str(tmp / f"notify-{channel}")
    argv = [args.python, "-c", "import sys; from hil.cli import main; sys.exit(main())",
            "controller", "--interface", "virtual", "--channel", channel,
            "--duration", str(args.duration), "--log-level", "WARNING"]
    if not args.telemetry:
        argv.append("--no-telemetry")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(notify_path)
        sock.settimeout(POLL_S)
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, env=_child_env(args.src, notify_path), cwd=tmp,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        ready_s: float | None = None
        waited: tuple[int, int, Any] = (0, 0, None)
        while time.perf_counter() - t0 < TIMEOUT_S:
            # os.wait4, not Popen.poll: it reaps the child and gives its resource usage
            waited = os.wait4(proc.pid, os.WNOHANG)
            if waited[0] == proc.pid:
                break
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            if ready_s is None and b"READY=1" in data.split(b"\n"):
                ready_s = time.perf_counter() - t0
        if waited[0] != proc.pid:
            proc.kill()
            waited = os.wait4(proc.pid, 0)
        exit_s = time.perf_counter() - t0
        _, status, usage = waited
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        if proc.stderr:
            proc.stderr.close()
    if proc.returncode != 0:
        print(f"run on {channel}: exit {proc.returncode}: {err.strip()[-500:]}",
              file=sys.stderr)
    return Run(ready_s, exit_s, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / KIB_PER_MB,
               proc.returncode)


def _spread(values: list[float]) -> str:
    return (f"median {statistics.median(values):.3f}  "
            f"range {min(values):.3f}-{max(values):.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="measured runs (after one cold run)")
    ap.add_argument("--duration", type=float, default=0.5, help="--duration of each run [s]")
    ap.add_argument("--python", default=sys.executable, help="the interpreter to run hil with")
    ap.add_argument("--src", type=Path, default=None, help="source tree first on PYTHONPATH")
    ap.add_argument("--telemetry", action="store_true", help="with Zenoh telemetry")
    ap.add_argument("--json", type=Path, default=None, help="write the runs here too")
    args = ap.parse_args(argv)
    if args.runs < 1:
        print("--runs must be >= 1", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        runs = [_once(args, f"startup{os.getpid()}-{k}", Path(tmp))
                for k in range(args.runs + 1)]
    cold, warm = runs[0], runs[1:]
    if any(r.returncode != 0 or r.ready_s is None for r in runs):
        print("a run failed or never ticked (see above)", file=sys.stderr)
        return 1
    ready = [r.ready_s for r in warm if r.ready_s is not None]
    print(f"hil controller start-up, {args.python}"
          + (f", source {args.src}" if args.src else "")
          + f", telemetry {'on' if args.telemetry else 'off'}, {len(warm)} runs")
    print(f"  cold run: READY {cold.ready_s:.3f} s, exit {cold.exit_s:.3f} s, "
          f"peak RSS {cold.peak_rss_mb:.1f} MB")
    print(f"  exec -> READY=1 [s]: {_spread(ready)}")
    print(f"  exec -> exit [s]:    {_spread([r.exit_s for r in warm])} "
          f"(--duration {args.duration})")
    print(f"  CPU time [s]:        {_spread([r.cpu_s for r in warm])} (user + system)")
    print(f"  peak RSS [MB]:       {_spread([r.peak_rss_mb for r in warm])}")
    if args.json is not None:
        args.json.write_text(json.dumps({
            "python": args.python, "src": str(args.src) if args.src else None,
            "telemetry": args.telemetry, "duration_s": args.duration,
            "cold": asdict(cold), "runs": [asdict(r) for r in warm],
            "median_ready_s": statistics.median(ready),
            "median_cpu_s": statistics.median(r.cpu_s for r in warm),
            "median_peak_rss_mb": statistics.median(r.peak_rss_mb for r in warm),
        }, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
