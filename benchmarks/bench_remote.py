"""The closed loop over a slow transport: two processes on python-can-remote in real time.

A script, not a test (the figures depend on the machine and its load)::

    .venv/bin/python benchmarks/bench_remote.py [--runs 3] [--hogs 0,2] [--json FILE]

For each load (``--hogs N``: N busy-loop processes beside the loop, started and stopped by the
script) and each setting of the loop-delay monitor (the long-delay gains on / off), it runs
``hil emulator`` and ``hil controller`` as separate processes through a python-can-remote
server on 127.0.0.1 (stale limit 200 ms, as tests/integration/test_two_processes.py), paper-flat
with realistic sensors, and reports per run: RMS e_w over the ACTIVE ticks, relief-open time,
spool-saturated fraction, ACTIVE fraction, the share of ticks on the long-delay gains and the
loop-delay estimate's p90.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.common.child import code_command, hil_command, module_command
from hil.runs.join import join_run, read_csv

PY = sys.executable
POLICY = "[fault_policy]\nstale_cycles = 40.0\n[delay]\nmonitor = {monitor}\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int) -> None:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(port)


def one_run(tmp: Path, monitor: bool) -> dict:
    port = free_port()
    server = subprocess.Popen([*module_command("can_remote"), "-i", "virtual", "-c", f"b{port}",
                               "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        wait_port(port)
        channel = f"127.0.0.1:{port}"
        cfg = tmp / "service.toml"
        cfg.write_text(POLICY.format(monitor="true" if monitor else "false"))
        with (tmp / "c.log").open("w") as clog, (tmp / "e.log").open("w") as elog:
            ctrl = subprocess.Popen([*hil_command("controller"), "--interface", "remote",
                                     "--channel", channel, "--config", str(cfg),
                                     # 40 cycles: beyond the fault reaction limit, a bench only
                                     "--test-slow-fault-reaction", "--record",
                                     str(tmp / "ticks.csv"), "--no-telemetry"], stdout=clog,
                                    stderr=subprocess.STDOUT)
            time.sleep(2.0)
            emu = subprocess.Popen([*hil_command("emulator"), "--interface", "remote",
                                    "--channel", channel, "--scenario", "paper-flat",
                                    "--sensors", "realistic", "--out", str(tmp / "truth.csv")],
                                   stdout=elog, stderr=subprocess.STDOUT)
            emu.wait(timeout=300)
            time.sleep(0.3)
            ctrl.send_signal(signal.SIGTERM)
            ctrl.wait(timeout=30)
    finally:
        server.terminate()
        server.wait(timeout=10)
    summary = json.loads((tmp / "truth.json").read_text())
    ticks = read_csv(tmp / "ticks.csv")
    run = join_run(ticks, read_csv(tmp / "truth.csv"), False, summary["relief_open_s"],
                   "paper-flat", "arc", "swing-hil")
    m = run.metrics
    active = ticks["state"] == 1
    est = ticks["loop_delay_s"][active]
    return {
        "rms_e_w": m["rms_e_w"], "relief_open_s": m["relief_open_s"],
        "spool_saturated_fraction": m["spool_saturated_fraction"],
        "active_fraction": m["active_fraction"],
        "long_delay_fraction": float(np.mean(ticks["long_delay"][active] > 0)) if active.any()
        else 0.0,
        # p90: the last ~40 ACTIVE ticks (2 %) are the 200 ms stale tail after the plant stops
        "loop_delay_p90_ms": float(np.nanpercentile(est, 90) * 1e3) if est.size else None,
        "plant_clock_slips": summary.get("clock_slips"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hogs", default="0,2", help="comma-separated numbers of busy processes")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    print("hogs | long-delay gains | RMS e_w | relief s | sat | ACTIVE | on long-delay | "
          "loop p90 ms | slips")
    for hogs in (int(h) for h in args.hogs.split(",")):
        for monitor in (False, True):
            for _ in range(args.runs):
                procs = [subprocess.Popen(code_command("while True: pass")) for _ in range(hogs)]
                try:
                    with tempfile.TemporaryDirectory() as d:
                        r = one_run(Path(d), monitor)
                finally:
                    for p in procs:
                        p.kill()
                r.update(hogs=hogs, monitor=monitor)
                rows.append(r)
                print(f"{hogs} | {'on' if monitor else 'off'} | {r['rms_e_w']:.2e} | "
                      f"{r['relief_open_s']:.2f} | {r['spool_saturated_fraction']:.0%} | "
                      f"{r['active_fraction']:.0%} | {r['long_delay_fraction']:.0%} | "
                      f"{r['loop_delay_p90_ms']:.1f} | {r['plant_clock_slips']}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
