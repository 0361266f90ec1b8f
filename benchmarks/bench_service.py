"""Real-time service timing: tick lateness, compute per tick and overruns of the 200 Hz loop,
with telemetry off, on, and on with a deliberately slow subscriber in another process.

A script, not a test (wall-clock numbers vary with the machine and its load)::

    .venv/bin/python benchmarks/bench_service.py [--seconds 10] [--json FILE]

Each case runs ``hil demo``'s loop (plant emulator + controller service on python-can's virtual
bus, real time, paper-flat, realistic sensors) and reports percentiles of the tick lateness
(start of a tick after its deadline) and the compute time of a tick (inputs, ARC step, frames,
telemetry hand-off), the overrun count, the telemetry records sent/dropped and RMS e_w.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from controller.params import load_controller_params
from hil.common.child import code_command
from hil.harness.demo import bus_metrics, run_demo
from hil.telemetry.service import ServiceTelemetry, free_loopback_port, open_publisher
from hil.telemetry.zenoh_config import ZenohOptions
from plant_emulator.scenario import load_scenario, scenario_from_dict
from plant_emulator.sensors import sensor_preset

SLOW_SUBSCRIBER = """
import sys, time, zenoh
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("connect/endpoints", '["%s"]')
cfg.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(cfg)
n = 0
def slow(sample):
    global n
    n += 1
    time.sleep(0.02)  # 50 records/s: four times slower than the 200 Hz producer
sub = s.declare_subscriber("swing-hil/**", slow)
print("ready", flush=True)
time.sleep(float(sys.argv[1]))
"""


def pct(hist, q: float) -> float:  # type: ignore[no-untyped-def]
    """The q-th percentile of a hil.rt.stats.Histogram [ms]."""
    return hist.percentile(q) * 1e3


def case(name: str, seconds: float, telemetry: str) -> dict:
    sc = load_scenario("paper-flat")
    if seconds != sc.duration_s:
        import tomllib

        from plant_emulator.scenario import SCENARIO_DIR

        data = tomllib.loads((SCENARIO_DIR / "paper-flat.toml").read_text())
        data["duration_s"] = seconds
        sc = scenario_from_dict(data, where="bench")
    params = load_controller_params("swing-hil")
    tel = None
    sub = None
    if telemetry != "off":
        port = free_loopback_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        pub, _ = open_publisher(ZenohOptions(listen=(endpoint,)), "bench", status=None)
        tel = ServiceTelemetry(pub)
        if telemetry == "slow-subscriber":
            sub = subprocess.Popen([*code_command(SLOW_SUBSCRIBER % endpoint),
                                    str(seconds + 30)], stdout=subprocess.PIPE, text=True)
            assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
            pub.wait_for_subscriber(timeout_s=10)
    try:
        res = run_demo(sc, "arc", params, lockstep=False, sensors=sensor_preset("realistic"),
                       telemetry=tel)
    finally:
        counters = tel.publisher.counters() if tel else {}
        if tel:
            tel.close()
        if sub:
            sub.kill()
    st = res.service.stats
    b = bus_metrics(res)
    return {
        "case": name,
        "ticks": st.ticks,
        "overruns": st.overruns,
        "lateness_ms_p50": pct(st.lateness, 50),
        "lateness_ms_p99": pct(st.lateness, 99),
        "lateness_ms_max": pct(st.lateness, 100),
        "compute_ms_p50": pct(st.compute, 50),
        "compute_ms_p99": pct(st.compute, 99),
        "rms_e_w": res.run.metrics["rms_e_w"],
        "active_fraction": res.run.metrics["active_fraction"],
        "frames_per_s": b["frames_per_s"],
        "telemetry": counters,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    for name, tel in (("telemetry off", "off"), ("telemetry on", "on"),
                      ("slow subscriber", "slow-subscriber")):
        t0 = time.perf_counter()
        rows.append(case(name, args.seconds, tel))
        rows[-1]["wall_s"] = time.perf_counter() - t0
    print(f"load average {os.getloadavg()[0]:.2f}")
    hdr = ("case", "ticks", "overruns", "late p50 ms", "late p99 ms", "comp p50 ms",
           "comp p99 ms", "RMS e_w", "tel sent/dropped")
    print(" | ".join(hdr))
    for r in rows:
        t = r["telemetry"]
        print(" | ".join([
            r["case"], str(r["ticks"]), str(r["overruns"]), f"{r['lateness_ms_p50']:.3f}",
            f"{r['lateness_ms_p99']:.3f}", f"{r['compute_ms_p50']:.3f}",
            f"{r['compute_ms_p99']:.3f}", f"{r['rms_e_w']:.3e}",
            f"{t.get('sent', '-')}/{t.get('dropped', '-')}",
        ]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
