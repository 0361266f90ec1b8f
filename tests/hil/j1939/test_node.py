"""hil.j1939's node against an independent J1939 stack: python-can-j1939 (PyPI
``can-j1939``, module ``j1939``) as a second ECU on a ``swinghil`` bus (its own bus object,
its own threads): it sees the address claim, requests data and gets them (single frame, BAM,
RTS/CTS with CTS windows), sends us TP messages, and wins or loses the contention as the
NAMEs say. The timeouts of the transport protocol run on a driven clock."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator

import can
import j1939
import pytest

from hil.can.routes import j1939_id
from hil.j1939.name import J1939Name
from hil.j1939.node import (
    NULL_ADDRESS,
    PGN_ACKNOWLEDGMENT,
    PGN_ADDRESS_CLAIMED,
    PGN_COMMANDED_ADDRESS,
    PGN_REQUEST,
    PGN_TP_CM,
    PGN_TP_DT,
    T3_S,
    CanLink,
    J1939Node,
    NodeConfig,
    Pdu,
)

PGN_SOFT = 65242  # Software Identification (J1939-71)
PGN_PROP = 0xEF00  # Proprietary A (PDU1): a destination-specific message to our node

OURS = J1939Name(identity_number=0x1234, manufacturer_code=0x7FF, function=0x81,
                 industry_group=3, arbitrary_address_capable=True)


def wait_for(cond, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


class Peer:
    """python-can-j1939's ECU on the bus, recording what it receives."""

    def __init__(self, channel: str, *, max_cmdt_packets: int = 1) -> None:
        self.ecu = j1939.ElectronicControlUnit(max_cmdt_packets=max_cmdt_packets)
        self.ecu.connect(interface="swinghil", channel=channel)
        self.got: list[tuple[int, int, int, bytes]] = []  # (pgn, source, dest, data)
        self.lock = threading.Lock()
        self.ecu.subscribe(self._rx)
        self.ca: j1939.ControllerApplication | None = None
        self.claims: list[tuple[int, bytes]] = []  # (source, NAME) of Address Claimed seen

    def _rx(self, priority, pgn, sa, timestamp, data) -> None:
        with self.lock:
            self.got.append((pgn, sa, -1, bytes(data)))

    def received(self, pgn: int, source: int | None = None) -> list[bytes]:
        if pgn == PGN_ADDRESS_CLAIMED:
            with self.lock:
                return [n for s, n in self.claims if source is None or s == source]
        with self.lock:
            return [d for p, s, _d, d in self.got
                    if p == pgn and (source is None or s == source)]

    def add_ca(self, name: j1939.Name, address: int) -> j1939.ControllerApplication:
        self.ca = SeeingCA(name, address, self)
        self.ecu.add_ca(controller_application=self.ca)
        self.ca.start()
        return self.ca

    def close(self) -> None:
        if self.ca is not None:
            self.ca.stop()
        self.ecu.disconnect()
        self.ecu.stop()


class SeeingCA(j1939.ControllerApplication):
    """The stack's controller application, noting each Address Claimed it parses (the stack
    hands claims to its CAs only, not to the ECU's subscribers)."""

    def __init__(self, name: j1939.Name, address: int, peer: Peer) -> None:
        super().__init__(name, address)
        self._peer = peer

    def _process_addressclaim(self, mid, data, timestamp):
        with self._peer.lock:
            self._peer.claims.append((mid.source_address, bytes(data)))
        super()._process_addressclaim(mid, data, timestamp)


@pytest.fixture
def channel() -> str:
    return f"j1939-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def node_bus(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="swinghil", channel=channel)
    yield bus
    bus.shutdown()


def make_node(bus: can.BusABC, name: J1939Name = OURS, address: int = 0x21, **kw) -> J1939Node:
    return J1939Node(NodeConfig(name, address, **kw), CanLink(bus))


def test_name_bits_are_those_of_an_independent_stack() -> None:
    fields = dict(identity_number=0x1ABCDE, manufacturer_code=0x5A5, ecu_instance=5,
                  function_instance=17, function=0x81, vehicle_system=0x55,
                  vehicle_system_instance=9, industry_group=3, arbitrary_address_capable=True)
    ours = J1939Name(**fields)
    theirs = j1939.Name(**{**fields, "arbitrary_address_capable": 1})
    assert ours.to_int() == theirs.value
    assert ours.to_bytes() == bytes(theirs.bytes)
    assert J1939Name.from_bytes(bytes(theirs.bytes)) == ours
    with pytest.raises(ValueError, match="function"):
        J1939Name(function=256)


def test_claim_is_seen_and_requests_are_answered(channel: str, node_bus: can.BusABC) -> None:
    peer = Peer(channel)
    node = make_node(node_bus)
    soft = b"1.2.3*" + b"a" * 64 + b"*arc-n*"  # 77 bytes: 11 TP packets
    requesters: list[int] = []
    node.provide(PGN_SOFT, lambda sa: (requesters.append(sa), soft)[1])
    addresses: list[tuple[int | None, str]] = []
    node.on_address(lambda a, s: addresses.append((a, s)))
    try:
        ca = peer.add_ca(j1939.Name(identity_number=7, arbitrary_address_capable=0), 0x30)
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        node.start()
        # Address Claimed from the preferred address, with our NAME, at once
        assert wait_for(lambda: peer.received(PGN_ADDRESS_CLAIMED, 0x21))
        assert peer.received(PGN_ADDRESS_CLAIMED, 0x21)[0] == OURS.to_bytes()
        assert node.address is None or node.state == "claimed"
        assert wait_for(lambda: node.state == "claimed")
        assert node.address == 0x21 and addresses[-1] == (0x21, "claimed")
        # a request to global: BAM to global
        ca.send_request(0, PGN_SOFT, 0xFF)
        assert wait_for(lambda: peer.received(PGN_SOFT, 0x21))
        assert peer.received(PGN_SOFT, 0x21) == [soft]
        # a request to our address: RTS/CTS to the requester, one packet per CTS
        ca.send_request(0, PGN_SOFT, 0x21)
        assert wait_for(lambda: len(peer.received(PGN_SOFT, 0x21)) == 2)
        assert peer.received(PGN_SOFT, 0x21)[1] == soft
        assert requesters == [0x30, 0x30]
        # a request for our claim, to global
        before = len(peer.received(PGN_ADDRESS_CLAIMED, 0x21))
        ca.send_request(0, PGN_ADDRESS_CLAIMED, 0xFF)
        assert wait_for(lambda: len(peer.received(PGN_ADDRESS_CLAIMED, 0x21)) > before)
        # an unsupported PGN: NACK to a request to us, nothing to a global one
        ca.send_request(0, 0xFEDB, 0xFF)
        ca.send_request(0, 0xFEDC, 0x21)
        assert wait_for(lambda: peer.received(PGN_ACKNOWLEDGMENT, 0x21))
        time.sleep(0.2)
        nacks = peer.received(PGN_ACKNOWLEDGMENT, 0x21)
        assert len(nacks) == 1 and nacks[0][0] == 1 and nacks[0][4] == 0x30
        assert int.from_bytes(nacks[0][5:8], "little") == 0xFEDC
        assert node.tp_aborts == 0 and node.send_errors == 0
    finally:
        node.close()
        peer.close()


def test_transport_messages_from_the_other_stack_are_reassembled(
        channel: str, node_bus: can.BusABC) -> None:
    peer = Peer(channel)
    node = make_node(node_bus, cts_window_packets=3)
    got: list[tuple[bytes, int, int]] = []
    node.on_pgn(PGN_PROP, lambda d, s, dst: got.append((d, s, dst)))
    node.on_pgn(0xFF50, lambda d, s, dst: got.append((d, s, dst)))
    try:
        node.start()
        assert wait_for(lambda: node.state == "claimed")
        ca = peer.add_ca(j1939.Name(identity_number=7), 0x30)
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        cmdt = bytes(range(40))  # RTS/CTS to us, in CTS windows of 3 packets
        ca.send_pgn(0, PGN_PROP >> 8, 0x21, 6, list(cmdt))
        assert wait_for(lambda: len(got) == 1)
        assert got[0] == (cmdt, 0x30, 0x21)
        bam = bytes(range(100, 130))  # BAM (a PDU2 PGN)
        ca.send_pgn(0, 0xFF, 0x50, 6, list(bam))
        assert wait_for(lambda: len(got) == 2)
        assert got[1] == (bam, 0x30, 0xFF)
    finally:
        node.close()
        peer.close()


@pytest.mark.parametrize("capable", [True, False])
def test_a_lower_name_takes_our_address(channel: str, node_bus: can.BusABC,
                                        capable: bool) -> None:
    peer = Peer(channel)
    ours = J1939Name(identity_number=0x1234, function=0x81, arbitrary_address_capable=capable)
    node = make_node(node_bus, ours, address_range=(0x80, 0x82))
    states: list[tuple[int | None, str]] = []
    node.on_address(lambda a, s: states.append((a, s)))
    try:
        node.start()
        assert wait_for(lambda: node.state == "claimed")
        ca = peer.add_ca(j1939.Name(identity_number=1), 0x21)  # a lower NAME
        if capable:
            assert wait_for(lambda: node.state == "claimed" and node.address == 0x80)
            assert peer.received(PGN_ADDRESS_CLAIMED, 0x80) == [ours.to_bytes()]
            assert (None, "claiming") in states
        else:
            assert wait_for(lambda: node.state == "cannot_claim")
            assert node.address is None
            assert wait_for(lambda: peer.received(PGN_ADDRESS_CLAIMED, NULL_ADDRESS))
            assert node.send_pgn(0xFF10, b"\0" * 8) is False
        assert ca.state == j1939.ControllerApplication.State.NORMAL and ca.device_address == 0x21
    finally:
        node.close()
        peer.close()


def test_a_higher_name_loses_to_us(channel: str, node_bus: can.BusABC) -> None:
    peer = Peer(channel)
    node = make_node(node_bus)
    try:
        node.start()
        assert wait_for(lambda: node.state == "claimed")
        ca = peer.add_ca(j1939.Name(identity_number=0x1FFFFF, manufacturer_code=0x7FF,
                                    function=0xFF, industry_group=7,
                                    arbitrary_address_capable=1), 0x21)
        # the other stack moves on (to its next address), we keep 0x21 and say so again
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        assert ca.device_address == 0x22
        assert peer.received(PGN_ADDRESS_CLAIMED, 0x21)  # our claim again
        assert node.state == "claimed" and node.address == 0x21
    finally:
        node.close()
        peer.close()


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_rts_cts_sender_aborts_after_t3_without_cts() -> None:
    a = can.Bus(interface="virtual", channel="t3", receive_own_messages=False)
    b = can.Bus(interface="virtual", channel="t3")
    clock = Clock()
    node = J1939Node(NodeConfig(OURS, 0x21), CanLink(a, reader=False), clock=clock)
    node.provide(PGN_SOFT, lambda sa: b"z" * 30)
    try:
        node.begin(0.0)
        clock.t = 0.3
        node.poll(clock.t)
        assert node.state == "claimed"
        b.send(can.Message(arbitration_id=j1939_id(PGN_REQUEST, 0x30, 0x21),
                           data=PGN_SOFT.to_bytes(3, "little"), is_extended_id=True))
        node.poll(clock.t)
        seen = []
        while (m := b.recv(0.0)) is not None:
            seen.append(m)
        rts = [m for m in seen if m.arbitration_id == j1939_id(PGN_TP_CM, 0x21, 0x30, 7)]
        assert len(rts) == 1 and rts[0].data[0] == 16  # RTS, no DT before a CTS
        clock.t += T3_S - 0.01
        node.poll(clock.t)
        assert b.recv(0.0) is None and node.tp_aborts == 0
        clock.t += 0.02
        node.poll(clock.t)
        abort = b.recv(0.0)
        assert abort is not None and abort.data[0] == 255 and abort.data[1] == 3  # timeout
        assert node.tp_aborts == 1
    finally:
        node.close()
        a.shutdown()
        b.shutdown()


class Manual:
    """A node on a virtual bus driven by hand on a fake clock, and the test's end of it."""

    def __init__(self, channel: str, **cfg: object) -> None:
        self.a = can.Bus(interface="virtual", channel=channel)
        self.b = can.Bus(interface="virtual", channel=channel)
        self.clock = Clock()
        self.got: list[tuple[bytes, int, int]] = []
        self.node = J1939Node(NodeConfig(OURS, 0x21, **cfg), CanLink(self.a, reader=False),
                              clock=self.clock)
        self.node.on_pgn(PGN_SOFT, lambda d, s, dst: self.got.append((d, s, dst)))
        self.node.begin(0.0)
        self.step(0.3)
        assert self.node.state == "claimed"
        self.frames()

    def step(self, dt: float) -> None:
        self.clock.t += dt
        self.node.poll(self.clock.t)

    def send(self, pgn: int, data: bytes, dst: int, src: int = 0x30) -> None:
        self.b.send(can.Message(arbitration_id=j1939_id(pgn, src, dst, 7), data=data,
                                is_extended_id=True))

    def frames(self) -> list[can.Message]:
        out = []
        while (m := self.b.recv(0.0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.node.close()
        self.a.shutdown()
        self.b.shutdown()


def _cm(ctrl: int, size: int, packets: int, extra: int = 0xFF) -> bytes:
    return bytes([ctrl, size & 0xFF, size >> 8, packets, extra]) + PGN_SOFT.to_bytes(3, "little")


def test_a_bam_missing_a_packet_is_dropped_after_t1() -> None:
    m = Manual("t1")
    try:
        m.send(PGN_TP_CM, _cm(32, 20, 3), 0xFF)  # BAM, 20 bytes, 3 packets
        m.step(0.01)
        m.send(PGN_TP_DT, bytes([1]) + bytes(7), 0xFF)
        m.step(0.01)
        m.step(0.74)  # T1 (750 ms) not yet over since the last packet
        m.send(PGN_TP_DT, bytes([2]) + bytes(7), 0xFF)
        m.step(0.01)
        m.step(0.76)  # now it is: packet 3 never came
        m.send(PGN_TP_DT, bytes([3]) + bytes(7), 0xFF)  # too late: no session any more
        m.step(0.01)
        assert m.got == [] and m.node.tp_aborts == 1
        assert m.frames() == []  # a BAM is never answered, not even with an abort
    finally:
        m.close()


def test_rts_cts_receiving_windows_and_the_t2_abort() -> None:
    m = Manual("t2", cts_window_packets=2)
    try:
        m.send(PGN_TP_CM, _cm(16, 20, 3), 0x21)  # RTS: 20 bytes in 3 packets
        m.step(0.01)
        cts = [f for f in m.frames() if f.data[0] == 17]
        assert len(cts) == 1 and list(cts[0].data[1:3]) == [2, 1]  # 2 packets from 1
        for seq in (1, 2):
            m.send(PGN_TP_DT, bytes([seq]) + bytes(range(seq * 7, seq * 7 + 7)), 0x21)
        m.step(0.01)
        cts = [f for f in m.frames() if f.data[0] == 17]
        assert len(cts) == 1 and list(cts[0].data[1:3]) == [1, 3]  # the next window
        m.step(1.24)
        assert m.node.tp_aborts == 0
        m.step(0.02)  # T2 (1250 ms) after the CTS without the packet: abort, reason 3
        aborts = [f for f in m.frames() if f.data[0] == 255]
        assert len(aborts) == 1 and aborts[0].data[1] == 3
        assert aborts[0].arbitration_id == j1939_id(PGN_TP_CM, 0x21, 0x30, 7)
        assert m.got == []
    finally:
        m.close()


def test_rts_cts_sending_holds_on_a_zero_cts_and_aborts_after_t4() -> None:
    m = Manual("t4")
    m.node.provide(0xFEDB, lambda sa: b"q" * 30)
    try:
        m.send(PGN_REQUEST, (0xFEDB).to_bytes(3, "little"), 0x21)
        m.step(0.01)
        assert [f.data[0] for f in m.frames()] == [16]  # RTS
        hold = bytes([17, 0, 1, 0xFF, 0xFF]) + (0xFEDB).to_bytes(3, "little")
        m.send(PGN_TP_CM, hold, 0x21)  # CTS with 0 packets: hold the connection
        m.step(0.01)
        m.step(1.04)
        assert m.frames() == [] and m.node.tp_aborts == 0  # still held (T4 = 1050 ms)
        m.step(0.02)
        aborts = m.frames()
        assert len(aborts) == 1 and aborts[0].data[0] == 255 and aborts[0].data[1] == 3
    finally:
        m.close()


def test_an_abort_from_the_receiver_ends_the_session() -> None:
    m = Manual("abort")
    m.node.provide(0xFEDB, lambda sa: b"q" * 30)
    try:
        m.send(PGN_REQUEST, (0xFEDB).to_bytes(3, "little"), 0x21)
        m.step(0.01)
        m.frames()
        m.send(PGN_TP_CM, bytes([255, 1, 0xFF, 0xFF, 0xFF]) + (0xFEDB).to_bytes(3, "little"),
               0x21)
        m.step(0.01)
        cts = bytes([17, 5, 1, 0xFF, 0xFF]) + (0xFEDB).to_bytes(3, "little")
        m.send(PGN_TP_CM, cts, 0x21)  # a CTS after the abort: no packets any more
        m.step(0.01)
        m.step(2.0)
        assert m.frames() == [] and m.node.tp_aborts == 1
    finally:
        m.close()


class FakeLink:
    """A link the test feeds by hand and that records every PDU sent, with the clock's time."""

    carries_tp = False

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.inbox: list[Pdu] = []
        self.sent: list[tuple[float, int, bytes, int, int]] = []  # (t, pgn, data, src, dst)

    def open(self, wake) -> None:
        pass

    def receive(self) -> list[Pdu]:
        out, self.inbox = self.inbox, []
        return out

    def send(self, pgn: int, data: bytes, source: int, destination: int,
             priority: int) -> None:
        self.sent.append((self.clock(), pgn, bytes(data), source, destination))

    def set_address(self, address: int | None) -> None:
        pass

    def close(self) -> None:
        pass


def _cannot_claim_node(name: J1939Name) -> tuple[J1939Node, FakeLink, Clock]:
    """A node that lost 0x21 to a lower NAME and cannot take another (not AAC)."""
    clock = Clock()
    link = FakeLink(clock)
    node = J1939Node(NodeConfig(name, 0x21), link, clock=clock)
    node.begin(0.0)
    link.inbox.append(Pdu(PGN_ADDRESS_CLAIMED, J1939Name(identity_number=1).to_bytes(), 0x21,
                          0xFF))
    node.poll(0.01)
    assert node.state == "cannot_claim"
    assert link.sent[-1][1:4] == (PGN_ADDRESS_CLAIMED, name.to_bytes(), NULL_ADDRESS)
    link.sent.clear()
    return node, link, clock


def _delay_of_answer(name: J1939Name, *, requests: int = 1) -> float:
    """When (after the Request) the node's Cannot Claim answering it goes out [s]."""
    node, link, clock = _cannot_claim_node(name)
    t0 = clock.t = 1.0
    for _ in range(requests):
        link.inbox.append(Pdu(PGN_REQUEST, PGN_ADDRESS_CLAIMED.to_bytes(3, "little"), 0x30,
                              0xFF))
    node.poll(clock.t)
    while not link.sent and clock.t < t0 + 0.2:
        clock.t = round(clock.t + 0.0003, 7)  # half a 0.6 ms step
        node.poll(clock.t)
    assert len(link.sent) == 1, link.sent  # one answer, also to two requests in a row
    t, pgn, data, src, dst = link.sent[0]
    assert (pgn, data, src, dst) == (PGN_ADDRESS_CLAIMED, name.to_bytes(), NULL_ADDRESS, 0xFF)
    assert node._next_deadline() >= clock.t  # nothing more due
    return t - t0


def test_cannot_claim_answers_a_request_after_a_pseudo_random_delay() -> None:
    names = [J1939Name(identity_number=i, function=0x81) for i in range(12)]
    delays = [_delay_of_answer(n) for n in names]
    for d in delays:  # J1939-81: 0..255 steps of 0.6 ms, at most 153 ms
        assert 0.0 <= d <= 0.153 + 1e-9
        assert abs(d / 0.6e-3 - round(d / 0.6e-3)) < 0.51  # on the 0.3 ms poll grid
    assert len({round(d, 4) for d in delays}) >= 8  # NAMEs wait differently: no collision
    assert max(delays) > 0.01  # not at once
    assert _delay_of_answer(names[3]) == delays[3]  # seeded by the NAME: the same again
    assert _delay_of_answer(names[5], requests=2) == delays[5]


def test_commanded_address_from_the_other_stack_moves_us(channel: str,
                                                         node_bus: can.BusABC) -> None:
    peer = Peer(channel)
    node = make_node(node_bus)
    try:
        node.start()
        assert wait_for(lambda: node.state == "claimed" and node.address == 0x21)
        ca = peer.add_ca(j1939.Name(identity_number=7), 0x30)
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        other = J1939Name(identity_number=0x999, function=0x81, arbitrary_address_capable=True)
        # Commanded Address (PGN 65240, PDU2: BAM) for another NAME: nothing changes
        ca.send_pgn(0, 0xFE, 0xD8, 6, list(other.to_bytes() + bytes([0x55])))
        time.sleep(0.8)  # a 9-byte BAM: 2 packets 50 ms apart
        assert node.address == 0x21 and node.commanded == 0
        ca.send_pgn(0, 0xFE, 0xD8, 6, list(OURS.to_bytes() + bytes([0x42])))
        assert wait_for(lambda: node.commanded == 1)
        assert wait_for(lambda: node.state == "claimed" and node.address == 0x42)
        assert peer.received(PGN_ADDRESS_CLAIMED, 0x42) == [OURS.to_bytes()]
        assert node.send_pgn(0xFF10, b"\0" * 8)
        assert wait_for(lambda: peer.received(0xFF10, 0x42))  # our frames from the new one
    finally:
        node.close()
        peer.close()


def _commanded(name: J1939Name, new: int) -> Pdu:
    return Pdu(PGN_COMMANDED_ADDRESS, name.to_bytes() + bytes([new]), 0x30, 0xFF)


@pytest.mark.parametrize(("capable", "configurable", "moves"), [
    (True, None, True), (False, None, False), (False, True, True), (True, False, False)])
def test_commanded_address_only_moves_a_command_configurable_node(
        capable: bool, configurable: bool | None, moves: bool) -> None:
    clock = Clock()
    link = FakeLink(clock)
    name = J1939Name(identity_number=0x77, function=0x81, arbitrary_address_capable=capable)
    node = J1939Node(NodeConfig(name, 0x21, command_configurable=configurable), link,
                     clock=clock)
    node.begin(0.0)
    node.poll(0.3)
    assert node.address == 0x21
    link.sent.clear()
    link.inbox.append(_commanded(name, 0x44))
    link.inbox.append(_commanded(name, NULL_ADDRESS))  # not a node address: ignored
    node.poll(0.31)
    if moves:
        assert [s[1:4] for s in link.sent] == [(PGN_ADDRESS_CLAIMED, name.to_bytes(), 0x44)]
        assert node.state == "claiming" and node.address is None
        node.poll(0.31 + 0.25)
        assert node.address == 0x44 and node.commanded == 1
    else:
        assert link.sent == [] and node.address == 0x21 and node.commanded == 0


def test_a_commanded_node_without_an_address_claims_the_commanded_one() -> None:
    name = J1939Name(identity_number=0x78, function=0x81)
    clock = Clock()
    link = FakeLink(clock)
    # not AAC, but configured command configurable: out of Cannot Claim to the new address
    node = J1939Node(NodeConfig(name, 0x21, command_configurable=True), link, clock=clock)
    node.begin(0.0)
    link.inbox.append(Pdu(PGN_ADDRESS_CLAIMED, J1939Name(identity_number=1).to_bytes(), 0x21,
                          0xFF))
    node.poll(0.01)
    assert node.state == "cannot_claim"
    link.inbox.append(Pdu(PGN_REQUEST, PGN_ADDRESS_CLAIMED.to_bytes(3, "little"), 0x30, 0xFF))
    node.poll(0.02)  # a delayed Cannot Claim is due...
    link.inbox.append(_commanded(name, 0x45))
    node.poll(0.03)  # ...but the command came first: no Cannot Claim any more
    node.poll(0.3)
    assert node.address == 0x45 and node.state == "claimed"
    assert not [s for s in link.sent if s[3] == NULL_ADDRESS and s[0] > 0.01]
