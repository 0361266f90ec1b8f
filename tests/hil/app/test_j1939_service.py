"""The controller service as a J1939 node (hil/app/j1939.py), in process on a virtual bus,
ticked by hand on virtual time while the node's thread runs: no application frame before the
claim holds, all frames re-addressed after a lost contention, Cannot Claim -> SAFE with the
reason in the status and an event, the plant followed to its new address, and a spoofed
sensor frame from a foreign source address that changes nothing in the control law."""

from __future__ import annotations

import dataclasses
import itertools
import time

import can
import pytest

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service
from hil.app.j1939 import PGN_ECU_ID, PGN_SOFTWARE_ID, j1939_sidecar, name_of, node_of
from hil.can.codec import Codec
from hil.can.routes import j1939_id, pgn_of, source_of
from hil.j1939.name import J1939Name
from hil.j1939.node import NULL_ADDRESS, PGN_ADDRESS_CLAIMED
from hil.service.config import ConfigError, ServiceConfig
from hil.service.service import State

PARAMS = load_controller_params()
DT = PARAMS.dt_s
SENSORS = {
    "SWING_STATE": {"omega": 0.01, "theta": 0.0},
    "MOTOR_PRESSURES": {"p1": 40.0, "p2": 30.0, "Ps": 255.0},
    "LINK_ANGLES": {"q1": 0.5, "q2": 2.0, "q3": 1.5},
}
_channels = itertools.count()


def wait_for(cond, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.005)
    return cond()


class Rig:
    """A built service with the J1939 sidecar on a virtual bus; the test plays the plant
    (and other nodes) and watches what the service sends."""

    def __init__(self, node: bool = True, **j1939: object) -> None:
        channel = f"j1939-svc-{next(_channels)}"
        cfg = dataclasses.replace(ServiceConfig(hold_time_s=0.05), j1939_enabled=node,
                                  **j1939)  # type: ignore[arg-type]
        self.events: list[tuple[str, dict]] = []
        sidecars = (j1939_sidecar(cfg, "excavator-7", "arc-n"),) if node else ()
        self.running = build_service(
            ServiceSetup(params=PARAMS, config=cfg, lockstep=True, sidecars=sidecars),
            can.Bus(interface="virtual", channel=channel),
            on_event=[lambda k, f: self.events.append((k, f))])
        self.svc = self.running.service
        self.tx = can.Bus(interface="virtual", channel=channel)
        self.mon = can.Bus(interface="virtual", channel=channel)
        self.plant = Codec()
        self.decoder = Codec()
        self.seen: list[can.Message] = []
        self.k = 0
        self.running.start()

    def send_inputs(self, extra: list[can.Message] = ()) -> None:
        if self.k % 4 == 0:
            self.tx.send(self.plant.encode("OPERATOR_CMD", {"omega_input": 0.0, "enable": 1}))
        for name, v in SENSORS.items():
            self.tx.send(self.plant.encode(name, v))
            for m in extra:
                if pgn_of(m.arbitration_id) == pgn_of(self.plant.frame_id(name)):
                    self.tx.send(m)

    def tick(self, extra: list[can.Message] = ()) -> None:
        self.send_inputs(extra)
        clock = self.running.clock
        rec = self.svc.tick(clock.now())
        self.svc._finish_tick(rec, 0.0)
        clock.advance(DT)  # type: ignore[attr-defined]
        self.k += 1

    def ticks_until(self, cond, timeout_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.tick()
            if cond():
                return True
            time.sleep(0.002)
        return cond()

    def frames(self) -> list[can.Message]:
        while (m := self.mon.recv(0.0)) is not None:
            self.seen.append(m)
        return self.seen

    def sent(self, name: str) -> list[can.Message]:
        pgn = pgn_of(self.decoder.frame_id(name))
        return [m for m in self.frames() if pgn_of(m.arbitration_id) == pgn]

    def claim(self, source: int, name: J1939Name) -> None:
        self.tx.send(can.Message(arbitration_id=j1939_id(PGN_ADDRESS_CLAIMED, source),
                                 is_extended_id=True, data=name.to_bytes()))

    def close(self) -> None:
        self.running.close()
        self.tx.shutdown()
        self.mon.shutdown()


@pytest.fixture
def rig():
    made: list[Rig] = []

    def make(**kw: object) -> Rig:
        made.append(Rig(**kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_no_application_frame_before_the_claim_holds(rig) -> None:
    r = rig()
    node = node_of(r.svc)
    assert node is not None
    for _ in range(5):  # inputs fine, but the claim has not held yet (250 ms)
        r.tick()
    assert node.state == "claiming"
    assert r.sent("VALVE_CMD") == [] and r.sent("CTRL_STATUS") == []
    assert r.svc.state is State.INIT and "J1939: claiming address 0x21" in r.svc.reason
    claims = [m for m in r.frames() if pgn_of(m.arbitration_id) == PGN_ADDRESS_CLAIMED]
    assert claims and source_of(claims[0].arbitration_id) == 0x21
    assert bytes(claims[0].data) == name_of(r.svc.config, "excavator-7").to_bytes()
    assert r.ticks_until(lambda: r.sent("VALVE_CMD"))
    assert node.state == "claimed" and r.svc.tx_hold is None
    first = r.sent("VALVE_CMD")[0]
    assert source_of(first.arbitration_id) == 0x21
    assert r.ticks_until(lambda: r.svc.state is State.ACTIVE)
    # the node asked who is on the bus (a Request for Address Claimed, to global)
    reqs = [m for m in r.frames() if pgn_of(m.arbitration_id) == 0xEA00]
    assert any(bytes(m.data[:3]) == PGN_ADDRESS_CLAIMED.to_bytes(3, "little") for m in reqs)
    assert any(k == "j1939" and f["state"] == "claimed" for k, f in r.events)


def test_a_lost_contention_readdresses_every_frame(rig) -> None:
    r = rig()
    assert r.ticks_until(lambda: r.svc.state is State.ACTIVE)
    r.claim(0x21, J1939Name(identity_number=1))  # a lower NAME takes 0x21
    assert r.ticks_until(lambda: node_of(r.svc).address == 0x80)
    before = len(r.frames())
    assert r.ticks_until(lambda: len(r.sent("CTRL_STATUS")) and any(
        source_of(m.arbitration_id) == 0x80 for m in r.sent("CTRL_STATUS")))
    r.ticks_until(lambda: False, timeout_s=0.1)
    later = r.frames()[before:]
    own = [m for m in later if pgn_of(m.arbitration_id) in
           {pgn_of(r.decoder.frame_id(n)) for n in ("VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH")}]
    assert own and {source_of(m.arbitration_id) for m in own} == {0x80}
    assert r.svc.health.j1939_address == 0x80 and not r.svc.health.addr_lost
    assert r.svc.safe_episodes == 1  # SAFE while it had no address, then recovering


def test_cannot_claim_stays_safe_and_says_why(rig) -> None:
    r = rig(j1939_arbitrary_address_capable=False)
    assert r.ticks_until(lambda: r.svc.state is State.ACTIVE)
    r.claim(0x21, J1939Name(identity_number=1))
    assert r.ticks_until(lambda: node_of(r.svc).state == "cannot_claim")
    n_valve = len(r.sent("VALVE_CMD"))
    for _ in range(20):
        r.tick()
    assert r.svc.state is State.SAFE and "cannot claim" in r.svc.reason
    assert len(r.sent("VALVE_CMD")) == n_valve  # no application frame any more
    assert r.svc.held["VALVE_CMD"] >= 20
    assert r.svc.health.addr_lost and r.svc.health.j1939_address == NULL_ADDRESS
    nulls = [m for m in r.frames() if m.arbitration_id == j1939_id(PGN_ADDRESS_CLAIMED,
                                                                    NULL_ADDRESS)]
    assert nulls  # Cannot Claim, from the null address
    assert any(k == "j1939" and f["state"] == "cannot_claim" for k, f in r.events)


def test_the_plant_is_followed_to_its_new_address(rig) -> None:
    r = rig()
    plant = J1939Name(identity_number=0x11, function=0x80)
    r.claim(0x11, plant)
    assert r.ticks_until(lambda: r.svc.state is State.ACTIVE)
    sidecar = r.running.sidecars[0]
    assert r.ticks_until(lambda: sidecar.plant_name == plant.to_int())  # learnt at 0x11
    r.claim(0x85, plant)
    assert r.ticks_until(lambda: r.svc.codec.trusted_source("SWING_STATE") == 0x85)
    r.plant.sender.set_source(list(SENSORS), 0x85)  # the plant sends from there now
    fresh = r.svc.inputs.sets
    for _ in range(5):
        r.tick()
    assert r.svc.inputs.sets > fresh and r.svc.state is State.ACTIVE
    old = can.Message(arbitration_id=(r.plant.frame_id("SWING_STATE") & ~0xFF) | 0x11,
                      is_extended_id=True, data=bytes(6))
    rejected = r.svc.codec.source_rejects
    r.tick([old])
    assert r.svc.codec.source_rejects == rejected + 1
    # the node copies the count into the health record (CTRL_HEALTH rej_source, telemetry)
    assert wait_for(lambda: r.svc.health.rej_source == rejected + 1)
    assert r.svc.state is State.ACTIVE


def _spoofed_run(spoof: bool) -> tuple[list, list, int]:
    """A run of 60 ticks (no J1939 node: the same ticks in both runs; the trusted address is
    the DBC's); with ``spoof``, a SWING_STATE from 0x99 after every genuine one (a plausible
    omega, its own counter and a valid CRC: only the source address is wrong)."""
    r = Rig(node=False)
    fake = Codec()
    fake.sender.set_source(["SWING_STATE"], 0x99)
    try:
        assert r.ticks_until(lambda: r.svc.state is State.ACTIVE)
        seen, cmds = [], []
        for _ in range(60):
            extra = [fake.encode("SWING_STATE", {"omega": -0.8, "theta": 1.0})] if spoof else []
            r.tick(extra)
            f = r.svc.inputs.latest["SWING_STATE"]
            seen.append((f.values["omega"], f.counter))
            c = r.svc.last_command
            cmds.append(None if c is None else (c.i_a_mA, c.i_b_mA))
        return seen, cmds, r.svc.codec.source_rejects
    finally:
        r.close()


def test_a_spoofed_sensor_frame_changes_nothing_and_is_counted() -> None:
    clean_inputs, clean_cmds, clean_rej = _spoofed_run(False)
    spoof_inputs, spoof_cmds, spoof_rej = _spoofed_run(True)
    assert clean_rej == 0 and spoof_rej == 60
    assert spoof_inputs == clean_inputs
    assert spoof_cmds == clean_cmds and any(c is not None for c in spoof_cmds)


def test_identification_payloads() -> None:
    r = Rig()
    try:
        node = node_of(r.svc)
        soft = node._providers[PGN_SOFTWARE_ID](0x30)
        ecu = node._providers[PGN_ECU_ID](0x30)
        fields = soft[1:].split(b"*")
        assert soft[0] == 3 and fields[-1] == b"" and len(fields) == 4
        assert fields[0].startswith(b"swing-hil ") and fields[2] == b"params arc-n"
        import hashlib

        digest = hashlib.sha256(r.svc.codec.path.read_bytes()).hexdigest().encode()
        assert fields[1] == b"dbc-sha256 " + digest
        assert ecu.split(b"*")[1] == b"excavator-7" and ecu.endswith(b"*")
    finally:
        r.close()


def test_a_wrong_address_range_is_one_line() -> None:
    cfg = ServiceConfig(j1939_enabled=True, j1939_address_min=200, j1939_address_max=150)
    with pytest.raises(ConfigError, match=r"\[j1939\]: address_min 200 is above address_max"):
        j1939_sidecar(cfg, "m", "arc-n")
