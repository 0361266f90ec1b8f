"""hil.can.timestamps in-process: the receive stamp's source from the control messages (a
synthetic ``SCM_TIMESTAMPING`` with the hardware stamp set, as a CAN driver that stamps
fills it; the kernel's software stamp; none), the kernel's own software stamp through a real
socket (an AF_UNIX datagram pair: the same ``SO_TIMESTAMPING`` / ``SO_TIMESTAMPNS`` control
messages a raw CAN socket gets), and sends that return at once on a full socket instead of
blocking. The kernel's CAN sockets themselves are in tests/vcan/test_vcan_timestamps.py."""

from __future__ import annotations

import errno
import socket
import struct
import threading
import time
from collections.abc import Iterator

import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame

from hil.can.timestamps import (
    HARDWARE,
    KERNEL_SOFTWARE,
    SOF_RX_FLAGS,
    USER_SPACE,
    StampedSocketcanBus,
    capture,
    interface_stamping,
    stamp_of,
)
from hil.service.health import tx_error_kind

# asm-generic/socket.h, linux/net_tstamp.h, written out (the test's own reference)
SCM_TIMESTAMPNS, SCM_TIMESTAMPING = 35, 37
SOF_TIMESTAMPING_RX_HARDWARE, SOF_TIMESTAMPING_RAW_HARDWARE = 1 << 2, 1 << 6
SOF_TIMESTAMPING_RX_SOFTWARE, SOF_TIMESTAMPING_SOFTWARE = 1 << 3, 1 << 4


def scm_timestamping(sw: tuple[int, int], hw: tuple[int, int]) -> bytes:
    """struct scm_timestamping { struct timespec ts[3]; }: software, legacy, raw hardware."""
    return struct.pack("@llllll", *sw, 0, 0, *hw)


def test_the_socket_asks_for_hardware_and_software_receive_stamps() -> None:
    assert SOF_RX_FLAGS == (SOF_TIMESTAMPING_RX_HARDWARE | SOF_TIMESTAMPING_RAW_HARDWARE
                            | SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE)


def test_a_hardware_stamp_wins_then_the_kernel_software_stamp_then_user_space() -> None:
    ns = struct.pack("@ll", 1_700_000_000, 250_000_000)
    both = [(socket.SOL_SOCKET, SCM_TIMESTAMPNS, ns),
            (socket.SOL_SOCKET, SCM_TIMESTAMPING,
             scm_timestamping((1_700_000_000, 250_000_000), (1_700_000_000, 249_000_123)))]
    t, source = stamp_of(both)
    assert source == HARDWARE and t == pytest.approx(1_700_000_000.249000123, abs=1e-7)
    no_hw = [(socket.SOL_SOCKET, SCM_TIMESTAMPING,
              scm_timestamping((1_700_000_001, 5), (0, 0)))]
    assert stamp_of(no_hw) == (pytest.approx(1_700_000_001.000000005), KERNEL_SOFTWARE)
    assert stamp_of([(socket.SOL_SOCKET, SCM_TIMESTAMPNS, ns)]) == (
        pytest.approx(1_700_000_000.25), KERNEL_SOFTWARE)
    before = time.time()
    t, source = stamp_of([(socket.SOL_IP, SCM_TIMESTAMPING, scm_timestamping((1, 0), (2, 0))),
                          (socket.SOL_SOCKET, SCM_TIMESTAMPING, b"short")])
    assert source == USER_SPACE and before <= t <= time.time()


class FakeCanSocket:
    """A raw CAN socket's recvmsg: one frame with the given control messages."""

    def __init__(self, frame: bytes, ancdata: list[tuple[int, int, bytes]]) -> None:
        self.frame, self.ancdata = frame, ancdata

    def recvmsg(self, bufsize: int, ancbufsize: int) -> tuple[bytes, list, int, tuple]:
        assert ancbufsize >= socket.CMSG_SPACE(16) + socket.CMSG_SPACE(48)
        return self.frame, self.ancdata, 0, ("can7",)


def test_a_frame_with_a_hardware_stamp_carries_it() -> None:
    sent = can.Message(arbitration_id=0x18FF1011, is_extended_id=True, data=b"\x01\x02\x03")
    anc = [(socket.SOL_SOCKET, SCM_TIMESTAMPNS, struct.pack("@ll", 1_700_000_000, 300)),
           (socket.SOL_SOCKET, SCM_TIMESTAMPING,
            scm_timestamping((1_700_000_000, 300), (1_699_999_999, 999_999_000)))]
    msg, source = capture(FakeCanSocket(build_can_frame(sent), anc))
    assert source == HARDWARE and msg.timestamp == pytest.approx(1_699_999_999.999999)
    assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data), msg.channel) == (
        0x18FF1011, True, b"\x01\x02\x03", "can7")
    assert not msg.is_error_frame and msg.is_rx


def stamped_bus_on(sock: socket.socket) -> StampedSocketcanBus:
    """A StampedSocketcanBus whose socket is ``sock`` (an AF_UNIX stand-in for AF_CAN)."""
    bus = object.__new__(StampedSocketcanBus)
    bus.socket = sock
    bus.channel = "vcanX"
    bus._is_filtered = False
    bus.stamp_counts = dict.fromkeys((HARDWARE, KERNEL_SOFTWARE, USER_SPACE), 0)
    bus.stamp_source = ""
    return bus


@pytest.fixture
def pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    yield a, b
    a.close()
    b.close()


def test_the_kernel_software_stamp_is_the_kernels_not_the_read_time(pair) -> None:
    tx, rx = pair
    rx.setsockopt(socket.SOL_SOCKET, SCM_TIMESTAMPNS, 1)  # SO_TIMESTAMPNS, as python-can sets it
    rx.setsockopt(socket.SOL_SOCKET, SCM_TIMESTAMPING, SOF_RX_FLAGS)  # SO_TIMESTAMPING
    bus = stamped_bus_on(rx)
    stamps = []
    for k in range(3):
        t_send = time.time()
        tx.send(build_can_frame(can.Message(arbitration_id=0x100 + k, data=b"\0")))
        time.sleep(0.05)  # the read comes well after the kernel queued the frame
        t_read = time.time()
        msg, _ = bus._recv_internal(1.0)
        assert msg is not None and msg.arbitration_id == 0x100 + k
        assert t_send - 1e-3 <= msg.timestamp < t_read - 0.03  # queued, not read, time
        stamps.append(msg.timestamp)
    assert stamps == sorted(stamps)
    assert bus.stamp_source == KERNEL_SOFTWARE and bus.stamp_counts[KERNEL_SOFTWARE] == 3


def test_no_stamp_from_the_kernel_is_the_user_space_read_time(pair) -> None:
    tx, rx = pair
    bus = stamped_bus_on(rx)
    tx.send(build_can_frame(can.Message(arbitration_id=0x123, data=b"\0")))
    before = time.time()
    msg, _ = bus._recv_internal(1.0)
    assert msg is not None and before <= msg.timestamp <= time.time()
    assert bus.stamp_source == USER_SPACE and bus.stamp_counts == {
        HARDWARE: 0, KERNEL_SOFTWARE: 0, USER_SPACE: 1}
    assert bus._recv_internal(0.0) == (None, False)


def test_a_send_on_a_full_socket_raises_at_once_and_is_a_full_queue(pair) -> None:
    tx, _rx = pair  # nobody reads _rx: its queue fills (net.unix.max_dgram_qlen)
    bus = stamped_bus_on(tx)
    msg = can.Message(arbitration_id=0x18FF1021, is_extended_id=True, data=bytes(8))
    outcome: list[BaseException | None] = []

    def fill() -> None:
        try:
            for _ in range(100_000):  # a blocking write would stop here for ever
                bus.send(msg)
            outcome.append(None)
        except can.CanOperationError as exc:
            outcome.append(exc)

    th = threading.Thread(target=fill, daemon=True)
    th.start()
    th.join(timeout=20.0)  # a hang guard, not a timing check
    assert not th.is_alive(), "send blocked on a full socket"
    exc = outcome[0]
    assert isinstance(exc, can.CanOperationError) and exc.error_code == errno.EAGAIN
    assert tx_error_kind(exc) == "full"


def test_an_interface_says_what_it_stamps() -> None:
    caps, phc = interface_stamping("lo") or (0, 0)
    assert caps & SOF_TIMESTAMPING_RX_SOFTWARE and not caps & SOF_TIMESTAMPING_RX_HARDWARE
    assert phc == -1
    assert interface_stamping("nosuchif0") is None
