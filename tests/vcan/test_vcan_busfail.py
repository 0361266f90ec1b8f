"""A bus that fails, on a real SocketCAN vcan0 (the qemu VM of tools/vcan-vm): the controller
service in this process on python-can's ``socketcan`` bus, its inputs sent by a second
socket, the faults made by the kernel.

* Error frames written to vcan0 by a raw ``AF_CAN`` socket of the standard library (not
  python-can): vcan passes them to every reader whose error mask is set (python-can sets
  ``CAN_RAW_ERR_FILTER`` to all classes), so the service counts them by class and follows the
  state they report: warning -> passive -> bus-off -> SAFE -> restarted -> ACTIVE after the
  hold time (docs/faults.md, "Bus failures"). A reader with the error mask cleared
  (``ignore_rx_error_frames``) gets none: the kernel filters them.
* ``ip link set vcan0 down``: the service's sends fail with ENETDOWN (its receive once), the
  netlink reading of the interface says down: bus-off, SAFE, never a raise out of the tick;
  ``up`` again: the fault policy's recovery.

A full transmit queue (ENOBUFS from the kernel's qdisc: ``pfifo limit 0`` on vcan0) is
tests/vcan/test_vcan_txqueue.py; with a fake bus, tests/hil/service/test_bus_failure.py.

One module, no extra processes (Python is ~40x slower in the VM): the service ticks in
virtual time, one tick per sensor set, as in lockstep.
"""

from __future__ import annotations

import socket
import struct
import subprocess
from collections.abc import Callable, Iterator

import can
import pytest

from controller.params import load_controller_params
from hil.can import frames
from hil.can.bus import id_filters
from hil.can.codec import Codec
from hil.can.linkstate import read_netlink
from hil.rt.clock import VirtualClock
from hil.service.config import ServiceConfig
from hil.service.health import BusState
from hil.service.linkpoll import LinkPoller
from hil.service.service import ControllerService, State
from tests.hil.service.test_service import PARAMS, FixedController, input_frames

pytestmark = pytest.mark.vcan

#: linux/can.h, linux/can/error.h (written out: the test's own reference, not the module's)
CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, CAN_ERR_CNT = 0x004, 0x040, 0x100, 0x200
CAN_ERR_PROT, CAN_ERR_ACK, CAN_ERR_BUSERROR = 0x008, 0x020, 0x080
CRTL_TX_WARNING, CRTL_TX_PASSIVE = 0x08, 0x20
CAN_FRAME = struct.Struct("=IB3x8s")  #: struct can_frame
SET_TIMEOUT_S = 10.0  #: a hang guard for the slow VM, not a timing check
DT = load_controller_params().dt_s


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", "set", *args], check=True, timeout=30)


class RawErrorWriter:
    """Error frames written to the interface by a raw CAN socket (the standard library)."""

    def __init__(self, channel: str) -> None:
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.bind((channel,))

    def write(self, class_bits: int, crtl: int = 0, tec: int = 0, rec: int = 0) -> None:
        data = bytes([0, crtl, 0, 0, 0, 0, tec, rec])
        self.sock.send(CAN_FRAME.pack(CAN_ERR_FLAG | class_bits, 8, data))

    def close(self) -> None:
        self.sock.close()


class VcanRig:
    """The service on vcan0 (kernel filters on its inputs), a sender of its inputs and a
    monitor of its output, all python-can socketcan buses."""

    def __init__(self, channel: str, socketcan_bus: Callable[..., can.BusABC]) -> None:
        self.codec_svc, self.codec_tx, self.codec_mon = Codec(), Codec(), Codec()
        ids = [self.codec_svc.frame_id(n) for n in frames.INPUTS]
        self.bus_svc = socketcan_bus(can_filters=id_filters(ids))
        self.bus_tx = socketcan_bus()
        self.bus_mon = socketcan_bus(can_filters=id_filters([self.codec_mon.frame_id(
            "CTRL_HEALTH")]))
        self.clock = VirtualClock()
        self.svc = ControllerService(self.bus_svc, self.codec_svc, FixedController(),
                                     self.clock, PARAMS, config=ServiceConfig(hold_time_s=0.1))
        self.poller = LinkPoller(self.svc, channel)
        self.k = 0

    def send_inputs(self) -> bool:
        """One sensor set (and OPERATOR_CMD every 4th); False when the interface refused."""
        msgs = input_frames(self.codec_tx, self.k)
        try:
            for m in msgs:
                self.bus_tx.send(m)
        except can.CanOperationError:
            return False
        return True

    def tick(self) -> None:
        """Inputs, wait until the service's socket has the set (the VM is slow), one tick."""
        if self.send_inputs():
            self.svc.inputs.wait_for_set(self.bus_svc, SET_TIMEOUT_S)
        self.svc.tick(self.clock.now())  # never raises, whatever the interface does
        self.clock.advance(DT)
        self.k += 1

    def health_frames(self) -> list[dict]:
        out = []
        while True:
            try:
                msg = self.bus_mon.recv(0.05)
            except can.CanOperationError:  # ENETDOWN once after the interface went down
                continue
            if msg is None:
                break
            f = self.codec_mon.decode(msg, 0.0)
            if f is not None and f.name == "CTRL_HEALTH":
                out.append(f.values)
        return out


@pytest.fixture(scope="module")
def channel() -> Iterator[str]:
    yield "vcan0"
    _ip("vcan0", "up")  # whatever a failed test left, the next module finds it up


def test_error_frames_written_to_vcan_drive_the_state_and_the_fault_policy(
        channel: str, socketcan_bus: Callable[..., can.BusABC]) -> None:
    rig = VcanRig(channel, socketcan_bus)
    deaf = socketcan_bus(ignore_rx_error_frames=True)  # error mask 0: the kernel drops them
    writer = RawErrorWriter(channel)
    try:
        for _ in range(3):
            rig.tick()
        assert rig.svc.state is State.ACTIVE
        for bits in (CAN_ERR_PROT, CAN_ERR_ACK, CAN_ERR_BUSERROR):
            writer.write(bits)
        writer.write(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CRTL_TX_WARNING, tec=100, rec=1)
        rig.tick()
        h = rig.svc.health
        assert h.error_classes["protocol"] == h.error_classes["no_ack"] == 1
        assert h.error_classes["bus_error"] == 1 and h.error_frames == 4
        assert h.bus_state is BusState.ERROR_WARNING and h.tx_err == 100
        assert rig.codec_svc.rejects["<unknown>"]["unknown_id"] == 0
        writer.write(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CRTL_TX_PASSIVE, tec=140, rec=1)
        rig.tick()
        assert h.bus_state is BusState.ERROR_PASSIVE and rig.svc.state is State.ACTIVE
        writer.write(CAN_ERR_BUSOFF)
        rig.tick()
        assert rig.svc.state is State.SAFE and "CAN bus-off" in rig.svc.reason
        health = rig.health_frames()
        assert health and health[-1]["bus_state"] == 3 and health[-1]["flt_bus_off"] == 1
        assert health[-1]["err_frames"] == 6
        writer.write(CAN_ERR_RESTARTED)
        n = 0
        while rig.svc.state is not State.ACTIVE:
            rig.tick()
            n += 1
            assert n < 100
        assert n >= round(0.1 / DT) and h.bus_state is BusState.ERROR_ACTIVE
        while (msg := deaf.recv(0.0)) is not None:
            assert not msg.is_error_frame  # the kernel filtered them for this reader
    finally:
        writer.close()
        rig.svc.close()


def test_interface_down_and_up_is_bus_off_safe_and_recovery(
        channel: str, socketcan_bus: Callable[..., can.BusABC]) -> None:
    rig = VcanRig(channel, socketcan_bus)
    try:
        for _ in range(3):
            rig.tick()
        assert rig.svc.state is State.ACTIVE
        assert rig.poller.poll_once()[3] is False
        _ip(channel, "down")
        link = read_netlink(channel)
        assert link is not None and not link.up and link.kind == "vcan"
        assert rig.poller.poll_once()[3] is True
        for _ in range(3):
            rig.tick()  # sends: ENETDOWN; the drain's receive: ENETDOWN once; no raise
        assert rig.svc.state is State.SAFE and "CAN interface down" in rig.svc.reason
        assert rig.svc.health.bus_state is BusState.BUS_OFF and rig.svc.send_errors > 0
        _ip(channel, "up")
        assert rig.poller.poll_once()[3] is False
        n = 0
        while rig.svc.state is not State.ACTIVE:
            rig.tick()
            n += 1
            assert n < 100
        assert n >= round(0.1 / DT)  # the hold time of fresh inputs, from the interface up
        assert rig.svc.health.bus_state is BusState.ERROR_ACTIVE
        assert rig.svc.health.bus_off_episodes == 1
        assert rig.health_frames()[-1]["flt_bus_off"] == 0
    finally:
        _ip(channel, "up")
        rig.svc.close()
