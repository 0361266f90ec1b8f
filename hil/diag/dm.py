"""J1939-73 diagnostic messages of the fault memory: DM1 (active DTCs, once per second and on
change), DM2 (previously active, on request), DM3 and DM11 (clears, on request, answered
with an Acknowledgment); docs/spec/diagnostics.md.

Byte layout (J1939-73, "DM1"): byte 1 lamp status (bits 8-7 malfunction indicator lamp, 6-5
red stop lamp, 4-3 amber warning lamp, 2-1 protect lamp: 00 off, 01 on), byte 2 the lamps'
flash status (11 = do not flash, each), then 4 bytes per DTC: SPN bits 8-1, SPN bits 16-9,
SPN bits 19-17 in bits 8-6 with the FMI in bits 5-1, then the SPN conversion method bit
(0: the method of J1939-73 today) and the 7-bit occurrence count. No DTC: one all-zero DTC,
padded to 8 bytes with 0xFF. More than one DTC (> 8 bytes) goes by the transport protocol
(the J1939 node's BAM).

:class:`DiagnosticMessages` runs on a J1939 node (``send_pgn``/``provide``, hil/j1939/node.py)
and a :class:`~hil.diag.memory.FaultMemory`; its :meth:`~DiagnosticMessages.poll` is called
by the diagnostics thread (hil/diag/feed.py), the requests on the node's thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

from hil.diag.memory import DtcRecord, FaultMemory

__all__ = ["ACKNOWLEDGE", "ACK_POSITIVE", "PGN_ACKNOWLEDGMENT", "PGN_DM1", "PGN_DM2",
           "PGN_DM3", "PGN_DM11", "DiagnosticMessages", "DmDtc", "DmMessage",
           "acknowledgment", "decode_dm", "encode_dm", "lamp_byte"]

PGN_DM1 = 0xFECA  #: 65226 active diagnostic trouble codes, J1939-73
PGN_DM2 = 0xFECB  #: 65227 previously active diagnostic trouble codes, J1939-73
PGN_DM3 = 0xFECC  #: 65228 diagnostic data clear/reset of previously active DTCs, J1939-73
PGN_DM11 = 0xFED3  #: 65235 diagnostic data clear/reset for active DTCs, J1939-73
PGN_ACKNOWLEDGMENT = 0xE800  #: 59392 Acknowledgment, J1939-21
GLOBAL_ADDRESS = 0xFF  #: J1939-21 destination "all nodes"

DM1_PERIOD_S = 1.0  #: J1939-73: DM1 is broadcast once per second (and on a change)
DM_PRIORITY = 6  #: J1939-73: default priority of DM1/DM2
ACK_POSITIVE = 0  #: J1939-21 Acknowledgment control byte: positive acknowledgment
#: a provider's answer asking the J1939 node (hil/j1939/node.py ``ACKNOWLEDGE``) for a
#: positive Acknowledgment to a destination-specific request instead of data
ACKNOWLEDGE = b""
_PAD = 0xFF  #: unused bytes (J1939-21)
_FLASH_OFF = 0xFF  #: byte 2: every lamp "do not flash" (11 each), J1939-73
_LAMP_ON = 0b01  #: J1939-73 lamp status "on"
#: bit position of each lamp's 2-bit field in byte 1 (J1939-73): MIL 7-6 (never lit here)
_LAMP_SHIFT = {"protect": 0, "amber": 2, "red": 4, "mil": 6}
_OC_MASK = 0x7F  #: 7-bit occurrence count
_CM_BIT = 0x80  #: SPN conversion method (1: a deprecated method)


@dataclass(frozen=True)
class DmDtc:
    """One DTC field of a DM1/DM2: SPN, FMI, occurrence count and conversion method bit."""

    spn: int
    fmi: int
    oc: int
    cm: int = 0


@dataclass(frozen=True)
class DmMessage:
    """A decoded DM1/DM2: the lit lamps and the DTCs (none: the all-zero DTC)."""

    lamps: frozenset[str]
    dtcs: tuple[DmDtc, ...]


def lamp_byte(records: Iterable[DtcRecord]) -> int:
    """Byte 1 of a DM1/DM2: each lamp of an active record on (the MIL is never lit: no
    emission-related DTC here)."""
    b = 0
    for r in records:
        if r.active:
            b |= _LAMP_ON << _LAMP_SHIFT[r.defn.lamp]
    return b


def encode_dm(records: Sequence[DtcRecord], lamps_of: Iterable[DtcRecord] | None = None
              ) -> bytes:
    """The DM1/DM2 payload listing ``records`` (SPN, FMI, OC each); the lamp byte from
    ``lamps_of`` (default: ``records``). At least 8 bytes."""
    out = bytearray([lamp_byte(records if lamps_of is None else lamps_of), _FLASH_OFF])
    if not records:
        out += bytes(4)
    for r in records:
        spn, fmi = r.defn.spn, r.defn.fmi
        out += bytes([spn & 0xFF, (spn >> 8) & 0xFF, ((spn >> 16) & 0x07) << 5 | fmi,
                      min(r.occurrences, _OC_MASK)])
    while len(out) < 8:
        out.append(_PAD)
    return bytes(out)


def decode_dm(data: bytes) -> DmMessage:
    """A DM1/DM2 payload decoded (the all-zero DTC of "no DTC" left out); ValueError when
    it is shorter than 6 bytes."""
    if len(data) < 6:
        raise ValueError(f"DM1/DM2 of {len(data)} bytes: at least 6 expected")
    lamps = frozenset(name for name, shift in _LAMP_SHIFT.items()
                      if (data[0] >> shift) & 0b11 == _LAMP_ON)
    dtcs = []
    n = (len(data) - 2) // 4
    for k in range(n):
        b = data[2 + 4 * k: 6 + 4 * k]
        if b == bytes([_PAD] * 4):
            continue  # padding of a single-frame DM
        spn = b[0] | b[1] << 8 | (b[2] >> 5) << 16
        fmi, oc, cm = b[2] & 0x1F, b[3] & _OC_MASK, b[3] >> 7
        if spn == 0 and fmi == 0:
            continue
        dtcs.append(DmDtc(spn, fmi, oc, cm))
    return DmMessage(lamps, tuple(dtcs))


def acknowledgment(pgn: int, requester: int, control: int = ACK_POSITIVE) -> bytes:
    """An Acknowledgment (J1939-21) of a Request for ``pgn`` from ``requester``: control
    byte, group function (n/a), two reserved bytes, the requester's address, the PGN."""
    return bytes([control, _PAD, _PAD, _PAD, requester & 0xFF]) + (pgn & 0x3FFFF).to_bytes(
        3, "little")


class Node(Protocol):
    """What this needs of a J1939 node (hil/j1939/node.py)."""

    address: int | None

    def send_pgn(self, pgn: int, data: bytes, destination: int = ...,
                 priority: int = ...) -> bool: ...

    def provide(self, pgn: int, respond: Callable[[int], bytes | None]) -> None: ...


class DiagnosticMessages:
    """DM1/DM2/DM3/DM11 of ``memory`` on ``node``: the clears are done on the node's thread
    (a Request's answer) and acknowledged by the node (J1939-21: to a destination-specific
    request only); DM1 goes out from :meth:`poll`'s thread."""

    def __init__(self, node: Node, memory: FaultMemory, *,
                 period_s: float = DM1_PERIOD_S) -> None:
        self.node = node
        self.memory = memory
        self.period_s = period_s
        self._lock = threading.Lock()
        self._next_s: float | None = None
        self._sent_active: tuple[tuple[str, int], ...] | None = None
        self._changed = threading.Event()  #: a clear asks for a DM1 at the next poll
        self.dm1_sent = 0  #: DM1 messages handed to the node
        self.dm1_refused = 0  #: DM1 the node refused (no address yet, cannot claim)
        self.clears = {PGN_DM3: 0, PGN_DM11: 0}  #: clears done, by PGN
        node.provide(PGN_DM1, self._dm1_request)
        node.provide(PGN_DM2, self._dm2_request)
        node.provide(PGN_DM3, self._dm3_request)
        node.provide(PGN_DM11, self._dm11_request)

    # ------------------------------------------------------------------ payloads
    def dm1(self) -> bytes:
        """The DM1 payload now (active DTCs, their lamps)."""
        return encode_dm(self.memory.active())

    def dm2(self) -> bytes:
        """The DM2 payload now (previously active DTCs with their counts; the lamps lit
        now)."""
        return encode_dm(self.memory.previously_active(), self.memory.active())

    # ------------------------------------------------------------------ periodic DM1
    def poll(self, now_s: float) -> bool:
        """Send DM1 when its period is up or the active DTCs changed (``now_s``: a
        monotonic clock [s]); True if one was sent."""
        active = self.memory.active()
        sig = tuple((r.defn.key, r.occurrences) for r in active)
        with self._lock:
            due = (self._next_s is None or now_s >= self._next_s or sig != self._sent_active
                   or self._changed.is_set())
            if not due:
                return False
            if not self.node.send_pgn(PGN_DM1, encode_dm(active), GLOBAL_ADDRESS,
                                      DM_PRIORITY):
                self.dm1_refused += 1  # (no address yet: again at the next poll)
                return False
            self._changed.clear()
            self._next_s = now_s + self.period_s
            self._sent_active = sig
            self.dm1_sent += 1
            return True

    # ------------------------------------------------------------------ requests
    def _dm1_request(self, _requester: int) -> bytes:
        return self.dm1()

    def _dm2_request(self, _requester: int) -> bytes:
        return self.dm2()

    def _dm3_request(self, _requester: int) -> bytes:
        self.memory.clear_previously_active()
        return self._cleared(PGN_DM3)

    def _dm11_request(self, _requester: int) -> bytes:
        self.memory.clear_active()
        return self._cleared(PGN_DM11)

    def _cleared(self, pgn: int) -> bytes:
        self.clears[pgn] += 1
        self._changed.set()  # a new DM1 at the next poll
        return ACKNOWLEDGE

