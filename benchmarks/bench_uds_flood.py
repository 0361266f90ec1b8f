"""Does a flood of diagnostic requests from another process move the controller's tick?
Tick lateness and overruns of ``hil controller`` (real time, 200 Hz, with ``hil emulator`` on a
``swinghil`` bus) without and with 1000 UDS requests per second from a second process.

A script, not a test (wall-clock numbers vary with the machine and its load; they are
reported, never asserted)::

    .venv/bin/python benchmarks/bench_uds_flood.py [--seconds 15] [--rate 1000] [--json FILE]

Cases, each a fresh controller and emulator (paper-flat, ideal sensors, telemetry off):

- ``no UDS``: ``hil controller --no-uds`` (no diagnostic routes, no server thread);
- ``no UDS, flood``: the same with the flood (its frames are not let through the input
  filters: the tick never sees them);
- ``UDS``: the server on, no tester;
- ``UDS, flood``: the server on; the flood process sends ``--rate`` ReadDataByIdentifier
  0x0110 (omega: a single-frame answer) single frames per second to 0x18DA21F1 and reads
  nothing: the tick takes at most ``[uds] max_frames_per_s`` into the server's queue (the
  rest is cut there, counted), the server answers at most ``max_requests_per_s`` and counts
  the rest (rate-limited, or dropped as they completed while it served one).

Reported per case: ticks, overruns, tick lateness p50/p99/max and compute p99 [ms] (the tick
log), and the server's counters (requests served, rate-limited, dropped).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.common.child import code_command, hil_command

#: the shipped stale limit: a late tick shows as SAFE episodes too
FLOOD = r"""
import sys, time, can
channel, rate, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
bus = can.Bus(interface="swinghil", channel=channel)
msg = can.Message(arbitration_id=0x18DA21F1, is_extended_id=True,
                  data=bytes([0x03, 0x22, 0x01, 0x10, 0xCC, 0xCC, 0xCC, 0xCC]))
sent, t0 = 0, time.monotonic()
while time.monotonic() - t0 < seconds:
    due = int((time.monotonic() - t0) * rate)
    while sent < due:
        bus.send(msg)
        sent += 1
    time.sleep(0.002)
print(f"sent {sent}", flush=True)
bus.shutdown()
"""


def run_case(tmp: Path, name: str, uds: bool, flood: bool, seconds: float, rate: float,
             env: dict) -> dict:
    channel = f"udsflood-{os.getpid()}-{name.replace(' ', '').replace(',', '')}"
    ticks = tmp / f"{channel}.csv"
    log = tmp / f"{channel}.log"
    ctrl = subprocess.Popen(
        hil_command("controller", "--interface", "swinghil", "--channel", channel,
         "--no-telemetry", "--record", str(ticks), *([] if uds else ["--no-uds"])),
        stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)
    time.sleep(3.0)
    emu = subprocess.Popen(
        hil_command("emulator", "--interface", "swinghil", "--channel", channel,
         "--scenario", "paper-flat", "--out", str(tmp / f"{channel}-truth.csv")),
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
    time.sleep(2.0)
    fl = None
    if flood:
        fl = subprocess.Popen(code_command(FLOOD, channel, str(rate), str(seconds)),
                              stdout=subprocess.PIPE, text=True, env=env)
    time.sleep(seconds)
    sent = 0
    if fl is not None:
        out, _ = fl.communicate(timeout=30)
        sent = int(out.split()[-1]) if out.strip() else 0
    ctrl.send_signal(signal.SIGTERM)
    ctrl.wait(timeout=30)
    emu.kill()
    emu.wait()
    rows = np.genfromtxt(ticks, delimiter=",", names=True)
    late = rows["lateness_s"] * 1e3
    comp = rows["compute_s"] * 1e3
    text = log.read_text()
    stop = re.search(r"stopped state=\S+ ticks=(\d+) overruns=(\d+)", text)
    uds_line = re.search(r"uds (requests=.*)", text)
    counters = dict(kv.split("=") for kv in uds_line.group(1).split()) if uds_line else {}
    return {
        "case": name, "ticks": int(stop.group(1)) if stop else len(rows),
        "overruns": int(stop.group(2)) if stop else None,
        "lateness_p50_ms": float(np.percentile(late, 50)),
        "lateness_p99_ms": float(np.percentile(late, 99)),
        "lateness_max_ms": float(late.max()), "compute_p99_ms": float(np.percentile(comp, 99)),
        "safe_episodes": text.count("ACTIVE -> SAFE"), "flood_sent": sent,
        "uds_requests": int(counters.get("requests", 0)),
        "uds_rate_limited": int(counters.get("rate_limited", 0)),
        "uds_busy_dropped": int(counters.get("busy_dropped", 0)),
        "uds_queue_dropped": int(counters.get("queue_dropped", 0)),
        "uds_frames_rate_dropped": int(counters.get("frames_rate_dropped", 0)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rate", type=float, default=1000.0, help="requests per second")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-uds-") as d:
        tmp = Path(d)
        env = dict(os.environ, PYTHONUNBUFFERED="1", SWINGHIL_BUS_DIR=str(tmp / "bus"))
        for name, uds, flood in (("no UDS", False, False), ("no UDS, flood", False, True),
                                 ("UDS", True, False), ("UDS, flood", True, True)):
            r = run_case(tmp, name, uds, flood, args.seconds, args.rate, env)
            results.append(r)
            print(f"{name:14s} ticks {r['ticks']:6d} overruns {r['overruns']:4d} lateness "
                  f"p50 {r['lateness_p50_ms']:.3f} p99 {r['lateness_p99_ms']:.3f} max "
                  f"{r['lateness_max_ms']:.2f} ms, compute p99 {r['compute_p99_ms']:.3f} ms, "
                  f"SAFE episodes {r['safe_episodes']}, flood sent {r['flood_sent']}, UDS "
                  f"served {r['uds_requests']} rate-limited {r['uds_rate_limited']} "
                  f"busy-dropped {r['uds_busy_dropped']} queue-dropped "
                  f"{r['uds_queue_dropped']} frames cut on the tick "
                  f"{r['uds_frames_rate_dropped']}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    sys.exit(main())
