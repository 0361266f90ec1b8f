"""The XCP address map (hil/xcp/memory.py): every parameter once, aligned, typed and limited
as its file key; writes staged until whole, checked like a parameter file, all or nothing;
the working page frozen as a parameter file that loads back to the same set."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import pytest

from controller.params import FIELD_SPECS, RULES, load_controller_params
from controller.retune import ARC_LIVE_FIELDS, PI_LIVE_FIELDS
from hil.service.service import State, TickRecord
from hil.xcp.memory import (
    CAL_BASE,
    CalPage,
    WriteRefusedError,
    address_map_markdown,
    cal_objects,
    meas_objects,
    params_toml,
    sample_values,
)

P = load_controller_params()


def test_every_number_of_the_parameter_set_is_one_aligned_object() -> None:
    objs = cal_objects(ARC_LIVE_FIELDS)
    numeric = [f for f, (k, _r) in FIELD_SPECS.items() if k != "str"]
    assert [o.field for o in objs] == numeric
    ends = CAL_BASE
    for o in objs:
        assert o.address % 8 == 0 and o.address >= ends  # aligned, no overlap
        ends = o.address + o.size
        if o.kind in ("float", "int", "vec6"):
            assert (o.lower, o.upper) == (RULES[o.field].lo, RULES[o.field].hi)
    assert {o.field for o in objs if o.writable} == ARC_LIVE_FIELDS
    assert next(o for o in objs if o.field == "Gamma").count == 6
    assert next(o for o in objs if o.field == "omega_t").unit == "rad/s"


def test_measurements_follow_the_ticks_signals() -> None:
    names = [m.name for m in meas_objects()]
    assert names[:5] == ["omega", "omega_d", "e_w", "P_L", "P_Ld"]
    assert names[5:11] == [f"beta_hat_{i}" for i in range(1, 7)]
    assert names[11:] == ["u", "i_a", "i_b", "state", "lateness", "compute"]
    rec = TickRecord(3, 0.015, 10.0, State.SAFE, 0, None, None, 0.0002, 0.0001)
    v = sample_values(rec)
    assert len(v) == len(names) and v[names.index("state")] == int(State.SAFE)
    assert v[names.index("lateness")] == pytest.approx(0.2)
    assert v[0] != v[0]  # no measurement: NaN


def _page(writable=ARC_LIVE_FIELDS) -> CalPage:
    return CalPage(P, cal_objects(writable))


def _obj(page: CalPage, field: str):
    return next(o for o in page.objects if o.field == field)


def test_a_write_is_applied_once_its_element_is_whole() -> None:
    page = _page()
    kw = _obj(page, "k_w")
    raw = struct.pack("<d", 90.0)
    assert page.write(kw.address, raw[:6], "t") is None
    new = page.write(kw.address + 6, raw[6:], "t")
    assert new is not None and new.k_w == 90.0 and dataclasses.replace(new, k_w=P.k_w) == P
    assert page.read(kw.address, 8) == struct.pack("<d", P.k_w)  # not yet committed
    page.commit(new)
    assert page.read(kw.address, 8) == raw


@pytest.mark.parametrize("value", [0.0, -3.0, float("nan"), float("inf"), 1e7])
def test_a_value_outside_its_limits_is_refused_and_nothing_changes(value: float) -> None:
    page = _page()
    kw = _obj(page, "k_w")
    before = page.image
    with pytest.raises(WriteRefusedError) as exc:
        page.write(kw.address, struct.pack("<d", value), "t")
    assert exc.value.reason == "OUT_OF_RANGE" and "k_w" in str(exc.value)
    assert page.image == before and page.params is P
    # the refused bytes are gone: a good write afterwards stands on its own
    assert page.write(kw.address, struct.pack("<d", 81.0), "t").k_w == 81.0


def test_the_consistency_rules_of_a_parameter_file_apply() -> None:
    page = _page(ARC_LIVE_FIELDS | {"I_min", "I_max"})
    with pytest.raises(WriteRefusedError, match=r"I_min_1000kgm2' < 'bounds\.I_max"):
        page.write(_obj(page, "I_min").address, struct.pack("<d", P.I_max + 1.0), "t")


def test_read_only_objects_gaps_and_foreign_addresses_are_refused() -> None:
    page = _page()
    with pytest.raises(WriteRefusedError) as exc:
        page.write(_obj(page, "dt_s").address, struct.pack("<d", 0.004), "t")
    assert exc.value.reason == "WRITE_PROTECTED"
    inc = _obj(page, "include_Cs4")  # a UBYTE: the 7 bytes after it are a gap
    with pytest.raises(WriteRefusedError, match="between"):
        page.write(inc.address, b"\x01\x00", "t")
    with pytest.raises(WriteRefusedError, match="outside"):
        page.write(CAL_BASE - 8, b"\x00" * 8, "t")
    with pytest.raises(WriteRefusedError, match="neither 0 nor 1"):
        page.write(inc.address, b"\x02", "t")


def test_one_element_of_a_vector() -> None:
    page = _page()
    g = _obj(page, "Gamma")
    new = page.write(g.address + 5 * 8, struct.pack("<d", 7.0), "t")
    assert new.Gamma == (*P.Gamma[:5], 7.0)


@pytest.mark.parametrize("set_name", ["arc-n", "arc-paper"])
def test_the_frozen_file_loads_back_as_the_same_set(tmp_path: Path, set_name: str) -> None:
    p = dataclasses.replace(load_controller_params(set_name), k_w=91.25,
                            Gamma=(1.0, 2.0, 3.0, 4.5e6, 5.0, 1e9))
    f = tmp_path / "frozen.toml"
    f.write_text(params_toml(p, "frozen by a test\nsecond line"))
    back = load_controller_params(f)
    assert dataclasses.replace(back, source=p.source) == p


def test_docs_calibration_md_has_the_address_map_as_served() -> None:
    doc = (Path(__file__).resolve().parents[3] / "docs" / "calibration.md").read_text()
    assert address_map_markdown({"arc": ARC_LIVE_FIELDS, "pi": PI_LIVE_FIELDS}) in doc
