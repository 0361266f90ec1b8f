"""Does a live dashboard slow the controller? Tick lateness and overruns of the real-time
200 Hz demo loop with telemetry on, without and with ``hil dashboard`` attached.

A script, not a test (wall-clock numbers vary with the machine and its load; they are
reported, never asserted)::

    .venv/bin/python benchmarks/bench_dashboard.py [--seconds 10] [--json FILE] [--no-browser]

Cases (each runs ``hil demo``'s loop: plant emulator + controller service on python-can's
virtual bus, real time, paper-flat, realistic sensors, telemetry published over Zenoh on a
loopback port, as benchmarks/bench_service.py does):

- ``no dashboard``: nobody subscribes;
- ``dashboard + ws client``: a ``hil dashboard --connect`` process (its own process, a Zenoh
  subscriber like any other) with one WebSocket client process that receives everything the
  page would (decimated window, markers, counters) without drawing it;
- ``dashboard + chromium``: the same with a real page in headless Chromium drawing the
  charts at the display rate (skipped without /usr/bin/chromium and playwright). On a 2-core
  machine this case shares the cores with a browser, which is the cost of *watching*, not of
  the dashboard.

Reported: ticks, overruns, tick lateness p50/p99/max and compute p50/p99 [ms], telemetry
records sent/dropped by the publisher, records the dashboard received, and the CPU time the
dashboard process used [s] (from /proc).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

from controller.params import load_controller_params
from hil.common.child import code_command, hil_command
from hil.harness.demo import bus_metrics, run_demo
from hil.telemetry.service import ServiceTelemetry, free_loopback_port, open_publisher
from hil.telemetry.zenoh_config import ZenohOptions
from plant_emulator.scenario import SCENARIO_DIR, load_scenario, scenario_from_dict
from plant_emulator.sensors import sensor_preset

try:
    import tomllib
except ModuleNotFoundError:  # python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"

WS_CLIENT = """
import json, sys
from websockets.sync.client import connect
n = 0
with connect(sys.argv[1], open_timeout=20, max_size=None) as ws:
    ws.recv(timeout=20)  # init
    ws.send(json.dumps({"type": "view", "columns": 1000}))
    print("ready", flush=True)
    try:
        while True:
            ws.recv(timeout=float(sys.argv[2]))
            n += 1
    except Exception:
        pass
print(n, flush=True)
"""

BROWSER = """
import sys, tempfile, time
from playwright.sync_api import sync_playwright
args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
with sync_playwright() as p:
    ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(), executable_path=sys.argv[2],
        args=args, headless=True, viewport={"width": 1500, "height": 1150})
    page = ctx.new_page()
    page.goto(sys.argv[1])
    page.wait_for_function("() => window.dash && dash.connected")
    print("ready", flush=True)
    time.sleep(float(sys.argv[3]))
    n = page.evaluate("() => dash.messages")
    ctx.close()
print(n, flush=True)
"""


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process [s] (Linux /proc), None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def scenario(seconds: float) -> Any:
    sc = load_scenario("paper-flat")
    if seconds == sc.duration_s:
        return sc
    data = tomllib.loads((SCENARIO_DIR / "paper-flat.toml").read_text())
    data["duration_s"] = seconds
    return scenario_from_dict(data, where="bench")


def start_dashboard(endpoint: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [*hil_command("dashboard"), "--connect", endpoint, "--listen",
         "127.0.0.1:0"], cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.match(r"dashboard: (http://\S+)", line)
    if not m:
        proc.kill()
        raise RuntimeError(f"hil dashboard did not start: {line!r}")
    return proc, m.group(1)


def case(name: str, seconds: float, attach: str) -> dict[str, Any]:
    sc = scenario(seconds)
    params = load_controller_params("swing-hil")
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    pub, _ = open_publisher(ZenohOptions(listen=(endpoint,)), "bench", status=None)
    tel = ServiceTelemetry(pub)
    dash = viewer = None
    url = ""
    try:
        if attach != "none":
            dash, url = start_dashboard(endpoint)
            if not pub.wait_for_subscriber(timeout_s=30):
                raise RuntimeError("the dashboard did not subscribe within 30 s")
            if attach == "ws":
                ws = url.replace("http://", "ws://") + "ws"
                viewer = subprocess.Popen(code_command(WS_CLIENT, ws, "5"),
                                          stdout=subprocess.PIPE, text=True)
            else:
                viewer = subprocess.Popen([*code_command(BROWSER), url, CHROMIUM,
                                           str(seconds + 3)], stdout=subprocess.PIPE, text=True)
            assert viewer.stdout is not None
            if viewer.stdout.readline().strip() != "ready":
                raise RuntimeError("the viewer did not connect")
        cpu0 = cpu_seconds(dash.pid) if dash else None
        res = run_demo(sc, "arc", params, lockstep=False, sensors=sensor_preset("realistic"),
                       telemetry=tel)
        cpu1 = cpu_seconds(dash.pid) if dash else None
        received = None
        if dash is not None:
            time.sleep(0.5)
            with urllib.request.urlopen(url + "api/health", timeout=10) as r:
                health = json.loads(r.read())
            received = sum(m["records"] for m in health["machines"].values())
    finally:
        counters = tel.publisher.counters()
        tel.close()
        for proc in (viewer, dash):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
    b = bus_metrics(res)
    return {
        "case": name,
        "ticks": b["ticks"],
        "overruns": b["overruns"],
        "lateness_ms_p50": b["lateness_p50_ms"],
        "lateness_ms_p99": b["lateness_p99_ms"],
        "lateness_ms_max": b["lateness_max_ms"],
        "compute_ms_p50": b["compute_p50_ms"],
        "compute_ms_p99": b["compute_p99_ms"],
        "telemetry_sent": counters.get("sent"),
        "telemetry_dropped": counters.get("dropped"),
        "dashboard_received": received,
        "dashboard_cpu_s": None if cpu0 is None or cpu1 is None else cpu1 - cpu0,
        "rms_e_w": res.run.metrics["rms_e_w"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="demo length [s] per case")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    ap.add_argument("--no-browser", action="store_true", help="skip the chromium case")
    args = ap.parse_args()
    cases = [("no dashboard", "none"), ("dashboard + ws client", "ws")]
    try:
        import playwright  # noqa: F401

        have_browser = Path(CHROMIUM).exists()
    except ImportError:
        have_browser = False
    if have_browser and not args.no_browser:
        cases.append(("dashboard + chromium", "browser"))
    rows = []
    for name, attach in cases:
        t0 = time.perf_counter()
        rows.append(case(name, args.seconds, attach))
        rows[-1]["wall_s"] = time.perf_counter() - t0
    print(f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs")
    hdr = ("case", "ticks", "overruns", "late p50 ms", "late p99 ms", "late max ms",
           "comp p99 ms", "tel sent/dropped", "dash recv", "dash CPU s")
    print(" | ".join(hdr))
    for r in rows:
        cpu = r["dashboard_cpu_s"]
        print(" | ".join([
            r["case"], str(r["ticks"]), str(r["overruns"]), f"{r['lateness_ms_p50']:.3f}",
            f"{r['lateness_ms_p99']:.3f}", f"{r['lateness_ms_max']:.3f}",
            f"{r['compute_ms_p99']:.3f}", f"{r['telemetry_sent']}/{r['telemetry_dropped']}",
            "-" if r["dashboard_received"] is None else str(r["dashboard_received"]),
            "-" if cpu is None else f"{cpu:.2f}",
        ]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
