"""A telemetry producer process for the two-process tests (and the latency benchmark).

Opens a Zenoh session on the given loopback endpoint, serves the status queryable, waits until
a subscriber matches the telemetry key, publishes ``--n`` records made by make_record (full
speed, or ``--rate`` Hz), one "start" and one "stop" event, flushes, and with ``--hold``
keeps serving status until stdin is closed. Prints one JSON summary line on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from controller.types import Command, Diagnostics, Measurement
from hil.telemetry.publisher import TelemetryPublisher
from hil.telemetry.record import make_record
from hil.telemetry.zenoh_config import ZenohOptions, build_config

STATUS = {"state": "ACTIVE", "config": {"params": "swing-hil", "dbc_hash": "abc123"},
          "versions": {"swing-hil": "test"}, "uptime_s": 1.5, "counters": {"overruns": 0}}


def sample(k: int) -> tuple[Measurement, Command]:
    m = Measurement(t=k * 0.005, omega=0.1, p1=120.0, p2=20.0, Ps=255.0, q=(0.1, 0.2, 0.3),
                    omega_input=0.5)
    d = Diagnostics(omega_d=0.1, omega_d_dot=0.0, omega_d_ddot=float("nan"), e_w=1e-4,
                    P_L=100.0, P_Ld=99.0, P_Lds=-1.0, e_p=1.0, Q_Ld=10.0, Q_Lda=9.0,
                    Q_Lds=1.0, robust_gain=2.0, u=0.1, beta_hat=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0))
    return m, Command(i_a_mA=400.0, i_b_mA=0.0, diag=d)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--machine-id", default="test-machine")
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--rate", type=float, default=0.0, help="records/s (0: full speed)")
    ap.add_argument("--queue-size", type=int, default=4096)
    ap.add_argument("--wait-sub", type=float, default=20.0)
    ap.add_argument("--hold", action="store_true")
    a = ap.parse_args()
    cfg = build_config(ZenohOptions(listen=tuple(a.listen), connect=tuple(a.connect)))
    tp = TelemetryPublisher.open(cfg, a.machine_id, lambda: STATUS, queue_size=a.queue_size)
    print(json.dumps({"ready": True}), flush=True)
    matched = tp.wait_for_subscriber(timeout_s=a.wait_sub)
    tp.publish_event("start", reason="test")
    costs = []
    m, cmd = sample(0)
    t_start = time.monotonic()
    for k in range(a.n):
        if a.rate > 0:
            while time.monotonic() < t_start + k / a.rate:
                time.sleep(0.0002)
        rec = make_record(k, time.monotonic(), time.time(), "ACTIVE", m, cmd, 1e-5, 2e-4,
                          {"crc": 0}, tp.dropped)
        t0 = time.perf_counter()
        tp.publish(rec)
        costs.append(time.perf_counter() - t0)
    elapsed = time.monotonic() - t_start
    tp.publish_event("stop", reason="test")
    flushed = tp.flush(timeout_s=30.0)
    if a.hold:
        sys.stdin.read()
    counters = tp.counters()
    tp.close()
    costs.sort()
    print(json.dumps({
        "matched": matched, "flushed": flushed, **counters,
        "publish_us_median": costs[len(costs) // 2] * 1e6 if costs else None,
        "publish_us_p99": costs[int(len(costs) * 0.99)] * 1e6 if costs else None,
        "publish_us_max": costs[-1] * 1e6 if costs else None,
        "offered_rate": a.n / elapsed if elapsed > 0 else None,
    }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
