"""Receive timestamps on a real SocketCAN vcan0 (the qemu VM of tools/vcan-vm): hil's
SocketCAN bus (what ``open_bus("socketcan", ...)`` opens for the service) asks for
SO_TIMESTAMPING with hardware stamps; vcan has none, so the frames carry the kernel's
software stamp: taken inside the sender's ``send`` (the CAN core hands the frame on there),
in order, long before the read. The startup log says which clock the stamps come from."""

from __future__ import annotations

import logging
import socket
import struct
import time

import pytest

from hil.can.bus import open_bus
from hil.can.timestamps import KERNEL_SOFTWARE, StampedSocketcanBus, interface_stamping

pytestmark = pytest.mark.vcan

CAN_FRAME = struct.Struct("=IB3x8s")  #: struct can_frame (linux/can.h)
SOF_TIMESTAMPING_RX_HARDWARE, SOF_TIMESTAMPING_RX_SOFTWARE = 1 << 2, 1 << 3
FRAMES = 5
GAP_S = 0.1  #: between two sends
READ_LATE_S = 0.3  #: the read comes this long after the last send


def test_vcan_frames_carry_the_kernels_software_stamp_in_order(
        vcan_channel: str, caplog: pytest.LogCaptureFixture) -> None:
    caps, phc = interface_stamping(vcan_channel) or (-1, -1)
    assert caps >= 0 and caps & SOF_TIMESTAMPING_RX_SOFTWARE
    assert not caps & SOF_TIMESTAMPING_RX_HARDWARE and phc == -1  # vcan: no hardware clock
    with caplog.at_level(logging.INFO, logger="hil.can.timestamps"):
        bus = open_bus("socketcan", vcan_channel)
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        assert isinstance(bus, StampedSocketcanBus) and bus.timestamping
        assert f"CAN {vcan_channel}: input timestamps from the kernel software clock" in (
            caplog.text)
        raw.bind((vcan_channel,))
        windows = []
        for k in range(FRAMES):
            before = time.time()
            raw.send(CAN_FRAME.pack(0x100 + k, 1, bytes([k]) + bytes(7)))
            windows.append((before, time.time()))
            time.sleep(GAP_S)
        time.sleep(READ_LATE_S)
        read_at = time.time()
        got = [bus.recv(5.0) for _ in range(FRAMES)]
        assert all(m is not None for m in got)
        stamps = [m.timestamp for m in got if m is not None]
        assert [m.arbitration_id for m in got if m is not None] == [
            0x100 + k for k in range(FRAMES)]
        for t, (lo, hi) in zip(stamps, windows, strict=True):
            assert lo <= t <= hi  # stamped inside the send: the kernel's, not the read's
        assert stamps == sorted(stamps) and stamps[-1] < read_at
        assert bus.stamp_source == KERNEL_SOFTWARE
        assert bus.stamp_counts[KERNEL_SOFTWARE] == FRAMES and sum(
            bus.stamp_counts.values()) == FRAMES
    finally:
        raw.close()
        bus.shutdown()
