"""The XCP command processor never raises and answers every packet as the standard allows:
nothing (not connected, or inside a block), a positive response, or an error packet with one
of the standard's codes; random packets, every command with every length, and DAQ set-up in
random orders (hypothesis drives the sequences)."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from hil.xcp.protocol import Cmd, Err
from tests.hil.xcp.slavebus import make_slave

ERRS = {int(e) for e in Err}
DAQ = [Cmd.FREE_DAQ, Cmd.ALLOC_DAQ, Cmd.ALLOC_ODT, Cmd.ALLOC_ODT_ENTRY, Cmd.SET_DAQ_PTR,
       Cmd.WRITE_DAQ, Cmd.SET_DAQ_LIST_MODE, Cmd.START_STOP_DAQ_LIST, Cmd.START_STOP_SYNCH]


def _check(answers: list[bytes]) -> None:
    for a in answers:
        assert 1 <= len(a) <= 8
        assert a[0] in (0xFF, 0xFE)
        if a[0] == 0xFE:
            assert a[1] in ERRS


def test_every_command_with_every_length_and_random_bytes() -> None:
    rng = random.Random(29)
    slave = make_slave(key=None)
    for _ in range(20):
        for cmd in [*range(0xC0, 0x100), 0x00, 0x7F]:
            for n in range(0, 9):
                if not slave.connected:
                    slave.command(bytes([Cmd.CONNECT, 0]))
                pkt = bytes([cmd, *(rng.randint(0, 255) for _ in range(n - 1))]) if n else b""
                _check(slave.command(pkt))
                _check(slave.dtos(rng.randint(0, 2**32), tuple(rng.uniform(-9, 9)
                                                                 for _ in range(17))))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(DAQ), st.binary(min_size=0, max_size=7)),
                max_size=40))
def test_daq_set_up_in_any_order_never_breaks_the_slave(seq) -> None:
    slave = make_slave(key=None)
    slave.command(bytes([Cmd.CONNECT, 0]))
    for cmd, body in seq:
        _check(slave.command(bytes([cmd]) + body))
        _check(slave.dtos(5000, (*(float(i) for i in range(14)), 1, 0.1, 0.2)))
    assert slave.command(bytes([Cmd.GET_STATUS]))[0][0] == 0xFF
