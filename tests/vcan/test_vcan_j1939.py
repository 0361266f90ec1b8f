"""The J1939 node over the kernel's J1939 stack on vcan0 (``modprobe can-j1939``; run in
tools/vcan-vm): the address claim goes out through a CAN_J1939 socket, and Requests for
Software Identification are answered with the kernel's transport protocol (RTS/CTS to the
requester, BAM to global) — received by python-can-j1939 on a raw socket (its own transport
protocol) and by a second kernel J1939 socket, two implementations that are not ours."""

from __future__ import annotations

import socket
import sys
import threading
import time
from collections.abc import Iterator

import can
import pytest

from hil.j1939.name import J1939Name
from hil.j1939.node import PGN_ADDRESS_CLAIMED, PGN_REQUEST, J1939Node, NodeConfig

pytestmark = pytest.mark.vcan

PGN_SOFT = 65242
SOFT = bytes([3]) + b"swing-hil 0.0*dbc-sha256 " + b"ab" * 32 + b"*params arc-n*"
OURS = J1939Name(identity_number=0x2222, function=129, industry_group=3,
                 arbitrary_address_capable=True)
TIMEOUT_S = 60.0  # a hang guard for the slow VM, not a timing check


def say(what: str) -> None:
    """Progress on stderr (run with -s: the slow VM's log shows how far a test got)."""
    print(f"[{time.monotonic():.1f}] {what}", file=sys.stderr, flush=True)


def wait_for(cond, timeout_s: float = TIMEOUT_S) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.02)
    return cond()


@pytest.fixture
def node(j1939_module: None, vcan_channel: str) -> Iterator[J1939Node]:
    from hil.j1939.kernel import KernelLink, kernel_j1939_available

    assert kernel_j1939_available()  # what the service checks before it takes this link
    link = KernelLink(vcan_channel, OURS)
    n = J1939Node(NodeConfig(OURS, 0x21), link)
    n.provide(PGN_SOFT, lambda _sa: SOFT)
    yield n
    n.close()


def test_claim_and_requests_through_the_kernel(node: J1939Node, vcan_channel: str) -> None:
    import j1939

    raw = can.Bus(interface="socketcan", channel=vcan_channel)
    ecu = j1939.ElectronicControlUnit(max_cmdt_packets=4)
    ecu.connect(interface="socketcan", channel=vcan_channel)
    got: list[tuple[int, int, bytes]] = []
    lock = threading.Lock()

    def on_message(priority, pgn, sa, timestamp, data) -> None:
        with lock:
            got.append((pgn, sa, bytes(data)))

    ecu.subscribe(on_message)
    ca = j1939.ControllerApplication(j1939.Name(identity_number=7), 0x30)
    ecu.add_ca(controller_application=ca)
    ca.start()
    kernel_peer = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
    say("python-can-j1939 connected")
    try:
        node.start()
        say("node started")
        # Address Claimed from 0x21 with our NAME, as the raw bus sees it
        claim = None
        end = time.monotonic() + TIMEOUT_S
        while claim is None and time.monotonic() < end:
            m = raw.recv(1.0)
            if m is not None and m.arbitration_id & 0x3FFFFFF == PGN_ADDRESS_CLAIMED << 8 | 0xFF21:
                claim = m
        assert claim is not None and bytes(claim.data) == OURS.to_bytes()
        say("claim seen")
        assert wait_for(lambda: node.state == "claimed" and node.address == 0x21)
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        say("both claimed")
        # python-can-j1939 asks us (RTS/CTS by the kernel) and everyone (BAM by the kernel)
        ca.send_request(0, PGN_SOFT, 0x21)
        assert wait_for(lambda: any(p == PGN_SOFT and s == 0x21 for p, s, _ in got))
        ca.send_request(0, PGN_SOFT, 0xFF)
        assert wait_for(lambda: sum(p == PGN_SOFT and s == 0x21 for p, s, _ in got) == 2)
        with lock:
            answers = [d for p, s, d in got if p == PGN_SOFT and s == 0x21]
        assert answers == [SOFT, SOFT]
        say("SOFT by RTS/CTS and BAM to python-can-j1939")
        # a second kernel J1939 socket asks too and gets the reassembled message
        peer_name = J1939Name(identity_number=0x3333, function=130)
        kernel_peer.bind((vcan_channel, peer_name.to_int(), socket.J1939_NO_PGN, 0x40))
        kernel_peer.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        kernel_peer.sendto(peer_name.to_bytes(),
                           (vcan_channel, socket.J1939_NO_NAME, PGN_ADDRESS_CLAIMED, 0xFF))
        time.sleep(0.5)  # its claim stands after 250 ms (the kernel holds sends till then)
        kernel_peer.settimeout(TIMEOUT_S)
        kernel_peer.sendto(PGN_SOFT.to_bytes(3, "little"),
                           (vcan_channel, socket.J1939_NO_NAME, PGN_REQUEST, 0x21))
        while True:
            data, addr = kernel_peer.recvfrom(2048)
            if addr[2] == PGN_SOFT:
                break
        assert data == SOFT and addr[3] == 0x21
        say("SOFT to a kernel socket")
        assert node.send_errors == 0
    finally:
        kernel_peer.close()
        ca.stop()
        ecu.disconnect()
        ecu.stop()
        raw.shutdown()


def test_both_sides_claim_through_the_kernel(j1939_module: None, vcan_channel: str) -> None:
    """The plant's and a controller's node, each on its own kernel J1939 socket: both claim,
    the controller hears the plant answer a Request for Address Claimed, and a lower NAME
    claiming 0x11 (a raw frame) moves the plant to 0x80, from where the kernel then sends
    its frames."""
    from hil.emulator.j1939 import PLANT_NAME
    from hil.j1939.kernel import KernelLink

    ctrl_name = J1939Name(identity_number=0x4444, function=129, industry_group=3,
                          arbitrary_address_capable=True)
    plant = J1939Node(NodeConfig(PLANT_NAME, 0x11), KernelLink(vcan_channel, PLANT_NAME))
    ctrl = J1939Node(NodeConfig(ctrl_name, 0x22), KernelLink(vcan_channel, ctrl_name))
    claims: list[tuple[int, bytes]] = []
    ctrl.on_pgn(PGN_ADDRESS_CLAIMED, lambda d, s, _dst: claims.append((s, bytes(d))))
    raw = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        plant.start()
        ctrl.start()
        assert wait_for(lambda: plant.state == "claimed" and ctrl.state == "claimed")
        say("plant and controller claimed")
        assert ctrl.send_pgn(PGN_REQUEST, PGN_ADDRESS_CLAIMED.to_bytes(3, "little"))
        assert wait_for(lambda: (0x11, PLANT_NAME.to_bytes()) in claims)
        raw.send(can.Message(arbitration_id=0x18EEFF11, is_extended_id=True,
                             data=J1939Name(identity_number=1).to_bytes()))
        assert wait_for(lambda: plant.state == "claimed" and plant.address == 0x80)
        say("the plant moved to 0x80")
        while raw.recv(0.0) is not None:
            pass
        assert plant.send_pgn(0xFF50, bytes(range(8)))
        sent = None
        end = time.monotonic() + TIMEOUT_S
        while sent is None and time.monotonic() < end:
            m = raw.recv(1.0)
            if m is not None and (m.arbitration_id >> 8) & 0x3FFFF == 0xFF50:
                sent = m
        assert sent is not None and sent.arbitration_id & 0xFF == 0x80
        assert plant.send_errors == 0 and ctrl.send_errors == 0
    finally:
        plant.close()
        ctrl.close()
        raw.shutdown()
