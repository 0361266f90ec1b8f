"""hil.faults.inject: every frame and bus fault, seen by a receiver on the other end."""

from __future__ import annotations

import itertools

import pytest

from hil.can.bus import open_bus
from hil.can.codec import Codec
from hil.faults.inject import Fault, FaultError, FaultInjectingBus, parse_fault

_ch = itertools.count()


def rig(*faults: Fault):
    ch = f"faults-{next(_ch)}"
    now = [0.0]
    inner = open_bus("virtual", ch)
    rx_bus = open_bus("virtual", ch)
    fib = FaultInjectingBus(inner, faults, clock=lambda: now[0])
    return fib, rx_bus, now


def received(rx_bus) -> list:
    out = []
    while (m := rx_bus.recv(0.0)) is not None:
        out.append(m)
    return out


def send_states(fib, tx: Codec, now: list[float], n: int, dt: float = 0.005) -> None:
    for _ in range(n):
        fib.send(tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}))
        now[0] += dt


@pytest.mark.parametrize(("kind", "param", "reason"), [
    ("corrupt", 3.0, "crc"),
    ("freeze_counter", float("nan"), "counter_repeat"),
    ("jump_counter", 5.0, "counter_jump"),
    ("out_of_range", float("nan"), "out_of_range"),
    ("wrong_length", float("nan"), "length"),
])
def test_frame_faults_are_rejected_for_their_reason(kind: str, param: float,
                                                    reason: str) -> None:
    fib, rx_bus, now = rig(Fault(kind, 0.02, 0.02, "SWING_STATE", param))
    tx, rx = Codec(), Codec()
    send_states(fib, tx, now, 12)
    for m in received(rx_bus):
        rx.decode(m, 0.0)
    assert rx.rejects["SWING_STATE"][reason] >= 1, rx.rejects["SWING_STATE"]
    assert fib.injected[kind] >= 1
    assert [e[3] for e in fib.log] == ["begin", "end"]


def test_drop_duplicate_and_delay_change_what_arrives() -> None:
    tx = Codec()
    fib, rx_bus, now = rig(Fault("drop", 0.0, 0.01, "SWING_STATE"))
    send_states(fib, tx, now, 4)
    assert len(received(rx_bus)) == 2
    fib, rx_bus, now = rig(Fault("duplicate", 0.0, 0.005))
    send_states(fib, tx, now, 2)
    assert len(received(rx_bus)) == 3
    fib, rx_bus, now = rig(Fault("delay", 0.0, 0.005, "SWING_STATE", 12.0))
    send_states(fib, tx, now, 2)  # the first is held 12 ms
    assert len(received(rx_bus)) == 1
    send_states(fib, tx, now, 2)  # at 10 ms: still held; at 15 ms: released before the new one
    assert len(received(rx_bus)) == 3


def test_silent_and_flood() -> None:
    tx = Codec()
    fib, rx_bus, now = rig(Fault("silent", 0.0, 0.02))
    send_states(fib, tx, now, 6)
    assert len(received(rx_bus)) == 2  # 20 ms of nothing, then back
    fib, rx_bus, now = rig(Fault("flood", 0.0, 1.0, param=0.5))
    send_states(fib, tx, now, 10)
    got = received(rx_bus)
    assert sum(m.arbitration_id == 1 for m in got) == 10  # half the frames are the flood


def test_fault_descriptions() -> None:
    f = parse_fault("delay:VALVE_CMD@3+1=8")
    assert (f.kind, f.message, f.start_s, f.duration_s, f.param) == ("delay", "VALVE_CMD",
                                                                     3.0, 1.0, 8.0)
    assert parse_fault("silent@4+0.1").message is None
    for bad in ("explode@1+1", "drop@x", "delay@1+1", "flood@1+1=2", "drop@-1+1"):
        with pytest.raises(FaultError):
            parse_fault(bad)
    with pytest.raises(FaultError, match="not in the DBC"):
        rig(Fault("drop", 0.0, 1.0, "NO_SUCH"))
