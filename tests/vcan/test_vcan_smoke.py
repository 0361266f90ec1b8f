"""Smoke tests of the real-SocketCAN test setup (tools/vcan-vm, the `vcan` marker).

The `vcan` tests prove that python-can's `socketcan` interface and Linux can-utils work on
vcan0, including a kernel-side CAN_RAW_FILTER.  The unmarked tests check, on any host, that
tests/conftest.py skips `vcan` tests exactly when the interface is missing.
"""

from __future__ import annotations

import contextlib
import queue
import re
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

CAN_EFF_MASK = 0x1FFFFFFF  # 29-bit identifier mask (linux/can.h)
SUBSCRIBED_ID = 0x18FF1234  # extended ID the filtered bus subscribes to
OTHER_ID = 0x18FF1235  # extended ID one bit away: must be dropped by the kernel filter
CANSEND_ID = 0x12345678
CANSEND_DATA = bytes.fromhex("DEADBEEF")
RECV_TIMEOUT_S = 5.0  # generous: a hang guard for the slow VM, not a timing check
QUIET_S = 0.3  # how long "nothing more arrives" is watched
CANDUMP_READY_DEADLINE_S = 20.0  # candump has no ready signal: cansend is retried until then

# candump -L line: "(1700000000.123456) vcan0 12345678#DEADBEEF" (ID: 3 or 8 hex digits)
CANDUMP_LOG_LINE = re.compile(
    r"\((?P<ts>\d+\.\d{6})\) (?P<iface>\S+) "
    r"(?P<frame>(?P<id>[0-9A-F]{8}|[0-9A-F]{3})#(?P<data>(?:[0-9A-F]{2})*))"
)


def _key(msg: can.Message) -> tuple[int, bool, bytes]:
    return msg.arbitration_id, msg.is_extended_id, bytes(msg.data)


@pytest.mark.vcan
def test_kernel_filter_delivers_only_the_subscribed_extended_id(
    socketcan_bus: Callable[..., can.BusABC],
) -> None:
    rx = socketcan_bus(
        can_filters=[{"can_id": SUBSCRIBED_ID, "can_mask": CAN_EFF_MASK, "extended": True}]
    )
    sniffer = socketcan_bus()  # unfiltered: proves every frame really was on the bus
    tx = socketcan_bus()

    # the filter sits in the kernel (CAN_RAW_FILTER), not in python-can's software fallback
    raw = rx.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8)  # type: ignore[attr-defined]
    kernel_id, kernel_mask = struct.unpack("=II", raw)
    assert kernel_id == SUBSCRIBED_ID | socket.CAN_EFF_FLAG
    assert kernel_mask & (CAN_EFF_MASK | socket.CAN_EFF_FLAG) == CAN_EFF_MASK | socket.CAN_EFF_FLAG

    sent = [
        can.Message(arbitration_id=OTHER_ID, is_extended_id=True, data=b"\x01"),
        # same low 11 bits as the subscribed ID, but a standard frame
        can.Message(arbitration_id=SUBSCRIBED_ID & 0x7FF, is_extended_id=False, data=b"\x02"),
        can.Message(arbitration_id=SUBSCRIBED_ID, is_extended_id=True, data=b"\xde\xad"),
    ]
    for msg in sent:
        tx.send(msg)

    seen = [sniffer.recv(timeout=RECV_TIMEOUT_S) for _ in sent]
    assert all(m is not None for m in seen)
    assert [_key(m) for m in seen] == [_key(m) for m in sent]  # type: ignore[arg-type]

    # the subscribed frame was sent last: receiving it first means the others were dropped
    got = rx.recv(timeout=RECV_TIMEOUT_S)
    assert got is not None
    assert _key(got) == _key(sent[-1])
    assert rx.recv(timeout=QUIET_S) is None


def _line_reader(stream: object, out: queue.Queue[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        out.put(line.rstrip("\n"))


@pytest.mark.vcan
def test_candump_logs_cansend_and_python_can_frames(
    socketcan_bus: Callable[..., can.BusABC], can_utils: dict[str, str], vcan_channel: str
) -> None:
    rx = socketcan_bus(
        can_filters=[{"can_id": CANSEND_ID, "can_mask": CAN_EFF_MASK, "extended": True}]
    )
    tx = socketcan_bus()
    candump = subprocess.Popen(
        [can_utils["candump"], "-L", vcan_channel],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_line_reader, args=(candump.stdout, lines), daemon=True).start()
    logged: list[str] = []
    try:
        cansend_frame = f"{CANSEND_ID:08X}#{CANSEND_DATA.hex().upper()}"
        assert cansend_frame == "12345678#DEADBEEF"
        deadline = time.monotonic() + CANDUMP_READY_DEADLINE_S
        while not logged and time.monotonic() < deadline:
            subprocess.run([can_utils["cansend"], vcan_channel, cansend_frame],
                           check=True, timeout=RECV_TIMEOUT_S)
            with contextlib.suppress(queue.Empty):
                logged.append(lines.get(timeout=0.5))
        assert logged, f"candump -L logged nothing (rc={candump.poll()})"

        # python-can receives cansend's frame through its kernel filter
        got = rx.recv(timeout=RECV_TIMEOUT_S)
        assert got is not None
        assert _key(got) == (CANSEND_ID, True, CANSEND_DATA)

        # and candump logs a python-can standard frame in the same format
        tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\xab"))
        while logged[-1].split(" ")[-1] != "123#0102AB":
            logged.append(lines.get(timeout=RECV_TIMEOUT_S))
    finally:
        candump.terminate()
        candump.wait(timeout=RECV_TIMEOUT_S)

    parsed = [CANDUMP_LOG_LINE.fullmatch(line) for line in logged]
    assert all(parsed), logged
    assert {m["iface"] for m in parsed} == {vcan_channel}  # type: ignore[index]
    frames = [m["frame"] for m in parsed]  # type: ignore[index]
    assert frames[0] == "12345678#DEADBEEF"
    assert set(frames[:-1]) == {"12345678#DEADBEEF"}  # only cansend's retries before ours
    stamps = [float(m["ts"]) for m in parsed]  # type: ignore[index]
    assert stamps == sorted(stamps)
    assert abs(stamps[-1] - time.time()) < 3600  # wall-clock epoch stamps, not uptime


# ----------------------------------------------------------- marker skip logic (any host)
def _run_with_channel(pytester: pytest.Pytester, channel: str) -> pytest.RunResult:
    conftest = (Path(__file__).resolve().parents[1] / "conftest.py").read_text()
    pytester.makeconftest(conftest + f"\nVCAN_CHANNEL = {channel!r}\n")
    pytester.makeini("[pytest]\nmarkers =\n    vcan: needs vcan0\n")
    pytester.makepyfile(
        test_probe=(
            "import pytest\n\n"
            "@pytest.mark.vcan\n"
            "def test_needs_vcan():\n    pass\n\n"
            "def test_plain():\n    pass\n"
        )
    )
    return pytester.runpytest_inprocess("-rs", "-p", "no:cacheprovider", "--strict-markers")


def test_vcan_tests_are_skipped_with_a_clear_reason_without_the_interface(
    pytester: pytest.Pytester,
) -> None:
    result = _run_with_channel(pytester, "vcan-absent9")
    result.assert_outcomes(passed=1, skipped=1)
    result.stdout.fnmatch_lines(["*needs a real SocketCAN interface vcan0; run tools/vcan-vm*"])


def test_vcan_tests_run_when_the_interface_exists(pytester: pytest.Pytester) -> None:
    result = _run_with_channel(pytester, "lo")  # loopback exists on every Linux host
    result.assert_outcomes(passed=2)
