"""Two real OS processes close the loop over a real python-can interface.

``hil emulator`` and ``hil controller`` run as separate processes and exchange frames through
python-can-remote's server (bound to 127.0.0.1 on a free port, started by the fixture); a third
client on the same bus watches every frame. The controller's tick log and the emulator's truth
file are joined on the common monotonic clock exactly as ``hil demo`` does.

Tracking bounds (stated): lockstep over the bus must match the batch simulation as the
virtual-bus loop does (RMS e_w <= 3.0e-4 flat, ideal sensors). The real-time run checks
behaviour only: whether it tracks over this transport depends on how loaded the machine is
(a verdict that would differ between an idle CI box and a busy laptop), so its figures are
measured and reported by benchmarks/bench_remote.py, not asserted here. The websocket
transport's latency spikes (up to 35 ms measured) would trip the shipped 15 ms stale limit by
themselves, so the real-time run uses a service config with a 200 ms limit (REMOTE_POLICY);
the shipped limit is checked on the virtual bus (tests/hil/service/test_service.py) and on vcan0.
Both processes must exit 0 on their own (emulator) or on SIGTERM
(controller), and the controller's last VALVE_CMD must be neutral.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from controller.params import DEFAULT_SET
from hil.can.codec import Codec
from hil.runs.join import join_run, read_csv

from .conftest import hil


class Monitor:
    """A bus client that decodes and keeps every VALVE_CMD and CTRL_STATUS it sees."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="remote", channel=channel)
        self.codec = Codec()
        self.frames: list[tuple[str, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is None:
                continue
            name = self.codec.name_of(msg.arbitration_id)
            if name in ("VALVE_CMD", "CTRL_STATUS"):
                f = self.codec.decode(msg, time.monotonic())
                if f is not None:
                    self.frames.append((f.name, f.values))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


#: python-can-remote relays every frame through one Python websocket server: measured latency
#: p50 0.5 ms, p99 9.7 ms, max 35 ms on an idle loopback, and its client's send blocks while the
#: server is busy (a 49 ms tick seen under CI load). The shipped 3-cycle (15 ms) stale limit
#: would trip on that transport alone, so real-time runs over it use this service config; only
#: the stale limit differs (the shipped one is tested on the virtual bus and on vcan0). Its
#: fault reaction time (40 x OPERATOR_CMD's 20 ms + 9.5 ms) is beyond the 250 ms safety limit,
#: so the controller runs with the test-bench switch (REMOTE_SWITCH).
REMOTE_POLICY = "[fault_policy]\nstale_cycles = 40.0   # 200 ms: python-can-remote's jitter\n"
REMOTE_SWITCH = "--test-slow-fault-reaction"


def run_pair(channel: str, tmp: Path, lockstep: bool, sensors: str, scenario: str):
    mode = ["--lockstep"] if lockstep else []
    config: list[str] = []
    if not lockstep:
        (tmp / "service.toml").write_text(REMOTE_POLICY)
        config = ["--config", str(tmp / "service.toml"), REMOTE_SWITCH]
    mon = Monitor(channel)
    ctrl = hil("controller", "--interface", "remote", "--channel", channel, *mode, *config,
               "--record", str(tmp / "ticks.csv"), "--no-telemetry", log=tmp / "controller.log")
    time.sleep(2.0)  # let the controller connect before the plant starts its clock
    emu = hil("emulator", "--interface", "remote", "--channel", channel, *mode,
              "--scenario", scenario, "--sensors", sensors, "--out", str(tmp / "truth.csv"),
              log=tmp / "emulator.log")
    try:
        assert emu.wait(timeout=240) == 0, (tmp / "emulator.log").read_text()[-3000:]
        time.sleep(0.3)
        ctrl.send_signal(signal.SIGTERM)
        assert ctrl.wait(timeout=30) == 0, (tmp / "controller.log").read_text()[-3000:]
        time.sleep(0.3)
    finally:
        for p in (ctrl, emu):
            if p.poll() is None:
                p.kill()
        mon.close()
    summary = json.loads((tmp / "truth.json").read_text())
    run = join_run(read_csv(tmp / "ticks.csv"), read_csv(tmp / "truth.csv"), lockstep,
                   summary["relief_open_s"], scenario, "arc", DEFAULT_SET)
    return run, mon.frames, (tmp / "controller.log").read_text()


@pytest.mark.slow
def test_two_processes_lockstep(remote_bus: str, tmp_path: Path) -> None:
    run, seen, log = run_pair(remote_bus, tmp_path, lockstep=True, sensors="ideal",
                              scenario="paper-flat")
    m = run.metrics
    assert m["rms_e_w"] <= 3.0e-4, m
    assert m["relief_open_s"] == 0.0
    assert m["active_fraction"] > 0.99
    valve = [v for n, v in seen if n == "VALVE_CMD"]
    assert len(valve) >= 2001
    assert valve[-1]["enable"] == 0 and valve[-1]["i_a"] == 0.0 and valve[-1]["i_b"] == 0.0
    assert "signal SIGTERM" in log and "stopped state=" in log


@pytest.mark.realtime
def test_two_processes_realtime(remote_bus: str, tmp_path: Path) -> None:
    """Real time over python-can-remote: what holds whatever the scheduling (the tracking
    figures depend on the machine's load and are reported by benchmarks/bench_remote.py):
    the loop runs and goes ACTIVE, both processes end cleanly, the controller ends SAFE with
    the stale bit once the plant stopped, its last VALVE_CMD is neutral, and the long-delay
    flag of CTRL_STATUS agrees with what the tick log says the service did."""
    run, seen, log = run_pair(remote_bus, tmp_path, lockstep=False, sensors="realistic",
                              scenario="paper-flat")
    assert "signal SIGTERM" in log and "stopped state=SAFE" in log
    assert run.metrics["active_fraction"] > 0.0, run.metrics
    valve = [v for n, v in seen if n == "VALVE_CMD"]
    assert valve[-1]["enable"] == 0 and valve[-1]["i_a"] == 0.0
    status = [v for n, v in seen if n == "CTRL_STATUS"]
    # the emulator stopped first: the controller saw its inputs go stale and went SAFE
    assert status[-1]["state"] == 2 and status[-1]["flt_swing_state_stale"] == 1
    ticks = read_csv(tmp_path / "ticks.csv")
    active = ticks["state"] == 1
    assert np.all(np.isfinite(ticks["loop_delay_s"][active]))  # estimated on every tick
    flagged = any(v["flt_input_delay"] == 1 for v in status)
    assert flagged == bool(np.any(ticks["long_delay"] > 0)), (flagged, log[-2000:])
