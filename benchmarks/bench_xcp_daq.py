"""What XCP DAQ costs the tick: the controller service on the demo's ``swinghil`` bus (virtual
time, telemetry to a null publisher), ticked at 200 Hz of wall time, without the XCP slave
and with it running a DAQ list of every measurement object at the tick (17 objects, 17 DTO
frames a tick, packed and sent on the slave's thread). Runs alternate (A, B, A, B, ...) so
that the machine's load falls on both alike.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_xcp_daq.py [--ticks 2000] [--pairs 2] [--no-tool-runs]
        [--json F]

Per run, p50 / p99 [us]: the tick's compute (``ControllerService.tick`` plus the sinks, as
``hil bench``'s "controller alone"), its lateness (the wake-up after the 5 ms deadline of
this loop's ``time.sleep``, before the set is sent) and set -> VALVE_CMD (from the first
frame of the sensor set sent to the VALVE_CMD the tick answers with, received by the
sending bus: the drain, the tick and the bus between); on the DAQ runs the DTOs sent, the
samples dropped in the slave's queue, the frames the bus dropped, and the DTOs the tool
received. The tool is a child process that reads the slave's id as fast as it can (a
calibration tool on its own interpreter); the sending bus takes only VALVE_CMD (its
published filter: the DTOs are not sent to it). The GIL switch interval is the real-time
loop's (0.2 ms, hil/configs/service.toml).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service, input_bus
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.common.child import code_command
from hil.rt.clock import VirtualClock
from hil.xcp.config import XcpConfig
from hil.xcp.memory import meas_objects
from hil.xcp.protocol import Cmd
from hil.xcp.sidecar import XcpSidecar, xcp_sidecar

PERIOD_S = 0.005  #: the tick [s]

#: the tool: reads the slave -> master id on the channel until stdin closes, then prints
#: how many frames it got
TOOL = """
import sys, threading
from hil.can.udsbus import SwingHilBus
ch, slave_id = sys.argv[1], int(sys.argv[2])
bus = SwingHilBus(ch, can_filters=[{"can_id": slave_id, "can_mask": 0x1FFFFFFF,
                                    "extended": True}])
print("ready", flush=True)
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
n = 0
while not done.is_set():
    if bus.recv(0.1) is not None:
        n += 1
print(n, flush=True)
bus.shutdown()
"""


def _start_daq_of_everything(side: XcpSidecar) -> int:
    """A DAQ list of every measurement object, one per ODT (the UBYTE beside the
    timestamp), started; the number of ODTs."""
    objs = sorted(meas_objects(), key=lambda m: m.size)  # the UBYTE first
    s = side.slave
    cmds = [bytes([Cmd.CONNECT, 0]), bytes([Cmd.FREE_DAQ]), bytes([Cmd.ALLOC_DAQ, 0, 1, 0]),
            bytes([Cmd.ALLOC_ODT, 0, 0, 0, len(objs)])]
    cmds += [bytes([Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, i, 1]) for i in range(len(objs))]
    for i, m in enumerate(objs):
        cmds.append(bytes([Cmd.SET_DAQ_PTR, 0, 0, 0, i, 0]))
        cmds.append(bytes([Cmd.WRITE_DAQ, 0xFF, m.size, 0, *struct.pack("<I", m.address)]))
    cmds += [bytes([Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 0, 0, 1, 0]),
             bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0])]
    for c in cmds:
        answer = s.command(c)
        assert answer and answer[0][0] == 0xFF, (c.hex(), answer)
    return len(objs)


def run(ticks: int, daq: bool, with_tool: bool = True) -> dict[str, Any]:
    params = load_controller_params()
    ch = f"bench-xcp-{os.getpid()}-{int(daq)}"
    clock = VirtualClock()
    codec_tx = Codec()
    sidecars = (xcp_sidecar(XcpConfig(queue_samples=400)),) if daq else ()
    running = build_service(ServiceSetup(params, "arc", lockstep=True, sidecars=sidecars),
                            input_bus("swinghil", ch), clock=clock)
    svc = running.service
    valve_id = codec_tx.frame_id("VALVE_CMD")
    bus_tx = open_bus("swinghil", ch, can_filters=id_filters([valve_id]))
    cfg = XcpConfig()
    tool = subprocess.Popen(code_command(TOOL, ch, str(cfg.slave_id)), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True) if daq and with_tool else None
    if tool is not None:
        assert tool.stdout is not None and tool.stdout.readline().strip() == "ready"
    compute: list[float] = []
    lateness: list[float] = []
    set_to_valve: list[float] = []
    out: dict[str, Any] = {"daq": daq, "tool": daq and with_tool, "tool_received": None}
    try:
        running.start()
        side = running.sidecars[0] if daq else None
        if side is not None:
            _start_daq_of_everything(side)  # type: ignore[arg-type]
            time.sleep(0.1)  # the slave's thread sees the running list
        next_t = time.perf_counter()
        for k in range(ticks):
            t_set = time.perf_counter()
            if k >= 200:
                lateness.append(max(0.0, t_set - next_t))
            if k % 4 == 0:
                bus_tx.send(codec_tx.encode("OPERATOR_CMD", {"omega_input": 0.5, "enable": 1}))
            w = 0.5 * (1.0 - math.exp(-k * 0.005))
            bus_tx.send(codec_tx.encode("SWING_STATE", {"omega": w, "theta": 0.0}))
            bus_tx.send(codec_tx.encode("MOTOR_PRESSURES",
                                        {"p1": 80.0 + k % 7, "p2": 40.0, "Ps": 255.0}))
            bus_tx.send(codec_tx.encode("LINK_ANGLES",
                                        {"q1": 0.5 + 1e-4 * k, "q2": 2.0, "q3": 1.5}))
            while bus_tx.recv(0.0) is not None:
                pass
            t0 = time.perf_counter()
            rec = svc.tick(clock.now())
            svc._finish_tick(rec, 0.0)
            if k >= 200:
                compute.append(time.perf_counter() - t0)
            deadline = time.perf_counter() + PERIOD_S
            while (left := deadline - time.perf_counter()) > 0:
                msg = bus_tx.recv(left)  # the DTOs on the way, as a tool takes them
                if msg is not None and msg.arbitration_id == valve_id:
                    if k >= 200:
                        set_to_valve.append(time.perf_counter() - t_set)
                    break
            clock.advance(params.dt_s)
            next_t += PERIOD_S
            time.sleep(max(0.0, next_t - time.perf_counter()))
        if side is not None:
            out.update(dtos_sent=side.dtos_sent, samples_dropped=side.samples_dropped,  # type: ignore[attr-defined]
                       bus_dropped=getattr(svc.bus, "dropped", None))
    finally:
        running.close()
        bus_tx.shutdown()
        if tool is not None:
            got = tool.communicate("", timeout=60)[0].split()
            out["tool_received"] = int(got[-1]) if got and got[-1].isdigit() else None
    s = sorted(compute)
    out.update(p50_us=statistics.median(s) * 1e6, p99_us=_p99(s) * 1e6,
               max_us=s[-1] * 1e6, ticks=len(s),
               lateness_p50_us=statistics.median(lateness) * 1e6,
               lateness_p99_us=_p99(sorted(lateness)) * 1e6,
               set_to_valve_p50_us=statistics.median(set_to_valve) * 1e6,
               set_to_valve_p99_us=_p99(sorted(set_to_valve)) * 1e6,
               valve_missing=len(s) - len(set_to_valve))
    return out


def _p99(s: list[float]) -> float:
    return s[min(len(s) - 1, int(0.99 * len(s)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-tool-runs", action="store_true",
                    help="a third run per round: DAQ on with no tool on the bus (the DTOs "
                    "packed and sent to nobody: the slave's thread alone, without the tool "
                    "process's CPU and the bus's flush thread)")
    args = ap.parse_args()
    # as the real-time loop sets it (hil/rt/realtime.py): the GIL back to the tick within
    # 0.2 ms of another thread's work (the slave's DTO packing)
    sys.setswitchinterval(2e-4)
    load0 = os.getloadavg()[0]
    kinds = [(False, False), (True, True)] + ([(True, False)] if args.no_tool_runs else [])
    runs = [run(args.ticks, daq, tool) for _ in range(args.pairs) for daq, tool in kinds]
    print(f"tick compute at 200 Hz, {args.ticks} ticks a run, load {load0:.2f} -> "
          f"{os.getloadavg()[0]:.2f}")
    print("  run      compute p50 / p99 [us]   lateness p50 / p99 [us]   "
          "set->VALVE_CMD p50 / p99 [us]")
    for r in runs:
        extra = (f"  DTOs {r['dtos_sent']} sent, {r['tool_received']} received by the tool; "
                 f"dropped {r['samples_dropped']} in the queue, {r['bus_dropped']} on the bus"
                 if r["daq"] else "")
        name = "no XCP " if not r["daq"] else "DAQ all" if r["tool"] else "DAQ, no tool"
        print(f"  {name:12s} {r['p50_us']:7.1f} / "
              f"{r['p99_us']:7.1f}      {r['lateness_p50_us']:7.1f} / "
              f"{r['lateness_p99_us']:7.1f}        {r['set_to_valve_p50_us']:7.1f} / "
              f"{r['set_to_valve_p99_us']:7.1f}{extra}")
    if args.json is not None:
        args.json.write_text(json.dumps({"python": platform.python_version(),
                                         "load_avg_1min": [load0, os.getloadavg()[0]],
                                         "runs": runs}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
