"""A J1939 node: address claim and Commanded Address (J1939-81), requests and
acknowledgments, the transport protocol (J1939-21: BAM to global, RTS/CTS to one
destination) on its own thread.

One node per process. The application talks to it through four calls, from any thread:
:meth:`J1939Node.send_pgn` (queued, never blocks), :meth:`J1939Node.provide` (answer a
Request for a PGN), :meth:`J1939Node.on_pgn` (received PDUs, reassembled transport messages
included) and :meth:`J1939Node.on_address` (the claimed address changed). Callbacks run on
the node's thread; they must not block it for long.

Below the node a *link* carries the frames:

- :class:`CanLink` over python-can (the virtual and ``swinghil`` buses, or any other): the
  node does the transport protocol itself. Inside the controller service the frames come
  from the tick's drain through :class:`~hil.can.routes.Routes` (the handler appends to a
  bounded queue and wakes the node: O(1) on the tick thread) and go out with the service
  bus's ``send`` from the node's thread; on a bus of its own a reader thread feeds it.
- :class:`~hil.j1939.kernel.KernelLink` over the Linux kernel's ``CAN_J1939`` socket
  (SocketCAN): the kernel segments and reassembles the transport protocol and tracks the
  address claims; the node still sends and answers the claims and requests.

Timings and control bytes are J1939-21's and J1939-81's (docs/spec/j1939.md, "Timings").
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import can

from hil.can.routes import GLOBAL_ADDRESS, Routes, destination_of, j1939_id, pgn_of, source_of
from hil.j1939.name import NAME_BYTES, J1939Name

__all__ = [
    "NULL_ADDRESS", "PGN_ACKNOWLEDGMENT", "PGN_ADDRESS_CLAIMED", "PGN_COMMANDED_ADDRESS",
    "PGN_REQUEST", "PGN_TP_CM",
    "PGN_TP_DT", "CanLink", "J1939Node", "Link", "NodeConfig", "Pdu", "let_pgns_through",
]

log = logging.getLogger("hil.j1939")

# -- parameter groups (J1939-21, J1939-81) --------------------------------------------------
PGN_REQUEST = 0xEA00  #: Request (59904), J1939-21
PGN_ADDRESS_CLAIMED = 0xEE00  #: Address Claimed / Cannot Claim (60928), J1939-81
PGN_ACKNOWLEDGMENT = 0xE800  #: Acknowledgment (59392), J1939-21
PGN_TP_CM = 0xEC00  #: transport protocol connection management (60416), J1939-21
PGN_TP_DT = 0xEB00  #: transport protocol data transfer (60160), J1939-21
NULL_ADDRESS = 0xFE  #: the source address of Cannot Claim (254), J1939-81
#: Commanded Address (65240), J1939-81: the NAME of the node to move (8 bytes, little
#: endian) and its new address (byte 9); 9 bytes, so it comes by the transport protocol
PGN_COMMANDED_ADDRESS = 0xFED8
COMMANDED_ADDRESS_BYTES = 9  #: NAME + new address

# -- transport protocol (J1939-21, "Transport Protocol") ------------------------------------
TP_RTS, TP_CTS, TP_EOM_ACK, TP_BAM, TP_ABORT = 16, 17, 19, 32, 255  #: TP.CM control bytes
ABORT_BUSY, ABORT_RESOURCES, ABORT_TIMEOUT = 1, 2, 3  #: TP.Conn_Abort reasons
TP_PACKET_BYTES = 7  #: data bytes per TP.DT packet
TP_MAX_BYTES = 1785  #: 255 packets x 7 bytes
T1_S = 0.750  #: receiver: time between two DT packets at most
T2_S = 1.250  #: receiver: CTS -> first DT at most
T3_S = 1.250  #: sender: last DT (or RTS) -> CTS / EndOfMsgAck at most
T4_S = 1.050  #: sender: a holding CTS (0 packets) -> the next CTS at most
BAM_PACKET_GAP_S = 0.050  #: the BAM sender's gap between DT packets (50..200 ms)
TP_PRIORITY = 7  #: priority of TP.CM / TP.DT (J1939-21 default)

# -- acknowledgment (J1939-21, "Acknowledgment") --------------------------------------------
ACK_NACK = 1  #: control byte of a negative acknowledgment
ACK_POSITIVE = 0  #: control byte of a positive acknowledgment
#: a provider's answer that asks for a positive Acknowledgment instead of the PGN's data (a
#: command done, e.g. the clears DM3/DM11 of J1939-73); none to a request sent to global
ACKNOWLEDGE = b""

# -- address claim (J1939-81) ---------------------------------------------------------------
CLAIM_WAIT_S = 0.250  #: an address claimed is used after this long without contention
CLAIM_PRIORITY = 6  #: Address Claimed and Request priority (J1939-81, J1939-21)
#: J1939-81: a Cannot Claim that answers a Request for Address Claimed goes out after a
#: pseudo-random delay of 0..255 steps of 0.6 ms (0..153 ms), so that several nodes without
#: an address (all sending from the null address) do not collide
CANNOT_CLAIM_DELAY_STEP_S = 0.6e-3
CANNOT_CLAIM_DELAY_STEPS = 256

_PAD = 0xFF  #: unused data bytes


class Pdu(NamedTuple):
    """One received parameter group (a single frame, or a reassembled TP message)."""

    pgn: int
    data: bytes
    source: int
    destination: int  #: GLOBAL_ADDRESS for broadcast (PDU2, BAM)


class Link(Protocol):
    """What carries the node's PDUs: python-can (:class:`CanLink`) or the kernel's socket."""

    #: True when the link segments and reassembles the transport protocol itself (kernel)
    carries_tp: bool

    def open(self, wake: Callable[[], None]) -> None:
        """Start receiving; call ``wake`` when something arrived."""

    def receive(self) -> list[Pdu]:
        """What arrived since the last call (never blocks)."""

    def send(self, pgn: int, data: bytes, source: int, destination: int,
             priority: int) -> None:
        """Send one PDU (8 bytes at most unless :attr:`carries_tp`); raise OSError or
        can.CanError when it cannot be sent."""

    def set_address(self, address: int | None) -> None:
        """The node's address changed (a kernel socket rebinds; None: lost)."""

    def close(self) -> None:
        """Stop receiving (the bus itself is the owner's)."""


class CanLink:
    """PDUs over a python-can bus.

    ``routes`` given (the controller service's): frames come from the tick's drain through
    the routes' handlers (each appends to a bounded queue; drops are counted in
    :attr:`dropped`), and are sent with ``bus.send`` from the node's thread. Without routes
    the link reads ``bus`` itself (a reader thread once :meth:`open` is called with
    ``reader=True``, else :meth:`receive` polls it).
    """

    carries_tp = False

    def __init__(self, bus: can.BusABC, routes: Routes | None = None, *,
                 queue_frames: int = 1024, reader: bool = True) -> None:
        self.bus = bus
        self.routes = routes
        self._queue: deque[can.Message] = deque(maxlen=queue_frames)
        self._wake: Callable[[], None] = lambda: None
        self._reader = reader and routes is None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._pgns: set[int] = set()
        self.dropped = 0  #: frames lost because the queue was full

    def listen(self, pgn: int) -> None:
        """Take frames of ``pgn`` (with routes: register it; a bus of its own takes all)."""
        if pgn in self._pgns:
            return
        self._pgns.add(pgn)
        if self.routes is not None:
            self.routes.add(pgn, self._enqueue)

    def _enqueue(self, msg: can.Message) -> None:
        """The routes' handler (on the tick thread): append and wake, nothing else."""
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append(msg)
        self._wake()

    def open(self, wake: Callable[[], None]) -> None:
        self._wake = wake
        if self._reader and self._thread is None:
            self._thread = threading.Thread(target=self._read, name="j1939-rx", daemon=True)
            self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.1)
            except (can.CanError, OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.1)
                continue
            if msg is not None:
                self._enqueue(msg)

    def receive(self) -> list[Pdu]:
        if self.routes is None and not self._reader:
            while (msg := self.bus.recv(timeout=0.0)) is not None:
                self._queue.append(msg)
        out: list[Pdu] = []
        q = self._queue
        while q:
            msg = q.popleft()
            if not msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
                continue
            fid = msg.arbitration_id
            if self.routes is None and pgn_of(fid) not in self._pgns:
                continue
            out.append(Pdu(pgn_of(fid), bytes(msg.data), source_of(fid), destination_of(fid)))
        return out

    def send(self, pgn: int, data: bytes, source: int, destination: int,
             priority: int) -> None:
        self.bus.send(can.Message(arbitration_id=j1939_id(pgn, source, destination, priority),
                                  is_extended_id=True, data=data, dlc=len(data)))

    def set_address(self, address: int | None) -> None:
        pass

    def close(self) -> None:
        self._stop.set()
        if self.routes is not None:
            for pgn in self._pgns:
                self.routes.remove(pgn)
        if self._thread is not None:
            self._thread.join(timeout=1.0)


@dataclass(frozen=True)
class NodeConfig:
    """A node's identity and addresses."""

    name: J1939Name
    preferred_address: int  #: the address claimed first (0..253)
    #: addresses an arbitrary-address-capable node tries after losing its preferred one
    #: (inclusive; J1939's self-configurable range is 128..247)
    address_range: tuple[int, int] = (0x80, 0xF7)
    #: TP.DT packets asked per CTS when receiving an RTS/CTS message (1..255)
    cts_window_packets: int = 16
    #: answer a Request for an unsupported PGN sent to this node with a NACK (J1939-21)
    nack_unsupported: bool = True
    #: take the address a Commanded Address (PGN 65240) for this NAME gives (J1939-81's
    #: command configurable address); None: when the NAME is arbitrary-address capable
    command_configurable: bool | None = None
    #: seed of the pseudo-random delay before a Cannot Claim that answers a request
    #: (None: the NAME, so that two nodes of different NAMEs wait differently)
    delay_seed: int | None = None

    def __post_init__(self) -> None:
        lo, hi = self.address_range
        if not 0 <= self.preferred_address <= 253:
            raise ValueError(f"J1939 preferred address {self.preferred_address} not in 0..253")
        if not 0 <= lo <= hi <= 253:
            raise ValueError(f"J1939 address range {lo}..{hi} not within 0..253")
        if not 1 <= self.cts_window_packets <= 255:
            raise ValueError(f"J1939 CTS window {self.cts_window_packets} not in 1..255")

    @property
    def accepts_commanded_address(self) -> bool:
        """True when a Commanded Address for this NAME moves the node (J1939-81)."""
        if self.command_configurable is None:
            return self.name.arbitrary_address_capable
        return self.command_configurable


@dataclass
class _TxSession:
    """One outgoing TP message (BAM or RTS/CTS)."""

    pgn: int
    data: bytes
    destination: int
    packets: int
    next_packet: int = 1  #: the next DT sequence number to send (1-based)
    window_end: int = 0  #: RTS/CTS: last packet of the current CTS window
    deadline: float = 0.0  #: RTS/CTS: CTS / EndOfMsgAck expected by; BAM: next DT at
    waiting: bool = True  #: RTS/CTS: waiting for a CTS (or EndOfMsgAck)


@dataclass
class _RxSession:
    """One incoming TP message."""

    pgn: int
    size: int
    packets: int
    source: int
    destination: int
    buf: bytearray = field(default_factory=bytearray)
    next_packet: int = 1
    window_end: int = 0  #: RTS/CTS: last packet of the CTS window we sent
    deadline: float = 0.0


#: EDP, DP, PF and PS of a 29-bit identifier (J1939-21): its PGN and destination, any source
#: and priority
_PGN_AND_PS_MASK = 0x03FFFF00


def let_pgns_through(bus: can.BusABC, frame_ids: Iterable[int],
                     filters: Iterable[Any] = ()) -> None:
    """Widen the receive filters of ``bus`` (a bus that filters, e.g. opened with the
    service's exact input identifiers) to the PGNs of ``frame_ids`` from any source address,
    so that a sender that claimed another address is heard, and a foreign sender is seen
    (and counted) rather than dropped unseen by the kernel; ``filters``: more python-can
    filters (a :class:`~hil.can.routes.Routes`' ``filters()``). ``bus`` may wrap the bus that
    filters (a CAN log's wrapper: its ``bus``); a bus without filters is left as it is."""
    inner = getattr(bus, "bus", None)
    target = inner if isinstance(inner, can.BusABC) else bus
    current = target.filters
    if not current:
        return
    extra: list[Any] = [{"can_id": fid & _PGN_AND_PS_MASK, "can_mask": _PGN_AND_PS_MASK,
                         "extended": True} for fid in frame_ids]
    target.set_filters([*current, *extra, *filters])


def _pgn_bytes(pgn: int) -> bytes:
    return (pgn & 0x3FFFF).to_bytes(3, "little")


def _pad8(data: bytes) -> bytes:
    return data + bytes([_PAD]) * (8 - len(data))


class J1939Node:
    """A J1939 node on its own thread (module doc). ``clock``: monotonic seconds (tests may
    drive :meth:`begin` and :meth:`poll` themselves without :meth:`start`)."""

    def __init__(self, config: NodeConfig, link: Link, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.link = link
        self.clock = clock
        self._name = config.name.to_int()
        self.address: int | None = None  #: the claimed address (None: claiming / cannot claim)
        self.state: str = "claiming"  #: "claiming" | "claimed" | "cannot_claim"
        self._claiming: int | None = None  #: the address being claimed (or held)
        self._claim_until = 0.0
        #: when the delayed Cannot Claim that answers a Request goes out (None: none due)
        self._cannot_claim_due: float | None = None
        self._rng = random.Random(config.delay_seed if config.delay_seed is not None
                                  else self._name)
        self.commanded = 0  #: Commanded Address messages for this NAME that moved the node
        #: addresses claimed by other nodes -> their NAME
        self.peers: dict[int, int] = {}
        self._providers: dict[int, Callable[[int], bytes | None]] = {}
        self._subscribers: dict[int, list[Callable[[bytes, int, int], None]]] = {}
        self._address_callbacks: list[Callable[[int | None, str], None]] = []
        #: periodic callbacks: [period [s], next due (None: not started), callback]
        self._timers: list[list] = []
        self._outbox: deque[tuple[int, bytes, int, int]] = deque(maxlen=256)
        self._tx_cm: dict[int, _TxSession] = {}  #: RTS/CTS out, by destination
        self._bam_queue: deque[_TxSession] = deque(maxlen=64)
        self._bam: _TxSession | None = None
        self._rx: dict[tuple[int, int], _RxSession] = {}  #: by (source, destination)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  #: guards the registries against the node thread
        self.send_errors = 0  #: PDUs the link refused (counted, the node goes on)
        self.tp_aborts = 0  #: TP sessions aborted (sent or received Abort, timeouts)
        self.callback_errors = 0  #: on_pgn / on_address / provide callbacks that raised
        self.begun = False
        for pgn in (PGN_REQUEST, PGN_ADDRESS_CLAIMED, PGN_ACKNOWLEDGMENT, PGN_TP_CM, PGN_TP_DT,
                    PGN_COMMANDED_ADDRESS):
            self._listen(pgn)

    # ------------------------------------------------------------------ application API
    def send_pgn(self, pgn: int, data: bytes, destination: int = GLOBAL_ADDRESS,
                 priority: int = 6) -> bool:
        """Queue ``data`` of ``pgn`` for the node's thread: one frame up to 8 bytes, else
        BAM (to global) or RTS/CTS (to ``destination``); False when the node has no address
        (or the message is longer than the transport protocol carries)."""
        if self.address is None or len(data) > TP_MAX_BYTES:
            return False
        self._outbox.append((pgn, bytes(data), destination, priority))
        self._wake.set()
        return True

    def provide(self, pgn: int, respond: Callable[[int], bytes | None]) -> None:
        """Answer a Request for ``pgn``: ``respond(requester_sa)`` gives the payload, None
        for a NACK, or :data:`ACKNOWLEDGE` for a positive Acknowledgment (neither to a
        request sent to global)."""
        with self._lock:
            self._providers[pgn] = respond

    def on_pgn(self, pgn: int, callback: Callable[[bytes, int, int], None]) -> None:
        """Call ``callback(data, source, destination)`` for every received PDU of ``pgn``
        (reassembled TP messages included). Register before :meth:`start` when the node
        receives through the service's routes (the bus filters are set at build time)."""
        with self._lock:
            self._subscribers.setdefault(pgn, []).append(callback)
        self._listen(pgn)

    def on_address(self, callback: Callable[[int | None, str], None]) -> None:
        """Call ``callback(address, state)`` whenever the claimed address or the state
        changes (address None while claiming and after Cannot Claim)."""
        with self._lock:
            self._address_callbacks.append(callback)

    def every(self, period_s: float, callback: Callable[[], None]) -> None:
        """Call ``callback()`` on the node's thread every ``period_s`` [s] from :meth:`start`
        (a cyclic message such as DM1, a counter copied to the status); a late call is not
        repeated to catch up."""
        if not period_s > 0.0:
            raise ValueError(f"J1939 node: timer period {period_s!r} s must be > 0")
        with self._lock:
            self._timers.append([float(period_s), None, callback])
        self._wake.set()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Send the first Address Claimed and run the node's thread."""
        if self._thread is not None:
            return
        self.link.open(self._wake.set)
        self.begin(self.clock())
        self._thread = threading.Thread(target=self._run, name="j1939-node", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and the link (a second call does nothing)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.link.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            try:
                self.poll(now)
            except Exception:  # the node goes on; the bug is logged
                log.exception("J1939 node: internal error")
            wait = self._next_deadline() - self.clock()
            self._wake.wait(timeout=min(max(wait, 0.0), 0.5))
            self._wake.clear()

    def _listen(self, pgn: int) -> None:
        listen = getattr(self.link, "listen", None)
        if listen is not None:
            listen(pgn)

    # ------------------------------------------------------------------ the work
    def begin(self, now: float) -> None:
        """Claim the preferred address (J1939-81): Address Claimed now, usable after
        :data:`CLAIM_WAIT_S` without contention."""
        self.begun = True
        self._claim(self.config.preferred_address, now)

    def poll(self, now: float) -> None:
        """Handle what arrived, what the application queued and the timers due at ``now``."""
        for pdu in self.link.receive():
            self._on_pdu(pdu, now)
        if self.state == "claiming" and self._claiming is not None and now >= self._claim_until:
            self._claimed(self._claiming)
        due = self._cannot_claim_due
        if due is not None and now >= due:
            self._cannot_claim_due = None
            if self.state == "cannot_claim":
                self._send_cannot_claim()
        while self._outbox:
            pgn, data, dst, prio = self._outbox.popleft()
            if self.address is not None:
                self._transmit(pgn, data, dst, prio, now)
        self._tp_timers(now)
        self._run_timers(now)

    def _run_timers(self, now: float) -> None:
        with self._lock:
            timers = list(self._timers)
        for t in timers:
            if t[1] is None:
                t[1] = now + t[0]
            elif now >= t[1]:
                due = t[1] + t[0]
                t[1] = due if due > now else now + t[0]
                try:
                    t[2]()
                except Exception:  # the application's bug, not the node's
                    self.callback_errors += 1
                    log.exception("J1939 timer callback failed")

    def _next_deadline(self) -> float:
        t = [self._claim_until] if self.state == "claiming" else []
        if self._cannot_claim_due is not None:
            t.append(self._cannot_claim_due)
        t += [x[1] for x in self._timers if x[1] is not None]
        t += [s.deadline for s in self._tx_cm.values()]
        t += [s.deadline for s in self._rx.values()]
        if self._bam is not None:
            t.append(self._bam.deadline)
        return min(t) if t else self.clock() + 0.5

    def _send(self, pgn: int, data: bytes, source: int, destination: int,
              priority: int) -> bool:
        try:
            self.link.send(pgn, data, source, destination, priority)
            return True
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 100 == 0:
                log.warning("J1939: sending PGN 0x%05X failed (%d so far): %s", pgn,
                            self.send_errors, exc)
            return False

    def _notify_address(self) -> None:
        with self._lock:
            callbacks = list(self._address_callbacks)
        for cb in callbacks:
            try:
                cb(self.address, self.state)
            except Exception:  # the application's bug, not the node's
                self.callback_errors += 1
                log.exception("J1939 on_address callback failed")

    # ------------------------------------------------------------------ address claim
    def _claim(self, address: int, now: float) -> None:
        self._claiming = address
        self._claim_until = now + CLAIM_WAIT_S
        self._cannot_claim_due = None
        changed = self.address is not None or self.state != "claiming"
        self.address, self.state = None, "claiming"
        self.link.set_address(address)
        self._send_claim(address)
        log.info("J1939: claiming address 0x%02X (NAME 0x%016X)", address, self._name)
        if changed:
            self._notify_address()

    def _send_claim(self, address: int) -> None:
        self._send(PGN_ADDRESS_CLAIMED, self.config.name.to_bytes(), address, GLOBAL_ADDRESS,
                   CLAIM_PRIORITY)

    def _claimed(self, address: int) -> None:
        self.address, self.state = address, "claimed"
        log.info("J1939: address 0x%02X claimed", address)
        self._notify_address()

    def _cannot_claim(self, why: str) -> None:
        self._claiming = None
        self.address, self.state = None, "cannot_claim"
        self.link.set_address(None)
        self._send_cannot_claim()
        log.error("J1939: cannot claim an address (%s); NAME 0x%016X", why, self._name)
        self._notify_address()

    def _send_cannot_claim(self) -> None:
        self._send(PGN_ADDRESS_CLAIMED, self.config.name.to_bytes(), NULL_ADDRESS,
                   GLOBAL_ADDRESS, CLAIM_PRIORITY)

    def _on_commanded_address(self, pdu: Pdu, now: float) -> None:
        """Commanded Address (J1939-81): a node commanded to a new address claims it, when
        the NAME in the message is its own and it is command configurable; the claim then
        runs as any other (250 ms, contention by NAME)."""
        d = pdu.data
        if len(d) < COMMANDED_ADDRESS_BYTES or int.from_bytes(d[:NAME_BYTES],
                                                              "little") != self._name:
            return
        new = d[NAME_BYTES]
        if not self.config.accepts_commanded_address:
            log.warning("J1939: Commanded Address 0x%02X from 0x%02X ignored: this node is "
                        "not command configurable (docs/spec/j1939.md)", new, pdu.source)
            return
        if new >= NULL_ADDRESS:
            log.warning("J1939: Commanded Address 0x%02X from 0x%02X ignored: not a node "
                        "address (0..253)", new, pdu.source)
            return
        if new == self._claiming and self.state != "cannot_claim":
            return  # there already (or claiming it)
        self.commanded += 1
        log.info("J1939: commanded to address 0x%02X by 0x%02X", new, pdu.source)
        self.peers.pop(new, None)  # whoever held it answers our claim if its NAME wins
        self._claim(new, now)

    def _free_address(self) -> int | None:
        lo, hi = self.config.address_range
        for a in range(lo, hi + 1):
            if a not in self.peers and a != self._claiming:
                return a
        return None

    def _on_claim(self, pdu: Pdu, now: float) -> None:
        if len(pdu.data) != NAME_BYTES:
            return
        other = int.from_bytes(pdu.data, "little")
        if pdu.source >= NULL_ADDRESS:
            return  # another node's Cannot Claim: it holds no address
        if other == self._name:
            return  # our own claim (a loop-back)
        # the address this node had noted for that NAME is free again
        for a, n in list(self.peers.items()):
            if n == other and a != pdu.source:
                del self.peers[a]
        self.peers[pdu.source] = other
        if pdu.source != self._claiming or self.state == "cannot_claim":
            return
        if self._name < other:  # our NAME has the higher priority: say so again
            self._send_claim(pdu.source)
            return
        lost = pdu.source
        log.warning("J1939: address 0x%02X lost to NAME 0x%016X", lost, other)
        if not self.config.name.arbitrary_address_capable:
            self._cannot_claim(f"address 0x{lost:02X} taken by NAME 0x{other:016X} and this "
                               "NAME is not arbitrary-address capable")
            return
        new = self._free_address()
        if new is None:
            lo, hi = self.config.address_range
            self._cannot_claim(f"address 0x{lost:02X} taken and no free address in "
                               f"0x{lo:02X}..0x{hi:02X}")
            return
        self._claim(new, now)

    # ------------------------------------------------------------------ requests
    def _on_request(self, pdu: Pdu, now: float) -> None:
        if len(pdu.data) < 3:
            return
        pgn = int.from_bytes(pdu.data[:3], "little")
        to_us = pdu.destination != GLOBAL_ADDRESS
        if pgn == PGN_ADDRESS_CLAIMED:
            if self.state == "cannot_claim":
                if self._cannot_claim_due is None:  # after the pseudo-random delay
                    self._cannot_claim_due = now + CANNOT_CLAIM_DELAY_STEP_S * (
                        self._rng.randrange(CANNOT_CLAIM_DELAY_STEPS))
            elif self._claiming is not None:
                self._send_claim(self._claiming)
            return
        if self.address is None:
            return
        with self._lock:
            respond = self._providers.get(pgn)
        payload: bytes | None = None
        if respond is not None:
            try:
                payload = respond(pdu.source)
            except Exception:  # a provider's bug: NACK, not a dead node
                self.callback_errors += 1
                log.exception("J1939 provider for PGN 0x%05X failed", pgn)
        if payload == ACKNOWLEDGE:
            if to_us:
                self._send(PGN_ACKNOWLEDGMENT, bytes([ACK_POSITIVE, _PAD, _PAD, _PAD,
                                                      pdu.source]) + _pgn_bytes(pgn),
                           self.address, GLOBAL_ADDRESS, 6)
        elif payload is not None:
            dst = pdu.source if to_us and pdu.source < NULL_ADDRESS else GLOBAL_ADDRESS
            self._transmit(pgn, payload, dst, 6, now)
        elif to_us and self.config.nack_unsupported:
            self._send(PGN_ACKNOWLEDGMENT,
                       bytes([ACK_NACK, _PAD, _PAD, _PAD, pdu.source]) + _pgn_bytes(pgn),
                       self.address, GLOBAL_ADDRESS, 6)

    # ------------------------------------------------------------------ dispatch
    def _on_pdu(self, pdu: Pdu, now: float) -> None:
        if pdu.pgn == PGN_ADDRESS_CLAIMED:
            self._on_claim(pdu, now)
            self._deliver(pdu)
            return
        ours = pdu.destination == GLOBAL_ADDRESS or (
            self.address is not None and pdu.destination == self.address)
        if not ours:
            return
        if pdu.pgn == PGN_REQUEST:
            self._on_request(pdu, now)
        elif pdu.pgn == PGN_COMMANDED_ADDRESS:
            self._on_commanded_address(pdu, now)
        elif pdu.pgn == PGN_TP_CM and not self.link.carries_tp:
            self._on_tp_cm(pdu, now)
        elif pdu.pgn == PGN_TP_DT and not self.link.carries_tp:
            self._on_tp_dt(pdu, now)
        else:
            self._deliver(pdu)

    def _deliver(self, pdu: Pdu) -> None:
        with self._lock:
            callbacks = list(self._subscribers.get(pdu.pgn, ()))
        for cb in callbacks:
            try:
                cb(pdu.data, pdu.source, pdu.destination)
            except Exception:  # the application's bug, not the node's
                self.callback_errors += 1
                log.exception("J1939 on_pgn callback for PGN 0x%05X failed", pdu.pgn)

    # ------------------------------------------------------------------ transport: send
    def _transmit(self, pgn: int, data: bytes, dst: int, prio: int, now: float) -> None:
        src = self.address
        if src is None:
            return
        if len(data) <= 8 or self.link.carries_tp:
            self._send(pgn, data, src, dst, prio)
            return
        packets = -(-len(data) // TP_PACKET_BYTES)
        s = _TxSession(pgn, data, dst, packets)
        size = len(data).to_bytes(2, "little")
        if dst == GLOBAL_ADDRESS:
            if self._bam is None:
                self._start_bam(s, now)
            else:
                self._bam_queue.append(s)
            return
        if dst in self._tx_cm:  # one RTS/CTS session per destination (J1939-21)
            self._abort(src, dst, self._tx_cm.pop(dst).pgn, ABORT_RESOURCES)
        s.deadline = now + T3_S
        self._tx_cm[dst] = s
        self._send(PGN_TP_CM, bytes([TP_RTS, *size, packets, 0xFF]) + _pgn_bytes(pgn),
                   src, dst, TP_PRIORITY)

    def _start_bam(self, s: _TxSession, now: float) -> None:
        assert self.address is not None
        size = len(s.data).to_bytes(2, "little")
        self._bam = s
        s.deadline = now + BAM_PACKET_GAP_S
        self._send(PGN_TP_CM, bytes([TP_BAM, *size, s.packets, _PAD]) + _pgn_bytes(s.pgn),
                   self.address, GLOBAL_ADDRESS, TP_PRIORITY)

    def _send_dt(self, s: _TxSession, seq: int, dst: int) -> None:
        assert self.address is not None
        chunk = s.data[(seq - 1) * TP_PACKET_BYTES:seq * TP_PACKET_BYTES]
        self._send(PGN_TP_DT, _pad8(bytes([seq]) + chunk), self.address, dst, TP_PRIORITY)

    def _abort(self, src: int, dst: int, pgn: int, reason: int) -> None:
        self.tp_aborts += 1
        self._send(PGN_TP_CM, bytes([TP_ABORT, reason, _PAD, _PAD, _PAD]) + _pgn_bytes(pgn),
                   src, dst, TP_PRIORITY)

    def _tp_timers(self, now: float) -> None:
        b = self._bam
        if b is not None and now >= b.deadline:
            if self.address is None:
                self._bam = None
            else:
                self._send_dt(b, b.next_packet, GLOBAL_ADDRESS)
                b.next_packet += 1
                b.deadline = now + BAM_PACKET_GAP_S
                if b.next_packet > b.packets:
                    self._bam = None
            if self._bam is None and self._bam_queue and self.address is not None:
                self._start_bam(self._bam_queue.popleft(), now)
        for dst, s in list(self._tx_cm.items()):
            if now >= s.deadline:
                del self._tx_cm[dst]
                log.warning("J1939 TP: no CTS / EndOfMsgAck from 0x%02X for PGN 0x%05X "
                            "(T3/T4): aborted", dst, s.pgn)
                if self.address is not None:
                    self._abort(self.address, dst, s.pgn, ABORT_TIMEOUT)
        for key, r in list(self._rx.items()):
            if now >= r.deadline:
                del self._rx[key]
                self.tp_aborts += 1
                log.warning("J1939 TP: message PGN 0x%05X from 0x%02X timed out (T1/T2)",
                            r.pgn, r.source)
                if r.destination != GLOBAL_ADDRESS and self.address is not None:
                    self._abort(self.address, r.source, r.pgn, ABORT_TIMEOUT)

    # ------------------------------------------------------------------ transport: receive
    def _on_tp_cm(self, pdu: Pdu, now: float) -> None:
        d = pdu.data
        if len(d) < 8:
            return
        ctrl, pgn = d[0], int.from_bytes(d[5:8], "little")
        src, dst = pdu.source, pdu.destination
        if ctrl == TP_BAM and dst == GLOBAL_ADDRESS:
            size, packets = int.from_bytes(d[1:3], "little"), d[3]
            if self._valid_size(size, packets):
                self._rx[(src, GLOBAL_ADDRESS)] = _RxSession(pgn, size, packets, src,
                                                             GLOBAL_ADDRESS,
                                                             deadline=now + T1_S)
        elif ctrl == TP_RTS and dst != GLOBAL_ADDRESS and self.address is not None:
            size, packets = int.from_bytes(d[1:3], "little"), d[3]
            if not self._valid_size(size, packets):
                self._abort(self.address, src, pgn, ABORT_RESOURCES)
                return
            r = _RxSession(pgn, size, packets, src, dst)
            self._rx[(src, dst)] = r  # a new RTS replaces an open session (J1939-21)
            self._send_cts(r, d[4], now)
        elif ctrl in (TP_CTS, TP_EOM_ACK, TP_ABORT) and dst != GLOBAL_ADDRESS:
            self._on_tp_reply(ctrl, d, src, pgn, now)

    @staticmethod
    def _valid_size(size: int, packets: int) -> bool:
        return 8 < size <= TP_MAX_BYTES and packets == -(-size // TP_PACKET_BYTES)

    def _send_cts(self, r: _RxSession, max_per_cts: int, now: float) -> None:
        assert self.address is not None
        n = min(self.config.cts_window_packets, max_per_cts or 0xFF,
                r.packets - r.next_packet + 1)
        r.window_end = r.next_packet + n - 1
        r.deadline = now + T2_S
        self._send(PGN_TP_CM, bytes([TP_CTS, n, r.next_packet, _PAD, _PAD])
                   + _pgn_bytes(r.pgn), self.address, r.source, TP_PRIORITY)

    def _on_tp_reply(self, ctrl: int, d: bytes, src: int, pgn: int, now: float) -> None:
        s = self._tx_cm.get(src)
        if s is None or s.pgn != pgn or self.address is None:
            return
        if ctrl == TP_ABORT:
            del self._tx_cm[src]
            self.tp_aborts += 1
            log.warning("J1939 TP: 0x%02X aborted PGN 0x%05X (reason %d)", src, pgn, d[1])
        elif ctrl == TP_EOM_ACK:
            del self._tx_cm[src]
        elif ctrl == TP_CTS:
            n, first = d[1], d[2]
            if n == 0:  # hold the connection open
                s.deadline = now + T4_S
                return
            if not 1 <= first <= s.packets:
                del self._tx_cm[src]
                self._abort(self.address, src, pgn, ABORT_RESOURCES)
                return
            last = min(first + n - 1, s.packets)
            for seq in range(first, last + 1):
                self._send_dt(s, seq, src)
            s.next_packet = last + 1
            s.deadline = self.clock() + T3_S

    def _on_tp_dt(self, pdu: Pdu, now: float) -> None:
        key = (pdu.source, pdu.destination)
        r = self._rx.get(key)
        d = pdu.data
        if r is None or len(d) < 2 or d[0] != r.next_packet:
            return  # not in a session, or out of order (the timers end it)
        r.buf += d[1:8]
        r.next_packet += 1
        r.deadline = now + T1_S
        if r.next_packet > r.packets:
            del self._rx[key]
            data = bytes(r.buf[:r.size])
            if r.destination != GLOBAL_ADDRESS and self.address is not None:
                size = r.size.to_bytes(2, "little")
                self._send(PGN_TP_CM, bytes([TP_EOM_ACK, *size, r.packets, _PAD])
                           + _pgn_bytes(r.pgn), self.address, r.source, TP_PRIORITY)
            pdu = Pdu(r.pgn, data, r.source, r.destination)
            if r.pgn == PGN_COMMANDED_ADDRESS:
                self._on_commanded_address(pdu, now)
            else:
                self._deliver(pdu)
        elif r.destination != GLOBAL_ADDRESS and r.next_packet > r.window_end:
            self._send_cts(r, 0xFF, now)
