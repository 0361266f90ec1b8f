"""The A2L (ASAM MCD-2 MC 1.71) of the XCP slave, generated from the same address map the
slave serves (hil/xcp/memory.py): MOD_PAR with the two memory segments, MOD_COMMON (Intel
byte order, natural alignment), one CHARACTERISTIC per parameter (its COMPU_METHOD with the
unit, the file's limits, READ_ONLY where the running controller cannot take it), one
MEASUREMENT per tick signal, and the XCP IF_DATA (protocol layer, DAQ limits, the tick's
event channel, the CAN identifiers). ``hil xcp a2l --out swing-hil.a2l`` writes it;
GET_ID tells its name and sha256 (:func:`a2l_sha256`).
"""

from __future__ import annotations

import hashlib
import re

from hil import version
from hil.xcp import protocol as P  # noqa: N812 - the standard's constants, short
from hil.xcp.config import XcpConfig
from hil.xcp.memory import CAL_BASE, MEAS_BASE, CalObject, CalPage, MeasObject
from hil.xcp.slave import EPK_BASE, MAX_ODT_ENTRY_SIZE, epk_text

__all__ = ["A2L_NAME", "a2l_sha256", "a2l_text"]

A2L_NAME = "swing-hil"  #: the file name GET_ID type 1 gives (without extension)
_MODULE = "swing_hil"
#: XCP timeouts T1..T7 the A2L states [ms] (part 2, "Timeouts"; T1: a command's answer)
_T_MS = (1000, 1000, 1000, 1000, 1000, 1000, 1000)
_CAN_EXTENDED = 0x8000_0000  #: bit 31 of an A2L CAN id: a 29-bit identifier (part 3)
_BITRATE = 500_000  #: [bit/s] the bus the DBC's load budget is for


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _cm_name(unit: str) -> str:
    return "CM_" + (re.sub(r"[^A-Za-z0-9]+", "_", unit).strip("_") or "none")


def _compu_methods(cal: tuple[CalObject, ...], meas: tuple[MeasObject, ...]) -> list[str]:
    units = sorted({o.unit for o in cal if o.kind not in ("bool", "aw")}
                   | {m.unit for m in meas if m.name != "state"})
    out = []
    for unit in units:
        out.append(f"    /begin COMPU_METHOD {_cm_name(unit)} {_q('identity [' + unit + ']')}\n"
                   f"      IDENTICAL \"%12.6\" {_q(unit)}\n    /end COMPU_METHOD")
    for name, tab, entries in (
            ("CM_bool", "VT_bool", ((0, "false"), (1, "true"))),
            ("CM_anti_windup", "VT_anti_windup", ((0, "conditional"), (1, "none"))),
            ("CM_state", "VT_state", ((0, "INIT"), (1, "ACTIVE"), (2, "SAFE"), (3, "FAULT")))):
        out.append(f"    /begin COMPU_METHOD {name} {_q('')}\n      TAB_VERB \"%3.0\" \"\"\n"
                   f"      COMPU_TAB_REF {tab}\n    /end COMPU_METHOD")
        pairs = " ".join(f"{k} {_q(v)}" for k, v in entries)
        out.append(f"    /begin COMPU_VTAB {tab} {_q('')} TAB_VERB {len(entries)} {pairs}\n"
                   "    /end COMPU_VTAB")
    return out


def _record_layouts() -> list[str]:
    return [f"    /begin RECORD_LAYOUT RL_{t}\n      FNC_VALUES 1 {t} COLUMN_DIR DIRECT\n"
            "    /end RECORD_LAYOUT" for t in ("FLOAT64_IEEE", "SLONG", "UBYTE")]


def _num(x: float) -> str:
    return repr(float(x))


def _characteristic(o: CalObject) -> str:
    cm = {"bool": "CM_bool", "aw": "CM_anti_windup"}.get(o.kind, _cm_name(o.unit))
    kind = "VAL_BLK" if o.count > 1 else "VALUE"
    desc = f"parameter file key {o.name}" + (f" [{o.unit}]" if o.unit else "")
    lines = [f"    /begin CHARACTERISTIC {o.name} {_q(desc)}",
             f"      {kind} 0x{o.address:08X} RL_{o.datatype} 0 {cm} {_num(o.lower)} "
             f"{_num(o.upper)}"]
    if o.count > 1:
        lines.append(f"      MATRIX_DIM {o.count}")
    if not o.writable:
        lines.append("      READ_ONLY")
    lines.append("    /end CHARACTERISTIC")
    return "\n".join(lines)


def _measurement(m: MeasObject) -> str:
    cm = "CM_state" if m.name == "state" else _cm_name(m.unit)
    return (f"    /begin MEASUREMENT {m.name} {_q(m.description)}\n"
            f"      {m.datatype} {cm} 0 0 {_num(m.lower)} {_num(m.upper)}\n"
            f"      ECU_ADDRESS 0x{m.address:08X}\n"
            "    /end MEASUREMENT")


def _if_data(cfg: XcpConfig) -> str:
    t = " ".join(str(x) for x in _T_MS)
    return f"""    /begin IF_DATA XCP
      /begin PROTOCOL_LAYER
        0x0100 {t} {P.CAN_MAX_CTO} {P.CAN_MAX_DTO}
        BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE
        SEED_AND_KEY_EXTERNAL_FUNCTION "hil.xcp.seedkey.key_for"
        OPTIONAL_CMD GET_COMM_MODE_INFO OPTIONAL_CMD GET_ID OPTIONAL_CMD GET_SEED
        OPTIONAL_CMD UNLOCK OPTIONAL_CMD SET_MTA OPTIONAL_CMD UPLOAD
        OPTIONAL_CMD SHORT_UPLOAD OPTIONAL_CMD BUILD_CHECKSUM
        OPTIONAL_CMD SET_CAL_PAGE OPTIONAL_CMD GET_CAL_PAGE OPTIONAL_CMD GET_DAQ_CLOCK
        OPTIONAL_CMD GET_DAQ_PROCESSOR_INFO OPTIONAL_CMD GET_DAQ_RESOLUTION_INFO
        OPTIONAL_CMD GET_DAQ_EVENT_INFO OPTIONAL_CMD FREE_DAQ OPTIONAL_CMD ALLOC_DAQ
        OPTIONAL_CMD ALLOC_ODT OPTIONAL_CMD ALLOC_ODT_ENTRY
        {"COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE" if cfg.slave_block_mode else ""}
      /end PROTOCOL_LAYER
      /begin DAQ
        DYNAMIC {cfg.max_daq_lists} 1 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE
        IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE
        {MAX_ODT_ENTRY_SIZE} NO_OVERLOAD_INDICATION
        /begin TIMESTAMP_SUPPORTED 1 SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED
        /begin EVENT "tick" "tick" 0 DAQ 255 5 {P.EVENT_TIME_UNIT_1MS} 0 /end EVENT
      /end DAQ
      /begin XCP_ON_CAN 0x0100
        CAN_ID_MASTER 0x{cfg.master_id | _CAN_EXTENDED:08X}
        CAN_ID_SLAVE 0x{cfg.slave_id | _CAN_EXTENDED:08X}
        BAUDRATE {_BITRATE}
      /end XCP_ON_CAN
    /end IF_DATA"""


def a2l_text(cfg: XcpConfig, cal: tuple[CalObject, ...], meas: tuple[MeasObject, ...],
             page: CalPage, controller: str) -> str:
    """The A2L of a slave with settings ``cfg`` serving ``cal`` and ``meas`` (``page``: the
    calibration segment's extent; ``controller``: the kind whose writable fields it marks)."""
    cal_size = page.end - CAL_BASE
    meas_size = max(m.address + m.size for m in meas) - MEAS_BASE
    head = f"""ASAP2_VERSION 1 71
/begin PROJECT {_MODULE} "swing-hil controller service {version()}"
  /begin HEADER "XCP on CAN calibration and measurement (docs/calibration.md)"
    VERSION "{version()}"
  /end HEADER
  /begin MODULE {_MODULE} "controller {controller}: parameters and tick signals"
    /begin MOD_PAR "swing-hil {version()}"
      VERSION "{version()}"
      ADDR_EPK 0x{EPK_BASE:08X}
      EPK {_q(epk_text())}
      SUPPLIER "swing-hil"
      /begin MEMORY_SEGMENT CAL "controller parameters" DATA RAM INTERN
        0x{CAL_BASE:08X} 0x{cal_size:X} -1 -1 -1 -1 -1
      /end MEMORY_SEGMENT
      /begin MEMORY_SEGMENT MEAS "signals of the newest tick" VARIABLES RAM INTERN
        0x{MEAS_BASE:08X} 0x{meas_size:X} -1 -1 -1 -1 -1
      /end MEMORY_SEGMENT
    /end MOD_PAR
    /begin MOD_COMMON "Intel byte order, natural alignment"
      BYTE_ORDER MSB_LAST
      ALIGNMENT_BYTE 1
      ALIGNMENT_WORD 2
      ALIGNMENT_LONG 4
      ALIGNMENT_INT64 8
      ALIGNMENT_FLOAT32_IEEE 4
      ALIGNMENT_FLOAT64_IEEE 8
    /end MOD_COMMON"""
    body = [head, _if_data(cfg), *_record_layouts(), *_compu_methods(cal, meas),
            *(_characteristic(o) for o in cal), *(_measurement(m) for m in meas),
            "  /end MODULE", "/end PROJECT", ""]
    return "\n".join(body)


def a2l_sha256(text: str) -> str:
    """The sha256 (hex) of an A2L text as written (latin-1, what the file holds)."""
    return hashlib.sha256(text.encode("latin-1")).hexdigest()
