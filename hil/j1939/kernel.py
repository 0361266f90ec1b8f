"""The node's link over the Linux kernel's J1939 stack (``CAN_J1939`` sockets, SocketCAN;
the kernel's Documentation/networking/j1939.rst).

The kernel segments and reassembles the transport protocol (BAM to global, RTS/CTS to a
destination, up to 1785 bytes here) and keeps the address-claim bookkeeping: the socket is
bound with the node's NAME and the address it claims, the node sends Address Claimed itself
(:class:`~hil.j1939.node.J1939Node` does, as over python-can), and the kernel sends the
node's other PDUs from the address its NAME holds once the claim stands for 250 ms
(before that, a send fails with EADDRNOTAVAIL). A lost address is re-bound (the kernel
allows a re-bind on the same interface) and claimed again; Cannot Claim goes out from the
null address. A receive filter (``SO_J1939_FILTER``) lets only the PGNs the node listens to
reach this socket, so the 200 Hz application frames on the same bus cost it nothing.
"""

from __future__ import annotations

import errno
import logging
import socket
import struct
import threading
from collections import deque
from collections.abc import Callable

from hil.can.routes import GLOBAL_ADDRESS
from hil.j1939.name import J1939Name
from hil.j1939.node import NULL_ADDRESS, PGN_TP_CM, PGN_TP_DT, Pdu

__all__ = ["KernelLink", "kernel_j1939_available"]

log = logging.getLogger("hil.j1939.kernel")

#: linux/can.h SOL_CAN_BASE (100) + CAN_J1939 (7): the level of the J1939 socket options
SOL_CAN_J1939 = 100 + 7
#: linux/can/j1939.h struct j1939_filter: name, name_mask (u64), pgn, pgn_mask (u32), addr,
#: addr_mask (u8), padded to the u64 alignment (32 bytes)
_FILTER = struct.Struct("=QQIIBBxxxxxx")
_PGN_MASK = 0x3FFFF  #: J1939_PGN_MAX: the whole PGN
_RECV_BYTES = 1785 + 8  #: the longest TP message, with room
_POLL_S = 0.1  #: the reader's receive timeout (how soon close() is seen) [s]


def kernel_j1939_available() -> bool:
    """True when this Python and kernel can open a ``CAN_J1939`` socket (the can-j1939
    module loaded, or loadable on first use)."""
    if not hasattr(socket, "CAN_J1939"):
        return False
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
    except OSError:
        return False
    s.close()
    return True


class KernelLink:
    """PDUs over a ``CAN_J1939`` socket on ``channel`` (module doc)."""

    carries_tp = True

    def __init__(self, channel: str, name: J1939Name, *, queue_pdus: int = 1024) -> None:
        self.channel = channel
        self.name = name.to_int()
        self._sock = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self._sock.settimeout(_POLL_S)
        self._address: int = NULL_ADDRESS
        self._bind(NULL_ADDRESS)
        self._pgns: set[int] = set()
        self._priority: int | None = None
        self._queue: deque[Pdu] = deque(maxlen=queue_pdus)
        self._wake: Callable[[], None] = lambda: None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  #: a re-bind and a send never overlap
        self.dropped = 0  #: PDUs lost because the queue was full
        self.send_errors = 0

    def _bind(self, address: int) -> None:
        self._sock.bind((self.channel, self.name, socket.J1939_NO_PGN, address))
        self._address = address

    def listen(self, pgn: int) -> None:
        """Let ``pgn`` through the socket's receive filter (the kernel's TP PGNs never reach
        a J1939 socket: the kernel consumes them)."""
        if pgn in (PGN_TP_CM, PGN_TP_DT) or pgn in self._pgns:
            return
        self._pgns.add(pgn)
        filters = b"".join(_FILTER.pack(0, 0, p, _PGN_MASK, 0, 0) for p in sorted(self._pgns))
        self._sock.setsockopt(SOL_CAN_J1939, socket.SO_J1939_FILTER, filters)

    def open(self, wake: Callable[[], None]) -> None:
        self._wake = wake
        if self._thread is None:
            self._thread = threading.Thread(target=self._read, name="j1939-kernel-rx",
                                            daemon=True)
            self._thread.start()

    def _read(self) -> None:
        # the kernel's ancillary data: SCM_J1939_DEST_ADDR (1 byte), SCM_J1939_DEST_NAME (8),
        # SCM_J1939_PRIO (1)
        cmsg_space = 2 * socket.CMSG_SPACE(1) + socket.CMSG_SPACE(8)
        while not self._stop.is_set():
            try:
                data, anc, _flags, addr = self._sock.recvmsg(_RECV_BYTES, cmsg_space)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                if exc.errno not in (errno.EAGAIN, errno.EINTR):
                    log.warning("J1939 socket on %s: receive failed: %s", self.channel, exc)
                    self._stop.wait(_POLL_S)
                continue
            dest = GLOBAL_ADDRESS
            for level, kind, value in anc:
                if level == SOL_CAN_J1939 and kind == socket.SCM_J1939_DEST_ADDR and value:
                    dest = value[0]
            _ifname, _name, pgn, source = addr
            q = self._queue
            if len(q) == q.maxlen:
                self.dropped += 1
            q.append(Pdu(pgn, bytes(data), source, dest))
            self._wake()

    def receive(self) -> list[Pdu]:
        out: list[Pdu] = []
        q = self._queue
        while q:
            out.append(q.popleft())
        return out

    def send(self, pgn: int, data: bytes, source: int, destination: int,
             priority: int) -> None:
        with self._lock:
            if priority != self._priority:
                self._sock.setsockopt(SOL_CAN_J1939, socket.SO_J1939_SEND_PRIO, priority)
                self._priority = priority
            if source != self._address:  # a claim from the address being claimed
                self._bind(source)
            self._sock.sendto(data, (self.channel, socket.J1939_NO_NAME, pgn, destination))

    def set_address(self, address: int | None) -> None:
        with self._lock:
            self._bind(NULL_ADDRESS if address is None else address)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._sock.close()
