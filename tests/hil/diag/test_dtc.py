"""The DTC table (hil/configs/dtc_table.toml): every fault of the fault policy has a row, the
SPN/FMI <-> UDS DTC mapping, and a bad file refused with one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.can import frames
from hil.diag.dtc import (
    LAMPS,
    PROPRIETARY_SPN,
    DtcTableError,
    condition_keys,
    dtc_by_key,
    dtc_table,
    load_dtc_table,
    spn_fmi_to_uds,
    uds_to_spn_fmi,
)

#: SPNs of J1939-71 the table uses (the rest must be proprietary)
STANDARD_SPNS = {629: "Controller #1", 639: "J1939 Network #1"}


def test_every_ctrl_status_fault_bit_has_a_row():
    """Each CTRL_STATUS fault bit is a DTC or a named condition (with its reason)."""
    dtcs, conditions = dtc_by_key(), condition_keys()
    for name in frames.FAULT_NAMES:
        key = name.removeprefix("flt_")
        assert (key in dtcs) != (key in conditions), name
    assert all(conditions.values())


def test_the_other_faults_of_the_policy_have_rows():
    keys = set(dtc_by_key())
    assert {"crc_reject", "counter_reject", "range_reject", "length_reject", "source_reject",
            "overrun", "input_delay", "step_error", "bus_off", "error_passive",
            "tx_queue_full", "tx_stalled", "addr_lost"} <= keys


def test_rows_are_unique_and_in_range():
    table = dtc_table()
    assert len({d.key for d in table}) == len(table)
    assert len({(d.spn, d.fmi) for d in table}) == len(table)
    assert len({d.uds_dtc for d in table}) == len(table)
    for d in table:
        assert d.spn in PROPRIETARY_SPN or d.spn in STANDARD_SPNS, d
        assert 0 <= d.fmi <= 31 and d.lamp in LAMPS and d.text
        assert 0 <= d.uds_dtc <= 0xFFFFFF


def test_uds_dtc_is_spn_shifted_by_five_or_fmi():
    assert spn_fmi_to_uds(520192, 9) == (520192 << 5) | 9 == 0xFE0009
    assert spn_fmi_to_uds(524287, 31) == 0xFFFFFF
    assert uds_to_spn_fmi(0xFE0009) == (520192, 9)
    for d in dtc_table():
        assert uds_to_spn_fmi(d.uds_dtc) == (d.spn, d.fmi)
        assert d.uds_dtc == spn_fmi_to_uds(d.spn, d.fmi)
    with pytest.raises(ValueError):
        spn_fmi_to_uds(1 << 19, 0)
    with pytest.raises(ValueError):
        uds_to_spn_fmi(1 << 24)


def _write(tmp_path: Path, rows: str) -> Path:
    p = tmp_path / "dtc.toml"
    p.write_text(rows)
    return p


ROW = '[[dtc]]\nkey = "a"\nspn = 520192\nfmi = 9\nlamp = "red"\ntext = "x"\n'


@pytest.mark.parametrize(("text", "says"), [
    (ROW + ROW, "appears twice"),
    (ROW + ROW.replace('"a"', '"b"'), "already 'a'"),
    (ROW.replace('"red"', '"blue"'), "lamp must be one of"),
    (ROW.replace("fmi = 9", "fmi = 32"), "dtc[0].fmi must be an integer >= 0 and <= 31"),
    (ROW.replace("spn = 520192", "spn = 524288"), "dtc[0].spn"),
    (ROW.replace("text", "txet"), "unknown key"),
    (ROW.replace('lamp = "red"\n', ""), "dtc[0].lamp: missing key"),
    ("[memory]\nheal_s = nan\n" + ROW, "memory.heal_s"),
    ("", "no [[dtc]] rows"),
])
def test_a_bad_table_is_refused_with_one_line(tmp_path, text, says):
    with pytest.raises(DtcTableError) as err:
        load_dtc_table(_write(tmp_path, text))
    msg = str(err.value)
    assert says in msg and "\n" not in msg and "dtc.toml" in msg


def test_a_good_table_loads(tmp_path):
    t = load_dtc_table(_write(tmp_path, "[memory]\nheal_s = 0.5\n" + ROW))
    assert t.heal_s == 0.5 and t.dtcs[0].uds_dtc == 0xFE0009


def test_the_spec_shows_the_table_as_it_is():
    """docs/spec/diagnostics.md's table is the file's (key, SPN, FMI, UDS DTC, lamp), and
    its conditions the file's."""
    import re

    doc = (Path(__file__).resolve().parents[3] / "docs" / "spec" / "diagnostics.md"
           ).read_text()
    rows = re.findall(r"^\| `(\w+)` \| (\d+) \| (\d+) \| `0x([0-9A-F]{6})` \| (\w+) \|",
                      doc, re.M)
    assert rows == [(d.key, str(d.spn), str(d.fmi), f"{d.uds_dtc:06X}", d.lamp)
                    for d in dtc_table()]
    conds = re.findall(r"^\| `flt_(\w+)` \|", doc, re.M)
    assert conds == list(condition_keys())

