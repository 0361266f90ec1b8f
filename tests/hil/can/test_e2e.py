"""CRC-8/SAE-J1850 and the alive-counter rule (hil/can/e2e.py)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can.e2e import (
    COUNTER_MODULO,
    CRC8_J1850_CHECK,
    CounterCheck,
    E2EState,
    TxCounter,
    crc8_j1850,
    data_id_bytes,
    e2e_crc,
)


def _crc8_bitwise(data: bytes) -> int:
    """Textbook bit-by-bit CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, MSB first)."""
    reg = 0xFF
    for byte in data:
        for i in range(7, -1, -1):
            bit = (byte >> i) & 1
            top = (reg >> 7) & 1
            reg = (reg << 1) & 0xFF
            if top ^ bit:
                reg ^= 0x1D
    return reg ^ 0xFF


def test_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert CRC8_J1850_CHECK == 0x4B


# Examples of the AUTOSAR "Specification of CRC Routines" for the SAE J1850 CRC-8.
@pytest.mark.parametrize(
    ("data", "crc"),
    [
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_autosar_examples(data: str, crc: int) -> None:
    assert crc8_j1850(bytes.fromhex(data)) == crc


@given(st.binary(max_size=16))
def test_table_matches_bitwise(data: bytes) -> None:
    assert crc8_j1850(data) == _crc8_bitwise(data)


@given(st.binary(min_size=1, max_size=9), st.data())
def test_every_single_bit_flip_changes_the_crc(data: bytes, draw: st.DataObject) -> None:
    bit = draw.draw(st.integers(0, 8 * len(data) - 1))
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert crc8_j1850(bytes(flipped)) != crc8_j1850(data)


def test_init_parameter_changes_the_result() -> None:
    assert crc8_j1850(b"123456789", init=0xFF) == 0x4B
    assert crc8_j1850(b"123456789", init=0x00) != 0x4B
    assert crc8_j1850(b"", init=0x00) == 0xFF  # empty data: init ^ xorout


def test_data_id_low_byte_first() -> None:
    assert data_id_bytes(0x5320) == b"\x20\x53"
    assert e2e_crc(0x5320, b"\x01\x02") == crc8_j1850(b"\x20\x53\x01\x02")
    with pytest.raises(ValueError):
        data_id_bytes(0x10000)


def test_tx_counter_wraps_modulo_16() -> None:
    tx = TxCounter()
    seq = [tx.next() for _ in range(2 * COUNTER_MODULO + 3)]
    assert seq[:17] == [*range(16), 0]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(seq))
    tx.set(14)
    assert [tx.next() for _ in range(3)] == [14, 15, 0]


def test_counter_sequence_accepted() -> None:
    st_ = E2EState(timeout_s=0.015)
    results = [st_.check(c % 16, 0.005 * i) for i, c in enumerate(range(3, 40))]
    assert results[0] is CounterCheck.RESYNC
    assert all(r is CounterCheck.OK for r in results[1:])


def test_repeat_is_rejected_and_keeps_the_reference() -> None:
    s = E2EState(timeout_s=0.015)
    assert s.check(5, 0.0) is CounterCheck.RESYNC
    assert s.check(5, 0.005) is CounterCheck.REPEAT
    assert s.check(6, 0.010) is CounterCheck.OK


def test_one_lost_frame_costs_one_reject() -> None:
    s = E2EState(timeout_s=0.015)
    s.check(15, 0.0)
    assert s.check(1, 0.010) is CounterCheck.JUMP  # 0 was lost (wraps 15 -> 1)
    assert s.check(2, 0.015) is CounterCheck.OK  # reference moved to 1
    assert s.check(3, 0.020) is CounterCheck.OK


def test_a_counter_just_behind_is_a_replay_and_keeps_the_reference() -> None:
    s = E2EState(timeout_s=1.0)
    s.check(8, 0.0)
    for old in (7, 6, 5):  # within the replay window (3 behind)
        assert s.check(old, 0.001) is CounterCheck.REPEAT
    assert s.reference == 8
    assert s.check(9, 0.002) is CounterCheck.OK  # the genuine sender loses nothing
    assert s.check(3, 0.003) is CounterCheck.JUMP  # further back: a jump


def test_an_old_frame_replayed_after_a_gap_does_not_resync() -> None:
    s = E2EState(timeout_s=0.015)
    s.check(4, 0.0)
    for old in (4, 3, 2, 1):
        assert s.check(old, 1.0) is CounterCheck.REPEAT  # after a long gap too
    assert s.reference == 4
    assert s.check(9, 1.1) is CounterCheck.RESYNC  # a genuine restart elsewhere: accepted


def test_the_replay_window_is_checked() -> None:
    import pytest

    with pytest.raises(ValueError):
        E2EState(timeout_s=1.0, max_delta=2, replay_window=13)


def test_resync_after_gap() -> None:
    s = E2EState(timeout_s=0.015)
    s.check(4, 0.0)
    assert s.check(11, 0.0151) is CounterCheck.RESYNC
    assert s.check(12, 0.02) is CounterCheck.OK


def test_stuck_counter_never_resyncs() -> None:
    s = E2EState(timeout_s=0.015)
    s.check(9, 0.0)
    # a sender stuck on 9, every 5 ms for 1 s: every frame after the first is a repeat
    assert all(s.check(9, 0.005 * i) is CounterCheck.REPEAT for i in range(1, 200))


def test_max_delta_two_tolerates_one_loss() -> None:
    s = E2EState(timeout_s=1.0, max_delta=2)
    s.check(0, 0.0)
    assert s.check(2, 0.01) is CounterCheck.OK
    assert s.check(5, 0.02) is CounterCheck.JUMP
    with pytest.raises(ValueError):
        E2EState(timeout_s=1.0, max_delta=15)


def test_reset_forgets_reference() -> None:
    s = E2EState(timeout_s=1.0)
    s.check(3, 0.0)
    s.reset()
    assert s.check(3, 0.001) is CounterCheck.RESYNC


def test_replay_of_the_last_frame_after_a_gap_is_still_a_repeat() -> None:
    s = E2EState(timeout_s=0.015)
    assert s.check(7, 0.0) is CounterCheck.RESYNC
    assert s.check(8, 0.005) is CounterCheck.OK
    # the sender goes quiet; 1 s later somebody replays the last frame (counter 8)
    assert s.check(8, 1.0) is CounterCheck.REPEAT
    assert s.check(8, 2.0) is CounterCheck.REPEAT  # and again after another gap
    # the genuine sender comes back with any other counter: accepted as a resync
    assert s.check(3, 3.0) is CounterCheck.RESYNC
    assert s.check(4, 3.005) is CounterCheck.OK
