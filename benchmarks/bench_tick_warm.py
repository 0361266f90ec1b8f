"""How much slower the same receive-and-decode runs after the thread slept (cold caches and
vCPU): one frame received on the ``swinghil`` bus and decoded, back to back vs after a pause.

A script, not a test::

    .venv/bin/python benchmarks/bench_tick_warm.py [--frames 2000]

Prints the median receive and decode time per frame for pauses of 0, 0.2 ms and 4 ms (the
control period's sleep) between sets of three frames.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.can.bus import open_bus
from hil.can.codec import Codec


def measure(pause_s: float, sets: int) -> tuple[float, float]:
    rx, tx = Codec(), Codec()
    ch = f"warm-{os.getpid()}-{pause_s}"
    bus_rx, bus_tx = open_bus("swinghil", ch), open_bus("swinghil", ch)
    recv_t, dec_t = [], []
    try:
        for k in range(sets):
            bus_tx.send(tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}))
            bus_tx.send(tx.encode("MOTOR_PRESSURES", {"p1": 80.0 + k % 7, "p2": 40.0,
                                                      "Ps": 255.0}))
            bus_tx.send(tx.encode("LINK_ANGLES", {"q1": 0.5 + 1e-4 * k, "q2": 2.0, "q3": 1.5}))
            if pause_s:
                time.sleep(pause_s)
            for _ in range(3):
                t0 = time.perf_counter()
                msg = bus_rx.recv(0.0)
                t1 = time.perf_counter()
                rx.decode(msg, t1)  # type: ignore[arg-type]
                t2 = time.perf_counter()
                if k > 100:
                    recv_t.append(t1 - t0)
                    dec_t.append(t2 - t1)
    finally:
        bus_rx.shutdown()
        bus_tx.shutdown()
    return statistics.median(recv_t) * 1e6, statistics.median(dec_t) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000, help="sets of three frames per case")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    for pause in (0.0, 0.0002, 0.004):
        r, d = measure(pause, args.frames)
        print(f"pause {pause * 1e3:4.1f} ms: receive {r:5.1f} us, decode {d:5.1f} us per frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
