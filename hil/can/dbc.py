"""The DBC database: every message's identifier, layout, scaling, range and E2E data ID, loaded
once per file and never changed afterwards (shared by every node in a process).

The DBC (``dbc/excavator_swing.dbc``, :data:`dbc.DEFAULT_DBC`) is the one source of truth.
Sign conventions (stated once here and in the DBC's comments): ``omega > 0`` is
counter-clockwise seen from above; motor port 1 = port A is the inlet for ``omega > 0``;
solenoid A drives the spool to ``x_v > 0`` (P->A, B->T), hence toward ``omega > 0``; pressures
are absolute, in bar.

Protocol *state* (TX alive counters, RX counter references, reject counts) is not here: it
belongs to one node and lives in :class:`hil.can.codec.Sender` / :class:`~hil.can.codec.Receiver`
(the split opendbc makes between its database, packer and parser).

Loading checks everything a node will rely on, so a bad file fails at start-up with one line
naming the file, the message, the signal and what to do: classic CAN only, no multiplexing, no
float signals, a positive ``GenMsgCycleTime`` (for the controller's inputs within the range of
``hil/configs/safety.toml``, 1..100 ms), complete E2E protection (4-bit ``Counter``,
8-bit ``CRC`` in the last byte, an ``E2EDataID``, unique per message), and every signal able to
carry its declared ``[min|max]`` with its width and scale.

Layouts are compiled: a little-endian (Intel) signal is ``(payload >> start) & mask`` on the
payload read as one little-endian integer, sign-extended when signed; messages with a
big-endian signal fall back to cantools. Both paths are checked against cantools in tests.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Database as CanDatabase
from cantools.database.can import Message as CanMessage
from cantools.database.can import Signal as CanSignal

from hil.can.e2e import crc8_of_prefix, crc8_register, data_id_bytes

COUNTER_SIGNAL = "Counter"  #: name of the 4-bit alive counter signal
CRC_SIGNAL = "CRC"  #: name of the 8-bit CRC signal (last byte)
DATA_ID_ATTRIBUTE = "E2EDataID"  #: DBC message attribute holding the 16-bit data ID
CYCLE_ATTRIBUTE = "GenMsgCycleTime"  #: DBC message attribute, cycle time [ms]

#: the controller's input messages (hil.can.frames.INPUTS): their cycle times must lie in the
#: range of hil/configs/safety.toml
CONTROLLER_INPUTS: tuple[str, ...] = ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES",
                                      "OPERATOR_CMD")

#: Messages (and their data signals, besides Counter/CRC) the service and emulator rely on.
REQUIRED_SIGNALS: dict[str, tuple[str, ...]] = {
    "SWING_STATE": ("omega", "theta"),
    "MOTOR_PRESSURES": ("p1", "p2", "Ps"),
    "LINK_ANGLES": ("q1", "q2", "q3"),
    "OPERATOR_CMD": ("omega_input", "enable"),
    "VALVE_CMD": ("i_a", "i_b", "enable"),
    "CTRL_STATUS": (
        "state", "test_slow_fault_reaction",
        "flt_swing_state_stale", "flt_swing_state_invalid",
        "flt_motor_pressures_stale", "flt_motor_pressures_invalid",
        "flt_link_angles_stale", "flt_link_angles_invalid",
        "flt_operator_cmd_stale", "flt_operator_cmd_invalid",
        "flt_step_error", "flt_recovery_pending", "flt_operator_disabled",
        "flt_input_delay",
        "overruns", "rej_crc", "rej_counter", "rej_range", "rej_length", "cmd_clipped",
    ),
    "CTRL_HEALTH": (
        "bus_state", "flt_bus_off", "flt_error_passive", "flt_tx_queue_full",
        "flt_tx_stalled", "flt_addr_lost", "rx_err", "tx_err", "err_frames", "tx_full",
        "rej_source", "j1939_address",
    ),
}


class DbcError(ValueError):
    """The DBC file is missing, unreadable or inconsistent (message names file, frame, fix)."""

    user_error = True


class EncodeError(ValueError):
    """A frame could not be encoded: unknown message, missing or unknown signal names.

    Defined here, beside the lookups that raise it, so that :mod:`hil.can.codec` imports the
    database and never the other way round (codec re-exports it)."""

    user_error = True


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """A data signal's layout, scaling and limits on the raw integer grid."""

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int  #: smallest raw value inside [minimum, maximum]
    raw_max: int  #: largest raw value inside [minimum, maximum]
    unit: str
    divisor: float  #: 1/scale when that is an integer (exact decimals: raw/10000), else 0
    start: int = 0  #: little-endian start bit (Intel signals)
    length: int = 0  #: bits
    signed: bool = False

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


class MessageSpec:
    """Everything a node needs about one DBC message (immutable after loading)."""

    __slots__ = (
        "counter_field", "crc_field", "crc_of", "crc_register", "cycle_s", "data_id",
        "data_id_prefix", "db_message", "decoders", "encoders", "fields", "frame_id", "intel",
        "is_extended", "length", "name", "payload_of", "protected", "signal_map", "signals",
        "values_of",
    )

    def __init__(self, db_message: CanMessage, path: Path) -> None:
        m = db_message
        self.db_message = m
        self.name: str = m.name
        self.frame_id: int = m.frame_id
        self.is_extended: bool = m.is_extended_frame
        self.length: int = m.length
        where = f"{path}: message {self.name}"
        if m.is_multiplexed():
            raise DbcError(f"{where}: multiplexed messages are not supported; remove the mux")
        if m.is_container or self.length > 8:
            raise DbcError(f"{where}: only classic CAN frames (length <= 8) are supported")
        cycle_ms = m.cycle_time
        if not cycle_ms or cycle_ms <= 0:
            raw = _attribute_text(path, CYCLE_ATTRIBUTE, self.dbc_id)
            got = f", got {raw}" if raw is not None else ""
            raise DbcError(f"{where}: needs a positive whole-millisecond {CYCLE_ATTRIBUTE} "
                           f"attribute [ms]{got}, e.g. "
                           f'BA_ "{CYCLE_ATTRIBUTE}" BO_ {self.dbc_id} 5;')
        self.cycle_s: float = cycle_ms / 1000.0
        names = [s.name for s in m.signals]
        attrs = m.dbc.attributes if m.dbc is not None else {}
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
        self.crc_register = 0  #: CRC register after the data ID prefix (crc8_continue)
        if self.protected:
            self.data_id = int(attrs[DATA_ID_ATTRIBUTE].value)
            if not 0 <= self.data_id <= 0xFFFF:
                raise DbcError(f"{where}: {DATA_ID_ATTRIBUTE} must be in 0..65535")
            self.data_id_prefix = data_id_bytes(self.data_id)
            self.crc_register = crc8_register(self.data_id_prefix)
            self._check_e2e_layout(m, where)
        self.signals: tuple[SignalSpec, ...] = tuple(
            _signal_spec(s, where) for s in m.signals
            if not (self.protected and s.name in (COUNTER_SIGNAL, CRC_SIGNAL))
        )
        self.signal_map = {s.name: s for s in self.signals}
        self.intel = all(s.byte_order == "little_endian" for s in m.signals)
        #: (name, start, mask, sign bit or 0) of every signal, for the compiled layout
        self.fields = tuple(
            (s.name, s.start, (1 << s.length) - 1, (1 << (s.length - 1)) if s.is_signed else 0)
            for s in m.signals
        )
        by = {f[0]: f for f in self.fields}
        #: per data signal: (name, start, mask, sign bit, raw_min, raw_max, divisor, scale,
        #: offset): everything the receiver's decode loop needs, in one tuple
        self.decoders = tuple(
            (s.name, *by[s.name][1:], s.raw_min, s.raw_max, s.divisor, s.scale, s.offset)
            for s in self.signals
        )
        #: per data signal: name -> (start, mask, raw_min, raw_max, offset, scale): what the
        #: sender's encode loop needs (the compiled layout of Intel messages), in one tuple
        self.encoders = {
            s.name: (by[s.name][1], by[s.name][2], s.raw_min, s.raw_max, s.offset, s.scale)
            for s in self.signals
        }
        #: Intel messages: ``values_of(x)``, the data signals' physical values of the payload
        #: integer ``x`` (None when one is outside its range): the decode loop over
        #: :attr:`decoders` written out for this layout
        self.values_of = _values_function(self.decoders) if self.intel else None
        #: Intel messages: ``payload_of(v, ...)``, the payload integer (counter and CRC 0) of
        #: the data signals' physical values given in :attr:`signals` order, or -1 when one
        #: is outside its range (NaN and +-inf raise ValueError / OverflowError): the
        #: sender's encode loop over :attr:`encoders` written out for this layout
        self.payload_of = _payload_function(self.name, self.signals, self.encoders) \
            if self.intel else None
        #: protected messages: ``crc_of(data)``, the CRC over the data ID and the payload's
        #: first length - 1 bytes (crc8_continue written out for this length)
        self.crc_of = crc8_of_prefix(self.crc_register, self.length - 1) if self.protected \
            else None
        self.counter_field = by.get(COUNTER_SIGNAL) if self.protected else None
        self.crc_field = by.get(CRC_SIGNAL) if self.protected else None

    @property
    def dbc_id(self) -> int:
        """The identifier as the DBC file writes it (bit 31 set for 29-bit frames)."""
        return self.frame_id | (0x80000000 if self.is_extended else 0)

    def _check_e2e_layout(self, m: CanMessage, where: str) -> None:
        sig = {s.name: s for s in m.signals}
        c, r = sig[COUNTER_SIGNAL], sig[CRC_SIGNAL]
        if c.length != 4 or c.is_signed or c.scale != 1 or c.offset != 0:
            raise DbcError(f"{where}: signal {COUNTER_SIGNAL} must be 4 bits, unsigned, "
                           "scale 1, offset 0")
        if r.length != 8 or r.is_signed or r.scale != 1 or r.offset != 0:
            raise DbcError(f"{where}: signal {CRC_SIGNAL} must be 8 bits, unsigned, "
                           "scale 1, offset 0")
        # CRC must fill exactly the last byte: encode a marker and look where it lands.
        raw = {s.name: 0 for s in m.signals}
        raw[CRC_SIGNAL] = 0xA5
        data = m.encode(raw, scaling=False, strict=False)
        if len(data) != self.length or data[-1] != 0xA5 or any(data[:-1]):
            raise DbcError(f"{where}: signal {CRC_SIGNAL} must occupy exactly the last byte "
                           f"(byte {self.length - 1}, little-endian start bit "
                           f"{8 * (self.length - 1)}, length 8)")

    # ------------------------------------------------------------------ raw layout
    def unpack(self, data: bytes) -> dict[str, int]:
        """Raw integers of every signal (Counter and CRC included) of a payload."""
        if not self.intel:  # big-endian signals: cantools' decoder (raw, unscaled: ints)
            raw = self.db_message.decode(data, decode_choices=False, scaling=False)
            assert isinstance(raw, dict)  # a plain (not container) message decodes to a dict
            # scaling=False and decode_choices=False give the raw integers, whatever cantools'
            # broader return type says
            return {k: int(v) for k, v in raw.items() if isinstance(v, (int, float))}
        x = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign in self.fields:
            r = (x >> start) & mask
            if sign and r & sign:
                r -= sign << 1
            out[name] = r
        return out

    def pack(self, raw: dict[str, int]) -> bytearray:
        """The payload of raw integers (every signal present; unused bits 0)."""
        if not self.intel:
            return bytearray(self.db_message.encode(raw, scaling=False, strict=False))
        x = 0
        for name, start, mask, _sign in self.fields:
            x |= (raw[name] & mask) << start
        return bytearray(x.to_bytes(self.length, "little"))


def _values_function(decoders: tuple[tuple, ...]) -> Callable[[int], dict[str, float] | None]:
    """``values_of(x)`` for one Intel layout: per signal of ``decoders`` (name, start, mask,
    sign bit, raw_min, raw_max, divisor, scale, offset) the raw field of ``x`` (sign
    extended), its range check and ``raw / divisor + offset`` (``raw * scale + offset``
    without an integer divisor), exactly the receiver's loop, with the loop and the tuple
    unpacking gone; the floats are the specs' own objects."""
    lines = ["def values_of(x):"]
    ns: dict[str, Any] = {}
    items = []
    for k, (sname, start, mask, sign, lo, hi, div, scale, offset) in enumerate(decoders):
        lines.append(f"    r = (x >> {int(start)}) & {int(mask)}")
        if sign:
            lines.append(f"    if r & {int(sign)}:\n        r -= {int(sign) << 1}")
        lines.append(f"    if r < {int(lo)} or r > {int(hi)}:\n        return None")
        ns[f"_d{k}"], ns[f"_s{k}"], ns[f"_o{k}"] = div, scale, offset
        lines.append(f"    v{k} = r / _d{k} + _o{k}" if div else f"    v{k} = r * _s{k} + _o{k}")
        items.append(f"{sname!r}: v{k}")  # (repr: a string literal, whatever the name holds)
    lines.append("    return {" + ", ".join(items) + "}")
    exec("\n".join(lines) + "\n", ns)  # (generated from integers and string literals only)
    fn: Callable[[int], dict[str, float] | None] = ns["values_of"]
    return fn


def _payload_function(name: str, signals: tuple[SignalSpec, ...],
                      encoders: dict[str, tuple]) -> Callable[..., int]:
    """``payload_of(v0, v1, ...)`` for one Intel layout: per data signal (in ``signals``
    order) ``round((float(v) - offset) / scale)``, its range check and its field in the
    payload integer, exactly the sender's loop over ``encoders`` (start, mask, raw_min,
    raw_max, offset, scale) without the dict, the loop and the tuple unpacking; the floats
    are the specs' own objects. -1: a value outside its range (the caller's dict path then
    clips and counts it, or raises, as for any encode)."""
    params = ", ".join(f"v{k}" for k in range(len(signals)))
    lines = [f"def payload_of({params}):", "    x = 0"]
    ns: dict[str, Any] = {}
    for k, sig in enumerate(signals):
        start, mask, lo, hi, offset, scale = encoders[sig.name]
        ns[f"_o{k}"], ns[f"_s{k}"] = offset, scale
        lines.append(f"    r = round((float(v{k}) - _o{k}) / _s{k})")
        lines.append(f"    if r < {int(lo)} or r > {int(hi)}:\n        return -1")
        lines.append(f"    x |= (r & {int(mask)}) << {int(start)}")
    lines.append("    return x")
    exec("\n".join(lines) + "\n", ns)  # (generated from integers only)
    fn: Callable[..., int] = ns["payload_of"]
    fn.__qualname__ = f"payload_of[{name}]"
    return fn


def _signal_spec(s: CanSignal, where: str) -> SignalSpec:
    name = s.name
    if s.is_float:
        raise DbcError(f"{where}: signal {name}: float signals are not supported")
    scale = float(s.scale)
    offset = float(s.offset)
    length = s.length
    signed = bool(s.is_signed)
    if signed:
        lo_raw, hi_raw = -(1 << (length - 1)), (1 << (length - 1)) - 1
    else:
        lo_raw, hi_raw = 0, (1 << length) - 1
    if not (math.isfinite(scale) and scale > 0) or not math.isfinite(offset):
        raise DbcError(f"{where}: signal {name}: scale must be a finite number > 0 and offset "
                       f"finite, got scale {scale}, offset {offset}")
    mn = s.minimum if s.minimum is not None else lo_raw * scale + offset
    mx = s.maximum if s.maximum is not None else hi_raw * scale + offset
    # raw grid points inside [mn, mx] (a tolerance of 1e-6 LSB absorbs decimal scales)
    raw_min = math.ceil((mn - offset) / scale - 1e-6)
    raw_max = math.floor((mx - offset) / scale + 1e-6)
    if raw_min < lo_raw or raw_max > hi_raw:
        sign = "signed" if signed else "unsigned"
        carries = (lo_raw * scale + offset, hi_raw * scale + offset)
        raise DbcError(f"{where}: signal {name}: a {length}-bit {sign} signal with scale "
                       f"{scale:g} and offset {offset:g} carries only "
                       f"[{carries[0]:.6g}|{carries[1]:.6g}], not its declared range "
                       f"[{mn:g}|{mx:g}]: widen the signal, coarsen the scale or narrow "
                       "the range (values outside would be clipped silently)")
    if raw_min > raw_max:
        raise DbcError(f"{where}: signal {name}: range [{mn}|{mx}] contains no raw value "
                       f"of a {length}-bit {'signed' if signed else 'unsigned'} signal "
                       f"with scale {scale} and offset {offset}")
    inv = 1.0 / scale
    divisor = float(round(inv)) if abs(inv - round(inv)) < 1e-9 * inv else 0.0
    return SignalSpec(name=name, scale=scale, offset=offset, minimum=float(mn),
                      maximum=float(mx), raw_min=raw_min, raw_max=raw_max,
                      unit=s.unit or "", divisor=divisor,
                      start=s.start, length=length, signed=signed)


def load_cantools(path: str | Path) -> CanDatabase:
    """Load a DBC with cantools (strict); :class:`DbcError` naming the file on any failure."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"DBC file {path} not found; pass an existing file (--dbc FILE) or "
                       "reinstall swing-hil to get dbc/excavator_swing.dbc")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # any parser failure becomes one clear line
        raise DbcError(f"DBC file {path} could not be loaded: {exc}; fix the file "
                       "(it must load with cantools.database.load_file(..., strict=True))"
                       ) from exc
    if not isinstance(db, CanDatabase):
        raise DbcError(f"DBC file {path} is not a CAN database")
    return db


class Database:
    """The messages of one DBC file (immutable; get it with :func:`load_dbc`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.cantools = load_cantools(path)
        self.specs: dict[str, MessageSpec] = {}
        self.by_id: dict[tuple[int, bool], MessageSpec] = {}
        self._by_int: dict[int, MessageSpec] = {}
        for m in self.cantools.messages:
            spec = MessageSpec(m, path)
            self.specs[spec.name] = spec
            self.by_id[(spec.frame_id, spec.is_extended)] = spec
            self._by_int.setdefault(spec.frame_id, spec)
        self._check_unique_data_ids()

    def check_required(self, required: dict[str, tuple[str, ...]]) -> None:
        """Every ``required`` message exists, is E2E-protected and has those signals."""
        for name, signals in required.items():
            spec = self.specs.get(name)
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
            if name in CONTROLLER_INPUTS:
                self._check_input_cycle(spec)

    def _check_input_cycle(self, spec: MessageSpec) -> None:
        """A controller input's cycle time must lie in the safety limits' range
        (hil/configs/safety.toml): its stale limit, hence the fault reaction time, is a
        multiple of it, and a cycle shorter than 1 ms would flood the bus."""
        from hil.common.safety import safety_limits

        lim = safety_limits()
        ms = spec.cycle_s * 1000.0
        if not lim.input_cycle_min_ms <= ms <= lim.input_cycle_max_ms:
            raise DbcError(
                f"DBC file {self.path}: message {spec.name}: {CYCLE_ATTRIBUTE} {ms:g} ms is "
                f"outside [{lim.input_cycle_min_ms:g}, {lim.input_cycle_max_ms:g}] ms for a "
                f"controller input (hil/configs/safety.toml); set BA_ \"{CYCLE_ATTRIBUTE}\" "
                f"BO_ {spec.dbc_id} to the sender's real cycle time within that range")

    def _check_unique_data_ids(self) -> None:
        seen: dict[int, str] = {}
        for spec in self.specs.values():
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
        return list(self.specs)

    def spec(self, name: str) -> MessageSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise EncodeError(f"message {name!r} is not in {self.path}; known: "
                              f"{', '.join(self.specs)}") from None

    def name_of(self, frame_id: int, is_extended: bool | None = None) -> str | None:
        """The message name of an identifier (None when unknown). ``is_extended=None``
        matches either frame format."""
        if is_extended is None:
            spec = self._by_int.get(frame_id)
        else:
            spec = self.by_id.get((frame_id, is_extended))
        return spec.name if spec is not None else None


def _attribute_text(path: Path, attribute: str, dbc_id: int) -> str | None:
    """The value of ``BA_ "attribute" BO_ dbc_id VALUE;`` as the file writes it (cantools
    reads a non-integer as 0), for error messages; None when absent or unreadable."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return None
    found = re.search(rf'BA_\s+"{re.escape(attribute)}"\s+BO_\s+{dbc_id}\s+([^;\s]+)\s*;',
                      text)
    return found.group(1) if found else None


@lru_cache(maxsize=16)
def _load(path: str, mtime_ns: int) -> Database:
    return Database(Path(path))


def load_dbc(path: str | Path | None = None,
             required: dict[str, tuple[str, ...]] | None = None) -> Database:
    """The :class:`Database` of ``path`` (default: the shipped DBC), loaded once per file
    version and shared; ``required`` messages/signals are checked (default
    :data:`REQUIRED_SIGNALS`; ``{}`` for an unrelated DBC)."""
    if path is None:
        from dbc import DEFAULT_DBC

        path = DEFAULT_DBC
    p = Path(path)
    try:
        mtime = p.stat().st_mtime_ns
    except OSError:
        mtime = -1  # missing: Database() raises the clear error
    db = _load(str(p), mtime)
    db.check_required(REQUIRED_SIGNALS if required is None else required)
    return db
