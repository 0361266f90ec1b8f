"""End-to-end (E2E) protection of swing-hil's CAN frames: CRC-8/SAE-J1850 and a 4-bit alive counter.

The scheme, exactly as the DBC (``dbc/excavator_swing.dbc``) states it, so any tool can check it:

- a 4-bit signal ``Counter`` that the sender increments by 1 modulo 16 per transmission;
- an 8-bit signal ``CRC`` that fills the last byte of the frame;
- ``CRC = CRC-8/SAE-J1850`` (polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no
  reflection; check value 0x4B for ASCII ``"123456789"``) over the two bytes of the message's
  16-bit data ID (DBC message attribute ``E2EDataID``), low byte first, followed by every payload
  byte except the CRC byte, in order (as AUTOSAR E2E profiles 1/2 do with their data IDs).

Receiver counter rule (:class:`E2EState`): with ``delta = (counter - reference) mod 16``,

- ``delta == 0``, or the counter up to ``replay_window`` (3) steps *behind* the reference:
  *repeat* (a stuck or duplicated sender, or a replay of an old frame) -> rejected, the
  reference is kept, gap or not (the window of AUTOSAR's E2E profiles); a replayed old frame
  therefore never moves the reference and never costs the genuine sender a frame;
- ``1 <= delta <= max_delta`` (default ``max_delta = 1``): accepted, reference := counter;
- otherwise: *jump* -> rejected, but the reference := counter, so one lost frame costs exactly
  one rejected frame (the one after the gap), and the next in-sequence frame is accepted again;
- no reference yet, or the last CRC-good frame was seen longer ago than the message's timeout:
  accepted as a *resync*, reference := counter — unless it is one of the repeats above (a
  genuine sender restarting on one of those 4 of 16 values loses a few frames).

The "last seen" time is that of the last frame whose length and CRC were good (whether the
counter check then passed or not), so a sender stuck on one counter value is rejected forever
and never re-admitted by the resync rule.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

CRC8_J1850_POLY = 0x1D  #: generator polynomial x^8 + x^4 + x^3 + x^2 + 1
CRC8_J1850_INIT = 0xFF  #: initial register value
CRC8_J1850_XOROUT = 0xFF  #: final XOR
CRC8_J1850_CHECK = 0x4B  #: CRC of b"123456789" (the catalogue check value)
COUNTER_MODULO = 16  #: the alive counter is 4 bits wide


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


_TABLE = _make_table(CRC8_J1850_POLY)


def crc8_j1850(data: bytes | bytearray | memoryview, init: int = CRC8_J1850_INIT) -> int:
    """CRC-8/SAE-J1850 of ``data`` (poly 0x1D, init ``init``, xorout 0xFF, not reflected).

    ``init`` is the register's start value (0xFF for the standard); the final XOR with 0xFF is
    always applied. Returns an int in 0..255.
    """
    reg = init & 0xFF
    table = _TABLE
    for b in data:
        reg = table[reg ^ b]
    return reg ^ CRC8_J1850_XOROUT


def crc8_register(data: bytes | bytearray | memoryview, init: int = CRC8_J1850_INIT) -> int:
    """The CRC register after ``data`` (no final XOR): the start value for
    :func:`crc8_continue`, so a constant prefix (the data ID) is processed once."""
    reg = init & 0xFF
    table = _TABLE
    for b in data:
        reg = table[reg ^ b]
    return reg


def crc8_continue(register: int, data: bytes | bytearray, n: int) -> int:
    """CRC-8/SAE-J1850 of (the prefix that left ``register``) + ``data[:n]``, final XOR
    applied: equal to ``crc8_j1850(prefix + data[:n])``."""
    reg = register
    table = _TABLE
    for i in range(n):
        reg = table[reg ^ data[i]]
    return reg ^ CRC8_J1850_XOROUT


def crc8_of_prefix(register: int, n: int) -> Callable[[bytes | bytearray], int]:
    """A function ``f(data)`` equal to ``crc8_continue(register, data, n)``, with the ``n``
    steps of the loop written out (one frame layout's CRC, per frame: no loop, no range,
    the register and the table bound once)."""
    if not 0 <= n <= 64:
        raise ValueError(f"n must be in 0..64, got {n}")
    body = "".join(f"    r = t[r ^ data[{i}]]\n" for i in range(n))
    src = (f"def crc(data):\n    t = _TABLE\n    r = {register & 0xFF}\n{body}"
           f"    return r ^ {CRC8_J1850_XOROUT}\n")
    ns: dict[str, Any] = {"_TABLE": _TABLE}
    exec(src, ns)  # (generated from integers only)
    fn: Callable[[bytes | bytearray], int] = ns["crc"]
    return fn


def data_id_bytes(data_id: int) -> bytes:
    """The two bytes of a 16-bit E2E data ID as they enter the CRC: low byte first."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID must be in 0..65535, got {data_id}")
    return bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))


def e2e_crc(data_id: int, payload_without_crc: bytes | bytearray | memoryview) -> int:
    """The ``CRC`` signal's value: CRC-8/SAE-J1850 over data ID (low byte first) + payload."""
    return crc8_j1850(data_id_bytes(data_id) + bytes(payload_without_crc))


class CounterCheck(enum.Enum):
    """Outcome of one receiver counter check."""

    OK = "ok"  #: next counter in sequence (or within max_delta)
    RESYNC = "resync"  #: first frame, or first after a gap longer than the timeout: accepted
    REPEAT = "counter_repeat"  #: same counter as the reference: rejected
    JUMP = "counter_jump"  #: counter skipped ahead (or back): rejected, reference moved


@dataclass
class E2EState:
    """Receiver-side alive-counter state of one message (see the module docstring for the rule).

    Attributes:
        timeout_s: gap after which the next frame is accepted as a resync [s].
        max_delta: largest accepted counter increment (1 = no frame may be lost).
        reference: counter of the last CRC-good frame that set the reference (None = none yet).
        last_seen_t: receive time of the last CRC-good frame [s] (None = none yet).
    """

    timeout_s: float
    max_delta: int = 1
    reference: int | None = None
    last_seen_t: float | None = None
    #: counters up to this many steps behind the reference are replays (AUTOSAR's window)
    replay_window: int = 3

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta <= COUNTER_MODULO - 2:
            raise ValueError(f"max_delta must be in 1..{COUNTER_MODULO - 2}, got {self.max_delta}")
        if not 0 <= self.replay_window <= COUNTER_MODULO - 2 - self.max_delta:
            raise ValueError(f"replay_window must be in 0..{COUNTER_MODULO - 2 - self.max_delta}"
                             f" with max_delta {self.max_delta}, got {self.replay_window}")

    def check(self, counter: int, now: float) -> CounterCheck:
        """Check ``counter`` received at ``now`` [s] and update the state. Never raises."""
        ref = self.reference
        last = self.last_seen_t
        self.last_seen_t = now
        if ref is not None:
            behind = (ref - counter) % COUNTER_MODULO
            if behind == 0 or behind <= self.replay_window:
                # the reference itself, or one of the few counters just before it: a replay
                # (or a duplicate) of an old frame, gap or not; the reference stays
                return CounterCheck.REPEAT
        if ref is None or last is None or now - last > self.timeout_s:
            self.reference = counter
            return CounterCheck.RESYNC
        delta = (counter - ref) % COUNTER_MODULO
        self.reference = counter
        if delta <= self.max_delta:
            return CounterCheck.OK
        return CounterCheck.JUMP

    def reset(self) -> None:
        """Forget the reference (after a known gap): the next frame is a resync."""
        self.reference = None
        self.last_seen_t = None


class TxCounter:
    """Sender-side alive counter: 0, 1, ..., 15, 0, ... (one value per transmission)."""

    __slots__ = ("_next",)

    def __init__(self, start: int = 0) -> None:
        self._next = start % COUNTER_MODULO

    def next(self) -> int:
        """The counter for this transmission; advances by 1 modulo 16."""
        value = self._next
        self._next = (value + 1) % COUNTER_MODULO
        return value

    def set(self, value: int) -> None:
        """Make ``value`` the next counter to send (fault injection, tests)."""
        self._next = value % COUNTER_MODULO

    @property
    def peek(self) -> int:
        """The counter the next transmission will carry."""
        return self._next
