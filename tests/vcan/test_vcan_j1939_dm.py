"""DM1 of the controller service through the kernel's J1939 stack on vcan0 (``modprobe
can-j1939``; run in tools/vcan-vm): the service with its J1939 sidecar on a CAN_J1939 socket
(hil/app/j1939.py picks the kernel's link on SocketCAN) and the diagnostics sidecar; once
the plant stops sending ("the emulator killed"), DM1 lists every input's stale DTC: four
DTCs, 18 bytes, segmented by the kernel's transport protocol (BAM) and received by
python-can-j1939 on a raw socket (its own transport protocol and DM1 parser). One process:
the service is ticked by a thread on virtual time with a stand-in controller (no compiled
control law under software emulation)."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator

import can
import pytest

from hil.can.codec import Codec
from hil.diag.dtc import dtc_by_key
from hil.diag.feed import FeedSettings
from hil.diag.memory import FaultMemory
from hil.diag.sidecar import DiagSidecar
from hil.rt.clock import VirtualClock
from hil.service.service import ControllerService, ServiceConfig, State
from tests.hil.service.test_service import PARAMS, FixedController

pytestmark = pytest.mark.vcan

TIMEOUT_S = 120.0  # a hang guard for the slow VM, not a timing check
TOOL_ADDRESS = 0xF9
INPUT_STALE = ("swing_state_stale", "motor_pressures_stale", "link_angles_stale",
               "operator_cmd_stale")
SENSORS = {"SWING_STATE": {"omega": 0.01, "theta": 0.0},
           "MOTOR_PRESSURES": {"p1": 40.0, "p2": 30.0, "Ps": 255.0},
           "LINK_ANGLES": {"q1": 0.5, "q2": 2.0, "q3": 1.5}}


def wait_for(cond, timeout_s: float = TIMEOUT_S) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.05)
    return cond()


class Service:
    """The service on vcan0 with its J1939 and diagnostics sidecars, ticked by a thread;
    the plant's frames from a raw socket until :attr:`plant_on` is cleared."""

    def __init__(self, channel: str) -> None:
        from hil.app.j1939 import j1939_sidecar, node_of

        # stale after 100 cycles of virtual time (the test-bench switch allows it): the
        # emulated guest's loopback is slow, and the plant is stopped on purpose here
        cfg = dataclasses.replace(
            ServiceConfig(hold_time_s=0.1, delay_monitor=False, stale_cycles=100.0,
                          test_slow_fault_reaction=True),
            j1939_enabled=True, j1939_arbitrary_address_capable=False)
        self.clock = VirtualClock()
        self.bus = can.Bus(interface="socketcan", channel=channel)
        self.svc = ControllerService(self.bus, Codec(), FixedController(), self.clock, PARAMS,
                                     config=cfg)
        self.j1939 = j1939_sidecar(cfg, "excavator-vm", "stand-in", interface="socketcan",
                                   channel=channel)(self.svc)
        self.memory = FaultMemory(None)
        self.diag = DiagSidecar(self.svc, self.memory, settings=FeedSettings(poll_s=0.05),
                                node_of=node_of)
        self.plant = can.Bus(interface="socketcan", channel=channel)
        self.plant_codec = Codec()
        self.plant_on = threading.Event()
        self.plant_on.set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.k = 0

    def start(self) -> None:
        self.svc.start()
        self.j1939.start()
        self.diag.start()
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            if self.plant_on.is_set():
                if self.k % 4 == 0:
                    self.plant.send(self.plant_codec.encode(
                        "OPERATOR_CMD", {"omega_input": 0.0, "enable": 1}))
                for name, v in SENSORS.items():
                    self.plant.send(self.plant_codec.encode(name, v))
            time.sleep(0.005)
            rec = self.svc.tick(self.clock.now())
            self.svc._finish_tick(rec, 0.0)
            self.clock.advance(self.svc.dt_s)
            self.k += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10.0)
        self.diag.close()
        self.j1939.close()
        self.svc.close()
        self.plant.shutdown()
        self.bus.shutdown()


@pytest.fixture(scope="module")
def running(j1939_module: None) -> Iterator[Service]:
    s = Service("vcan0")
    s.start()
    yield s
    s.close()


def test_dm1_after_the_plant_stops_through_the_kernel(running: Service) -> None:
    import j1939

    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="socketcan", channel="vcan0")
    ca = j1939.ControllerApplication(
        j1939.Name(arbitrary_address_capable=0, industry_group=3, function=0x82,
                   identity_number=0x97, manufacturer_code=0x7FF), TOOL_ADDRESS)
    ecu.add_ca(controller_application=ca)
    lock = threading.Lock()
    dm1: list[tuple[int, dict, set[tuple[int, int]]]] = []

    def on_dm1(sa, lamps, dtcs, _timestamp) -> None:
        with lock:
            dm1.append((sa, dict(lamps), {(d["spn"], d["fmi"]) for d in dtcs if d["spn"]}))

    j1939.Dm1(ca).subscribe(on_dm1)
    ca.start()
    try:
        from hil.j1939.kernel import KernelLink

        assert isinstance(running.j1939.node.link, KernelLink)  # the kernel's stack
        assert wait_for(lambda: running.svc.state is State.ACTIVE), running.svc.reason
        assert wait_for(lambda: any(sa == 0x21 for sa, _l, _d in list(dm1)))
        with lock:
            assert not any(d for _sa, _l, d in dm1 if d & {(520192, 9)})
        running.plant_on.clear()  # the emulator killed
        table = dtc_by_key()
        want = {(table[k].spn, table[k].fmi) for k in INPUT_STALE}
        assert wait_for(lambda: any(want <= d for _sa, _l, d in list(dm1))), dm1[-3:]
        with lock:
            sa, lamps, _d = next(x for x in dm1 if want <= x[2])
        assert sa == 0x21 and lamps["rsl"] == j1939.DtcLamp.ON
        r = running.memory.record("swing_state_stale")
        assert r is not None and float(r.snapshot["p1"]) == pytest.approx(40.0, abs=0.05)
    finally:
        ca.stop()
        ecu.disconnect()
