"""DM1/DM2/DM3/DM11 of a running service (built as hil controller builds it: the J1939
sidecar of hil/app/j1939.py and the diagnostics sidecar on the one fault memory), read by an
independent J1939 stack: python-can-j1939 (PyPI ``can-j1939``) as a second ECU on the
``swinghil`` bus decodes DM1 with its own Dm1 parser (the transport protocol's BAM for two
DTCs) for an injected stale input (drop SWING_STATE) and an injected CRC fault (corrupt
LINK_ANGLES), requests DM2, and clears with DM3 and DM11 (answered with an
Acknowledgment)."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid

import can
import j1939
import pytest

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service
from hil.app.j1939 import j1939_sidecar, node_of
from hil.can.codec import Codec
from hil.diag import dm
from hil.diag.dm import PGN_ACKNOWLEDGMENT, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11
from hil.diag.dtc import dtc_by_key
from hil.diag.feed import FeedSettings
from hil.diag.memory import FaultMemory
from hil.diag.sidecar import DiagSidecar, diag_sidecar
from hil.faults.inject import FaultInjectingBus, parse_fault
from hil.j1939 import node as j1939_node
from hil.j1939.node import J1939Node
from hil.service.service import ServiceConfig

TOOL_ADDRESS = 0xF9  #: J1939: the off-board diagnostic service tool #1
FAULT_AT_S, FAULT_FOR_S = 1.0, 1.5  #: service (virtual) time of the injected faults [s]

STALE = (dtc_by_key()["swing_state_stale"].spn, dtc_by_key()["swing_state_stale"].fmi)
CRC = (dtc_by_key()["crc_reject"].spn, dtc_by_key()["crc_reject"].fmi)


def wait_for(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


class Tool:
    """python-can-j1939's ECU with one controller application (a service tool at 0xF9):
    its Dm1 parser, and every PDU it receives."""

    def __init__(self, channel: str) -> None:
        self.ecu = j1939.ElectronicControlUnit()
        self.ecu.connect(interface="swinghil", channel=channel)
        self.ca = j1939.ControllerApplication(
            j1939.Name(arbitrary_address_capable=0, industry_group=3, function=0x82,
                       identity_number=0x99, manufacturer_code=0x7FF), TOOL_ADDRESS)
        self.ecu.add_ca(controller_application=self.ca)
        self.lock = threading.Lock()
        self.dm1: list[tuple[int, dict, list[dict]]] = []  # (source, lamps, dtcs)
        self.got: list[tuple[int, int, bytes]] = []  # (pgn, source, data)
        self.dm1_parser = j1939.Dm1(self.ca)
        self.dm1_parser.subscribe(self._on_dm1)
        self.ca.subscribe(self._rx)
        self.ca.start()

    def _on_dm1(self, sa, lamps, dtcs, _timestamp) -> None:
        with self.lock:
            self.dm1.append((sa, dict(lamps), list(dtcs)))

    def _rx(self, _priority, pgn, sa, _timestamp, data) -> None:
        with self.lock:
            self.got.append((pgn, sa, bytes(data)))

    def received(self, pgn: int) -> list[bytes]:
        with self.lock:
            return [d for p, _s, d in self.got if p == pgn]

    def dm1_dtcs(self) -> list[set[tuple[int, int]]]:
        with self.lock:
            return [{(d["spn"], d["fmi"]) for d in dtcs if d["spn"]} for _sa, _l, dtcs
                    in self.dm1]

    def close(self) -> None:
        self.ca.stop()
        self.ecu.disconnect()


class Running:
    """The controller service as hil controller composes it (hil.app.build_service with the
    J1939 sidecar of hil/app/j1939.py and the diagnostics sidecar finding its node) on the
    swinghil bus, ticked by a thread (virtual time, one tick per ~5 ms of wall time), the
    plant's frames through a fault injector."""

    def __init__(self, channel: str, faults: list[str]) -> None:
        cfg = dataclasses.replace(ServiceConfig(hold_time_s=0.1, delay_monitor=False),
                                  j1939_enabled=True, j1939_arbitrary_address_capable=False)
        self.memory = FaultMemory(None, heal_s=1.0)
        self.running = build_service(
            ServiceSetup(params=load_controller_params(), config=cfg, lockstep=True,
                         sidecars=(j1939_sidecar(cfg, "excavator-dm", "arc-n"),
                                   diag_sidecar(self.memory, node_of=node_of))),
            can.Bus(interface="swinghil", channel=channel))
        self.svc = self.running.service
        self.clock = self.running.clock
        self.side = next(s for s in self.running.sidecars if isinstance(s, DiagSidecar))
        self.side.feed.settings = FeedSettings(poll_s=0.02)
        self.tx_codec = Codec()
        self.bus_tx = FaultInjectingBus(can.Bus(interface="swinghil", channel=channel),
                                        [parse_fault(f) for f in faults], clock=self.clock.now)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.k = 0

    @property
    def node(self) -> J1939Node:
        node = node_of(self.svc)
        assert node is not None
        return node

    def start(self) -> None:
        self.running.start()
        self.thread.start()

    def _run(self) -> None:
        values = {"SWING_STATE": {"omega": 0.01, "theta": 0.0},
                  "MOTOR_PRESSURES": {"p1": 40.0, "p2": 30.0, "Ps": 255.0},
                  "LINK_ANGLES": {"q1": 0.5, "q2": 2.0, "q3": 1.5}}
        while not self.stop.is_set():
            if self.k % 4 == 0:
                self.bus_tx.send(self.tx_codec.encode(
                    "OPERATOR_CMD", {"omega_input": 0.0, "enable": 1}))
            for name, v in values.items():
                self.bus_tx.send(self.tx_codec.encode(name, v))
            time.sleep(0.002)  # (the swinghil bus carries them to the service's side)
            rec = self.svc.tick(self.clock.now())
            self.svc._finish_tick(rec, 0.0)
            self.clock.advance(self.svc.dt_s)  # type: ignore[attr-defined]
            self.k += 1
            time.sleep(0.003)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.running.close()
        self.bus_tx.shutdown()


@pytest.fixture(scope="module")
def session():
    channel = f"diag-{uuid.uuid4().hex[:8]}"
    tool = Tool(channel)
    run = Running(channel, [f"drop:SWING_STATE@{FAULT_AT_S}+{FAULT_FOR_S}",
                            f"corrupt:LINK_ANGLES@{FAULT_AT_S}+{FAULT_FOR_S}=5"])
    run.start()
    yield run, tool
    run.close()
    tool.close()


def test_the_node_s_acknowledge_token_is_the_one_the_dms_answer():
    assert dm.ACKNOWLEDGE == j1939_node.ACKNOWLEDGE


def test_dm1_decoded_by_python_can_j1939_names_the_table_s_dtcs(session):
    run, tool = session
    assert wait_for(lambda: run.node.state == "claimed")
    # before the faults: DM1 with no DTC, once a second
    assert wait_for(lambda: len(tool.dm1_dtcs()) >= 1)
    assert tool.dm1_dtcs()[0] == set() and tool.dm1[0][0] == 0x21
    # the faults: both DTCs in one DM1 (two DTCs: 10 bytes, by BAM), lamps red and amber
    assert wait_for(lambda: any({STALE, CRC} <= d for d in tool.dm1_dtcs()), 20.0), \
        tool.dm1_dtcs()
    with tool.lock:
        sa, lamps, dtcs = next(x for x in tool.dm1
                               if {STALE, CRC} <= {(d["spn"], d["fmi"]) for d in x[2]})
    assert sa == 0x21
    assert lamps["rsl"] == j1939.DtcLamp.ON and lamps["awl"] == j1939.DtcLamp.ON
    assert lamps["mil"] == j1939.DtcLamp.OFF
    assert all(d["oc"] >= 1 for d in dtcs)
    assert run.svc.safe_episodes >= 1  # the fault policy reacted too (SAFE)


def test_dm2_dm3_and_dm11_on_request(session):
    run, tool = session
    # the faults end; healed (1 s): previously active, DM1 empty again
    assert wait_for(lambda: run.memory.active() == [] and run.memory.previously_active(),
                    30.0)
    tool.ca.send_request(0, PGN_DM2, 0x21)
    assert wait_for(lambda: tool.received(PGN_DM2))
    dm2 = dm.decode_dm(tool.received(PGN_DM2)[-1])
    assert {STALE, CRC} <= {(d.spn, d.fmi) for d in dm2.dtcs}
    # DM11: nothing active to clear, acknowledged; DM3: the previously active ones cleared
    tool.ca.send_request(0, PGN_DM11, 0x21)
    tool.ca.send_request(0, PGN_DM3, 0x21)
    assert wait_for(lambda: len(tool.received(PGN_ACKNOWLEDGMENT)) >= 2)
    acks = tool.received(PGN_ACKNOWLEDGMENT)
    assert {(a[0], a[4], int.from_bytes(a[5:8], "little")) for a in acks} == {
        (0, TOOL_ADDRESS, PGN_DM11), (0, TOOL_ADDRESS, PGN_DM3)}
    assert wait_for(lambda: run.memory.previously_active() == [])
    tool.ca.send_request(0, PGN_DM2, 0x21)
    assert wait_for(lambda: len(tool.received(PGN_DM2)) >= 2)
    assert dm.decode_dm(tool.received(PGN_DM2)[-1]).dtcs == ()
    assert PGN_DM1 in {p for p, _s, _d in tool.got}
