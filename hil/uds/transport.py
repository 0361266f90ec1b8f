"""ISO 15765-2 (ISO-TP) for the UDS server: 29-bit normal fixed addressing (docs/spec/uds.md).

Two transports with one interface (:class:`Transport`: ``recv`` a request, ``send`` a
response, ``close``, ``counters``):

- :class:`RoutedTransport`, over python-can (the ``swinghil`` and ``virtual`` buses and any
  other): the service's :class:`~hil.can.routes.Routes` hand the diagnostic frames from the
  tick's drain into a bounded queue (an O(1) append and an event, nothing else on the tick
  thread); the server's thread feeds them to can-isotp's :class:`isotp.TransportLayer` (its
  own receive and transmit state machines: flow control, block size and STmin both ways) and
  sends with ``service.bus.send`` from that thread.
- :class:`KernelTransport`, on SocketCAN: the kernel's ``CAN_ISOTP`` sockets on the channel
  (one physical, one functional), no routes.

Malformed first and consecutive frames (lengths, sequence numbers, overflow, unexpected
frames) are counted by kind in ``counters`` and dropped; the receiver starts over at the next
first or single frame.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import select
import socket
import threading
import time
from typing import Protocol

import can
import isotp

from hil.can.routes import j1939_id

__all__ = [
    "PGN_FUNCTIONAL",
    "PGN_PHYSICAL",
    "KernelTransport",
    "RoutedTransport",
    "Transport",
    "kernel_isotp_available",
]

log = logging.getLogger("hil.uds.transport")

#: ISO 15765-2 normal fixed addressing, 29-bit: N_TAtype physical (PF 0xDA) and functional
#: (PF 0xDB), identifier = priority 6 | PF | N_TA | N_SA (ISO 15765-2, "Normal fixed
#: addressing"; the J1939 PGNs 55808 and 56064)
PGN_PHYSICAL = 0xDA00
PGN_FUNCTIONAL = 0xDB00
PRIORITY = 6  #: the priority ISO 15765-2 gives diagnostic frames on 29-bit identifiers
#: N_PCI of a single frame: type in the high nibble 0, SF_DL in the low nibble (ISO 15765-2,
#: "Single frame"; classic CAN: 1..7 bytes)
_PCI_TYPE_MASK = 0xF0
_SF_DL_MASK = 0x0F
_SF_MAX_DL = 7
_PCI_FLOW_CONTROL = 0x30  #: N_PCI type 3: flow control (ISO 15765-2)
_IDLE_WAIT_S = 0.05  #: longest wait without frames: can-isotp's receive timeouts run on this
#: can-isotp logs each malformed frame as a WARNING: under a flood of them that would flood the
#: journal, so its logger for this transport says only errors; each is counted instead
ISOTP_LOGGER = "hil.uds.isotp"
logging.getLogger(ISOTP_LOGGER).setLevel(logging.ERROR)


class Transport(Protocol):
    """What the server needs of a transport."""

    counters: dict[str, int]

    def recv(self, timeout_s: float) -> tuple[bytes, bool] | None:
        """The next complete request and whether it came functionally addressed, or None
        after ``timeout_s`` [s]."""
        ...

    def send(self, payload: bytes) -> None:
        """Send a response (physically addressed to the tester) and return once it left."""
        ...

    def discard_pending(self) -> int:
        """Drop the requests that completed while one was served; their number."""
        ...

    def rebind(self, address: int) -> None:
        """Serve physical requests to ``address`` from now on."""
        ...

    def close(self) -> None: ...


def _count(counters: dict[str, int], key: str) -> None:
    counters[key] = counters.get(key, 0) + 1


def single_frame_payload(data: bytes | bytearray) -> bytes | None:
    """The payload of an ISO-TP single frame on classic CAN, or None (not a single frame, or a
    length that does not fit the frame)."""
    if not data or data[0] & _PCI_TYPE_MASK:
        return None
    n = data[0] & _SF_DL_MASK
    if n == 0 or n > _SF_MAX_DL or len(data) < 1 + n:
        return None
    return bytes(data[1:1 + n])


class RoutedTransport:
    """ISO-TP over the service's bus through its routes (module doc).

    ``routes``: the service's :class:`~hil.can.routes.Routes` (PGN 0xDA00 to ``address`` and
    0xDB00 to ``functional_address`` are added here); ``send_frame``: sends one CAN frame on the
    service's bus (from the server's thread)."""

    def __init__(self, routes, send_frame, *, address: int, tester_address: int,
                 functional_address: int, stmin_ms: int, block_size: int,
                 queue_frames: int, n_bs_ms: int = 1000, n_cr_ms: int = 1000,
                 max_payload: int = 4095, any_destination: bool = False,
                 max_frames_per_s: float = 400.0) -> None:
        """``any_destination``: take physical requests to any address (the controller's may
        change: a J1939 node that lost its address claims another, :meth:`rebind`), and
        drop those not to the current one here, off the tick (counted
        ``other_destination``)."""
        self.counters: dict[str, int] = {}
        self.dropped = 0  #: frames the full queue refused (on the tick thread)
        self.rate_dropped = 0  #: frames beyond ``max_frames_per_s`` (on the tick thread)
        self._rate = max_frames_per_s
        self._tokens = max_frames_per_s  #: a token bucket of one second's frames
        self._tokens_at = time.monotonic()
        self._queue: collections.deque[can.Message] = collections.deque(maxlen=queue_frames)
        self._event = threading.Event()
        self._send_frame = send_frame
        self._tester = tester_address
        self.address = address
        self._pending: collections.deque[isotp.CanMessage] = collections.deque()
        self._functional: collections.deque[bytes] = collections.deque()
        self.tp = isotp.TransportLayer(
            rxfn=self._rxfn, txfn=self._txfn,
            address=isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                  source_address=address, target_address=tester_address),
            error_handler=self._error,
            params={"stmin": stmin_ms, "blocksize": block_size, "max_frame_size": max_payload,
                    "tx_padding": 0xCC, "wftmax": 0, "logger_name": ISOTP_LOGGER,
                    "rx_flowcontrol_timeout": n_bs_ms, "rx_consecutive_frame_timeout": n_cr_ms})
        routes.add(PGN_PHYSICAL, self._take,
                   destinations=None if any_destination else (address,))
        routes.add(PGN_FUNCTIONAL, self._take, destinations=(functional_address,))
        self._routes = routes
        self.response_id = j1939_id(PGN_PHYSICAL, address, tester_address, PRIORITY)

    # -- on the tick thread: a token, one append, one event ---------------------------------
    def _take(self, msg: can.Message) -> None:
        now = time.monotonic()
        tokens = min(self._rate, self._tokens + (now - self._tokens_at) * self._rate)
        self._tokens_at = now
        if tokens < 1.0:  # a flood: dropped here, the server's thread never wakes for it
            self._tokens = tokens
            self.rate_dropped += 1
            return
        self._tokens = tokens - 1.0
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append(msg)
        self._event.set()

    # -- on the server's thread ------------------------------------------------------------
    def _rxfn(self) -> isotp.CanMessage | None:
        return self._pending.popleft() if self._pending else None

    def _txfn(self, m: isotp.CanMessage) -> None:
        try:
            self._send_frame(can.Message(arbitration_id=m.arbitration_id, is_extended_id=True,
                                         data=bytes(m.data), dlc=len(m.data)))
        except (can.CanError, OSError) as exc:
            _count(self.counters, "send_errors")
            log.debug("ISO-TP send failed: %s", exc)

    def _error(self, exc: Exception) -> None:
        _count(self.counters, type(exc).__name__)

    def _sort(self, busy: bool = False) -> None:
        """Move the queued frames to can-isotp (physical) or the functional requests.
        ``busy`` (a response is being sent): only the tester's flow control goes on; any other
        frame would start a request that is not served, so it is dropped here, before
        can-isotp's work (counted ``busy_frames``)."""
        q = self._queue
        while q:
            msg = q.popleft()
            fid = msg.arbitration_id
            if fid & 0xFF != self._tester:
                _count(self.counters, "other_source")
                continue
            if (fid >> 16) & 0xFF == PGN_PHYSICAL >> 8 and (fid >> 8) & 0xFF != self.address:
                _count(self.counters, "other_destination")
                continue
            if busy and (not msg.data or msg.data[0] & _PCI_TYPE_MASK != _PCI_FLOW_CONTROL):
                _count(self.counters, "busy_frames")
                continue
            if msg.is_fd or len(msg.data) > 8:
                _count(self.counters, "not_classic_can")
                continue
            if (fid >> 16) & 0xFF == PGN_FUNCTIONAL >> 8:
                payload = single_frame_payload(msg.data)
                if payload is None:  # functional requests are single frames only
                    _count(self.counters, "functional_not_single_frame")
                else:
                    self._functional.append(payload)
                continue
            self._pending.append(isotp.CanMessage(arbitration_id=fid, dlc=len(msg.data),
                                                  data=bytes(msg.data), extended_id=True))

    def _pump(self, wait_s: float, busy: bool = False) -> None:
        """Wait up to ``wait_s`` [s] for frames, then run can-isotp once on what came."""
        if wait_s > 0.0 and not self._queue:
            self._event.wait(wait_s)
        self._event.clear()
        self._sort(busy)
        try:
            self.tp.process()
        except Exception as exc:  # noqa: BLE001 - a transport bug drops the frame, never the node
            _count(self.counters, "transport_errors")
            log.debug("ISO-TP process failed: %r", exc)
            self.tp.reset()

    def recv(self, timeout_s: float) -> tuple[bytes, bool] | None:
        deadline = time.monotonic() + timeout_s
        while True:
            if self._functional:
                return self._functional.popleft(), True
            data = self.tp.recv()
            if data is not None:
                return bytes(data), False
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            self._pump(min(left, self._wait_s()))

    def _wait_s(self) -> float:
        """How long to wait for frames: can-isotp's next consecutive-frame time while it sends,
        else until frames come (at most :data:`_IDLE_WAIT_S`, for its receive timeouts)."""
        delay = self.tp.next_cf_delay()
        if delay is not None:
            return delay
        return min(self.tp.sleep_time(), _IDLE_WAIT_S) if self.tp.transmitting() else _IDLE_WAIT_S

    def rebind(self, address: int) -> None:
        """Serve physical requests to ``address`` from now on (the server's thread)."""
        self.address = address
        self.tp.set_address(isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                          source_address=address,
                                          target_address=self._tester))
        self.response_id = j1939_id(PGN_PHYSICAL, address, self._tester, PRIORITY)

    def discard_pending(self) -> int:
        """Drop the complete requests that arrived while one was served (a server serves one
        request at a time: those are not answered, the tester repeats them); their number."""
        n = len(self._functional) + len(self._pending) + len(self._queue)
        self._functional.clear()
        self._pending.clear()
        self._queue.clear()  # (the tick thread may append meanwhile: those wait for the next)
        while self.tp.recv() is not None:
            n += 1
        return n

    def send(self, payload: bytes) -> None:
        self.tp.send(payload)
        # the response leaves frame by frame as the tester's flow control allows (the first at
        # once); can-isotp's flow-control timeout (N_Bs) ends a send the tester never answers
        self._pump(0.0, busy=True)
        while self.tp.transmitting():
            self._pump(self._wait_s(), busy=True)

    def close(self) -> None:
        self._routes.remove(PGN_PHYSICAL)
        self._routes.remove(PGN_FUNCTIONAL)
        self._event.set()


def kernel_isotp_available() -> bool:
    """The kernel's ISO-TP sockets can be opened (the can-isotp module is loaded)."""
    proto = getattr(socket, "CAN_ISOTP", None)
    if proto is None:
        return False
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, proto)
    except OSError:
        return False
    s.close()
    return True


class KernelTransport:
    """ISO-TP through the kernel's ``CAN_ISOTP`` sockets (can-isotp's :mod:`isotp.socket`
    wrapper) on a SocketCAN ``channel``: the kernel does flow control, block size and STmin,
    and drops malformed frames itself (they never reach this process)."""

    def __init__(self, channel: str, *, address: int, tester_address: int,
                 functional_address: int, stmin_ms: int, block_size: int) -> None:
        self.counters: dict[str, int] = {}
        self._channel, self._tester = channel, tester_address
        self._stmin_ms, self._block_size = stmin_ms, block_size
        phys = isotp.socket()
        phys.set_fc_opts(stmin=stmin_ms, bs=block_size, wftmax=0)
        phys.bind(channel, isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                         source_address=address,
                                         target_address=tester_address))
        func = isotp.socket()
        # functional requests arrive on 0x18DB<functional><tester>; this socket only listens
        # (its transmit identifier is never used: responses go out on the physical socket)
        func.bind(channel, isotp.Address(isotp.AddressingMode.Normal_29bits,
                                         rxid=j1939_id(PGN_FUNCTIONAL, tester_address,
                                                       functional_address, PRIORITY),
                                         txid=j1939_id(PGN_FUNCTIONAL, address,
                                                       tester_address, PRIORITY)))
        self._phys, self._func = phys, func

    def rebind(self, address: int) -> None:
        """Serve physical requests to ``address`` from now on: the physical socket bound
        again (the functional one stays)."""
        old = self._phys
        phys = isotp.socket()
        phys.set_fc_opts(stmin=self._stmin_ms, bs=self._block_size, wftmax=0)
        phys.bind(self._channel, isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                               source_address=address,
                                               target_address=self._tester))
        self._phys = phys
        with contextlib.suppress(OSError):
            old.close()

    def discard_pending(self) -> int:
        """Drop the requests the kernel completed while one was served; their number."""
        n = 0
        while self.recv(0.0) is not None:
            n += 1
        return n

    def recv(self, timeout_s: float) -> tuple[bytes, bool] | None:
        socks = [self._phys.real_socket(), self._func.real_socket()]
        ready, _, _ = select.select(socks, [], [], timeout_s)
        for s in ready:
            try:
                data = s.recv(4095)
            except OSError as exc:  # a malformed transfer the kernel aborted (EILSEQ, ETIMEDOUT)
                _count(self.counters, f"socket_error_{exc.errno}")
                continue
            return bytes(data), s is socks[1]
        return None

    def send(self, payload: bytes) -> None:
        try:
            self._phys.send(payload)
        except OSError as exc:
            _count(self.counters, f"send_error_{exc.errno}")

    def close(self) -> None:
        for s in (self._phys, self._func):
            with contextlib.suppress(OSError):
                s.close()
