"""Frame and bus fault injection as a python-can bus wrapper: ``FaultInjectingBus(bus, ...)``
works the same around the virtual bus, ``swinghil``, python-can-remote or a real vcan0/can0.

A fault acts on the frames *sent* through the wrapper while ``start_s <= t < start_s +
duration_s`` on the wrapper's clock (injected: the emulator passes its plant time, so a
lockstep run is deterministic). Frame faults name a message (``message = None``: every one):

============== ============================================================================
kind            what the frame becomes
============== ============================================================================
drop            not sent
delay           sent ``param`` ms later (released by a later send at or after that time)
duplicate       sent twice
corrupt         one payload bit flipped (bit ``param``), CRC left as it was: the CRC fails
freeze_counter  the alive counter held at the last value sent before (CRC recomputed)
jump_counter    the alive counter advanced by ``param`` (default 5) extra steps (CRC ok)
out_of_range    the first data signal's raw value set beyond its DBC maximum (CRC ok)
wrong_length    the payload cut by one byte (the DLC says so too)
============== ============================================================================

Bus faults: ``silent`` (nothing is sent: bus-off-like), ``flood`` (high-priority foreign
frames, identifier 0x00000001, are sent beside every frame so that they take ``param`` of the
bus's bandwidth, e.g. 0.5).

Every fault's begin and end is recorded in :attr:`FaultInjectingBus.log` as
``(t, kind, message, "begin"|"end")`` so results and telemetry show cause and effect.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from hil.can.dbc import COUNTER_SIGNAL, CRC_SIGNAL, Database, MessageSpec, load_dbc
from hil.can.e2e import crc8_continue

FRAME_FAULTS = ("drop", "delay", "duplicate", "corrupt", "freeze_counter", "jump_counter",
                "out_of_range", "wrong_length")
BUS_FAULTS = ("silent", "flood")
KINDS = FRAME_FAULTS + BUS_FAULTS
TIME_EPS_S = 1e-9  #: fault edges are this much early (see Fault.active) [s]
FLOOD_ID = 0x00000001  #: the flood's identifier: 29-bit, the highest priority there is
#: bits of a worst-case extended frame with 8 data bytes (stuffing included, hil.can.busload)
FRAME_BITS = 160


class FaultError(ValueError):
    """A fault description is invalid (the message names the field and what is allowed)."""

    user_error = True


@dataclass(frozen=True)
class Fault:
    """One scheduled fault (see the module docstring). Times in seconds of the wrapper's
    clock; ``param``: delay [ms], bit index, counter steps or bus load fraction."""

    kind: str
    start_s: float
    duration_s: float
    message: str | None = None
    param: float = math.nan

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise FaultError(f"fault kind {self.kind!r}: allowed: {', '.join(KINDS)}")
        for name in ("start_s", "duration_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise FaultError(f"fault {self.kind}: {name} must be a finite number >= 0, "
                                 f"got {v!r}")
        if self.kind == "delay" and not (math.isfinite(self.param) and 0 < self.param <= 10000):
            raise FaultError("fault delay: param (the delay [ms]) must be in (0, 10000]")
        if self.kind == "flood" and not (math.isfinite(self.param) and 0 < self.param <= 1):
            raise FaultError("fault flood: param (the bus load fraction) must be in (0, 1]")

    def active(self, t: float) -> bool:
        """``start_s <= t < start_s + duration_s``, each edge 1 ns early, so that plant times
        summed from periods (2.0000000001) and ends summed from floats (0.01 + 0.05 =
        0.060000000000000005) meet where the numbers say."""
        return self.start_s - TIME_EPS_S <= t < self.start_s + self.duration_s - TIME_EPS_S


def parse_fault(text: str) -> Fault:
    """``KIND[:MESSAGE]@START+DURATION[=PARAM]`` (seconds; e.g. ``drop:SWING_STATE@2+0.05``,
    ``delay:VALVE_CMD@3+1=8``, ``silent@4+0.1``, ``flood@5+1=0.6``) -> :class:`Fault`."""
    try:
        head, _, rest = text.partition("@")
        when, _, param = rest.partition("=")
        start, _, dur = when.partition("+")
        kind, _, message = head.partition(":")
        return Fault(kind.strip(), float(start), float(dur), message.strip() or None,
                     float(param) if param else math.nan)
    except ValueError as exc:
        if isinstance(exc, FaultError):
            raise
        raise FaultError(f"fault {text!r}: expected KIND[:MESSAGE]@START+DURATION[=PARAM], "
                         "e.g. drop:SWING_STATE@2+0.05") from None


class FaultInjectingBus(can.BusABC):
    """Wraps ``bus``; faults act on what is sent through it (module docstring)."""

    def __init__(self, bus: can.BusABC, faults: Sequence[Fault], clock: Callable[[], float],
                 db: Database | None = None, bitrate: float = 500_000.0,
                 owns_bus: bool = True, **kwargs: Any) -> None:
        self.bus = bus
        self.owns_bus = owns_bus  #: shutdown() also shuts ``bus``
        self.faults = tuple(faults)
        self.clock = clock
        self.db = db or load_dbc()
        for f in self.faults:
            if f.message is not None and f.message not in self.db.specs:
                raise FaultError(f"fault {f.kind}: message {f.message!r} is not in the DBC; "
                                 f"known: {', '.join(self.db.message_names)}")
        self.bitrate = bitrate
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self._frozen: dict[tuple[int, str], int] = {}  #: (fault, message) -> held counter
        #: the counter last sent per message (tracked only when a counter freezes)
        self._last_counter: dict[str, int] = {}
        self._track_counters = any(f.kind == "freeze_counter" for f in self.faults)
        self._was_active = [False] * len(self.faults)
        self.log: list[tuple[float, str, str | None, str]] = []
        self.injected: dict[str, int] = dict.fromkeys(KINDS, 0)
        self._flood_credit = 0.0
        self.channel_info = f"fault injection on {getattr(bus, 'channel_info', bus)}"
        super().__init__(channel=str(getattr(bus, "channel", "") or "faults"), **kwargs)

    # ------------------------------------------------------------------ helpers
    def _update_log(self, t: float) -> list[int]:
        active = []
        for i, f in enumerate(self.faults):
            on = f.active(t)
            if on != self._was_active[i]:
                self.log.append((t, f.kind, f.message, "begin" if on else "end"))
                self._was_active[i] = on
            if on:
                active.append(i)
        return active

    def _reseal(self, spec: MessageSpec, raw: dict[str, int]) -> bytes:
        raw[CRC_SIGNAL] = 0
        buf = spec.pack(raw)
        buf[-1] = crc8_continue(spec.crc_register, buf, len(buf) - 1)
        return bytes(buf)

    def _mutate(self, i: int, f: Fault, msg: can.Message, spec: MessageSpec
                ) -> list[can.Message] | None:
        """The frames to send instead of ``msg`` for fault ``f`` (None: unchanged)."""
        data = bytes(msg.data)
        if f.kind == "drop":
            return []
        if f.kind == "duplicate":
            return [msg, _copy(msg, data)]
        if f.kind == "corrupt":
            bit = 0 if math.isnan(f.param) else int(f.param) % (8 * (len(data) - 1))
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            return [_copy(msg, bytes(b))]
        if f.kind == "wrong_length":
            return [_copy(msg, data[:-1])]
        if not spec.protected:
            return None
        raw = spec.unpack(data)
        if f.kind == "freeze_counter":  # the sender's counter stops: it repeats the last
            held = self._frozen.setdefault(  # one sent before the fault
                (i, spec.name), self._last_counter.get(spec.name, raw[COUNTER_SIGNAL]))
            raw[COUNTER_SIGNAL] = held
        elif f.kind == "jump_counter":
            steps = 5 if math.isnan(f.param) else int(f.param)
            raw[COUNTER_SIGNAL] = (raw[COUNTER_SIGNAL] + steps) % 16
        elif f.kind == "out_of_range":
            s = spec.signals[0]
            field = next(x for x in spec.fields if x[0] == s.name)
            beyond = s.raw_max + 1
            if beyond > field[2] >> (1 if field[3] else 0):  # no raw value beyond the range
                beyond = s.raw_min - 1
            raw[s.name] = beyond
        else:
            return None
        return [_copy(msg, self._reseal(spec, raw))]

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = self.clock()
        active = self._update_log(t)
        while self._delayed and self._delayed[0][0] <= t:  # delayed frames now due
            self.bus.send(heapq.heappop(self._delayed)[2], timeout)
        if any(self.faults[i].kind == "silent" for i in active):
            self.injected["silent"] += 1
            return
        spec = self.db.by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        out = [msg]
        for i in active:
            f = self.faults[i]
            if f.kind in BUS_FAULTS or spec is None:
                continue
            if f.message is not None and f.message != spec.name:
                continue
            if f.kind == "delay":
                self._seq += 1
                heapq.heappush(self._delayed, (t + f.param * 1e-3, self._seq, msg))
                self.injected["delay"] += 1
                out = []
                break
            changed = self._mutate(i, f, msg, spec)
            if changed is not None:
                self.injected[f.kind] += 1
                out = changed
                break
        for m in out:
            self.bus.send(m, timeout)
        if self._track_counters and spec is not None and spec.protected and out:
            sent = out[-1]
            if len(sent.data) == spec.length:
                self._last_counter[spec.name] = spec.unpack(bytes(sent.data))[COUNTER_SIGNAL]
        for i in active:
            f = self.faults[i]
            if f.kind == "flood":
                # foreign frames so that they take f.param of the bandwidth beside ours
                ours = FRAME_BITS * len(out)
                self._flood_credit += ours * f.param / max(1e-9, 1.0 - f.param) / FRAME_BITS
                while self._flood_credit >= 1.0:
                    self.bus.send(can.Message(arbitration_id=FLOOD_ID, is_extended_id=True,
                                              data=b"\xff" * 8), timeout)
                    self._flood_credit -= 1.0
                    self.injected["flood"] += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.bus.recv(timeout), False

    def fileno(self) -> int:
        return self.bus.fileno()

    def shutdown(self) -> None:
        """Shut the wrapper down, and the wrapped bus unless ``owns_bus`` was False."""
        if self._is_shutdown:
            return
        if self.owns_bus:
            self.bus.shutdown()
        super().shutdown()


def _copy(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, dlc=len(data), data=data,
                       is_rx=False, check=False)
