"""Error frames and the CAN controller state (hil/can/canstate.py) against linux/can/error.h."""

from __future__ import annotations

import pytest

from hil.can import canstate as cs
from hil.can.canstate import CanState, ErrorFrameCounter, classes_of, error_frame_data, state_of

#: linux/can/error.h as the kernel headers spell it (written out here, not imported from the
#: module under test): class bits and controller-problem bits
ERROR_H_CLASSES = {
    "tx_timeout": 0x001, "lost_arbitration": 0x002, "controller": 0x004, "protocol": 0x008,
    "transceiver": 0x010, "no_ack": 0x020, "bus_off": 0x040, "bus_error": 0x080,
    "restarted": 0x100, "counters": 0x200,
}
CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, CRTL_ACTIVE = (
    0x04, 0x08, 0x10, 0x20, 0x40)


def test_class_bits_are_those_of_error_h() -> None:
    assert dict(cs.ERROR_CLASSES) == ERROR_H_CLASSES
    assert cs.CAN_ERR_FLAG == 0x20000000
    assert (cs.CAN_ERR_CRTL_RX_WARNING, cs.CAN_ERR_CRTL_TX_WARNING, cs.CAN_ERR_CRTL_RX_PASSIVE,
            cs.CAN_ERR_CRTL_TX_PASSIVE, cs.CAN_ERR_CRTL_ACTIVE) == (
        CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, CRTL_ACTIVE)


@pytest.mark.parametrize("name", list(ERROR_H_CLASSES))
def test_each_class_is_counted_under_its_name(name: str) -> None:
    c = ErrorFrameCounter()
    c.feed(ERROR_H_CLASSES[name], bytes(8))
    assert c.frames == 1
    assert {k: v for k, v in c.by_class.items() if v} == {name: 1}


def test_several_classes_in_one_frame_and_unknown_bits() -> None:
    assert classes_of(0x004 | 0x080) == ("controller", "bus_error")
    assert classes_of(0x400) == ("unknown",)
    c = ErrorFrameCounter()
    c.feed(0x008 | 0x020, bytes(8))
    assert c.by_class["protocol"] == c.by_class["no_ack"] == 1 and c.frames == 1


@pytest.mark.parametrize(("bits", "crtl", "state"), [
    (0x004, CRTL_TX_WARNING, CanState.ERROR_WARNING),
    (0x004, CRTL_RX_WARNING, CanState.ERROR_WARNING),
    (0x004, CRTL_RX_PASSIVE, CanState.ERROR_PASSIVE),
    (0x004, CRTL_TX_PASSIVE | CRTL_TX_WARNING, CanState.ERROR_PASSIVE),  # passive wins
    (0x004, CRTL_ACTIVE, CanState.ERROR_ACTIVE),
    (0x040, 0, CanState.BUS_OFF),
    (0x040 | 0x004, CRTL_ACTIVE, CanState.BUS_OFF),  # bus-off wins
    (0x100, 0, CanState.ERROR_ACTIVE),  # restarted
    (0x004, 0x01, None),  # an RX overflow says nothing about the state
    (0x080, 0, None),
])
def test_state_of_an_error_frame(bits: int, crtl: int, state: CanState | None) -> None:
    assert state_of(bits, error_frame_data(0, crtl=crtl)) == state


def test_the_sequence_warning_passive_bus_off_restarted_with_counters() -> None:
    c = ErrorFrameCounter()
    seq = [(0x004 | 0x200, CRTL_TX_WARNING, 97, 3, CanState.ERROR_WARNING),
           (0x004 | 0x200, CRTL_TX_PASSIVE, 130, 3, CanState.ERROR_PASSIVE),
           (0x040, 0, 0, 0, CanState.BUS_OFF),
           (0x100, 0, 0, 0, CanState.ERROR_ACTIVE)]
    for bits, crtl, tec, rec, state in seq:
        assert c.feed(bits, error_frame_data(0, crtl=crtl, tec=tec, rec=rec))
        assert c.state is state
    assert c.by_class["controller"] == 2 and c.by_class["bus_off"] == 1
    assert (c.tx_err, c.rx_err) == (0, 0)  # cleared by the restart
    c2 = ErrorFrameCounter()
    c2.feed(0x004 | 0x200, error_frame_data(0, crtl=CRTL_TX_PASSIVE, tec=200, rec=5))
    assert (c2.tx_err, c2.rx_err) == (200, 5)
    assert not c2.feed(0x080, bytes(8))  # a bus error alone changes neither state nor counters
