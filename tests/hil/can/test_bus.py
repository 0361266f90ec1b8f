"""hil/can/bus.py's lockstep wait (recv_until), on python-can's in-process virtual bus."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from hil.can.bus import recv_until


@pytest.fixture()
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    tx = can.Bus(interface="virtual", channel="test-recv-until")
    rx = can.Bus(interface="virtual", channel="test-recv-until")
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def _send(bus: can.BusABC, *ids: int) -> None:
    for i in ids:
        bus.send(can.Message(arbitration_id=i, data=b"", is_extended_id=True))


def test_it_returns_at_the_frame_accepted_and_leaves_the_rest(
        pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = pair
    _send(tx, 1, 2, 3, 4)
    seen: list[int] = []

    def accept(msg: can.Message) -> bool:
        seen.append(msg.arbitration_id)
        return msg.arbitration_id == 3

    assert recv_until(rx, accept, timeout_s=5.0) is True
    assert seen == [1, 2, 3]
    left = rx.recv(timeout=1.0)
    assert left is not None and left.arbitration_id == 4


def test_without_the_wanted_frame_it_gives_up(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = pair
    _send(tx, 1, 2)
    seen: list[int] = []
    assert recv_until(rx, lambda m: seen.append(m.arbitration_id) is not None,
                      timeout_s=0.05) is False
    assert seen == [1, 2]  # every frame was offered (and consumed) before giving up
    assert recv_until(rx, lambda m: True, timeout_s=0.0) is False  # no time: no wait
