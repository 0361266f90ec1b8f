"""Worst-case bus load (hil/can/busload.py) and ``hil dbc busload``."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import DEFAULT_DBC
from hil.can.busload import (
    LOAD_LIMIT,
    BusloadError,
    busload,
    format_report,
    frame_bits_worst_case,
)
from hil.commands import dbc as dbc_command


# Hand-computed from bits = g + 8n + 13 + floor((g + 8n - 1)/4), g = 54 (29-bit) / 34 (11-bit):
#   29-bit, n=8: 54+64+13 + floor(117/4)=29 -> 160     n=6: 102+13 + 25 -> 140
#   29-bit, n=4: 86+13 + 21 -> 120                     n=0: 54+13 + 13 -> 80
#   11-bit, n=8: 98+13 + 24 -> 135 (the figure quoted by Davis et al. 2007)   n=0: 34+13+8 -> 55
@pytest.mark.parametrize(
    ("dlc", "extended", "bits"),
    [(8, True, 160), (6, True, 140), (4, True, 120), (0, True, 80), (8, False, 135),
     (0, False, 55)],
)
def test_worst_case_frame_bits_hand_computed(dlc: int, extended: bool, bits: int) -> None:
    assert frame_bits_worst_case(dlc, extended) == bits
    assert frame_bits_worst_case(dlc, extended, include_ifs=False) == bits - 3


@pytest.mark.parametrize("n", range(9))
def test_without_ifs_equals_the_8n_plus_64_form(n: int) -> None:
    assert frame_bits_worst_case(n, True, include_ifs=False) == 8 * n + 64 + (54 + 8 * n - 1) // 4


def test_dlc_out_of_range() -> None:
    with pytest.raises(ValueError):
        frame_bits_worst_case(9)


# ------------------------------------------------------------------ an actual bit-stuffed frame
def _crc15(bits: list[int]) -> list[int]:
    reg = 0
    for b in bits:
        top = ((reg >> 14) & 1) ^ b
        reg = (reg << 1) & 0x7FFF
        if top:
            reg ^= 0x4599
    return [(reg >> i) & 1 for i in range(14, -1, -1)]


def _bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _stuffed_frame_length(frame_id: int, extended: bool, data: bytes) -> int:
    """Bit times of a real CAN 2.0 data frame incl. its stuff bits, ACK..EOF and 3-bit IFS."""
    n = len(data)
    if extended:
        head = [0, *_bits(frame_id >> 18, 11), 1, 1, *_bits(frame_id & 0x3FFFF, 18), 0, 0, 0]
    else:
        head = [0, *_bits(frame_id, 11), 0, 0, 0]
    body = head + _bits(n, 4) + [b for byte in data for b in _bits(byte, 8)]
    body += _crc15(body)
    stuffed, run_bit, run = 0, None, 0
    for b in body:
        if b == run_bit:
            run += 1
        else:
            run_bit, run = b, 1
        if run == 5:  # insert the complement; it starts a new run
            stuffed += 1
            run_bit, run = 1 - b, 1
    return len(body) + stuffed + 10 + 3


@settings(max_examples=300, deadline=None)
@given(extended=st.booleans(), fid=st.integers(0, 2**29 - 1),
       data=st.one_of(st.binary(max_size=8), st.sampled_from(
           [b"", b"\x00" * 8, b"\xff" * 8, b"\x0f" * 8, b"\xf0" * 8, b"\x78\x3c\x1e\x0f" * 2])))
def test_real_frames_never_exceed_the_bound(extended: bool, fid: int, data: bytes) -> None:
    if not extended:
        fid &= 0x7FF
    length = _stuffed_frame_length(fid, extended, data)
    assert length <= frame_bits_worst_case(len(data), extended)
    assert length >= frame_bits_worst_case(len(data), extended) - (54 + 8 * len(data) - 1) // 4


def test_stuffing_counter_sees_stuff_bits() -> None:
    """Self-check of the reference serializer: zeros force stuff bits, alternating bits none."""
    assert _stuffed_frame_length(0, False, b"\x00" * 8) > _stuffed_frame_length(0x555, False,
                                                                               b"\x55" * 8)


# ------------------------------------------------------------------ the shipped DBC
def test_shipped_dbc_is_under_30_percent() -> None:
    report = busload()
    assert report.bitrate == 500000
    # hand-computed: 2 x 140 bits / 5 ms + 2 x 160 / 5 ms + 120 / 20 ms + 160 / 50 ms
    #                + 160 / 100 ms (CTRL_HEALTH)
    #              = 56000 + 64000 + 6000 + 3200 + 1600 = 130800 bit/s = 26.16 % of 500 kbit/s
    assert report.total_bits_per_s == pytest.approx(130800.0)
    assert report.total_load == pytest.approx(0.2616)
    assert report.total_load < LOAD_LIMIT
    rows = {r.name: r for r in report.rows}
    assert rows["MOTOR_PRESSURES"].bits == 160 and rows["OPERATOR_CMD"].bits == 120
    assert sum(r.load for r in report.rows) == pytest.approx(report.total_load)


def test_bitrate_override_scales_the_load() -> None:
    assert busload(bitrate=250000).total_load == pytest.approx(2 * busload().total_load)


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_DBC.read_text()
    assert old in text
    path = tmp_path / "variant.dbc"
    path.write_text(text.replace(old, new))
    return path


def test_missing_baudrate_needs_bitrate(tmp_path: Path) -> None:
    path = tmp_path / "no_baudrate.dbc"
    text = DEFAULT_DBC.read_text()
    for line in ('BA_ "Baudrate" 500000;\n', 'BA_DEF_  "Baudrate" INT 0 1000000;\n',
                 'BA_DEF_DEF_  "Baudrate" 500000;\n'):
        assert line in text
        text = text.replace(line, "")
    path.write_text(text)
    with pytest.raises(BusloadError, match="--bitrate") as exc:
        busload(path)
    assert exc.value.user_error is True
    assert busload(path, bitrate=500000).total_load == pytest.approx(busload().total_load)


def test_message_without_cycle_time(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'BA_ "GenMsgCycleTime" BO_ 2566864929 50;\n', "")
    with pytest.raises(BusloadError, match="CTRL_STATUS"):
        busload(path)


# ------------------------------------------------------------------ the command
def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil")
    dbc_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_hil_dbc_busload_prints_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["dbc", "busload"]) == 0
    out = capsys.readouterr().out
    for name in ("VALVE_CMD", "SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES", "OPERATOR_CMD",
                 "CTRL_STATUS", "CTRL_HEALTH"):
        assert name in out
    assert "500 kbit/s" in out
    assert "OK: total 26.16 %" in out
    assert format_report(busload()) in out


def test_hil_dbc_busload_over_limit_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["dbc", "busload", "--bitrate", "250000"]) == 1
    assert "OVER: total 52.32 %" in capsys.readouterr().out
    assert _run(["dbc", "busload", "--limit", "20"]) == 1
