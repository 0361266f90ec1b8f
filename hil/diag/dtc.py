"""The diagnostic trouble code table: every fault of the fault policy as a J1939-73 SPN/FMI,
its DM1 lamp and the 3-byte UDS DTC (docs/spec/diagnostics.md).

The table is data (``hil/configs/dtc_table.toml``), loaded and checked once per process.
The UDS DTC is derived, never written down: ``DTC = SPN << 5 | FMI`` (19 + 5 bits = the 3
bytes of an ISO 14229-1 DTC, reported with DTCFormatIdentifier ISO_14229-1_DTCFormat), so the
two views of the one fault memory cannot disagree.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

__all__ = ["DTC_TABLE_PATH", "LAMPS", "PROPRIETARY_SPN", "DtcDef", "DtcTable", "DtcTableError",
           "condition_keys", "dtc_by_key", "dtc_table", "heal_s", "load_dtc_table",
           "spn_fmi_to_uds", "uds_to_spn_fmi"]

DTC_TABLE_PATH = Path(__file__).resolve().parents[1] / "configs" / "dtc_table.toml"

SPN_MAX = (1 << 19) - 1  #: J1939-73: the SPN has 19 bits
FMI_MAX = (1 << 5) - 1  #: J1939-73: the FMI has 5 bits
FMI_BITS = 5
#: J1939-71: SPNs 520192..524287 are reserved for proprietary use
PROPRIETARY_SPN = range(520192, 524288)
LAMPS: tuple[str, ...] = ("red", "amber", "protect")  #: J1939-73 DM1 lamps a DTC may light

_ROW: dict[str, Key] = {
    "key": Key("key", str),
    "spn": Key("spn", int, 1, SPN_MAX),
    "fmi": Key("fmi", int, 0, FMI_MAX),
    "lamp": Key("lamp", str),
    "text": Key("text", str),
}
_CONDITION: dict[str, Key] = {"key": Key("key", str), "why": Key("why", str)}
_TABLES = ("memory", "feed", "dtc", "condition")  #: [feed]: hil/diag/feed.py reads it
_MEMORY: dict[str, Key] = {"heal_s": Key("heal_s", float, 0.0, 3600.0, default=2.0)}


class DtcTableError(ValueError):
    """The DTC table file is invalid (the message names the file, the row and the key)."""

    user_error = True


@dataclass(frozen=True)
class DtcDef:
    """One DTC: the fault's key (``"swing_state_stale"``), its J1939 SPN and FMI, the UDS
    DTC (``spn << 5 | fmi``, 3 bytes), the DM1 lamp and a line of text."""

    key: str
    spn: int
    fmi: int
    uds_dtc: int
    lamp: str
    text: str


@dataclass(frozen=True)
class DtcTable:
    """The checked file: the DTCs, the fault bits that are conditions (no DTC) and the
    memory's healing time [s]."""

    dtcs: tuple[DtcDef, ...]
    conditions: dict[str, str]  #: fault key -> why it is no DTC
    heal_s: float


def spn_fmi_to_uds(spn: int, fmi: int) -> int:
    """The 3-byte UDS DTC of ``spn``/``fmi``: ``spn << 5 | fmi``."""
    if not 0 <= spn <= SPN_MAX or not 0 <= fmi <= FMI_MAX:
        raise ValueError(f"SPN {spn} (0..{SPN_MAX}) or FMI {fmi} (0..{FMI_MAX}) out of range")
    return (spn << FMI_BITS) | fmi


def uds_to_spn_fmi(dtc: int) -> tuple[int, int]:
    """``(spn, fmi)`` of a 3-byte UDS DTC (the inverse of :func:`spn_fmi_to_uds`)."""
    if not 0 <= dtc <= 0xFFFFFF:
        raise ValueError(f"UDS DTC 0x{dtc:X} is not 3 bytes")
    return dtc >> FMI_BITS, dtc & FMI_MAX


def _pick(table: object, schema: dict[str, Key], where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise DtcTableError(f"{where} must be a table")
    for name in table:
        if name not in schema:
            raise DtcTableError(f"{where}.{name}: unknown key{did_you_mean(name, schema)}")
    return {name: k.pick(table, name, f"{where}.{name}", DtcTableError)
            for name, k in schema.items()}


def load_dtc_table(path: Path = DTC_TABLE_PATH) -> DtcTable:
    """Read and check the table: every key known, in range, keys and SPN/FMI pairs unique,
    a lamp of :data:`LAMPS`; :class:`DtcTableError` with one line otherwise."""
    data = read_toml(path, DtcTableError, "the DTC table")
    for name in data:
        if name not in _TABLES:
            raise DtcTableError(f"{path}: unknown table [{name}]"
                                f"{did_you_mean(name, _TABLES)}")
    memory = _pick(data.get("memory", {}), _MEMORY, f"{path}: memory")
    rows = data.get("dtc", [])
    if not isinstance(rows, list) or not rows:
        raise DtcTableError(f"{path}: no [[dtc]] rows")
    dtcs: list[DtcDef] = []
    keys: set[str] = set()
    pairs: dict[tuple[int, int], str] = {}
    for n, row in enumerate(rows):
        where = f"{path}: dtc[{n}]"
        v = _pick(row, _ROW, where)
        key, spn, fmi, lamp = str(v["key"]), int(v["spn"]), int(v["fmi"]), str(v["lamp"])
        if key in keys:
            raise DtcTableError(f"{where}.key: {key!r} appears twice; give each fault one row")
        if (spn, fmi) in pairs:
            raise DtcTableError(f"{where}: SPN {spn} FMI {fmi} is already {pairs[spn, fmi]!r}; "
                                "each DTC needs its own SPN/FMI pair")
        if lamp not in LAMPS:
            raise DtcTableError(f"{where}.lamp must be one of {', '.join(LAMPS)}, got "
                                f"{lamp!r}{did_you_mean(lamp, LAMPS)}")
        keys.add(key)
        pairs[spn, fmi] = key
        dtcs.append(DtcDef(key, spn, fmi, spn_fmi_to_uds(spn, fmi), lamp, str(v["text"])))
    conditions: dict[str, str] = {}
    for n, row in enumerate(data.get("condition", [])):
        v = _pick(row, _CONDITION, f"{path}: condition[{n}]")
        key = str(v["key"])
        if key in keys or key in conditions:
            raise DtcTableError(f"{path}: condition[{n}].key: {key!r} is already a row")
        conditions[key] = str(v["why"])
    return DtcTable(tuple(dtcs), conditions, float(memory["heal_s"]))


@functools.cache
def _shipped() -> DtcTable:
    return load_dtc_table()


def dtc_table() -> tuple[DtcDef, ...]:
    """The shipped table's DTCs (loaded and checked once per process)."""
    return _shipped().dtcs


def dtc_by_key() -> dict[str, DtcDef]:
    """The shipped DTCs by key."""
    return {d.key: d for d in dtc_table()}


def heal_s() -> float:
    """How long an active DTC stays active after its fault went away [s] (the table's
    ``memory.heal_s``)."""
    return _shipped().heal_s


def condition_keys() -> dict[str, str]:
    """Fault bits that are conditions, not faults (no DTC), with the reason."""
    return dict(_shipped().conditions)
