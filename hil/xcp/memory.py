"""The XCP slave's memory model: a documented address map, not raw memory (docs/calibration.md).

Two segments, byte addresses, Intel byte order (address extension 0):

* **calibration** (segment 0, from :data:`CAL_BASE`): every number of the controller's
  parameter set (controller/params.py's schema: type, unit in the key name, limits) as one
  calibration object, in the schema's order, each on an 8-byte boundary. A float is a
  FLOAT64_IEEE, an int a SLONG, a bool a UBYTE (0, 1), the anti-windup mode a UBYTE index into
  :data:`controller.params.ANTI_WINDUP_MODES`, a six-vector (``Gamma``, ``beta_min``,
  ``beta_max``) a block of six FLOAT64_IEEE. Two pages: 0 = the working page (RAM, what the
  controller runs on), 1 = the reference page (the file the service started from, read-only).
* **measurement** (from :data:`MEAS_BASE`): the signals of the newest tick (TickRecord and the
  command's diagnostics) as FLOAT32_IEEE (``state`` a UBYTE), each on a 4-byte boundary.

A write (:class:`CalPage`) is staged byte by byte; once every object it touches is whole, the
new values are checked with the parameter file's own rules (each key's range and
:func:`controller.params.check_consistency`) and committed together, or refused together with
nothing changed. Only the fields the running controller takes without a reset
(controller/retune.py) are writable; the others are read-only objects.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.params import (
    ANTI_WINDUP_MODES,
    FIELD_KEYS,
    FIELD_SPECS,
    RULES,
    ControllerParams,
    ControllerParamsError,
    check_consistency,
    check_field,
)
from hil.service.service import TickRecord

__all__ = ["CAL_BASE", "MEAS_BASE", "CalObject", "CalPage", "MeasObject", "WriteRefusedError",
           "cal_objects", "dto_layout", "meas_objects", "params_toml", "sample_values"]

CAL_BASE = 0x0001_0000  #: first address of the calibration segment
MEAS_BASE = 0x0002_0000  #: first address of the measurement segment
CAL_ALIGN = 8  #: [bytes] every calibration object starts on this boundary
MEAS_ALIGN = 4  #: [bytes] every measurement object starts on this boundary
VEC = 6  #: elements of a six-vector parameter

#: A2L data type -> (struct code, size [bytes])
DATATYPES: dict[str, tuple[str, int]] = {"FLOAT64_IEEE": ("d", 8), "FLOAT32_IEEE": ("f", 4),
                                         "SLONG": ("i", 4), "UBYTE": ("B", 1)}


class WriteRefusedError(Exception):
    """A write the memory model refuses; ``reason`` names the XCP error (hil.xcp.protocol.Err
    name) to answer with, ``message`` says why (for the log)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class CalObject:
    """One calibration object: a parameter field at an address."""

    name: str  #: the parameter file's key, ``table.key`` (the A2L name)
    field: str  #: the ControllerParams field
    kind: str  #: the schema's kind: float, int, bool, aw, vec6
    datatype: str  #: A2L data type of one element
    address: int
    count: int  #: elements (6 for a six-vector, else 1)
    lower: float  #: the file's lower limit (one element)
    upper: float  #: the file's upper limit
    unit: str  #: from the key name ("" when it has none)
    writable: bool  #: the running controller takes it without a reset

    @property
    def element_size(self) -> int:
        return DATATYPES[self.datatype][1]

    @property
    def size(self) -> int:
        return self.element_size * self.count

    def encode(self, value: Any) -> bytes:
        code = "<" + DATATYPES[self.datatype][0]
        if self.kind == "vec6":
            return b"".join(struct.pack(code, float(x)) for x in value)
        if self.kind == "aw":
            return struct.pack(code, ANTI_WINDUP_MODES.index(value))
        if self.kind == "bool":
            return struct.pack(code, 1 if value else 0)
        return struct.pack(code, value)

    def decode(self, raw: bytes) -> Any:
        """The field's value from its bytes; :class:`WriteRefusedError` (OUT_OF_RANGE) when the
        bytes are no value of the field (a bool 2, a mode index past the list)."""
        code = "<" + DATATYPES[self.datatype][0]
        if self.kind == "vec6":
            return tuple(struct.unpack_from(code, raw, 8 * i)[0] for i in range(VEC))
        (v,) = struct.unpack(code, raw)
        if self.kind == "aw":
            if v >= len(ANTI_WINDUP_MODES):
                raise WriteRefusedError("OUT_OF_RANGE", f"{self.name}: mode index {v} is none of "
                                   f"0..{len(ANTI_WINDUP_MODES) - 1}")
            return ANTI_WINDUP_MODES[v]
        if self.kind == "bool":
            if v > 1:
                raise WriteRefusedError("OUT_OF_RANGE", f"{self.name}: {v} is neither 0 nor 1")
            return bool(v)
        return v


@dataclass(frozen=True)
class MeasObject:
    """One measurement object: a signal of the tick at an address."""

    name: str
    datatype: str
    address: int
    unit: str
    description: str
    lower: float  #: a plausible range for the tool's display (the A2L's limits)
    upper: float

    @property
    def size(self) -> int:
        return DATATYPES[self.datatype][1]


#: unit suffixes of the parameter file's key names -> the unit
_UNIT_SUFFIXES = (("_rad_s2", "rad/s^2"), ("_rad_s3", "rad/s^3"), ("_rad_s", "rad/s"),
                  ("_1000kgm2", "1000 kg*m^2"), ("_1000kg", "1000 kg"), ("_bar", "bar"),
                  ("_sqrtbar", "sqrt(bar)"), ("_Lmin_sqrtbar", "(L/min)/sqrt(bar)"),
                  ("_Lmin_per_bar", "(L/min)/bar"), ("_Lmin_per_rad_s", "(L/min)/(rad/s)"),
                  ("_Lmin_per_rad", "(L/min)/rad"), ("_kNm_per_rad_s", "kN*m/(rad/s)"),
                  ("_kNm", "kN*m"), ("_mA_per_tick", "mA/tick"), ("_mA", "mA"), ("_Hz", "Hz"),
                  ("_ms", "ms"), ("_s", "s"), ("_L", "L"), ("_bar_per_s_per_Lmin",
                                                        "bar/s per L/min"))
_DATATYPE_OF_KIND = {"float": "FLOAT64_IEEE", "vec6": "FLOAT64_IEEE", "int": "SLONG",
                     "bool": "UBYTE", "aw": "UBYTE"}


def _unit(key: str) -> str:
    best = ""
    for suffix, _u in _UNIT_SUFFIXES:
        if key.endswith(suffix) and len(suffix) > len(best):
            best = suffix
    return dict(_UNIT_SUFFIXES).get(best, "")


def cal_objects(writable: Iterable[str]) -> tuple[CalObject, ...]:
    """The calibration segment's map: every number of the parameter schema in its order;
    ``writable`` are the fields the running controller takes (controller/retune.py)."""
    live = frozenset(writable)
    out: list[CalObject] = []
    addr = CAL_BASE
    for field, (section, key) in FIELD_KEYS.items():
        kind = FIELD_SPECS[field][0]
        if kind == "str":  # the set's name and description: GET_ID's text, not an object
            continue
        rule = RULES[field]
        datatype = _DATATYPE_OF_KIND[kind]
        if kind in ("bool", "aw"):
            lo, hi = 0.0, 1.0 if kind == "bool" else float(len(ANTI_WINDUP_MODES) - 1)
        else:
            lo, hi = float(rule.lo), float(rule.hi)
        obj = CalObject(f"{section}.{key}", field, kind, datatype, addr,
                        VEC if kind == "vec6" else 1, lo, hi, _unit(key), field in live)
        out.append(obj)
        addr += -(-obj.size // CAL_ALIGN) * CAL_ALIGN
    return tuple(out)


#: the measurement objects: name, data type, unit, description, display range
_MEAS: tuple[tuple[str, str, str, str, float, float], ...] = (
    ("omega", "FLOAT32_IEEE", "rad/s", "swing velocity w (the measurement the tick used)",
     -3.0, 3.0),
    ("omega_d", "FLOAT32_IEEE", "rad/s", "desired velocity w_d, eq. (7)", -3.0, 3.0),
    ("e_w", "FLOAT32_IEEE", "rad/s", "velocity tracking error w - w_d", -3.0, 3.0),
    ("P_L", "FLOAT32_IEEE", "bar", "load pressure p1 - p2", -600.0, 600.0),
    ("P_Ld", "FLOAT32_IEEE", "bar", "desired load pressure, eq. (14)+(20)", -600.0, 600.0),
    *((f"beta_hat_{i}", "FLOAT32_IEEE", "", f"parameter estimate beta_hat_{i}, eq. (23)",
       -1e9, 1e9) for i in range(1, VEC + 1)),
    ("u", "FLOAT32_IEEE", "", "normalised spool opening command", -1.0, 1.0),
    ("i_a", "FLOAT32_IEEE", "mA", "solenoid A current sent (after the limits)", 0.0, 1000.0),
    ("i_b", "FLOAT32_IEEE", "mA", "solenoid B current sent (after the limits)", 0.0, 1000.0),
    ("state", "UBYTE", "", "service state: 0 INIT, 1 ACTIVE, 2 SAFE, 3 FAULT", 0.0, 3.0),
    ("lateness", "FLOAT32_IEEE", "ms", "the tick's wake-up lateness after its deadline",
     0.0, 1000.0),
    ("compute", "FLOAT32_IEEE", "ms", "the tick's compute time", 0.0, 1000.0),
)


def meas_objects() -> tuple[MeasObject, ...]:
    """The measurement segment's map (:data:`_MEAS` in order from :data:`MEAS_BASE`)."""
    out, addr = [], MEAS_BASE
    for name, datatype, unit, text, lo, hi in _MEAS:
        obj = MeasObject(name, datatype, addr, unit, text, lo, hi)
        out.append(obj)
        addr += -(-obj.size // MEAS_ALIGN) * MEAS_ALIGN
    return tuple(out)


NAN = math.nan


def sample_values(rec: TickRecord) -> tuple[float, ...]:
    """The measurement objects' values of one tick, in :func:`meas_objects` order (NaN where
    the tick had no measurement or no command)."""
    m, cmd = rec.measurement, rec.command
    omega = m.omega if m is not None else NAN
    if cmd is not None:
        d = cmd.diag
        law: tuple[float, ...] = (d.omega_d, d.e_w, d.P_L, d.P_Ld, *d.beta_hat, d.u,
                                  cmd.i_a_mA, cmd.i_b_mA)
    else:
        law = (NAN,) * 13
    return (omega, *law, int(rec.state), rec.lateness_s * 1e3, rec.compute_s * 1e3)


class CalPage:
    """The working page: the running parameter set as bytes, and the staging of writes."""

    def __init__(self, params: ControllerParams, objects: tuple[CalObject, ...]) -> None:
        self.objects = objects
        self.end = max(o.address + o.size for o in objects)
        self.params = params
        self.image = self.encode(params)
        self._staged: dict[int, int] = {}  #: address -> byte written, not yet committed

    @property
    def start(self) -> int:
        return CAL_BASE

    def encode(self, params: ControllerParams) -> bytes:
        """The page's bytes for ``params`` (gaps between objects are 0)."""
        buf = bytearray(self.end - CAL_BASE)
        for o in self.objects:
            off = o.address - CAL_BASE
            buf[off:off + o.size] = o.encode(getattr(params, o.field))
        return bytes(buf)

    def read(self, address: int, n: int) -> bytes:
        """``n`` bytes from ``address`` (the committed values)."""
        off = address - CAL_BASE
        return self.image[off:off + n]

    def covers(self, address: int, n: int) -> bool:
        return address >= CAL_BASE and address + n <= self.end

    def _element(self, address: int) -> tuple[CalObject, int, int]:
        """The object and the element (start, size) that byte ``address`` belongs to;
        :class:`WriteRefusedError` for a gap or a read-only object."""
        for o in self.objects:
            if o.address <= address < o.address + o.size:
                if not o.writable:
                    raise WriteRefusedError("WRITE_PROTECTED", f"{o.name} is read-only while the "
                                       "controller runs (restart with a new parameter file)")
                k = (address - o.address) // o.element_size
                return o, o.address + k * o.element_size, o.element_size
        raise WriteRefusedError("OUT_OF_RANGE", f"0x{address:08X} is between calibration objects")

    def write(self, address: int, data: bytes, where: str) -> ControllerParams | None:
        """Stage ``data`` at ``address``; once every element the staged bytes touch is whole,
        the new set (checked as a parameter file is) -- and None while some element is
        still partly written. :class:`WriteRefusedError` (the staged bytes dropped, nothing
        changed) for a gap, a read-only object, or a value the rules refuse."""
        if not self.covers(address, len(data)):
            self._staged.clear()
            raise WriteRefusedError("OUT_OF_RANGE", f"0x{address:08X}+{len(data)} is outside the "
                               "calibration segment")
        try:
            for i in range(len(data)):
                self._element(address + i)
        except WriteRefusedError:
            self._staged.clear()
            raise
        for i, b in enumerate(data):
            self._staged[address + i] = b
        units = {(*self._element(a)[1:], self._element(a)[0]) for a in self._staged}
        if any(any(a not in self._staged for a in range(start, start + size))
               for start, size, _o in units):
            return None  # an element is still partly written: wait for its other bytes
        staged, self._staged = self._staged, {}
        image = bytearray(self.image)
        for a, b in staged.items():
            image[a - CAL_BASE] = b
        changes: dict[str, Any] = {}
        for o in {u[2] for u in units}:
            off = o.address - CAL_BASE
            value = o.decode(bytes(image[off:off + o.size]))
            try:
                changes[o.field] = check_field(o.field, list(value) if o.kind == "vec6"
                                               else value, f"{where}: {o.name}")
            except ControllerParamsError as exc:
                raise WriteRefusedError("OUT_OF_RANGE", str(exc)) from None
        new = dataclasses.replace(self.params, **changes)
        try:
            check_consistency(new, Path(where))
        except ControllerParamsError as exc:
            raise WriteRefusedError("OUT_OF_RANGE", str(exc)) from None
        return new

    def commit(self, params: ControllerParams) -> None:
        """Make ``params`` the page's values (after the loop took them)."""
        self.params = params
        self.image = self.encode(params)

    def discard(self) -> None:
        """Drop bytes staged but not committed (a new session, a DOWNLOAD sequence broken)."""
        self._staged.clear()


#: [bytes] a DTO on classical CAN: 8 (part 3), its PID 1, the first ODT's timestamp 4
_DTO_PAYLOAD, _TIMESTAMP = 7, 4


def dto_layout(objects: Iterable[MeasObject], timestamps: bool = True) -> list[int]:
    """The data lengths [bytes] of the DTO frames one sample of a DAQ list of ``objects``
    takes, packed as tools pack them (first fit, largest first, into ODTs of 7 bytes; the
    first ODT 4 bytes shorter with a timestamp, and sent even when that leaves it empty)."""
    first = _DTO_PAYLOAD - (_TIMESTAMP if timestamps else 0)
    odts = [first]
    for size in sorted((o.size for o in objects), reverse=True):
        for i, room in enumerate(odts):
            if room >= size:
                odts[i] -= size
                break
        else:
            odts.append(_DTO_PAYLOAD - size)
    full = [first, *([_DTO_PAYLOAD] * (len(odts) - 1))]
    return [1 + (f - left) + (_TIMESTAMP if i == 0 and timestamps else 0)
            for i, (f, left) in enumerate(zip(full, odts, strict=True))]


def address_map_markdown(live: dict[str, frozenset[str]]) -> str:
    """The address map as the Markdown tables of docs/calibration.md (``live``: controller
    kind -> the fields it takes while running)."""
    writable = frozenset().union(*live.values())
    rows = ["| address | name (parameter file key) | type | unit | limits | writable by |",
            "|---|---|---|---|---|---|"]
    for o in cal_objects(writable):
        t = o.datatype + (f" x{o.count}" if o.count > 1 else "")
        who = ", ".join(k for k, f in live.items() if o.field in f) or "read-only"
        rows.append(f"| 0x{o.address:08X} | `{o.name}` | {t} | {o.unit or '-'} | "
                    f"{o.lower:g} .. {o.upper:g} | {who} |")
    rows += ["", "| address | name | type | unit | what |", "|---|---|---|---|---|"]
    rows += [f"| 0x{m.address:08X} | `{m.name}` | {m.datatype} | {m.unit or '-'} | "
             f"{m.description} |" for m in meas_objects()]
    return "\n".join(rows) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)  # the shortest text that reads back as the same double
    return str(v)


def params_toml(p: ControllerParams, header: str) -> str:
    """``p`` as a complete parameter file (every key of the schema, no ``base``) that
    :func:`controller.params.load_controller_params` reads back as the same values;
    ``header`` becomes its comment lines."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += [f"name = {_toml_value(p.name)}", f"description = {_toml_value(p.description)}"]
    section = ""
    for field, (sec, key) in FIELD_KEYS.items():
        if not sec:
            continue
        if sec != section:
            lines += ["", f"[{sec}]"]
            section = sec
        lines.append(f"{key} = {_toml_value(getattr(p, field))}")
    return "\n".join(lines) + "\n"
