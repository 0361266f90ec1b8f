"""The data identifiers the UDS server reads and writes (docs/spec/uds.md, "Data identifiers").

Identification DIDs are ISO 14229-1 Annex C's (0xF18C, 0xF190, 0xF195) and the
manufacturer-specific identification range 0xF1A0..0xF1EF; live data and settings sit in the
vehicle-manufacturer range 0x0100..0xA5FF. Numbers are big-endian; a float is an IEEE 754
single (4 bytes) in the unit its row names; strings are ASCII of variable length.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from hil.can.codec import REASONS
from hil.service.service import ControllerService

__all__ = ["DIDS", "Did", "Identity", "decode", "decode_snapshot", "did_name", "params_sha256",
           "snapshot_dids"]

F32 = struct.Struct(">f")
U32 = struct.Struct(">I")
U32_MAX = 0xFFFFFFFF
REASON_BYTES = 32  #: a freeze frame's reason: ASCII, NUL padded


@dataclass(frozen=True)
class Identity:
    """What identifies this controller (read once at start)."""

    software_version: str
    machine_id: str
    dbc_sha256: str  #: 64 hex digits
    params_name: str
    params_sha256: str  #: 64 hex digits
    started_s: float = dataclasses.field(default_factory=time.monotonic)


def params_sha256(params: Any) -> str:
    """The sha256 of a parameter set's values (its fields as canonical JSON), 64 hex digits:
    equal for equal sets, whatever file they came from."""
    fields = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    text = json.dumps(fields, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Did:
    """One data identifier: ``read(service, identity) -> bytes``; ``write`` takes the data
    and returns None (written) or an ISO 14229-1 NRC."""

    did: int
    name: str
    read: Callable[[ControllerService, Identity], bytes]
    size: int | None = None  #: bytes (None: variable)
    unit: str = ""
    write: Callable[[ControllerService, bytes], int | None] | None = None
    write_secured: bool = True  #: a write needs SecurityAccess


def _f32(x: float) -> bytes:
    return F32.pack(x if math.isfinite(x) else math.nan)


def _u32(x: int) -> bytes:
    return U32.pack(min(max(int(x), 0), U32_MAX))


def _measured(attr: str) -> Callable[[ControllerService, Identity], bytes]:
    def read(s: ControllerService, _i: Identity) -> bytes:
        from hil.can import frames

        try:  # the newest valid input frames (a copy: the tick thread replaces entries)
            m = frames.measurement(dict(s.inputs.latest), 0.0)
        except KeyError:  # an input never received: not a number
            return _f32(math.nan)
        return _f32(m.p1 - m.p2 if attr == "P_L" else getattr(m, attr))
    return read


def _current(attr: str) -> Callable[[ControllerService, Identity], bytes]:
    def read(s: ControllerService, _i: Identity) -> bytes:
        cmd = s.last_command
        return _f32(getattr(cmd, attr) if cmd is not None else 0.0)
    return read


def _rejects(s: ControllerService, _i: Identity) -> bytes:
    totals = s.codec.reject_totals()
    return b"".join(_u32(totals.get(r, 0)) for r in REASONS)


#: the write range of the payload estimate [1000 kg] (the parameter files' rule for m_L_hat)
PAYLOAD_RANGE_1000KG = (0.0, 100.0)
#: a payload-estimate write asks for conditionsNotCorrect while the loop is ACTIVE
NRC_CONDITIONS_NOT_CORRECT = 0x22
NRC_REQUEST_OUT_OF_RANGE = 0x31
NRC_INCORRECT_LENGTH = 0x13


def _write_payload(s: ControllerService, data: bytes) -> int | None:
    if len(data) != F32.size:
        return NRC_INCORRECT_LENGTH
    (value,) = F32.unpack(data)
    lo, hi = PAYLOAD_RANGE_1000KG
    if not (math.isfinite(value) and lo <= value <= hi):
        return NRC_REQUEST_OUT_OF_RANGE
    if not s.request_payload_estimate(value):
        return NRC_CONDITIONS_NOT_CORRECT
    return None


def _read_payload(s: ControllerService, _i: Identity) -> bytes:
    pending = s.pending_payload_estimate
    return _f32(pending if pending is not None else s.params.m_L_hat)


def _ascii(text: str) -> bytes:
    return text.encode("ascii", "replace")


def _state(s: ControllerService, _i: Identity) -> bytes:
    return bytes([int(s.state)]) + _ascii(s.reason)[:REASON_BYTES].ljust(REASON_BYTES, b"\0")


_DIDS: tuple[Did, ...] = (
    Did(0xF195, "software version", lambda s, i: _ascii(i.software_version)),
    Did(0xF18C, "ECU serial number (the machine id)", lambda s, i: _ascii(i.machine_id)),
    Did(0xF190, "VIN (the machine id)", lambda s, i: _ascii(i.machine_id)),
    Did(0xF1A0, "DBC sha256", lambda s, i: bytes.fromhex(i.dbc_sha256), 32),
    Did(0xF1A1, "parameter set name", lambda s, i: _ascii(i.params_name)),
    Did(0xF1A2, "parameter set sha256", lambda s, i: bytes.fromhex(i.params_sha256), 32),
    Did(0x0100, "controller state (INIT 0, ACTIVE 1, SAFE 2, FAULT 3) and reason", _state,
        1 + REASON_BYTES),
    Did(0x0101, "uptime", lambda s, i: _u32((time.monotonic() - i.started_s) * 1e3), 4, "ms"),
    Did(0x0102, "E2E reject counters (" + ", ".join(REASONS) + ")", _rejects,
        4 * len(REASONS)),
    Did(0x0110, "swing velocity omega", _measured("omega"), 4, "rad/s"),
    Did(0x0111, "motor pressure p1", _measured("p1"), 4, "bar"),
    Did(0x0112, "motor pressure p2", _measured("p2"), 4, "bar"),
    Did(0x0113, "load pressure P_L = p1 - p2", _measured("P_L"), 4, "bar"),
    Did(0x0114, "solenoid current i_a", _current("i_a_mA"), 4, "mA"),
    Did(0x0115, "solenoid current i_b", _current("i_b_mA"), 4, "mA"),
    Did(0x0120, "payload estimate at start m_L_hat (applied at a tick boundary, used from "
        "the next controller reset; refused while ACTIVE)", _read_payload, 4, "1000 kg",
        write=_write_payload),
)
DIDS: dict[int, Did] = {d.did: d for d in _DIDS}

#: a freeze frame's data identifiers (ReadDTCInformation 0x04): key in the fault memory's
#: snapshot -> (DID, encoder)
SNAPSHOT_RECORD = 0x01  #: the one snapshot record number


def _snap_f32(v: Any) -> bytes:
    try:
        return _f32(float(v))
    except (TypeError, ValueError):
        return _f32(math.nan)


def _snap_state(v: Any) -> bytes:
    from hil.can.frames import State

    if isinstance(v, str):
        try:
            return bytes([int(State[v])])
        except KeyError:
            return b"\xff"
    try:
        return bytes([int(v) & 0xFF])
    except (TypeError, ValueError):
        return b"\xff"


def _snap_reason(v: Any) -> bytes:
    return _ascii("" if v is None else str(v))[:REASON_BYTES].ljust(REASON_BYTES, b"\0")


#: snapshot key -> (DID, size [bytes], encoder, meaning)
SNAPSHOT_DIDS: dict[str, tuple[int, int, Callable[[Any], bytes], str]] = {
    "time": (0xDF00, 4, _snap_f32, "service time [s]"),
    "state": (0xDF01, 1, _snap_state, "controller state"),
    "omega": (0xDF02, 4, _snap_f32, "omega [rad/s]"),
    "omega_d": (0xDF03, 4, _snap_f32, "omega_d [rad/s]"),
    "p1": (0xDF04, 4, _snap_f32, "p1 [bar]"),
    "p2": (0xDF05, 4, _snap_f32, "p2 [bar]"),
    "reason": (0xDF06, REASON_BYTES, _snap_reason, "reason (ASCII, NUL padded)"),
}


def snapshot_dids(snapshot: Any) -> list[tuple[int, bytes]]:
    """A freeze frame as (DID, data) pairs in :data:`SNAPSHOT_DIDS` order (a missing value:
    NaN, 0xFF or an empty reason)."""
    get = snapshot.get if hasattr(snapshot, "get") else (lambda _k: None)
    return [(did, enc(get(key))) for key, (did, _size, enc, _what) in SNAPSHOT_DIDS.items()]


#: the server's own counters DID (hil.uds.server.DID_DIAGNOSTIC_COUNTERS)
COUNTER_NAMES = ("requests", "rate_limited", "malformed_frames", "queue_dropped")
_STATE_NAMES = {0: "INIT", 1: "ACTIVE", 2: "SAFE", 3: "FAULT"}


def did_name(did: int) -> str:
    """What a DID holds (its table row; the counters DID; else "DID 0x....")."""
    if did == 0x0103:
        return "diagnostic counters (" + ", ".join(COUNTER_NAMES) + ")"
    d = DIDS.get(did)
    return d.name if d is not None else f"DID 0x{did:04X}"


def decode(did: int, data: bytes) -> Any:
    """A DID's data as plain values (for ``hil diag``): a number in its row's unit, a string,
    a hex digest, or a mapping; unknown DIDs as hex."""
    data = bytes(data)
    if did == 0x0103 and len(data) == 4 * len(COUNTER_NAMES):
        return dict(zip(COUNTER_NAMES, struct.unpack(">4I", data), strict=True))
    d = DIDS.get(did)
    if d is None:
        return data.hex()
    if did == 0x0100 and data:
        return {"state": _STATE_NAMES.get(data[0], data[0]),
                "reason": data[1:].rstrip(b"\0").decode("ascii", "replace")}
    if did == 0x0102 and len(data) == 4 * len(REASONS):
        return dict(zip(REASONS, struct.unpack(f">{len(REASONS)}I", data), strict=True))
    if did in (0xF1A0, 0xF1A2):
        return data.hex()
    if d.size == F32.size and d.unit and did != 0x0101:
        return F32.unpack(data)[0]
    if d.size == U32.size:
        return U32.unpack(data)[0]
    return data.decode("ascii", "replace")


def decode_snapshot(pairs: Iterable[tuple[int, bytes]]) -> dict[str, Any]:
    """A freeze frame's (DID, data) pairs as ``{key: value}`` (:data:`SNAPSHOT_DIDS`)."""
    by_did = {did: (key, size) for key, (did, size, _enc, _what) in SNAPSHOT_DIDS.items()}
    out: dict[str, Any] = {}
    for did, data in pairs:
        key, size = by_did.get(did, (f"0x{did:04X}", len(data)))
        data = bytes(data)
        if key == "state":
            out[key] = _STATE_NAMES.get(data[0], data[0]) if data else None
        elif key == "reason":
            out[key] = data.rstrip(b"\0").decode("ascii", "replace")
        elif size == F32.size:
            out[key] = F32.unpack(data)[0]
        else:
            out[key] = data.hex()
    return out
