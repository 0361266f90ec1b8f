"""One node's end of the CAN frames: a :class:`Sender` (TX alive counters, CRC, range checks)
and a :class:`Receiver` (E2E checks, counter state, reject reasons) over one shared, immutable
:class:`~hil.can.dbc.Database`. :class:`Codec` bundles the two for a node.

Sending (:meth:`Sender.encode`): physical values -> range check (or clipping with
``clip=True``, counted) -> raw integers -> the compiled layout -> the per-message alive
counter and the CRC are filled in (:mod:`hil.can.e2e`). Receiving (:meth:`Receiver.decode`):
checks in this order, the first failure rejects the frame and is counted with its reason,
nothing is ever raised:

1. ``unknown_id``: no message with this identifier (and frame format) in the DBC, or an error
   frame; remote frames and frames with a DLC different from the DBC's are ``length``;
2. ``length``: data length differs from the DBC's message length;
3. ``crc``: the CRC over data ID + payload does not match the last byte;
4. ``counter_repeat`` / ``counter_jump``: the alive-counter rule of :class:`hil.can.e2e.E2EState`
   (a jump moves the reference, so one lost frame costs one rejected frame; the first frame,
   or the first after a gap longer than the message's timeout, is accepted as a resync);
5. ``out_of_range``: any signal's raw value outside the DBC's ``[min|max]`` (checked on the
   integer grid, so values exactly at min/max pass).

Source-address trust (J1939): cantools and the DBC match whole 29-bit identifiers, so a
frame whose PGN is a DBC message's but whose source address is not the one trusted for that
message (the DBC's, or the sender's claimed address: :meth:`Receiver.trust_source`) is not
"unknown": it is rejected as ``source`` (counted per message and in
:attr:`Receiver.source_rejects`) and never decoded; the genuine sender's state is untouched.
A node that claimed another address stamps it into its frames' identifiers
(:meth:`Sender.set_source`).

Range checks and scaling are done on raw integers (``raw = round((value - offset)/scale)``),
so a value on the resolution grid survives a round trip exactly (to the float nearest to
``raw*scale + offset``).

Thread safety: :meth:`Receiver.decode` and :meth:`Receiver.reset_rx` share one lock (another
thread may read counters while the control thread decodes); :meth:`Sender.encode` of one
message must be called from one thread at a time.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import can

from hil.can.dbc import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    Database,
    DbcError,
    EncodeError,
    MessageSpec,
    SignalSpec,
    load_dbc,
)
from hil.can.e2e import CounterCheck, E2EState, TxCounter, crc8_continue
from hil.can.routes import pgn_of, source_of

__all__ = [
    "ERROR_FRAME", "REASONS", "UNKNOWN_MESSAGE", "Codec", "DbcError", "EncodeError",
    "EncodeRangeError", "Frame", "Receiver", "RejectReason", "RxInfo", "Sender", "SignalSpec",
    "candump_line",
]

log = logging.getLogger("hil.can.codec")

UNKNOWN_MESSAGE = "<unknown>"  #: the rejects key under which unknown identifiers are counted
#: the "reason" an error frame (bus error report, hil.can.canstate) is returned with: not a
#: rejected frame, not counted as an unknown identifier; the service counts it by class
ERROR_FRAME = "error_frame"
DEFAULT_TIMEOUT_CYCLES = 3.0  #: resync after a gap of more than this many cycles
_BYTES = tuple(bytes((b,)) for b in range(256))  #: the one-byte strings (the CRC byte)
_REPEAT, _JUMP = CounterCheck.REPEAT, CounterCheck.JUMP  #: (per frame: no enum lookups)


class RejectReason(str, enum.Enum):
    """Why :meth:`Receiver.decode` rejected a frame (the values are the ``rejects`` keys)."""

    CRC = "crc"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_JUMP = "counter_jump"
    OUT_OF_RANGE = "out_of_range"
    LENGTH = "length"
    UNKNOWN_ID = "unknown_id"
    SOURCE = "source"  #: a DBC message's PGN from a source address not trusted for it
    DECODE_ERROR = "decode_error"  #: internal error while decoding (a bug; logged)


REASONS: tuple[str, ...] = tuple(r.value for r in RejectReason)


class EncodeRangeError(EncodeError):
    """A value to send is outside its signal's DBC range (or not a finite number)."""


class Frame(NamedTuple):
    """One accepted, decoded frame (immutable; a named tuple because one is built per
    received frame on the 200 Hz path and a tuple is the cheapest immutable record).

    Attributes:
        name: DBC message name.
        values: physical values of the data signals (DBC units; Counter and CRC excluded).
        t_rx: receive time passed to :meth:`Receiver.decode` [s].
        counter: the frame's alive counter (0..15).
    """

    name: str
    values: dict[str, float]
    t_rx: float
    counter: int


@dataclass
class RxInfo:
    """Receiver state of one message (read it through :meth:`Receiver.rx_info`).

    Attributes:
        last_frame: the last accepted frame (None = none since start or reset).
        last_reason: reason of the last rejection of this message (None = last frame accepted).
        valid: True when the newest frame of this message was accepted.
    """

    last_frame: Frame | None = None
    last_reason: str | None = None
    valid: bool = False


def _database(dbc: Database | str | Path | None,
              required: dict[str, tuple[str, ...]] | None) -> Database:
    if isinstance(dbc, Database):
        if required is not None:
            dbc.check_required(required)
        return dbc
    return load_dbc(dbc, required)


class _Lookups:
    """Read-only questions about the database, shared by Sender, Receiver and Codec."""

    db: Database

    @property
    def path(self) -> Path:
        return self.db.path

    @property
    def message_names(self) -> list[str]:
        """The DBC's message names, in file order."""
        return self.db.message_names

    def frame_id(self, name: str) -> int:
        """The message's CAN identifier (29-bit for extended frames, without flag bits)."""
        return self.db.spec(name).frame_id

    def is_extended(self, name: str) -> bool:
        """True when the message uses a 29-bit identifier."""
        return self.db.spec(name).is_extended

    def length(self, name: str) -> int:
        """The message's data length [bytes]."""
        return self.db.spec(name).length

    def cycle_time_s(self, name: str) -> float:
        """The message's ``GenMsgCycleTime`` [s]."""
        return self.db.spec(name).cycle_s

    def data_id(self, name: str) -> int:
        """The message's ``E2EDataID`` (0 for an unprotected message)."""
        return self.db.spec(name).data_id

    def is_protected(self, name: str) -> bool:
        """True when the message carries Counter, CRC and E2EDataID."""
        return self.db.spec(name).protected

    def signal_names(self, name: str) -> list[str]:
        """The message's data signal names (what :meth:`Sender.encode` needs)."""
        return list(self.db.spec(name).signal_map)

    def signal(self, name: str, signal: str) -> SignalSpec:
        """Scaling and limits of one data signal."""
        spec = self.db.spec(name)
        try:
            return spec.signal_map[signal]
        except KeyError:
            raise EncodeError(f"message {name} has no signal {signal!r}; it has "
                              f"{', '.join(spec.signal_map)}") from None

    def name_of(self, frame_id: int, is_extended: bool | None = None) -> str | None:
        """The message name of an identifier (None when unknown)."""
        return self.db.name_of(frame_id, is_extended)

    def quantize(self, name: str, values: dict[str, float]) -> dict[str, float]:
        """Physical values as a receiver would see them after a clipped encode and a decode
        (clipped to the range, rounded to the resolution); other keys pass unchanged."""
        sigs = self.db.spec(name).signal_map
        return {k: (sigs[k].quantize(float(v)) if k in sigs else v) for k, v in values.items()}


class Sender(_Lookups):
    """A node's transmit side: one alive counter per message, CRC, range checks, clip counts."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._tx: dict[str, TxCounter] = {n: TxCounter() for n in db.specs}
        #: the identifier each message goes out with: the DBC's, or with the source address
        #: this node claimed stamped in (:meth:`set_source`)
        self._frame_id: dict[str, int] = {n: s.frame_id for n, s in db.specs.items()}
        self.clipped: dict[str, dict[str, int]] = {
            n: dict.fromkeys(s.signal_map, 0) for n, s in db.specs.items()
        }
        self.clipped_total = 0  #: encodes (all messages) that saturated a value to its range
        #: frames per message with at least one value saturated to its range
        self.clipped_frames: dict[str, int] = dict.fromkeys(db.specs, 0)
        #: per Intel message: (a copy of the last values encoded, their payload integer
        #: without counter and CRC, the signals clipped): a repeat reuses the payload
        self._last: dict[str, tuple[dict[str, float], int, tuple[str, ...]]] = {}
        #: per message named in :meth:`reuse_frames`: [the last values tuple encode_args
        #: encoded on its layout (None: none yet), its payload integer, {alive counter: frame
        #: data}]; new values replace the entry, so it holds at most one frame per counter
        #: value (16) of the values being sent now
        self._frames: dict[str, list[Any]] = {}

    def encode(self, name: str, values: dict[str, float], timestamp: float = 0.0, *,
               clip: bool = False, counter: int | None = None) -> can.Message:
        """Build the frame of message ``name`` from physical ``values`` (DBC units).

        ``values`` must hold every data signal of the message (see :meth:`signal_names`) and
        nothing else; Counter and CRC are filled in: the counter is the message's TX counter
        (+1 modulo 16 per call) unless ``counter`` forces one (then the TX counter continues
        from it), the CRC per :mod:`hil.can.e2e`.

        With ``clip=False`` a value outside its DBC range raises :class:`EncodeRangeError`;
        with ``clip=True`` it is saturated to the range and counted in :attr:`clipped`.
        A non-finite value (NaN) raises in both modes (+-inf saturate with ``clip=True``).

        An Intel message is encoded on its compiled layout (one integer, shifts and masks;
        :meth:`_payload`); values equal to the message's last encode reuse that payload, so
        a periodic status that did not change costs only its counter and CRC (the clips it
        had are counted again, as a fresh encode counts them).
        """
        spec = self.db.specs.get(name) or self.db.spec(name)
        sigs = spec.signal_map
        if values.keys() != sigs.keys():
            missing = [s for s in sigs if s not in values]
            extra = [k for k in values if k not in sigs]
            raise EncodeError(f"message {name}: "
                              + (f"missing signal(s) {', '.join(missing)}" if missing else "")
                              + ("; " if missing and extra else "")
                              + (f"unknown signal(s) {', '.join(map(str, extra))}" if extra
                                 else "")
                              + f" (signals: {', '.join(sigs)})")
        if spec.intel:
            last = self._last.get(name)
            if last is not None and last[0] == values and (clip or not last[2]):
                x, clipped = last[1], last[2]
                if clipped:
                    per = self.clipped[name]
                    for sname in clipped:
                        per[sname] += 1
                    self.clipped_total += len(clipped)
                    self.clipped_frames[name] += 1
            else:
                x, clipped = self._payload(spec, values, clip)
                self._last[name] = (dict(values), x, clipped)
            n = spec.length
            if spec.protected:
                tx = self._tx[name]
                if counter is not None:
                    tx.set(counter)
                x |= tx.next() << spec.counter_field[1]  # type: ignore[index]
                buf = x.to_bytes(n, "little")
                data = buf[:-1] + _BYTES[spec.crc_of(buf)]  # type: ignore[misc,operator]
            else:
                data = x.to_bytes(n, "little")
            return can.Message(timestamp=timestamp, arbitration_id=self._frame_id[name],
                               is_extended_id=spec.is_extended, dlc=n, data=data,
                               is_rx=False, check=False)
        raw: dict[str, int] = {}
        any_clip = False
        for sname, value in values.items():
            s = sigs[sname]
            v = float(value)
            if v != v:  # NaN
                raise EncodeRangeError(f"message {name}: signal {sname} is NaN; "
                                       f"allowed [{s.minimum}, {s.maximum}] {s.unit}")
            if v == math.inf or v == -math.inf:  # one step beyond the range: clipped below
                r = s.raw_max + 1 if v > 0 else s.raw_min - 1
                out = True
            else:
                r = round((v - s.offset) / s.scale)
                out = r < s.raw_min or r > s.raw_max
            if out:
                if not clip:
                    raise EncodeRangeError(f"message {name}: signal {sname} = {v} {s.unit} is "
                                           f"outside [{s.minimum}, {s.maximum}] {s.unit}")
                r = s.raw_min if r < s.raw_min else s.raw_max
                self.clipped[name][sname] += 1
                self.clipped_total += 1
                any_clip = True
            raw[sname] = r
        if any_clip:
            self.clipped_frames[name] += 1
        if not spec.protected:
            data = bytes(spec.pack(raw))
        else:
            tx = self._tx[name]
            if counter is not None:
                tx.set(counter)
            raw[COUNTER_SIGNAL] = tx.next()
            raw[CRC_SIGNAL] = 0
            buf = spec.pack(raw)
            buf[-1] = crc8_continue(spec.crc_register, buf, len(buf) - 1)
            data = bytes(buf)
        return can.Message(timestamp=timestamp, arbitration_id=self._frame_id[name],
                           is_extended_id=spec.is_extended, dlc=spec.length, data=data,
                           is_rx=False, check=False)

    def encode_args(self, name: str, args: tuple[float, ...], timestamp: float = 0.0, *,
                    clip: bool = False) -> can.Message:
        """:meth:`encode` with the data signals' values given positionally, in the order of
        the message's :attr:`~hil.can.dbc.MessageSpec.signals` (the DBC's, Counter and CRC
        left out): the same frame, counter and clip counts. An Intel message whose values are
        all finite and in range is encoded on its written-out layout
        (:attr:`~hil.can.dbc.MessageSpec.payload_of`: no dict, no loop; the service's
        VALVE_CMD every tick); anything else (a value to clip, NaN, another layout) goes
        through :meth:`encode` with the values as a dict. For a message named in
        :meth:`reuse_frames`, values equal to the last tuple encoded on the layout reuse its
        payload, and the frame data of the same counter value once it was built (a status
        that did not change: a tuple compare and a lookup)."""
        spec = self.db.specs.get(name) or self.db.spec(name)
        last = self._frames.get(name)  # (None: a message without reuse, VALVE_CMD)
        if last is not None and (last[0] is args or last[0] == args):
            # the values of the last frame (in range: only those are kept): its payload, and
            # the frame data of this counter value when it was sent before
            c = self._tx[name].next()
            data = last[2].get(c)
            if data is None:
                data = last[2][c] = self._protected_data(spec, last[1], c)
            return can.Message(timestamp=timestamp, arbitration_id=self._frame_id[name],
                               is_extended_id=spec.is_extended, dlc=spec.length, data=data,
                               is_rx=False, check=False)
        payload_of = spec.payload_of
        x = -1
        if payload_of is not None and spec.protected and len(args) == len(spec.signals):
            try:
                x = payload_of(*args)
            except (ValueError, OverflowError):  # NaN, +-inf: the dict path decides
                x = -1
        if x < 0:
            return self.encode(name, dict(zip(spec.signal_map, args, strict=True)), timestamp,
                               clip=clip)
        # as encode's Intel branch for a protected message (counter, then CRC)
        n = spec.length
        c = self._tx[name].next()
        buf = (x | c << spec.counter_field[1]).to_bytes(n, "little")  # type: ignore[index]
        data = buf[:-1] + _BYTES[spec.crc_of(buf)]  # type: ignore[misc,operator]
        if last is not None and type(args) is tuple:  # (a list could change under the entry)
            last[0], last[1], last[2] = args, x, {c: data}
        return can.Message(timestamp=timestamp, arbitration_id=self._frame_id[name],
                           is_extended_id=spec.is_extended, dlc=n, data=data,
                           is_rx=False, check=False)

    def reuse_frames(self, names: Iterable[str]) -> None:
        """Keep the frames :meth:`encode_args` builds for the messages ``names`` while their
        values repeat (at most one per alive counter value): for periodic status messages
        whose values change rarely (the service's CTRL_STATUS and CTRL_HEALTH), not for a
        command that changes every frame."""
        for n in names:
            self._frames.setdefault(self.db.spec(n).name, [None, 0, {}])

    @staticmethod
    def _protected_data(spec: MessageSpec, x: int, counter: int) -> bytes:
        """The frame data of payload integer ``x`` (counter and CRC 0) with alive counter
        ``counter``: as :meth:`encode`'s Intel branch for a protected message (counter, then
        the CRC over the data ID and the other bytes; hil.can.e2e)."""
        buf = (x | counter << spec.counter_field[1]).to_bytes(  # type: ignore[index]
            spec.length, "little")
        return buf[:-1] + _BYTES[spec.crc_of(buf)]  # type: ignore[misc,operator]

    def retract(self, name: str) -> None:
        """The frame of ``name`` encoded last was never sent (the interface refused it): its
        alive counter goes to the next encode, so receivers see no gap."""
        tx = self._tx[name]
        tx.set(tx.peek - 1)

    def _payload(self, spec: MessageSpec, values: dict[str, float], clip: bool
                 ) -> tuple[int, tuple[str, ...]]:
        """The payload integer of an Intel message's data signals (counter and CRC 0) and
        the signals clipped; the checks, the rounding and the clip counts of the dict path
        of :meth:`encode`, in the order of ``values``."""
        name = spec.name
        encoders = spec.encoders
        x = 0
        clipped: list[str] = []
        for sname, value in values.items():
            start, mask, raw_min, raw_max, offset, scale = encoders[sname]
            v = float(value)
            if v != v:  # NaN
                s = spec.signal_map[sname]
                raise EncodeRangeError(f"message {name}: signal {sname} is NaN; "
                                       f"allowed [{s.minimum}, {s.maximum}] {s.unit}")
            if v == math.inf or v == -math.inf:  # one step beyond the range: clipped below
                r = raw_max + 1 if v > 0 else raw_min - 1
            else:
                r = round((v - offset) / scale)
            if r < raw_min or r > raw_max:
                if not clip:
                    s = spec.signal_map[sname]
                    raise EncodeRangeError(f"message {name}: signal {sname} = {v} {s.unit} is "
                                           f"outside [{s.minimum}, {s.maximum}] {s.unit}")
                r = raw_min if r < raw_min else raw_max
                self.clipped[name][sname] += 1
                self.clipped_total += 1
                clipped.append(sname)
            x |= (r & mask) << start
        if clipped:
            self.clipped_frames[name] += 1
        return x, tuple(clipped)

    def set_source(self, names: Iterable[str], address: int) -> None:
        """Send the 29-bit messages ``names`` from J1939 source ``address`` (0..253) from now
        on: the node claimed that address instead of the DBC's (J1939-81)."""
        if not 0 <= address <= 253:
            raise ValueError(f"J1939 source address {address} not in 0..253")
        for n in names:
            spec = self.db.spec(n)
            if spec.is_extended:
                self._frame_id[spec.name] = (spec.frame_id & ~0xFF) | address

    def frame_id_sent(self, name: str) -> int:
        """The identifier ``name`` goes out with now (the DBC's, or re-addressed)."""
        return self._frame_id[self.db.spec(name).name]

    def reset_tx(self, name: str | None = None, start: int = 0) -> None:
        """Restart the TX counter of ``name`` (all messages when None) at ``start``."""
        names = self.db.specs if name is None else (self.db.spec(name).name,)
        for n in names:
            self._tx[n].set(start)

    def clip_totals(self) -> dict[str, int]:
        """Encodes that saturated a value to its DBC range, per ``MESSAGE.signal`` (only the
        signals that were clipped at least once)."""
        return {f"{m}.{sig}": n for m, per in self.clipped.items() for sig, n in per.items()
                if n}


class Receiver(_Lookups):
    """A node's receive side: E2E counter state per message, validity, reject counts.

    Args:
        db: the shared database.
        timeout_cycles: a message whose last CRC-good frame is older than this many of its
            cycle times is re-synchronised (its next frame accepted whatever its counter).
        max_counter_delta: largest accepted counter increment (1: any lost frame rejects
            the frame after it; 2: one lost frame is tolerated, as AUTOSAR's MaxDeltaCounter).
    """

    def __init__(self, db: Database, *, timeout_cycles: float = DEFAULT_TIMEOUT_CYCLES,
                 max_counter_delta: int = 1) -> None:
        if not (math.isfinite(timeout_cycles) and timeout_cycles > 0):
            raise ValueError(f"timeout_cycles must be > 0, got {timeout_cycles}")
        if not 1 <= max_counter_delta <= 14:
            raise ValueError(f"max_counter_delta must be in 1..14, got {max_counter_delta}")
        self.db = db
        self._state: dict[str, E2EState] = {
            n: E2EState(timeout_s=timeout_cycles * s.cycle_s, max_delta=max_counter_delta)
            for n, s in db.specs.items()
        }
        self._rx: dict[str, RxInfo] = {n: RxInfo() for n in db.specs}
        #: the identifiers accepted, to their message: the DBC's, or with the source address
        #: the sender claimed (:meth:`trust_source`)
        self._ids: dict[tuple[int, bool], MessageSpec] = dict(db.by_id)
        #: 29-bit messages by PGN: a known PGN from an untrusted source is ``source``
        self._by_pgn: dict[int, MessageSpec] = {
            pgn_of(s.frame_id): s for s in db.specs.values() if s.is_extended}
        self.source_rejects = 0  #: frames rejected as ``source`` (all messages)
        self._lock = threading.Lock()
        self.rejects: dict[str, dict[str, int]] = {
            n: dict.fromkeys(REASONS, 0) for n in [*db.specs, UNKNOWN_MESSAGE]
        }
        self.accepted: dict[str, int] = dict.fromkeys(db.specs, 0)
        self.unknown_ids: dict[int, int] = {}  #: unknown identifier -> count (first 256 ids)
        self.last_reject: tuple[str, str] | None = None  #: (message name, reason) of the last
        #: rejects per reason over all messages, kept as they are counted (CTRL_STATUS reads
        #: them every cycle: no sum over every message's counters)
        self._reject_totals: dict[str, int] = dict.fromkeys(REASONS, 0)

    def timeout_s(self, name: str) -> float:
        """The resync gap of the message's counter check [s] (timeout_cycles x cycle time)."""
        return self._state[self.db.spec(name).name].timeout_s

    def decode(self, msg: can.Message, now: float) -> Frame | None:
        """Check and decode a received frame; None when rejected or unknown (counted).

        ``now`` is the receive time [s] from the caller's clock (it stamps the Frame and
        drives the counter-resync timeout). Never raises, whatever the frame holds.
        """
        return self.decode_with_reason(msg, now)[0]

    def decode_with_reason(self, msg: can.Message, now: float
                           ) -> tuple[Frame | None, str | None, str | None]:
        """Like :meth:`decode`, returning ``(frame, message name, reject reason)``.

        Accepted: ``(frame, name, None)``; rejected: ``(None, name, reason)`` with
        name = :data:`UNKNOWN_MESSAGE` for unknown identifiers. Never raises.
        """
        with self._lock:
            try:
                return self._decode(msg, now)
            except Exception:  # decode must never raise into the receive loop
                log.exception("internal error decoding %r", msg)
                return self._reject(UNKNOWN_MESSAGE, None, RejectReason.DECODE_ERROR.value)

    def _reject(self, name: str, spec: MessageSpec | None, reason: str
                ) -> tuple[None, str, str]:
        self.rejects[name][reason] += 1
        self._reject_totals[reason] += 1
        self.last_reject = (name, reason)
        if spec is not None:
            rx = self._rx[name]
            rx.valid = False
            rx.last_reason = reason
        return None, name, reason

    def _decode(self, msg: can.Message, now: float
                ) -> tuple[Frame | None, str | None, str | None]:
        fid = msg.arbitration_id
        spec = None
        if not msg.is_error_frame:
            spec = self._ids.get((fid, bool(msg.is_extended_id)))
        if spec is None:
            if msg.is_error_frame:
                return None, None, ERROR_FRAME
            if (msg.is_extended_id and not msg.is_error_frame
                    and (known := self._by_pgn.get(pgn_of(fid))) is not None):
                self.source_rejects += 1  # a spoofed or misaddressed sender: never decoded
                return self._reject(known.name, None, RejectReason.SOURCE.value)
            if len(self.unknown_ids) < 256 or fid in self.unknown_ids:
                self.unknown_ids[fid] = self.unknown_ids.get(fid, 0) + 1
            return self._reject(UNKNOWN_MESSAGE, None, RejectReason.UNKNOWN_ID.value)
        name = spec.name
        data = bytes(msg.data) if msg.data is not None else b""
        if msg.is_remote_frame or len(data) != spec.length or msg.dlc != spec.length:
            return self._reject(name, spec, RejectReason.LENGTH.value)
        counter = 0
        if spec.protected and spec.crc_of(data) != data[-1]:  # type: ignore[misc]
            return self._reject(name, spec, RejectReason.CRC.value)
        if spec.intel:  # the compiled layout: one integer, shifts and masks
            x = int.from_bytes(data, "little")
            if spec.protected:
                _n, cstart, cmask, _s = spec.counter_field  # type: ignore[misc]
                counter = (x >> cstart) & cmask
            raw = None
        else:
            raw = spec.unpack(data)
            if spec.protected:
                counter = int(raw[COUNTER_SIGNAL])
        if spec.protected:
            check = self._state[name].check(counter, now)
            if check is _REPEAT:
                return self._reject(name, spec, RejectReason.COUNTER_REPEAT.value)
            if check is _JUMP:
                return self._reject(name, spec, RejectReason.COUNTER_JUMP.value)
        if raw is None:  # the layout's own decode loop, written out (MessageSpec.values_of)
            values = spec.values_of(x)  # type: ignore[misc]
            if values is None:
                return self._reject(name, spec, RejectReason.OUT_OF_RANGE.value)
        else:
            values = {}
            for sname, _start, _mask, _sign, lo, hi, div, scale, offset in spec.decoders:
                r = raw[sname]
                if r < lo or r > hi:
                    return self._reject(name, spec, RejectReason.OUT_OF_RANGE.value)
                values[sname] = r / div + offset if div else r * scale + offset
        frame = Frame(name, values, now, counter)  # (positional: per frame, the cheaper call)
        self.accepted[name] += 1
        rx = self._rx[name]
        rx.last_frame = frame
        rx.last_reason = None
        rx.valid = True
        return frame, name, None

    def trust_source(self, names: Iterable[str], address: int) -> None:
        """Accept the 29-bit messages ``names`` only from J1939 source ``address`` from now
        on (the sender claimed it, J1939-81); the same PGN from any other address is
        rejected as ``source``. Thread-safe (the decode's lock)."""
        with self._lock:
            for n in names:
                spec = self.db.spec(n)
                if not spec.is_extended:
                    continue
                for key in [k for k, s in self._ids.items() if s is spec]:
                    del self._ids[key]
                self._ids[((spec.frame_id & ~0xFF) | address, True)] = spec

    def trusted_source(self, name: str) -> int | None:
        """The source address ``name`` is accepted from (None: an 11-bit message)."""
        spec = self.db.spec(name)
        with self._lock:
            return next((source_of(fid) for (fid, ext), s in self._ids.items()
                         if s is spec and ext), None)

    def reset_rx(self, name: str | None = None) -> None:
        """Forget the RX counter state of ``name`` (all messages when None): the next frame
        of that message is accepted as a resync. Counters of rejects/accepts are kept."""
        with self._lock:
            names: Iterable[str] = self.db.specs if name is None else (self.db.spec(name).name,)
            for n in names:
                self._state[n].reset()
                self._rx[n] = RxInfo()

    def rx_info(self, name: str) -> RxInfo:
        """A copy of the receiver state of one message (last accepted frame, validity)."""
        with self._lock:
            rx = self._rx[self.db.spec(name).name]
            return RxInfo(last_frame=rx.last_frame, last_reason=rx.last_reason, valid=rx.valid)

    def rejects_of(self, key: int | str, reason: str | None = None) -> int:
        """Rejects of one message (by name or identifier; unknown ids -> the unknown bucket),
        for one reason or (``reason=None``) all reasons."""
        if isinstance(key, str):
            name = key if key in self.rejects else UNKNOWN_MESSAGE
        else:
            name = self.name_of(key) or UNKNOWN_MESSAGE
        per = self.rejects[name]
        return sum(per.values()) if reason is None else per.get(reason, 0)

    def reject_totals(self) -> dict[str, int]:
        """Rejects per reason, summed over all messages (unknown ids included); a copy."""
        return dict(self._reject_totals)


class Codec(Receiver):
    """One node: a :class:`Receiver` and a :class:`Sender` over a shared database.

    Args:
        dbc: a :class:`~hil.can.dbc.Database` (shared), a DBC path, or None for the shipped
            ``dbc/excavator_swing.dbc`` (loaded once per process and shared).
        timeout_cycles, max_counter_delta: see :class:`Receiver`.
        required: message -> data signal names that must exist (None = the service's
            :data:`~hil.can.dbc.REQUIRED_SIGNALS`; ``{}`` for an unrelated DBC).

    Raises:
        DbcError: missing/unparsable file, or a message that violates the DBC rules.
    """

    def __init__(self, dbc: Database | str | Path | None = None, *,
                 timeout_cycles: float = DEFAULT_TIMEOUT_CYCLES, max_counter_delta: int = 1,
                 required: dict[str, tuple[str, ...]] | None = None) -> None:
        db = _database(dbc, required)
        super().__init__(db, timeout_cycles=timeout_cycles, max_counter_delta=max_counter_delta)
        self.sender = Sender(db)

    # the sending side
    def encode(self, name: str, values: dict[str, float], timestamp: float = 0.0, *,
               clip: bool = False, counter: int | None = None) -> can.Message:
        """See :meth:`Sender.encode`."""
        return self.sender.encode(name, values, timestamp, clip=clip, counter=counter)

    def reset_tx(self, name: str | None = None, start: int = 0) -> None:
        """See :meth:`Sender.reset_tx`."""
        self.sender.reset_tx(name, start)

    @property
    def clipped(self) -> dict[str, dict[str, int]]:
        return self.sender.clipped

    @property
    def clipped_total(self) -> int:
        return self.sender.clipped_total

    def clip_totals(self) -> dict[str, int]:
        """See :meth:`Sender.clip_totals`."""
        return self.sender.clip_totals()


def candump_line(msg: can.Message, channel: str = "vcan0") -> str:
    """One frame as a ``candump -L`` log line: ``(1700000000.000000) vcan0 0CFF2011#0011...``."""
    fid = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"({msg.timestamp:.6f}) {channel} {fid}#{bytes(msg.data).hex().upper()}"
