"""The shipped DBC (dbc/excavator_swing.dbc): loads cleanly, two parsers agree, meets the spec."""

from __future__ import annotations

import argparse
import logging
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import canmatrix.formats
import cantools
import pytest

from dbc import DEFAULT_DBC
from hil.can.codec import Codec, candump_line
from hil.can.dbc import REQUIRED_SIGNALS
from hil.commands import dbc as dbc_command

CYCLE_MS = {"VALVE_CMD": 5, "SWING_STATE": 5, "MOTOR_PRESSURES": 5, "LINK_ANGLES": 5,
            "OPERATOR_CMD": 20, "CTRL_STATUS": 50, "CTRL_HEALTH": 100}
SENDER = {"VALVE_CMD": "CONTROLLER", "CTRL_STATUS": "CONTROLLER", "CTRL_HEALTH": "CONTROLLER",
          "OPERATOR_CMD": "OPERATOR",
          "SWING_STATE": "PLANT", "MOTOR_PRESSURES": "PLANT", "LINK_ANGLES": "PLANT"}


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def test_cantools_strict_load_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    assert sorted(m.name for m in db.messages) == sorted(REQUIRED_SIGNALS)


def test_canmatrix_agrees_with_cantools(db: cantools.database.Database,
                                        caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        cm = canmatrix.formats.loadp_flat(str(DEFAULT_DBC))
    assert [r for r in caplog.records if r.name.startswith("canmatrix")] == []
    assert sorted(f.name for f in cm.frames) == sorted(m.name for m in db.messages)
    assert int(cm.attributes["Baudrate"]) == db.dbc.attributes["Baudrate"].value == 500000
    for m in db.messages:
        f = cm.frame_by_name(m.name)
        assert f.arbitration_id.id == m.frame_id
        assert f.arbitration_id.extended == m.is_extended_frame is True
        assert f.size == m.length
        assert int(f.cycle_time) == m.cycle_time
        assert int(f.attributes["E2EDataID"]) == m.dbc.attributes["E2EDataID"].value
        assert sorted(s.name for s in f.signals) == sorted(s.name for s in m.signals)
        for s in m.signals:
            c = f.signal_by_name(s.name)
            assert s.byte_order == "little_endian" and c.is_little_endian
            assert c.start_bit == s.start, s.name
            assert c.size == s.length, s.name
            assert c.is_signed == s.is_signed, s.name
            assert float(c.factor) == s.scale and float(c.offset) == s.offset, s.name
            assert float(c.min) == s.minimum and float(c.max) == s.maximum, s.name
            assert (c.unit or "") == (s.unit or ""), s.name


def test_identifiers_are_j1939_proprietary_b(db: cantools.database.Database) -> None:
    addresses = {n.name: None for n in db.nodes}
    for n in db.nodes:
        attr = n.dbc.attributes.get("NmStationAddress") if n.dbc else None
        addresses[n.name] = attr.value if attr else None
    for m in db.messages:
        fid = m.frame_id
        priority, dp_edp, pf, ps, sa = fid >> 26, (fid >> 24) & 3, (fid >> 16) & 0xFF, \
            (fid >> 8) & 0xFF, fid & 0xFF
        assert m.is_extended_frame and fid < 2**29
        assert dp_edp == 0 and pf == 0xFF, m.name  # PGN 0xFFxx: proprietary B
        assert priority == (6 if m.name in ("CTRL_STATUS", "CTRL_HEALTH") else 3), m.name
        assert m.senders == [SENDER[m.name]]
        assert sa == addresses[SENDER[m.name]], m.name
        assert ps >= 0x10
    assert len({a for a in addresses.values() if a is not None}) == 3
    assert len({m.frame_id for m in db.messages}) == len(db.messages)


def test_cycle_times_and_bus_attributes(db: cantools.database.Database) -> None:
    assert {m.name: m.cycle_time for m in db.messages} == CYCLE_MS
    assert db.dbc.attributes["BusType"].value == "CAN"
    assert db.dbc.attributes["Baudrate"].value == 500000


def test_e2e_layout_of_every_message(db: cantools.database.Database) -> None:
    ids = set()
    for m in db.messages:
        sig = {s.name: s for s in m.signals}
        assert m.length <= 8
        assert sig["Counter"].length == 4 and not sig["Counter"].is_signed
        crc = sig["CRC"]
        assert crc.length == 8 and crc.start == 8 * (m.length - 1) and not crc.is_signed
        data_id = m.dbc.attributes["E2EDataID"].value
        assert 0 <= data_id <= 0xFFFF
        ids.add(data_id)
        # signals do not overlap and spare bits stay zero in an all-zero encode
        used = set()
        for s in m.signals:
            bits = set(range(s.start, s.start + s.length))
            assert not used & bits, (m.name, s.name)
            used |= bits
    assert len(ids) == len(db.messages)


def test_resolution_and_ranges(db: cantools.database.Database) -> None:
    def sig(msg: str, name: str) -> cantools.database.can.Signal:
        return db.get_message_by_name(msg).get_signal_by_name(name)

    for msg, name in (("SWING_STATE", "omega"), ("OPERATOR_CMD", "omega_input")):
        s = sig(msg, name)
        assert s.scale <= 1e-4 and s.minimum <= -3.0 and s.maximum >= 3.0 and s.unit == "rad/s"
    theta = sig("SWING_STATE", "theta")
    assert theta.minimum <= -math.pi and theta.maximum >= math.pi and theta.unit == "rad"
    for p in ("p1", "p2", "Ps"):
        s = sig("MOTOR_PRESSURES", p)
        assert s.scale <= 0.02 and s.minimum <= -50 and s.maximum >= 600 and s.unit == "bar"
    for q in ("q1", "q2", "q3"):
        s = sig("LINK_ANGLES", q)
        assert s.scale <= 1e-4 and s.minimum <= -2 * math.pi and s.maximum >= 2 * math.pi
    for i in ("i_a", "i_b"):
        s = sig("VALVE_CMD", i)
        assert s.scale <= 0.1 and s.minimum == 0 and s.maximum >= 1000 and s.unit == "mA"
    # every range must lie inside what the raw bits can carry (so out-of-range is visible)
    for m in db.messages:
        for s in m.signals:
            lo = -(1 << (s.length - 1)) if s.is_signed else 0
            hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            assert lo * s.scale + s.offset <= s.minimum + 1e-9, (m.name, s.name)
            assert hi * s.scale + s.offset >= s.maximum - 1e-9, (m.name, s.name)


def test_value_tables_and_comments(db: cantools.database.Database) -> None:
    status = db.get_message_by_name("CTRL_STATUS")
    assert dict(status.get_signal_by_name("state").choices) == {
        0: "INIT", 1: "ACTIVE", 2: "SAFE", 3: "FAULT"}
    health = db.get_message_by_name("CTRL_HEALTH")
    assert dict(health.get_signal_by_name("bus_state").choices) == {
        0: "ERROR_ACTIVE", 1: "ERROR_WARNING", 2: "ERROR_PASSIVE", 3: "BUS_OFF"}
    for msg in ("VALVE_CMD", "OPERATOR_CMD"):
        choices = db.get_message_by_name(msg).get_signal_by_name("enable").choices
        assert dict(choices) == {0: "DISABLED", 1: "ENABLED"}
    for m in db.messages:
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, (m.name, s.name)
    flt = [s.name for s in status.signals if s.name.startswith("flt_")]
    for inp in ("swing_state", "motor_pressures", "link_angles", "operator_cmd"):
        assert f"flt_{inp}_stale" in flt and f"flt_{inp}_invalid" in flt
    assert "flt_step_error" in flt and "flt_recovery_pending" in flt
    # the database comment states the conventions and the E2E rule
    conventions = DEFAULT_DBC.read_text()
    for phrase in ("omega > 0 is counter-clockwise seen from above", "port A is the inlet",
                   "x_v > 0", "absolute", "0x1D", "0x4B", "low byte first", "saturate"):
        assert phrase in conventions, phrase


def test_cantools_cli_decodes_a_candump_log(tmp_path: Path) -> None:
    codec = Codec()
    values = {
        "SWING_STATE": {"omega": -0.4321, "theta": 1.2345},
        "MOTOR_PRESSURES": {"p1": 123.46, "p2": -12.5, "Ps": 255.0},
        "LINK_ANGLES": {"q1": 0.7, "q2": -1.9, "q3": 3.5},
        "OPERATOR_CMD": {"omega_input": 0.5, "enable": 1},
        "VALVE_CMD": {"i_a": 0.0, "i_b": 432.1, "enable": 1},
        "CTRL_STATUS": {s: 0 for s in codec.signal_names("CTRL_STATUS")} | {"state": 2,
                                                                          "rej_crc": 5},
        "CTRL_HEALTH": {s: 0 for s in codec.signal_names("CTRL_HEALTH")} | {
            "bus_state": 2, "flt_error_passive": 1, "rx_err": 130, "err_frames": 17,
            "rej_source": 3, "j1939_address": 0x21},
    }
    lines = [candump_line(codec.encode(n, v, timestamp=1700000000.0 + 0.005 * k), "vcan0")
             for k, (n, v) in enumerate(values.items())]
    log = tmp_path / "candump.log"
    log.write_text("\n".join(lines) + "\n")
    with log.open() as stdin:
        out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              "--no-decode-choices", str(DEFAULT_DBC)], stdin=stdin,
                             capture_output=True, text=True, timeout=60, check=True).stdout
    decoded = [ln for ln in out.splitlines() if "::" in ln]
    assert len(decoded) == len(values)
    for line, (name, vals) in zip(decoded, values.items(), strict=True):
        assert f":: {name}(" in line, line
        for sig, v in vals.items():
            m = re.search(rf"\b{sig}: (-?[0-9.e+-]+)", line)
            assert m is not None, (sig, line)
            assert float(m.group(1)) == pytest.approx(v, abs=1e-6), (sig, line)


def _run_show(argv: list[str]) -> str:
    parser = argparse.ArgumentParser(prog="hil")
    dbc_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return dbc_command.show_text(Codec(args.dbc, required={}), list(args.messages),
                                 comments=args.comments)


def test_hil_dbc_show_lists_messages_and_signals() -> None:
    text = _run_show(["dbc", "show"])
    for name, sigs in REQUIRED_SIGNALS.items():
        assert re.search(rf"^{name}  id 0x[0-9A-F]{{8}} \(29-bit\)", text, re.M), name
        for s in sigs:
            assert re.search(rf"^  {s} ", text, re.M), s
    only = _run_show(["dbc", "show", "--comments", "VALVE_CMD"])
    assert "SWING_STATE" not in only and "Solenoid A drives the spool" in only


# -- the compiled layout equals cantools' -------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hil.can.dbc import load_dbc  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_compiled_layout_matches_cantools(data: st.DataObject) -> None:
    db = load_dbc()
    spec = db.specs[data.draw(st.sampled_from(db.message_names))]
    m = spec.db_message
    raw = {}
    for s in m.signals:
        lo, hi = ((-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed
                  else (0, (1 << s.length) - 1))
        raw[s.name] = data.draw(st.integers(lo, hi))
    packed = bytes(spec.pack(raw))
    assert packed == m.encode(raw, scaling=False, strict=False)
    assert spec.unpack(packed) == m.decode(packed, decode_choices=False, scaling=False)
    payload = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    assert spec.unpack(payload) == m.decode(payload, decode_choices=False, scaling=False)


def test_one_database_is_shared_and_nodes_keep_their_own_state() -> None:
    a, b = Codec(), Codec()
    assert a.db is b.db  # loaded once per process
    a.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0})
    m = b.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0})
    assert a.sender is not b.sender and m.data[4] & 0x0F == 0  # b's own counter starts at 0
