"""Encode and decode swing-hil's CAN frames through cantools, with end-to-end protection.

The DBC (``dbc/excavator_swing.dbc``, :data:`dbc.DEFAULT_DBC`) is the one source of truth.
Sign conventions (stated once here and in the DBC's comments): ``omega > 0`` is
counter-clockwise seen from above; motor port 1 = port A is the inlet for ``omega > 0``;
solenoid A drives the spool to ``x_v > 0`` (P->A, B->T), hence toward ``omega > 0``; pressures
are absolute, in bar.

Sending (:meth:`Codec.encode`): physical values -> range check (or clipping with ``clip=True``)
-> raw integers -> cantools -> the per-message alive counter and the CRC are filled in
(:mod:`hil.can.e2e`). Receiving (:meth:`Codec.decode`): checks in this order, the first failure
rejects the frame and is counted with its reason, nothing is ever raised:

1. ``unknown_id``: no message with this identifier (and frame format) in the DBC, or an error
   frame; remote frames and frames with a DLC different from the DBC's are ``length``;
2. ``length``: data length differs from the DBC's message length;
3. ``crc``: the CRC over data ID + payload does not match the last byte;
4. ``counter_repeat`` / ``counter_jump``: the alive-counter rule of :class:`hil.can.e2e.E2EState`
   (a jump moves the reference, so one lost frame costs one rejected frame; the first frame,
   or the first after a gap longer than the message's timeout, is accepted as a resync);
5. ``out_of_range``: any signal's raw value outside the DBC's ``[min|max]`` (checked on the
   integer grid, so values exactly at min/max pass).

Range checks and scaling are done on raw integers (``raw = round((value - offset)/scale)``),
so a value on the resolution grid survives a round trip exactly (to the float nearest to
``raw*scale + offset``).

Thread safety: :meth:`decode` and :meth:`reset_rx` share one lock (a python-can Notifier
thread may decode while the control thread reads counters); :meth:`encode` of one message
must be called from one thread at a time.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools

from hil.can.e2e import CounterCheck, E2EState, TxCounter, crc8_j1850, data_id_bytes

log = logging.getLogger("hil.can.codec")

COUNTER_SIGNAL = "Counter"  #: name of the 4-bit alive counter signal
CRC_SIGNAL = "CRC"  #: name of the 8-bit CRC signal (last byte)
DATA_ID_ATTRIBUTE = "E2EDataID"  #: DBC message attribute holding the 16-bit data ID
CYCLE_ATTRIBUTE = "GenMsgCycleTime"  #: DBC message attribute, cycle time [ms]
UNKNOWN_MESSAGE = "<unknown>"  #: the rejects key under which unknown identifiers are counted
DEFAULT_TIMEOUT_CYCLES = 3.0  #: resync after a gap of more than this many cycles

#: Messages (and their data signals, besides Counter/CRC) the service and emulator rely on.
REQUIRED_SIGNALS: dict[str, tuple[str, ...]] = {
    "SWING_STATE": ("omega", "theta"),
    "MOTOR_PRESSURES": ("p1", "p2", "Ps"),
    "LINK_ANGLES": ("q1", "q2", "q3"),
    "OPERATOR_CMD": ("omega_input", "enable"),
    "VALVE_CMD": ("i_a", "i_b", "enable"),
    "CTRL_STATUS": (
        "state",
        "flt_swing_state_stale", "flt_swing_state_invalid",
        "flt_motor_pressures_stale", "flt_motor_pressures_invalid",
        "flt_link_angles_stale", "flt_link_angles_invalid",
        "flt_operator_cmd_stale", "flt_operator_cmd_invalid",
        "flt_step_error", "flt_recovery_pending", "flt_operator_disabled",
        "overruns", "rej_crc", "rej_counter", "rej_range", "rej_length",
    ),
}


class RejectReason(str, enum.Enum):
    """Why :meth:`Codec.decode` rejected a frame (the values are the ``rejects`` keys)."""

    CRC = "crc"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_JUMP = "counter_jump"
    OUT_OF_RANGE = "out_of_range"
    LENGTH = "length"
    UNKNOWN_ID = "unknown_id"
    DECODE_ERROR = "decode_error"  #: internal error while decoding (a bug; logged)


REASONS: tuple[str, ...] = tuple(r.value for r in RejectReason)


class DbcError(ValueError):
    """The DBC file is missing, unreadable or inconsistent (message names file, frame, fix)."""

    user_error = True


class EncodeError(ValueError):
    """A frame could not be encoded: unknown message, missing or unknown signal names."""

    user_error = True


class EncodeRangeError(EncodeError):
    """A value to send is outside its signal's DBC range (or not a finite number)."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One accepted, decoded frame.

    Attributes:
        name: DBC message name.
        values: physical values of the data signals (DBC units; Counter and CRC excluded).
        t_rx: receive time passed to :meth:`Codec.decode` [s].
        counter: the frame's alive counter (0..15).
    """

    name: str
    values: dict[str, float]
    t_rx: float
    counter: int


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """A data signal's scaling and limits on the raw integer grid."""

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int  #: smallest raw value inside [minimum, maximum]
    raw_max: int  #: largest raw value inside [minimum, maximum]
    unit: str
    divisor: float  #: 1/scale when that is an integer (exact decimals: raw/10000), else 0

    def to_raw(self, value: float) -> int:
        """Nearest raw integer to a physical value (no range check)."""
        return round((value - self.offset) / self.scale)

    def to_phys(self, raw: int) -> float:
        """Physical value of a raw integer (``raw / divisor + offset`` for decimal scales, so
        1234 at scale 0.0001 gives exactly the float 0.1234)."""
        if self.divisor:
            return raw / self.divisor + self.offset
        return raw * self.scale + self.offset

    def quantize(self, value: float) -> float:
        """``value`` as it arrives after a round trip: clipped to the range, on the grid."""
        r = self.to_raw(min(max(value, self.minimum), self.maximum))
        return self.to_phys(min(max(r, self.raw_min), self.raw_max))


@dataclass
class RxInfo:
    """Receiver state of one message (read it through :meth:`Codec.rx_info`).

    Attributes:
        last_frame: the last accepted frame (None = none since start or reset).
        last_reason: reason of the last rejection of this message (None = last frame accepted).
        valid: True when the newest frame of this message was accepted.
    """

    last_frame: Frame | None = None
    last_reason: str | None = None
    valid: bool = False


class _MessageSpec:
    """Everything the codec needs about one DBC message, precomputed for speed."""

    __slots__ = (
        "cycle_s", "data_id", "data_id_prefix", "db_message", "frame_id", "is_extended",
        "length", "name", "protected", "rx", "rx_state", "signal_map", "signals", "tx",
    )

    def __init__(self, db_message: object, path: Path, timeout_cycles: float,
                 max_counter_delta: int) -> None:
        m = db_message
        self.db_message = m
        self.name: str = m.name  # type: ignore[attr-defined]
        self.frame_id: int = m.frame_id  # type: ignore[attr-defined]
        self.is_extended: bool = m.is_extended_frame  # type: ignore[attr-defined]
        self.length: int = m.length  # type: ignore[attr-defined]
        where = f"{path}: message {self.name}"
        if m.is_multiplexed():  # type: ignore[attr-defined]
            raise DbcError(f"{where}: multiplexed messages are not supported; remove the mux")
        if m.is_container or self.length > 8:  # type: ignore[attr-defined]
            raise DbcError(f"{where}: only classic CAN frames (length <= 8) are supported")
        cycle_ms = m.cycle_time  # type: ignore[attr-defined]
        if not cycle_ms or cycle_ms <= 0:
            raise DbcError(f"{where}: needs a positive {CYCLE_ATTRIBUTE} attribute [ms], e.g. "
                           f'BA_ "{CYCLE_ATTRIBUTE}" BO_ {self._dbc_id()} 5;')
        self.cycle_s: float = cycle_ms / 1000.0
        names = [s.name for s in m.signals]  # type: ignore[attr-defined]
        attrs = m.dbc.attributes if m.dbc is not None else {}  # type: ignore[attr-defined]
        has = {COUNTER_SIGNAL in names, CRC_SIGNAL in names, DATA_ID_ATTRIBUTE in attrs}
        self.protected = has == {True}
        if has == {True, False}:
            missing = [
                what for what, ok in (
                    (f"signal {COUNTER_SIGNAL}", COUNTER_SIGNAL in names),
                    (f"signal {CRC_SIGNAL}", CRC_SIGNAL in names),
                    (f"attribute {DATA_ID_ATTRIBUTE}", DATA_ID_ATTRIBUTE in attrs),
                ) if not ok
            ]
            raise DbcError(f"{where}: E2E protection is incomplete, missing {', '.join(missing)}; "
                           f"a protected message needs a 4-bit {COUNTER_SIGNAL}, an 8-bit "
                           f"{CRC_SIGNAL} in the last byte and a {DATA_ID_ATTRIBUTE} attribute")
        self.data_id = 0
        self.data_id_prefix = b""
        if self.protected:
            self.data_id = int(attrs[DATA_ID_ATTRIBUTE].value)
            if not 0 <= self.data_id <= 0xFFFF:
                raise DbcError(f"{where}: {DATA_ID_ATTRIBUTE} must be in 0..65535")
            self.data_id_prefix = data_id_bytes(self.data_id)
            self._check_e2e_layout(m, where)
        self.signals: tuple[SignalSpec, ...] = tuple(
            self._signal_spec(s, where) for s in m.signals  # type: ignore[attr-defined]
            if not (self.protected and s.name in (COUNTER_SIGNAL, CRC_SIGNAL))
        )
        self.signal_map = {s.name: s for s in self.signals}
        self.tx = TxCounter()
        self.rx_state = E2EState(timeout_s=timeout_cycles * self.cycle_s,
                                 max_delta=max_counter_delta)
        self.rx = RxInfo()

    def _dbc_id(self) -> int:
        return self.frame_id | (0x80000000 if self.is_extended else 0)

    def _check_e2e_layout(self, m: object, where: str) -> None:
        sig = {s.name: s for s in m.signals}  # type: ignore[attr-defined]
        c, r = sig[COUNTER_SIGNAL], sig[CRC_SIGNAL]
        if c.length != 4 or c.is_signed or c.scale != 1 or c.offset != 0:
            raise DbcError(f"{where}: signal {COUNTER_SIGNAL} must be 4 bits, unsigned, "
                           "scale 1, offset 0")
        if r.length != 8 or r.is_signed or r.scale != 1 or r.offset != 0:
            raise DbcError(f"{where}: signal {CRC_SIGNAL} must be 8 bits, unsigned, "
                           "scale 1, offset 0")
        # CRC must fill exactly the last byte: encode a marker and look where it lands.
        raw = {s.name: 0 for s in m.signals}  # type: ignore[attr-defined]
        raw[CRC_SIGNAL] = 0xA5
        data = m.encode(raw, scaling=False, strict=False)  # type: ignore[attr-defined]
        if len(data) != self.length or data[-1] != 0xA5 or any(data[:-1]):
            raise DbcError(f"{where}: signal {CRC_SIGNAL} must occupy exactly the last byte "
                           f"(byte {self.length - 1}, little-endian start bit "
                           f"{8 * (self.length - 1)}, length 8)")

    @staticmethod
    def _signal_spec(s: object, where: str) -> SignalSpec:
        name = s.name  # type: ignore[attr-defined]
        if s.is_float:  # type: ignore[attr-defined]
            raise DbcError(f"{where}: signal {name}: float signals are not supported")
        scale = float(s.scale)  # type: ignore[attr-defined]
        offset = float(s.offset)  # type: ignore[attr-defined]
        length = s.length  # type: ignore[attr-defined]
        if s.is_signed:  # type: ignore[attr-defined]
            lo_raw, hi_raw = -(1 << (length - 1)), (1 << (length - 1)) - 1
        else:
            lo_raw, hi_raw = 0, (1 << length) - 1
        if scale <= 0:
            raise DbcError(f"{where}: signal {name}: scale must be > 0, got {scale}")
        mn = s.minimum if s.minimum is not None else lo_raw * scale + offset  # type: ignore[attr-defined]
        mx = s.maximum if s.maximum is not None else hi_raw * scale + offset  # type: ignore[attr-defined]
        # raw grid points inside [mn, mx] (a tolerance of 1e-6 LSB absorbs decimal scales)
        raw_min = math.ceil((mn - offset) / scale - 1e-6)
        raw_max = math.floor((mx - offset) / scale + 1e-6)
        if raw_min < lo_raw or raw_max > hi_raw:
            sign = "signed" if s.is_signed else "unsigned"  # type: ignore[attr-defined]
            carries = (lo_raw * scale + offset, hi_raw * scale + offset)
            raise DbcError(f"{where}: signal {name}: a {length}-bit {sign} signal with scale "
                           f"{scale:g} and offset {offset:g} carries only "
                           f"[{carries[0]:.6g}|{carries[1]:.6g}], not its declared range "
                           f"[{mn:g}|{mx:g}]: widen the signal, coarsen the scale or narrow "
                           "the range (values outside would be clipped silently)")
        if raw_min > raw_max:
            raise DbcError(f"{where}: signal {name}: range [{mn}|{mx}] contains no raw value "
                           f"of a {length}-bit {'signed' if s.is_signed else 'unsigned'} signal "  # type: ignore[attr-defined]
                           f"with scale {scale} and offset {offset}")
        inv = 1.0 / scale
        divisor = float(round(inv)) if abs(inv - round(inv)) < 1e-9 * inv else 0.0
        return SignalSpec(name=name, scale=scale, offset=offset, minimum=float(mn),
                          maximum=float(mx), raw_min=raw_min, raw_max=raw_max,
                          unit=s.unit or "", divisor=divisor)  # type: ignore[attr-defined]


def load_database(path: str | Path) -> object:
    """Load a DBC with cantools (strict); :class:`DbcError` naming the file on any failure."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"DBC file {path} not found; pass an existing file (--dbc FILE) or "
                       "reinstall swing-hil to get dbc/excavator_swing.dbc")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # any parser failure becomes one clear line
        raise DbcError(f"DBC file {path} could not be loaded: {exc}; fix the file "
                       "(it must load with cantools.database.load_file(..., strict=True))"
                       ) from exc


class Codec:
    """The frames of one DBC: encode with E2E, decode with E2E/length/range checks.

    Args:
        dbc_path: the DBC file; None = the shipped ``dbc/excavator_swing.dbc``.
        timeout_cycles: a message whose last CRC-good frame is older than this many of its
            cycle times is re-synchronised (its next frame accepted whatever its counter).
        max_counter_delta: largest accepted counter increment (1: any lost frame rejects
            the frame after it; 2: one lost frame is tolerated, as AUTOSAR's MaxDeltaCounter).
        required: message -> data signal names that must exist (None = :data:`REQUIRED_SIGNALS`;
            pass ``{}`` for an unrelated DBC). Every required message must be E2E-protected.

    Raises:
        DbcError: missing/unparsable file, or a message that violates the rules above.
    """

    def __init__(self, dbc_path: str | Path | None = None, *,
                 timeout_cycles: float = DEFAULT_TIMEOUT_CYCLES, max_counter_delta: int = 1,
                 required: dict[str, tuple[str, ...]] | None = None) -> None:
        if dbc_path is None:
            from dbc import DEFAULT_DBC

            dbc_path = DEFAULT_DBC
        self.path = Path(dbc_path)
        if not timeout_cycles > 0:
            raise ValueError(f"timeout_cycles must be > 0, got {timeout_cycles}")
        if not 1 <= max_counter_delta <= 14:
            raise ValueError(f"max_counter_delta must be in 1..14, got {max_counter_delta}")
        self.db = load_database(self.path)
        self._specs: dict[str, _MessageSpec] = {}
        self._by_id: dict[tuple[int, bool], _MessageSpec] = {}
        self._by_int: dict[int, _MessageSpec] = {}
        for m in self.db.messages:  # type: ignore[attr-defined]
            spec = _MessageSpec(m, self.path, timeout_cycles, max_counter_delta)
            self._specs[spec.name] = spec
            self._by_id[(spec.frame_id, spec.is_extended)] = spec
            self._by_int.setdefault(spec.frame_id, spec)
        self._check_required(REQUIRED_SIGNALS if required is None else required)
        self._check_unique_data_ids()
        self._lock = threading.Lock()
        self.rejects: dict[str, dict[str, int]] = {
            n: dict.fromkeys(REASONS, 0) for n in [*self._specs, UNKNOWN_MESSAGE]
        }
        self.accepted: dict[str, int] = dict.fromkeys(self._specs, 0)
        self.clipped: dict[str, dict[str, int]] = {
            n: dict.fromkeys(s.signal_map, 0) for n, s in self._specs.items()
        }
        self.clipped_total = 0  #: encodes (all messages) that saturated a value to its range
        self.unknown_ids: dict[int, int] = {}  #: unknown identifier -> count (first 256 ids)
        self.last_reject: tuple[str, str] | None = None  #: (message name, reason) of the last

    # ------------------------------------------------------------------ validation
    def _check_required(self, required: dict[str, tuple[str, ...]]) -> None:
        for name, signals in required.items():
            spec = self._specs.get(name)
            if spec is None:
                raise DbcError(f"DBC file {self.path}: message {name} is missing; swing-hil "
                               f"needs {', '.join(required)}")
            if not spec.protected:
                raise DbcError(f"DBC file {self.path}: message {name} carries control data and "
                               f"must be E2E-protected (signals {COUNTER_SIGNAL}, {CRC_SIGNAL} "
                               f"and attribute {DATA_ID_ATTRIBUTE})")
            missing = [s for s in signals if s not in spec.signal_map]
            if missing:
                raise DbcError(f"DBC file {self.path}: message {name} lacks signal(s) "
                               f"{', '.join(missing)}; add them (see dbc/excavator_swing.dbc)")

    def _check_unique_data_ids(self) -> None:
        seen: dict[int, str] = {}
        for spec in self._specs.values():
            if not spec.protected:
                continue
            other = seen.setdefault(spec.data_id, spec.name)
            if other != spec.name:
                raise DbcError(f"DBC file {self.path}: messages {other} and {spec.name} share "
                               f"{DATA_ID_ATTRIBUTE} {spec.data_id}; give each its own")

    # ------------------------------------------------------------------ lookups
    @property
    def message_names(self) -> list[str]:
        """The DBC's message names, in file order."""
        return list(self._specs)

    def _spec(self, name: str) -> _MessageSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise EncodeError(f"message {name!r} is not in {self.path}; known: "
                              f"{', '.join(self._specs)}") from None

    def frame_id(self, name: str) -> int:
        """The message's CAN identifier (29-bit for extended frames, without flag bits)."""
        return self._spec(name).frame_id

    def is_extended(self, name: str) -> bool:
        """True when the message uses a 29-bit identifier."""
        return self._spec(name).is_extended

    def length(self, name: str) -> int:
        """The message's data length [bytes]."""
        return self._spec(name).length

    def cycle_time_s(self, name: str) -> float:
        """The message's ``GenMsgCycleTime`` [s]."""
        return self._spec(name).cycle_s

    def timeout_s(self, name: str) -> float:
        """The resync gap of the message's counter check [s] (timeout_cycles x cycle time)."""
        return self._spec(name).rx_state.timeout_s

    def data_id(self, name: str) -> int:
        """The message's ``E2EDataID`` (0 for an unprotected message)."""
        return self._spec(name).data_id

    def is_protected(self, name: str) -> bool:
        """True when the message carries Counter, CRC and E2EDataID."""
        return self._spec(name).protected

    def signal_names(self, name: str) -> list[str]:
        """The message's data signal names (what :meth:`encode` needs; no Counter/CRC)."""
        return list(self._spec(name).signal_map)

    def signal(self, name: str, signal: str) -> SignalSpec:
        """Scaling and limits of one data signal."""
        spec = self._spec(name)
        try:
            return spec.signal_map[signal]
        except KeyError:
            raise EncodeError(f"message {name} has no signal {signal!r}; it has "
                              f"{', '.join(spec.signal_map)}") from None

    def name_of(self, frame_id: int, is_extended: bool | None = None) -> str | None:
        """The message name of an identifier (None when unknown). ``is_extended=None``
        matches either frame format."""
        if is_extended is None:
            spec = self._by_int.get(frame_id)
        else:
            spec = self._by_id.get((frame_id, is_extended))
        return spec.name if spec is not None else None

    def quantize(self, name: str, values: dict[str, float]) -> dict[str, float]:
        """Physical values as a receiver would see them after :meth:`encode` with
        ``clip=True`` and :meth:`decode` (clipped to the range, rounded to the resolution);
        signals not in the message are passed through unchanged. For batch simulation."""
        sigs = self._spec(name).signal_map
        return {k: (sigs[k].quantize(float(v)) if k in sigs else v) for k, v in values.items()}

    # ------------------------------------------------------------------ encode
    def encode(self, name: str, values: dict[str, float], timestamp: float = 0.0, *,
               clip: bool = False, counter: int | None = None) -> can.Message:
        """Build the frame of message ``name`` from physical ``values`` (DBC units).

        ``values`` must hold every data signal of the message (see :meth:`signal_names`) and
        nothing else; Counter and CRC are filled in: the counter is the message's TX counter
        (+1 modulo 16 per call) unless ``counter`` forces one (then the TX counter continues
        from it), the CRC per :mod:`hil.can.e2e`.

        With ``clip=False`` a value outside its DBC range raises :class:`EncodeRangeError`;
        with ``clip=True`` it is saturated to the range and counted in ``codec.clipped``.
        A non-finite value (NaN) raises in both modes (+-inf saturate with ``clip=True``).
        """
        spec = self._spec(name)
        sigs = spec.signal_map
        if len(values) != len(sigs) or any(k not in sigs for k in values):
            missing = [s for s in sigs if s not in values]
            extra = [k for k in values if k not in sigs]
            raise EncodeError(f"message {name}: "
                              + (f"missing signal(s) {', '.join(missing)}" if missing else "")
                              + ("; " if missing and extra else "")
                              + (f"unknown signal(s) {', '.join(map(str, extra))}" if extra
                                 else "")
                              + f" (signals: {', '.join(sigs)})")
        raw: dict[str, int] = {}
        for sname, value in values.items():
            s = sigs[sname]
            v = float(value)
            if v != v:  # NaN
                raise EncodeRangeError(f"message {name}: signal {sname} is NaN; "
                                       f"allowed [{s.minimum}, {s.maximum}] {s.unit}")
            if v == math.inf or v == -math.inf:
                r = s.raw_max if v > 0 else s.raw_min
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
            raw[sname] = r
        if not spec.protected:
            data = spec.db_message.encode(raw, scaling=False, strict=False)  # type: ignore[attr-defined]
        else:
            if counter is not None:
                spec.tx.set(counter)
            raw[COUNTER_SIGNAL] = spec.tx.next()
            raw[CRC_SIGNAL] = 0
            buf = bytearray(spec.db_message.encode(raw, scaling=False, strict=False))  # type: ignore[attr-defined]
            buf[-1] = crc8_j1850(spec.data_id_prefix + bytes(buf[:-1]))
            data = bytes(buf)
        return can.Message(timestamp=timestamp, arbitration_id=spec.frame_id,
                           is_extended_id=spec.is_extended, dlc=spec.length, data=data,
                           is_rx=False, check=False)

    # ------------------------------------------------------------------ decode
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

    def _reject(self, name: str, spec: _MessageSpec | None, reason: str
                ) -> tuple[None, str, str]:
        self.rejects[name][reason] += 1
        self.last_reject = (name, reason)
        if spec is not None:
            spec.rx.valid = False
            spec.rx.last_reason = reason
        return None, name, reason

    def _decode(self, msg: can.Message, now: float
                ) -> tuple[Frame | None, str | None, str | None]:
        fid = msg.arbitration_id
        spec = None
        if not msg.is_error_frame:
            spec = self._by_id.get((fid, bool(msg.is_extended_id)))
        if spec is None:
            if len(self.unknown_ids) < 256 or fid in self.unknown_ids:
                self.unknown_ids[fid] = self.unknown_ids.get(fid, 0) + 1
            return self._reject(UNKNOWN_MESSAGE, None, RejectReason.UNKNOWN_ID.value)
        name = spec.name
        data = bytes(msg.data) if msg.data is not None else b""
        if msg.is_remote_frame or len(data) != spec.length or msg.dlc != spec.length:
            return self._reject(name, spec, RejectReason.LENGTH.value)
        counter = 0
        if spec.protected and crc8_j1850(spec.data_id_prefix + data[:-1]) != data[-1]:
            return self._reject(name, spec, RejectReason.CRC.value)
        raw = spec.db_message.decode(data, decode_choices=False, scaling=False)  # type: ignore[attr-defined]
        if spec.protected:
            counter = int(raw[COUNTER_SIGNAL])
            check = spec.rx_state.check(counter, now)
            if check is CounterCheck.REPEAT:
                return self._reject(name, spec, RejectReason.COUNTER_REPEAT.value)
            if check is CounterCheck.JUMP:
                return self._reject(name, spec, RejectReason.COUNTER_JUMP.value)
        values: dict[str, float] = {}
        for s in spec.signals:
            r = raw[s.name]
            if r < s.raw_min or r > s.raw_max:
                return self._reject(name, spec, RejectReason.OUT_OF_RANGE.value)
            values[s.name] = r / s.divisor + s.offset if s.divisor else r * s.scale + s.offset
        frame = Frame(name=name, values=values, t_rx=now, counter=counter)
        self.accepted[name] += 1
        rx = spec.rx
        rx.last_frame = frame
        rx.last_reason = None
        rx.valid = True
        return frame, name, None

    # ------------------------------------------------------------------ state and counters
    def reset_rx(self, name: str | None = None) -> None:
        """Forget the RX counter state of ``name`` (all messages when None): the next frame
        of that message is accepted as a resync. Counters of rejects/accepts are kept."""
        with self._lock:
            specs: Iterable[_MessageSpec] = (
                self._specs.values() if name is None else (self._spec(name),)
            )
            for spec in specs:
                spec.rx_state.reset()
                spec.rx = RxInfo()

    def reset_tx(self, name: str | None = None, start: int = 0) -> None:
        """Restart the TX counter of ``name`` (all messages when None) at ``start``."""
        specs = self._specs.values() if name is None else (self._spec(name),)
        for spec in specs:
            spec.tx.set(start)

    def rx_info(self, name: str) -> RxInfo:
        """A copy of the receiver state of one message (last accepted frame, validity)."""
        with self._lock:
            rx = self._spec(name).rx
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

    def clip_totals(self) -> dict[str, int]:
        """Encodes that saturated a value to its DBC range, per ``MESSAGE.signal`` (only the
        signals that were clipped at least once)."""
        return {f"{m}.{sig}": n for m, per in self.clipped.items() for sig, n in per.items()
                if n}

    def reject_totals(self) -> dict[str, int]:
        """Rejects per reason, summed over all messages (unknown ids included)."""
        totals = dict.fromkeys(REASONS, 0)
        for per in self.rejects.values():
            for reason, n in per.items():
                totals[reason] += n
        return totals


def candump_line(msg: can.Message, channel: str = "vcan0") -> str:
    """One frame as a ``candump -L`` log line: ``(1700000000.000000) vcan0 0CFF2011#0011...``."""
    fid = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"({msg.timestamp:.6f}) {channel} {fid}#{bytes(msg.data).hex().upper()}"
