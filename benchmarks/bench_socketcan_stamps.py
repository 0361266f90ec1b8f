"""The per-frame cost of hil's SocketCAN bus (hil.can.timestamps) against python-can's own
``socketcan`` code, on the tick thread's two paths: the receive of one frame (``capture``,
which reads two control messages, SCM_TIMESTAMPNS and SCM_TIMESTAMPING, against python-can's
``capture_message`` with its one) and the send of one frame (one ``send`` with MSG_DONTWAIT
against python-can's ``select`` and ``send``).

A script, not a test (timings are reported, never asserted). This host has no SocketCAN, so
the receive reads from a stand-in socket that returns a frame and the control messages the
kernel gives (the parsing is what differs; the system call is the same ``recvmsg``), and the
send goes to an AF_UNIX datagram pair drained by a reader thread (the system calls are
real)::

    .venv/bin/python benchmarks/bench_socketcan_stamps.py [--frames 20000]

Medians and 99th percentiles in microseconds, A/B/A/B.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import statistics
import struct
import threading
import time

import can
from can.interfaces.socketcan import socketcan as pcs

from hil.can import timestamps as ts


class StandIn:
    """recvmsg of a raw CAN socket: one frame and the given control messages."""

    def __init__(self, ancdata: list[tuple[int, int, bytes]]) -> None:
        msg = can.Message(arbitration_id=0x18FF1011, is_extended_id=True, data=bytes(8))
        self.frame = pcs.build_can_frame(msg)
        self.ancdata = ancdata

    def recvmsg(self, bufsize: int, ancbufsize: int) -> tuple[bytes, list, int, tuple]:
        return self.frame, self.ancdata, 0, ("vcan0",)


def _percentiles(xs: list[float]) -> tuple[float, float]:
    xs = sorted(xs)
    return statistics.median(xs) * 1e6, xs[int(0.99 * (len(xs) - 1))] * 1e6


def time_calls(fn, n: int) -> tuple[float, float]:
    pc = time.perf_counter
    out = []
    for _ in range(n):
        t0 = pc()
        fn()
        out.append(pc() - t0)
    return _percentiles(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    n = ap.parse_args().frames
    now = time.time()
    sec, nsec = int(now), int((now % 1) * 1e9)
    ns = (socket.SOL_SOCKET, ts.SO_TIMESTAMPNS, struct.pack("@ll", sec, nsec))
    tsing = (socket.SOL_SOCKET, ts.SO_TIMESTAMPING,
             struct.pack("@llllll", sec, nsec, 0, 0, 0, 0))
    theirs_rx, ours_rx = StandIn([ns]), StandIn([ns, tsing])

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    b.setblocking(False)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                b.recv(128)
            except BlockingIOError:
                time.sleep(0)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    theirs = object.__new__(pcs.SocketcanBus)
    theirs.socket, theirs.channel = a, "vcan0"
    ours = object.__new__(ts.StampedSocketcanBus)
    ours.socket, ours.channel = a, "vcan0"
    msg = can.Message(arbitration_id=0x18FF1021, is_extended_id=True, data=bytes(8))

    def send_theirs() -> None:
        with contextlib.suppress(can.CanOperationError):  # the reader fell behind
            pcs.SocketcanBus.send(theirs, msg)

    def send_ours() -> None:
        with contextlib.suppress(can.CanOperationError):
            ours.send(msg)

    rows = {"receive python-can": [], "receive hil": [], "send python-can": [],
            "send hil": []}
    for _ in range(2):  # A/B/A/B
        rows["receive python-can"].append(
            time_calls(lambda: pcs.capture_message(theirs_rx), n))
        rows["receive hil"].append(time_calls(lambda: ts.capture(ours_rx, "vcan0"), n))
        rows["send python-can"].append(time_calls(send_theirs, n))
        rows["send hil"].append(time_calls(send_ours, n))
    stop.set()
    reader.join()
    print(f"{n} frames per run; median / p99 [us] of each run")
    for name, runs in rows.items():
        print(f"  {name:20s} " + "   ".join(f"{m:6.2f} / {p:6.2f}" for m, p in runs))


if __name__ == "__main__":
    main()
