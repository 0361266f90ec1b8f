"""A deliberately slow telemetry subscriber (sleeps in its callback) for tests/test_telemetry.py.

Usage: telemetry_slow_subscriber.py PORT MACHINE_ID SLEEP_S. Listens on tcp/127.0.0.1:PORT,
prints "ready", exits 1 s after the last record and prints {"seqs": [...], "last_dropped": n}.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from hil.telemetry.zenoh_config import ZenohOptions, build_config


def main() -> int:
    port, machine, sleep_s = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    s = zenoh.open(build_config(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",))))
    seqs: list[int] = []
    last = {"dropped": None, "t": time.monotonic()}

    def cb(sample: zenoh.Sample) -> None:
        rec = json.loads(sample.payload.to_string())
        seqs.append(rec["seq"])
        last["dropped"] = rec["dropped"]
        last["t"] = time.monotonic()
        time.sleep(sleep_s)

    sub = s.declare_subscriber(f"swing-hil/{machine}/controller/telemetry", cb)
    print("ready", flush=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not seqs or time.monotonic() - last["t"] < 1.0):
        time.sleep(0.05)
    sub.undeclare()
    s.close()
    print(json.dumps({"seqs": seqs, "last_dropped": last["dropped"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
