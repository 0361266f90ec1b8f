"""The controller service alone in real time: its 200 Hz loop (phase lock, waits, real-time
set-up, telemetry handed to a real Zenoh publisher) fed by a sensor process on the demo's
``swinghil`` bus, without the plant's physics. An A/B of one :class:`ServiceConfig` field,
runs interleaved (A B, B A, ...), each in a fresh process.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_tick_period.py [--pairs 4] [--seconds 8]
        [--field sync_offset_s --values 0.0005,0.0001] [--json F]

Per run: the host's steal (busiest CPU), the tick's compute p50/p99 [us], set received ->
VALVE_CMD sent p50/p99 [ms], wake-up lateness p99 [ms], overruns, and the late sets (ticks
that waited for their set) and how many of them it caught. Unlike ``hil bench``'s
"controller alone" (back to back on virtual time), the ticks here are 5 ms apart, as on the
gateway: the tick finds its code and data as a real period leaves them (docs/realtime.md,
findings 4 and 10). The sender runs on the other CPU at SCHED_FIFO 40 where permitted, like
the demo's plant; its sets are as regular as its sleep.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: the sensor process: OPERATOR_CMD every 20 ms, a sensor set every 5 ms
SENDER = r"""
import math, os, sys, threading, time
from hil.can.bus import open_bus
from hil.can.codec import Codec
from hil.emulator.node import sleep_until
channel, duration, cpu = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
if cpu >= 0:
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
    except OSError:
        pass
bus, codec, stop = open_bus("swinghil", channel), Codec(), threading.Event()
t0, k = time.monotonic(), 0
while time.monotonic() - t0 < duration:
    sleep_until(t0 + k * 0.005, stop)
    if k % 4 == 0:
        bus.send(codec.encode("OPERATOR_CMD", {"omega_input": 0.5, "enable": 1}))
    w = 0.5 * (1.0 - math.exp(-k * 0.005))
    bus.send(codec.encode("SWING_STATE", {"omega": w, "theta": 0.0}))
    bus.send(codec.encode("MOTOR_PRESSURES", {"p1": 80.0 + k % 7, "p2": 40.0, "Ps": 255.0}))
    bus.send(codec.encode("LINK_ANGLES", {"q1": 0.5 + 1e-4 * k, "q2": 2.0, "q3": 1.5}))
    while bus.recv(0.0) is not None:
        pass
    k += 1
bus.shutdown()
"""


def run_once(field: str, value: float, seconds: float) -> dict[str, Any]:
    """One run in this process: the service for ``seconds`` with ``field`` = ``value``."""
    from controller.params import load_controller_params
    from hil.app import ServiceSetup, build_service, input_bus
    from hil.bench import suite as bench
    from hil.common.child import code_command
    from hil.harness.demo import DEMO_CONTROLLER_RT, demo_cpus
    from hil.service.service import ServiceConfig

    params = load_controller_params()
    sender_cpu, ctrl_cpu = demo_cpus()
    cfg = dataclasses.replace(ServiceConfig(cpu=ctrl_cpu, **DEMO_CONTROLLER_RT),
                              **{field: value})
    channel = f"tick-period-{os.getpid()}"
    steal0 = bench.host_steal_ms()
    with bench._telemetry() as tel:
        running = build_service(ServiceSetup(params, "arc", cfg), input_bus("swinghil", channel),
                                telemetry=tel)
        svc = running.service
        sender = subprocess.Popen([*code_command(SENDER), channel, str(seconds + 0.5),
                                   str(sender_cpu)])
        try:
            time.sleep(0.3)  # the sender's start-up
            svc.run_realtime(seconds)
        finally:
            sender.wait(timeout=30)
            running.close()
    st = svc.stats
    return {field: value, "host_steal_ms": bench.steal_between(steal0, bench.host_steal_ms()),
            "compute_p50_us": st.compute.percentile(50) * 1e6,
            "compute_p99_us": st.compute.percentile(99) * 1e6,
            "sample_to_command_p50_ms": st.set_to_send.percentile(50) * 1e3,
            "sample_to_command_p99_ms": st.set_to_send.percentile(99) * 1e3,
            "lateness_p99_ms": st.lateness.percentile(99) * 1e3, "overruns": st.overruns,
            "late_sets": st.late_sets, "late_sets_caught": st.late_sets_caught,
            "final_state": svc.state.name}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4, help="A/B pairs (interleaved)")
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each run [s]")
    ap.add_argument("--field", default="sync_offset_s", help="the ServiceConfig field")
    ap.add_argument("--values", default="0.0005,0.0001", help="A,B values of the field")
    ap.add_argument("--json", type=Path, help="write the runs here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    values = [float(v) for v in args.values.split(",")]
    if args.child:  # one run, its figures on stdout
        print(json.dumps(run_once(args.field, values[0], args.seconds)))
        return 0
    rows: list[dict[str, Any]] = []
    print(f"load average {os.getloadavg()[0]:.2f}; {args.field} A/B {values}", flush=True)
    for k in range(args.pairs):
        for v in values if k % 2 == 0 else values[::-1]:
            out = subprocess.run([sys.executable, __file__, "--child", "--field", args.field,
                                  "--values", repr(v), "--seconds", str(args.seconds)],
                                 capture_output=True, text=True, check=False)
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                return 1
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print("  ".join(f"{key} {val:.3g}" if isinstance(val, float) else f"{key} {val}"
                            for key, val in row.items()), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
