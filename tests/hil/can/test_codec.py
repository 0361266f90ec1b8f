"""The frame codec (hil/can/codec.py): round trips, E2E checks, reject reasons, DBC validation."""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import DEFAULT_DBC
from hil.can.codec import (
    ERROR_FRAME,
    UNKNOWN_MESSAGE,
    Codec,
    DbcError,
    EncodeError,
    EncodeRangeError,
    Frame,
    RejectReason,
    candump_line,
)
from hil.can.dbc import REQUIRED_SIGNALS
from hil.can.e2e import crc8_j1850

DT = 0.005  # receive spacing used in these tests [s] (one 5 ms cycle)
NAMES = tuple(REQUIRED_SIGNALS)


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(str(DEFAULT_DBC))


def mid_values(codec: Codec, name: str) -> dict[str, float]:
    """A valid value for every data signal: the grid point nearest the middle of the range."""
    out = {}
    for s in codec.signal_names(name):
        spec = codec.signal(name, s)
        out[s] = spec.to_phys((spec.raw_min + spec.raw_max) // 2)
    return out


def expected_crc(db: cantools.database.Database, name: str, data: bytes) -> int:
    """The CRC exactly as the DBC comment states it, from the DBC's own attribute."""
    data_id = db.get_message_by_name(name).dbc.attributes["E2EDataID"].value
    return crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + data[:-1])


def raw_frame(db: cantools.database.Database, name: str, raw: dict[str, int],
              fix_crc: bool = True) -> can.Message:
    """A frame built from raw values by cantools directly (bypassing the codec's checks)."""
    m = db.get_message_by_name(name)
    full = {s.name: 0 for s in m.signals} | raw
    data = bytearray(m.encode(full, scaling=False, strict=False))
    if fix_crc:
        data[-1] = expected_crc(db, name, bytes(data))
    return can.Message(arbitration_id=m.frame_id, is_extended_id=True, data=bytes(data))


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", NAMES)
def test_round_trip_min_max_mid(name: str) -> None:
    codec = Codec()
    for pick in ("raw_min", "raw_max", "mid"):
        values = {}
        for s in codec.signal_names(name):
            spec = codec.signal(name, s)
            raw = (spec.raw_min + spec.raw_max) // 2 if pick == "mid" else getattr(spec, pick)
            values[s] = spec.to_phys(raw)
        rx = Codec()
        frame = rx.decode(codec.encode(name, values), now=0.0)
        assert frame is not None, (name, pick, rx.rejects[name])
        assert frame.values == values


@pytest.mark.parametrize("name", NAMES)
def test_dbc_min_max_are_encodable_and_exact(name: str, db: cantools.database.Database) -> None:
    """The DBC's min and max themselves (e.g. -50 and 600 bar) survive a round trip."""
    codec = Codec()
    for bound in ("minimum", "maximum"):
        values = {s.name: getattr(s, bound) for s in db.get_message_by_name(name).signals
                  if s.name not in ("Counter", "CRC")}
        frame = Codec().decode(codec.encode(name, values), now=0.0)
        assert frame is not None
        for k, v in values.items():
            assert frame.values[k] == pytest.approx(v, abs=1e-9)


def _draw_message(data: st.DataObject, codec: Codec, draw_value: Callable[[Any], float]
                  ) -> tuple[str, dict[str, float]]:
    """A message name and a physical value per data signal, each from ``draw_value(spec)``."""
    name = data.draw(st.sampled_from(NAMES))
    return name, {s: draw_value(codec.signal(name, s)) for s in codec.signal_names(name)}


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_round_trip_on_the_resolution_grid(data: st.DataObject) -> None:
    codec = Codec()
    name, values = _draw_message(
        data, codec, lambda spec: spec.to_phys(data.draw(st.integers(spec.raw_min, spec.raw_max))))
    frame = Codec().decode(codec.encode(name, values), now=0.0)
    assert frame is not None
    assert frame.values == values


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_off_grid_values_round_to_half_a_step(data: st.DataObject) -> None:
    codec = Codec()
    name, values = _draw_message(
        data, codec, lambda spec: data.draw(st.floats(spec.minimum, spec.maximum)))
    frame = Codec().decode(codec.encode(name, values), now=0.0)
    assert frame is not None
    for s, v in values.items():
        step = codec.signal(name, s).scale
        assert abs(frame.values[s] - v) <= step / 2 + 1e-12
        assert frame.values[s] == codec.quantize(name, {s: v})[s]


def test_decimal_grid_values_decode_to_the_nearest_float() -> None:
    codec = Codec()
    frame = Codec().decode(codec.encode("SWING_STATE", {"omega": 0.1234, "theta": -1.5708}), 0.0)
    assert frame is not None
    assert frame.values == {"omega": 0.1234, "theta": -1.5708}


# ---------------------------------------------------------------------------- E2E on send
@pytest.mark.parametrize("name", NAMES)
def test_counter_and_crc_on_send(name: str, db: cantools.database.Database) -> None:
    codec = Codec()
    values = mid_values(codec, name)
    counters = []
    for _ in range(35):
        msg = codec.encode(name, values, timestamp=12.5)
        assert msg.is_extended_id and msg.arbitration_id == codec.frame_id(name)
        assert msg.dlc == len(msg.data) == db.get_message_by_name(name).length
        assert msg.timestamp == 12.5
        assert msg.data[-1] == expected_crc(db, name, bytes(msg.data))
        counters.append(db.decode_message(msg.arbitration_id, msg.data)["Counter"])
    assert counters[:17] == [*range(16), 0]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_forced_counter_continues_from_it() -> None:
    codec, rx = Codec(), Codec()
    v = mid_values(codec, "VALVE_CMD")
    assert rx.decode(codec.encode("VALVE_CMD", v, counter=9), 0.0).counter == 9
    assert rx.decode(codec.encode("VALVE_CMD", v), DT).counter == 10


# ---------------------------------------------------------------------------- rejects
@pytest.mark.parametrize("name", NAMES)
def test_every_flipped_bit_is_a_crc_reject(name: str) -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode(name, mid_values(tx, name))
    n_bits = 8 * len(msg.data)
    for bit in range(n_bits):
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True,
                          data=bytes(data))
        frame, got_name, reason = rx.decode_with_reason(bad, now=0.0)
        assert frame is None and got_name == name and reason == "crc", bit
    assert rx.rejects[name]["crc"] == n_bits
    assert rx.accepted[name] == 0
    assert rx.decode(msg, now=0.0) is not None  # the intact frame still passes


def test_repeated_counter_is_rejected() -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0})
    assert rx.decode(msg, 0.0) is not None
    assert rx.decode(msg, DT) is None
    assert rx.rejects["SWING_STATE"]["counter_repeat"] == 1
    assert rx.last_reject == ("SWING_STATE", "counter_repeat")
    assert not rx.rx_info("SWING_STATE").valid
    assert rx.decode(tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}), 2 * DT) is not None
    assert rx.rx_info("SWING_STATE").valid


def test_jumped_counter_is_rejected_once() -> None:
    tx, rx = Codec(), Codec()
    v = mid_values(tx, "MOTOR_PRESSURES")
    assert rx.decode(tx.encode("MOTOR_PRESSURES", v), 0.0) is not None
    tx.encode("MOTOR_PRESSURES", v)  # lost on the bus
    assert rx.decode(tx.encode("MOTOR_PRESSURES", v), 2 * DT) is None
    assert rx.decode(tx.encode("MOTOR_PRESSURES", v), 3 * DT) is not None
    assert rx.rejects["MOTOR_PRESSURES"]["counter_jump"] == 1
    assert rx.accepted["MOTOR_PRESSURES"] == 2


def test_max_counter_delta_two_accepts_one_lost_frame() -> None:
    tx, rx = Codec(), Codec(max_counter_delta=2)
    v = mid_values(tx, "MOTOR_PRESSURES")
    rx.decode(tx.encode("MOTOR_PRESSURES", v), 0.0)
    tx.encode("MOTOR_PRESSURES", v)
    assert rx.decode(tx.encode("MOTOR_PRESSURES", v), 2 * DT) is not None


def test_gap_longer_than_timeout_resyncs() -> None:
    tx, rx = Codec(), Codec()
    v = mid_values(tx, "LINK_ANGLES")
    rx.decode(tx.encode("LINK_ANGLES", v), 0.0)
    for _ in range(6):
        tx.encode("LINK_ANGLES", v)  # 6 frames lost: 30 ms > 3 cycles
    assert rx.timeout_s("LINK_ANGLES") == pytest.approx(3 * DT)
    assert rx.decode(tx.encode("LINK_ANGLES", v), 0.035) is not None
    assert rx.reject_totals()["counter_jump"] == 0


def test_reset_rx_accepts_the_next_frame() -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("OPERATOR_CMD", {"omega_input": 0.0, "enable": 1})
    assert rx.decode(msg, 0.0) is not None
    rx.reset_rx("OPERATOR_CMD")
    assert rx.rx_info("OPERATOR_CMD").last_frame is None
    assert rx.decode(msg, 0.001) is not None  # same counter, but state was forgotten
    rx.reset_rx()
    assert rx.decode(msg, 0.002) is not None


@pytest.mark.parametrize("length", [0, 3, 5, 7, 8])
def test_wrong_length_is_rejected(length: int) -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("SWING_STATE", {"omega": 0.0, "theta": 0.0})  # 6 bytes
    data = (bytes(msg.data) + b"\x00\x00")[:length]
    bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True, data=data)
    assert rx.decode(bad, 0.0) is None
    assert rx.rejects["SWING_STATE"]["length"] == 1


def test_remote_frame_is_a_length_reject() -> None:
    codec = Codec()
    rtr = can.Message(arbitration_id=codec.frame_id("VALVE_CMD"), is_extended_id=True,
                      is_remote_frame=True, dlc=6)
    assert codec.decode(rtr, 0.0) is None
    assert codec.rejects["VALVE_CMD"]["length"] == 1


@pytest.mark.parametrize(
    ("name", "signal", "raw"),
    [
        ("SWING_STATE", "omega", 30001),  # 3.0001 rad/s > 3
        ("SWING_STATE", "omega", -30001),
        ("SWING_STATE", "theta", 32767),
        ("MOTOR_PRESSURES", "p1", 65535),  # 1260.7 bar > 600
        ("MOTOR_PRESSURES", "Ps", 32501),  # 600.02 bar
        ("LINK_ANGLES", "q3", -65536),
        ("OPERATOR_CMD", "omega_input", 30001),
        ("VALVE_CMD", "i_b", 50001),  # 1000.02 mA
        ("CTRL_STATUS", "state", 4),
    ],
)
def test_out_of_range_is_rejected(name: str, signal: str, raw: int,
                                  db: cantools.database.Database) -> None:
    rx = Codec()
    assert rx.decode(raw_frame(db, name, {signal: raw}), 0.0) is None
    assert rx.rejects[name]["out_of_range"] == 1
    assert rx.decode(raw_frame(db, name, {signal: 0, "Counter": 1}), DT) is not None


def test_unknown_ids_are_counted() -> None:
    codec = Codec()
    sw = codec.frame_id("SWING_STATE")
    msgs = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8),
        can.Message(arbitration_id=0x18FEF100, is_extended_id=True, data=b"\x00" * 8),
        can.Message(arbitration_id=sw & 0x7FF, is_extended_id=False, data=b"\x00" * 6),
    ]
    for m in msgs:
        assert codec.decode(m, 0.0) is None
    # an error frame (a bus error report, whatever its id bits) is handed on, not counted
    error = can.Message(arbitration_id=sw, is_extended_id=True, is_error_frame=True)
    assert codec.decode_with_reason(error, 0.0) == (None, None, ERROR_FRAME)
    assert codec.rejects[UNKNOWN_MESSAGE]["unknown_id"] == 3
    assert codec.reject_totals()["unknown_id"] == 3
    assert codec.rejects_of(0x18FEF100, "unknown_id") == 3
    assert codec.unknown_ids[0x123] == 1


def test_reject_totals_and_rejects_of() -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("SWING_STATE", {"omega": 0.0, "theta": 0.0})
    rx.decode(msg, 0.0)
    rx.decode(msg, DT)  # repeat
    bad = bytearray(msg.data)
    bad[0] ^= 0x80
    rx.decode(can.Message(arbitration_id=msg.arbitration_id, data=bytes(bad)), DT)
    assert rx.rejects_of("SWING_STATE") == 2
    assert rx.rejects_of(msg.arbitration_id, "crc") == 1
    assert rx.name_of(msg.arbitration_id) == "SWING_STATE"
    assert rx.name_of(msg.arbitration_id, is_extended=False) is None
    totals = rx.reject_totals()
    assert totals["crc"] == 1 and totals["counter_repeat"] == 1
    assert set(totals) == {r.value for r in RejectReason}


@settings(max_examples=300, deadline=None)
@given(
    fid=st.one_of(st.integers(0, 0x1FFFFFFF),
                  st.sampled_from([0x0CFF1021, 0x0CFF2011, 0x0CFF2111, 0x0CFF2211, 0x0CFF3031,
                                   0x18FF4021])),
    ext=st.booleans(),
    data=st.binary(max_size=8),
    remote=st.booleans(),
    error=st.booleans(),
    now=st.floats(allow_nan=True, allow_infinity=True),
)
def test_decode_never_raises(fid: int, ext: bool, data: bytes, remote: bool, error: bool,
                             now: float) -> None:
    codec = _FUZZ_CODEC
    if not ext:
        fid &= 0x7FF
    msg = can.Message(arbitration_id=fid, is_extended_id=ext, data=data,
                      is_remote_frame=remote, is_error_frame=error, check=False)
    result = codec.decode(msg, now)
    assert result is None or isinstance(result, Frame)
    assert codec.reject_totals()["decode_error"] == 0


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(NAMES), body=st.binary(min_size=8, max_size=8),
       now=st.floats(0, 10))
def test_decode_fuzz_with_valid_crc(name: str, body: bytes, now: float,
                                    db: cantools.database.Database) -> None:
    """Random payloads with a correct CRC reach the counter and range checks."""
    codec = _FUZZ_CODEC
    n = db.get_message_by_name(name).length
    data = bytearray(body[:n])
    data[-1] = expected_crc(db, name, bytes(data))
    msg = can.Message(arbitration_id=codec.frame_id(name), data=bytes(data))
    frame, _, reason = codec.decode_with_reason(msg, now)
    assert (frame is None) != (reason is None)
    assert reason in (None, "counter_repeat", "counter_jump", "out_of_range")
    if frame is not None:
        for s, v in frame.values.items():
            spec = codec.signal(name, s)
            assert math.isfinite(v) and spec.minimum - 1e-9 <= v <= spec.maximum + 1e-9
    assert codec.reject_totals()["decode_error"] == 0


_FUZZ_CODEC = Codec()


# ---------------------------------------------------------------------------- encode errors
def test_encode_out_of_range_raises_naming_frame_and_signal() -> None:
    codec = Codec()
    with pytest.raises(EncodeRangeError, match=r"MOTOR_PRESSURES.*p1.*-50.*600") as exc:
        codec.encode("MOTOR_PRESSURES", {"p1": 700.0, "p2": 0.0, "Ps": 255.0})
    assert exc.value.user_error is True
    with pytest.raises(EncodeRangeError, match="NaN"):
        codec.encode("VALVE_CMD", {"i_a": math.nan, "i_b": 0.0, "enable": 1}, clip=True)


def test_encode_clip_saturates_and_counts() -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("VALVE_CMD", {"i_a": 1500.0, "i_b": -3.0, "enable": 1}, clip=True)
    frame = rx.decode(msg, 0.0)
    assert frame is not None and frame.values["i_a"] == 1000.0 and frame.values["i_b"] == 0.0
    assert tx.clipped["VALVE_CMD"] == {"i_a": 1, "i_b": 1, "enable": 0}
    msg = tx.encode("SWING_STATE", {"omega": math.inf, "theta": 0.0}, clip=True)
    assert rx.decode(msg, 0.0).values["omega"] == 3.0


def test_encode_clip_minus_inf_saturates_to_the_minimum() -> None:
    tx, rx = Codec(), Codec()
    msg = tx.encode("SWING_STATE", {"omega": -math.inf, "theta": 0.0}, clip=True)
    assert rx.decode(msg, 0.0).values["omega"] == -3.0
    msg = tx.encode("VALVE_CMD", {"i_a": -math.inf, "i_b": math.inf, "enable": 1}, clip=True)
    frame = rx.decode(msg, 0.0)
    assert frame is not None and (frame.values["i_a"], frame.values["i_b"]) == (0.0, 1000.0)
    assert tx.clipped["VALVE_CMD"] == {"i_a": 1, "i_b": 1, "enable": 0}


def test_encode_signal_name_errors() -> None:
    codec = Codec()
    with pytest.raises(EncodeError, match=r"missing signal.*theta"):
        codec.encode("SWING_STATE", {"omega": 0.0})
    with pytest.raises(EncodeError, match=r"unknown signal.*omgea"):
        codec.encode("SWING_STATE", {"omega": 0.0, "theta": 0.0, "omgea": 1.0})
    with pytest.raises(EncodeError, match="NOPE"):
        codec.encode("NOPE", {})


def test_lookups() -> None:
    codec = Codec()
    assert codec.message_names == ["VALVE_CMD", "SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES",
                                   "OPERATOR_CMD", "CTRL_STATUS", "CTRL_HEALTH"]
    assert codec.frame_id("VALVE_CMD") == 0x0CFF1021
    assert codec.frame_id("CTRL_HEALTH") == 0x18FF4121  # PGN 0xFF41, priority 6, SA 0x21
    assert codec.cycle_time_s("CTRL_HEALTH") == pytest.approx(0.100)
    assert codec.cycle_time_s("OPERATOR_CMD") == pytest.approx(0.020)
    assert codec.cycle_time_s("CTRL_STATUS") == pytest.approx(0.050)
    assert codec.signal_names("VALVE_CMD") == ["i_a", "i_b", "enable"]


def test_candump_line_format() -> None:
    codec = Codec()
    msg = codec.encode("OPERATOR_CMD", {"omega_input": 0.5, "enable": 1}, timestamp=1700000000.0)
    line = candump_line(msg, "vcan0")
    assert re.fullmatch(r"\(1700000000\.000000\) vcan0 0CFF3031#[0-9A-F]{8}", line)
    assert line.endswith(bytes(msg.data).hex().upper())


# ---------------------------------------------------------------------------- DBC validation
def _variant(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = DEFAULT_DBC.read_text()
    assert text.count(old) >= count, old
    path = tmp_path / "variant.dbc"
    path.write_text(text.replace(old, new, count))
    return path


def test_missing_dbc_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="not found") as exc:
        Codec(tmp_path / "nope.dbc")
    assert exc.value.user_error is True


def test_unparsable_dbc(tmp_path: Path) -> None:
    path = tmp_path / "bad.dbc"
    path.write_text("BO_ this is not a dbc\n")
    with pytest.raises(DbcError, match=r"bad\.dbc"):
        Codec(path)


def test_missing_crc_signal_is_named(tmp_path: Path) -> None:
    path = _variant(tmp_path, ' SG_ CRC : 40|8@1+ (1,0) [0|255] "" CONTROLLER,MONITOR\n', "")
    with pytest.raises(DbcError, match=r"SWING_STATE.*missing signal CRC"):
        Codec(path)


def test_missing_data_id_is_named(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'BA_ "E2EDataID" BO_ 2365530385 21281;\n', "")
    with pytest.raises(DbcError, match=r"MOTOR_PRESSURES.*E2EDataID"):
        Codec(path)


def test_crc_not_in_last_byte(tmp_path: Path) -> None:
    path = _variant(tmp_path, "BO_ 2365530129 SWING_STATE: 6 PLANT",
                    "BO_ 2365530129 SWING_STATE: 7 PLANT")
    with pytest.raises(DbcError, match=r"SWING_STATE.*last byte"):
        Codec(path)


def test_duplicate_data_id(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'BA_ "E2EDataID" BO_ 2365530641 21282;',
                    'BA_ "E2EDataID" BO_ 2365530641 21281;')
    with pytest.raises(DbcError, match=r"MOTOR_PRESSURES and LINK_ANGLES"):
        Codec(path)


def test_missing_required_signal(tmp_path: Path) -> None:
    path = _variant(tmp_path, " SG_ Ps : 32|16", " SG_ Pump : 32|16")
    with pytest.raises(DbcError, match=r"MOTOR_PRESSURES lacks signal\(s\) Ps"):
        Codec(path)
    assert Codec(path, required={}).signal_names("MOTOR_PRESSURES") == ["p1", "p2", "Pump"]


def test_missing_cycle_time(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'BA_ "GenMsgCycleTime" BO_ 2365534257 20;\n', "")
    with pytest.raises(DbcError, match=r"OPERATOR_CMD.*GenMsgCycleTime"):
        Codec(path)
