"""DM1 of ``hil controller`` in its own process, read by python-can-j1939 (PyPI ``can-j1939``)
as a service tool ECU in the test process, on the ``swinghil`` bus: with the plant emulator
running, DM1 names no input fault (none either from the start, before the plant's first
frames); once the emulator is killed it lists every input's stale DTC (four DTCs: the
transport protocol's BAM) with the red stop lamp, and the fault memory's file keeps them
with the last inputs as freeze frames for the next start. A bench settings file with the
test-bench switch (stale after 100 cycles: a loaded test machine's late frames do not trip
it). One module-scoped session, two processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import j1939
import pytest

from hil.can.codec import Codec
from hil.can.frames import State
from hil.diag.dtc import dtc_by_key
from hil.diag.memory import FaultMemory
from tests.hil.scenarios import still_links_scenario

pytestmark = pytest.mark.realtime  # staleness (the killed emulator) needs the wall clock

PY = sys.executable
TOOL_ADDRESS = 0xF9  #: J1939: the off-board diagnostic service tool #1
INPUT_STALE = ("swing_state_stale", "motor_pressures_stale", "link_angles_stale",
               "operator_cmd_stale")

SCENARIO = still_links_scenario(
    "dm-session",
    "operator neutral, links still: a long run for diagnostics",
    "[[0.0, 0.0]]",
    duration_s=300.0)


def settings_toml(memory: Path) -> str:
    """The controller's settings: a bench file (no gateway section), so the test-bench switch
    may allow stale limits a loaded test machine's late frames do not reach (the plant is
    killed on purpose here; the shipped limit is tested elsewhere)."""
    return f"""
[fault_policy]
stale_cycles = 100.0
[j1939]
enabled = true
[diagnostics]
fault_memory_file = "{memory}"
"""


class StatusWatch(can.Listener):
    """The controller's CTRL_STATUS states, decoded with the DBC (a plain python-can bus)."""

    def __init__(self, channel: str) -> None:
        self.codec = Codec()
        self.bus = can.Bus(interface="swinghil", channel=channel)
        self.states: list[int] = []
        self.notifier = can.Notifier(self.bus, [self])

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.codec.frame_id("CTRL_STATUS"):
            return
        f = self.codec.decode(msg, time.monotonic())
        if f is not None:
            self.states.append(int(f.values["state"]))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


class Tool:
    """python-can-j1939's ECU with a service tool's controller application and its Dm1
    parser."""

    def __init__(self, channel: str) -> None:
        self.ecu = j1939.ElectronicControlUnit()
        self.ecu.connect(interface="swinghil", channel=channel)
        self.ca = j1939.ControllerApplication(
            j1939.Name(arbitrary_address_capable=0, industry_group=3, function=0x82,
                       identity_number=0x98, manufacturer_code=0x7FF), TOOL_ADDRESS)
        self.ecu.add_ca(controller_application=self.ca)
        self.lock = threading.Lock()
        self.dm1: list[tuple[int, dict, set[tuple[int, int]]]] = []
        self.parser = j1939.Dm1(self.ca)
        self.parser.subscribe(self._on_dm1)
        self.ca.start()

    def _on_dm1(self, sa, lamps, dtcs, _timestamp) -> None:
        with self.lock:
            self.dm1.append((sa, dict(lamps), {(d["spn"], d["fmi"]) for d in dtcs
                                               if d["spn"]}))

    def seen(self) -> list[tuple[int, dict, set[tuple[int, int]]]]:
        with self.lock:
            return list(self.dm1)

    def close(self) -> None:
        self.ca.stop()
        self.ecu.disconnect()


def wait_for(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return pred()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    tmp = tmp_path_factory.mktemp("dm")
    channel = f"dm-{os.getpid()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", SWINGHIL_BUS_DIR=str(tmp / "bus"))
    mp = pytest.MonkeyPatch()
    mp.setenv("SWINGHIL_BUS_DIR", str(tmp / "bus"))
    config = tmp / "gateway.toml"
    config.write_text(settings_toml(tmp / "faults.json"))
    (tmp / "scenario.toml").write_text(SCENARIO)
    tool = Tool(channel)
    watch = StatusWatch(channel)
    controller = subprocess.Popen(
        [PY, "-m", "hil.cli", "controller", "--config", str(config),
         "--test-slow-fault-reaction", "--interface", "swinghil", "--channel", channel,
         "--no-telemetry", "--startup-window", "60"],
        stdout=(tmp / "controller.log").open("w"), stderr=subprocess.STDOUT, env=env)
    time.sleep(1.0)
    emulator = subprocess.Popen(
        [PY, "-m", "hil.cli", "emulator", "--interface", "swinghil", "--channel", channel,
         "--scenario", str(tmp / "scenario.toml"), "--out", str(tmp / "truth.csv")],
        stdout=(tmp / "emulator.log").open("w"), stderr=subprocess.STDOUT, env=env)
    s = {"tmp": tmp, "tool": tool, "controller": controller, "emulator": emulator,
         "watch": watch}
    try:
        yield s
    finally:
        for p in (emulator, controller):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
        tool.close()
        watch.close()
        mp.undo()


def _log(s: dict) -> str:
    return (s["tmp"] / "controller.log").read_text()[-3000:]


def _input_dtcs() -> set[tuple[int, int]]:
    table = dtc_by_key()
    return {(d.spn, d.fmi) for k, d in table.items()
            if k.endswith(("_stale", "_invalid"))}


def test_dm1_with_the_plant_running_names_no_input_fault(session: dict) -> None:
    """(A loaded test machine's overruns and loop delay are real faults: their DTCs may show;
    the inputs' may not, nor from the start before the plant's first frames.)"""
    tool, watch = session["tool"], session["watch"]
    assert wait_for(lambda: State.ACTIVE in watch.states, 120.0), _log(session)
    n = len(tool.seen())
    assert wait_for(lambda: len(tool.seen()) >= n + 2, 30.0), _log(session)
    seen = tool.seen()
    assert seen and all(sa == 0x21 for sa, _l, _d in seen)
    assert not any(dtcs & _input_dtcs() for _sa, _l, dtcs in seen), seen


def test_dm1_after_the_emulator_is_killed_names_every_stale_input(session: dict) -> None:
    tool = session["tool"]
    session["emulator"].kill()
    session["emulator"].wait(10)
    table = dtc_by_key()
    want = {(table[k].spn, table[k].fmi) for k in INPUT_STALE}
    assert wait_for(lambda: any(want <= dtcs for _sa, _l, dtcs in tool.seen()), 60.0), (
        tool.seen()[-3:], _log(session))
    sa, lamps, _dtcs = next(x for x in tool.seen() if want <= x[2])
    assert sa == 0x21 and lamps["rsl"] == j1939.DtcLamp.ON


def test_the_fault_memory_file_keeps_them_for_the_next_start(session: dict) -> None:
    controller = session["controller"]
    controller.send_signal(signal.SIGTERM)
    assert controller.wait(timeout=30) == 0, _log(session)
    memory = FaultMemory(session["tmp"] / "faults.json")
    keys = {r.defn.key for r in memory.records()}
    assert set(INPUT_STALE) <= keys
    r = memory.record("swing_state_stale")
    assert r is not None and r.occurrences == 1  # the kill, not the start before the plant
    for frame in (r.first_snapshot, r.snapshot):  # the last inputs before the plant died
        assert {"omega", "p1", "p2", "reason", "state"} <= set(frame), frame
        assert abs(float(frame["omega"])) < 0.1 and float(frame["p1"]) > 1.0
        assert "SWING_STATE" in str(frame["reason"])
