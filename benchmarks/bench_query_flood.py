"""Does a flood from another local process move the controller's timing? Tick lateness and
overruns of the real-time 200 Hz demo loop with telemetry on, without and with a flood of
status queries and 64 KB puts from a separate process on loopback.

A script, not a test (wall-clock numbers vary with the machine and its load; they are
reported, never asserted)::

    .venv/bin/python benchmarks/bench_query_flood.py [--seconds 10] [--json FILE]

Cases (each runs ``hil demo``'s loop: plant emulator + controller service on python-can's
virtual bus, real time, paper-flat, realistic sensors, telemetry published over Zenoh on a
loopback port, as benchmarks/bench_dashboard.py does):

- ``no flood``: nobody else is there;
- ``flood, open``: the loopback default (a peer); a flood process (its own Zenoh client
  session) sends status queries as fast as it can (up to 2000/s, never more than 64 in
  flight) and puts 64 KB blobs at 100/s onto the controller's telemetry key and beside it;
- ``flood, open, per-query status``: the same against the former behaviour (a Python
  callback on a Zenoh thread built the status for every query, unlimited, and Zenoh's threads
  ran SCHED_FIFO like every thread of the demo), for comparison;
- ``flood, secure``: the ``secure`` profile (the controller is a router whose access control
  refuses the puts at ingress); the queries are still allowed (read-only) and answered from
  the snapshot, at most 20 per second.

Reported: ticks, overruns, tick lateness p50/p99/max and compute p99 [ms], telemetry sent /
dropped, the queries and puts the flood sent and the answers it got, and the status queries
the controller counted and shed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from controller.params import load_controller_params
from hil.common.child import code_command
from hil.harness.demo import bus_metrics, run_demo
from hil.telemetry import publisher as publisher_module
from hil.telemetry.service import ServiceTelemetry, free_loopback_port, open_publisher
from hil.telemetry.zenoh_config import ZenohOptions, profile_config
from plant_emulator.scenario import SCENARIO_DIR, load_scenario, scenario_from_dict
from plant_emulator.sensors import sensor_preset

try:
    import tomllib
except ModuleNotFoundError:  # python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
MACHINE = "bench"

FLOOD = r"""
import json, sys, threading, time, zenoh
endpoint, machine, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
kinds = set(sys.argv[4].split(","))
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
print("ready", flush=True)
lock = threading.Lock()
stats = {"queries": 0, "answers": 0, "puts": 0, "put_errors": 0}
inflight = [0]
def on_reply(reply):
    if reply.ok is not None:
        with lock:
            stats["answers"] += 1
def on_done():
    with lock:
        inflight[0] -= 1
blob = b"x" * 65536
keys = [f"swing-hil/{machine}/controller/telemetry", f"swing-hil/{machine}/controller/events",
        f"swing-hil/{machine}/flood"]
t0 = time.monotonic()
next_put = t0
k = 0
while time.monotonic() - t0 < seconds:
    now = time.monotonic()
    if now >= next_put and "puts" in kinds:
        try:
            s.put(keys[k % len(keys)], blob)
            stats["puts"] += 1
        except Exception:
            stats["put_errors"] += 1
        next_put += 0.01
        k += 1
    with lock:
        busy = inflight[0] >= 64
    if not busy and "queries" in kinds and stats["queries"] < 2000 * (now - t0 + 1):
        with lock:
            inflight[0] += 1
        s.get(f"swing-hil/{machine}/controller/status", zenoh.handlers.Callback(on_reply, on_done),
              timeout=1.0)
        stats["queries"] += 1
    else:
        time.sleep(0.0002)
time.sleep(1.0)
print(json.dumps(stats), flush=True)
s.close()
"""


class PerQueryStatusPublisher(publisher_module.TelemetryPublisher):
    """The status answer as it used to be built: a Python callback on a Zenoh thread that
    builds the status per query, unlimited; Zenoh's threads left as the real-time set-up
    made them (SCHED_FIFO)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.poll_s = None
        self._queryable.undeclare()
        self._queryable = self.session.declare_queryable(self._status_key, self._per_query)

    def _periodic(self) -> None:
        self.refresh_status()  # (not used for answers here; no thread demotion)

    def _per_query(self, query: Any) -> None:
        self.status_queries += 1
        try:
            query.reply(self._status_key, publisher_module.to_json(self.status()),
                        encoding=self._zenoh.Encoding.APPLICATION_JSON)
        finally:
            query.drop()


def scenario(seconds: float) -> Any:
    sc = load_scenario("paper-flat")
    if seconds == sc.duration_s:
        return sc
    data = tomllib.loads((SCENARIO_DIR / "paper-flat.toml").read_text())
    data["duration_s"] = seconds
    return scenario_from_dict(data, where="bench")


def case(name: str, seconds: float, flood: bool, profile: str, per_query: bool,
         kinds: str = "puts,queries") -> dict[str, Any]:
    sc = scenario(seconds)
    params = load_controller_params("swing-hil")
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    opts = ZenohOptions(config_file=profile_config(profile), listen=(endpoint,))
    holder: list[ServiceTelemetry] = []
    original = publisher_module.TelemetryPublisher
    if per_query:
        import hil.telemetry.service as service_module

        service_module.TelemetryPublisher = PerQueryStatusPublisher  # type: ignore[misc]
    try:
        pub, _ = open_publisher(opts, MACHINE, status=lambda: holder[0].status() if holder
                                else {"state": "STARTING"})
    finally:
        if per_query:
            service_module.TelemetryPublisher = original  # type: ignore[misc]
    tel = ServiceTelemetry(pub)
    holder.append(tel)
    proc = None
    try:
        if flood:
            proc = subprocess.Popen([*code_command(FLOOD), endpoint, MACHINE,
                                     str(seconds + 2), kinds], cwd=REPO, stdout=subprocess.PIPE,
                                    text=True)
            assert proc.stdout is not None
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError("the flood process did not connect")
            time.sleep(1.0)  # let it build up
        res = run_demo(sc, "arc", params, lockstep=False, sensors=sensor_preset("realistic"),
                       telemetry=tel)
        flood_stats = None
        if proc is not None:
            assert proc.stdout is not None
            out, _ = proc.communicate(timeout=60)
            flood_stats = json.loads(out.strip().splitlines()[-1])
    finally:
        counters = tel.publisher.counters()
        tel.close()
        if proc is not None and proc.poll() is None:
            proc.kill()
    b = bus_metrics(res)
    return {
        "case": name, "ticks": b["ticks"], "overruns": b["overruns"],
        "lateness_ms_p50": b["lateness_p50_ms"], "lateness_ms_p99": b["lateness_p99_ms"],
        "lateness_ms_max": b["lateness_max_ms"], "compute_ms_p99": b["compute_p99_ms"],
        "telemetry_sent": counters.get("sent"), "telemetry_dropped": counters.get("dropped"),
        "status_queries_seen": counters.get("status_queries"),
        "status_shed": counters.get("status_shed"),
        "flood_queries": (flood_stats or {}).get("queries"),
        "flood_answers": (flood_stats or {}).get("answers"),
        "flood_puts_64k": (flood_stats or {}).get("puts"),
        "rms_e_w": res.run.metrics["rms_e_w"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="demo length [s] per case")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    ap.add_argument("--split", action="store_true",
                    help="also run the flood's two halves alone (queries only, puts only)")
    args = ap.parse_args()
    cases = [("no flood", False, "open", False, ""), ("flood, open", True, "open", False,
                                                      "puts,queries"),
             ("flood, open, per-query status", True, "open", True, "puts,queries"),
             ("flood, secure", True, "secure", False, "puts,queries")]
    if args.split:
        cases += [("queries only, open", True, "open", False, "queries"),
                  ("64 KB puts only, open", True, "open", False, "puts")]
    rows = []
    for name, flood, profile, per_query, kinds in cases:
        t0 = time.perf_counter()
        row = case(name, args.seconds, flood, profile, per_query, kinds)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    cols = ("case", "ticks", "overruns", "lateness_ms_p50", "lateness_ms_p99",
            "lateness_ms_max", "compute_ms_p99", "flood_queries", "flood_answers",
            "status_shed", "flood_puts_64k", "telemetry_dropped")
    print()
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
