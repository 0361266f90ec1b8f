"""The emulator's real-time loop (hil.emulator): one wake-up per period, each VALVE_CMD applied
from the first RK4 step that starts at or after its arrival (exact in plant time whatever the
machine's load), frames on cycle; the inbox's arrival bookkeeping."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from hil import frames
from hil.codec import Codec
from hil.emulator import Emulator, ValveInbox, truth_columns
from plant_emulator.scenario import load_scenario


def _valve_msg(codec: Codec, i_a: float, i_b: float = 0.0) -> can.Message:
    return codec.encode("VALVE_CMD", {"i_a": i_a, "i_b": i_b, "enable": 1}, clip=True)


def test_inbox_hands_out_commands_by_arrival_time() -> None:
    tx, inbox = Codec(), ValveInbox(Codec())
    assert inbox.take_arrived(time.monotonic()) is None
    before = time.monotonic()
    inbox.on_message_received(_valve_msg(tx, 100.0))
    first = inbox.last_rx
    inbox.on_message_received(_valve_msg(tx, 200.0))
    second = inbox.last_rx
    assert first is not None and second is not None and before <= first <= second
    assert inbox.take_arrived(before - 1.0) is None  # nothing had arrived by then
    assert inbox.take_arrived(first) == (100.0, 0.0)
    assert inbox.take_arrived(second + 1.0) == (200.0, 0.0)
    assert inbox.take_arrived(second + 1.0) is None  # taken
    assert inbox.accepted == 2
    inbox.on_message_received(_valve_msg(tx, 300.0))
    assert inbox.take() == (300.0, 0.0)  # lockstep: the newest; clears the queue too
    assert inbox.take_arrived(time.monotonic() + 1.0) is None


def test_realtime_applies_a_command_at_its_arrival_and_sends_each_period() -> None:
    sc = replace(load_scenario("const-flat"), duration_s=0.6)
    channel = f"emu-rt-{time.monotonic_ns()}"
    plant_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ctrl_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(plant_bus, Codec(), sc)
        result: dict = {}
        th = threading.Thread(target=lambda: result.setdefault("r", emu.run_realtime()))
        th.start()
        time.sleep(0.25)
        ctrl_bus.send(_valve_msg(Codec(), 450.0))
        th.join(timeout=60)
        assert not th.is_alive()
        seen = []
        while (m := ctrl_bus.recv(timeout=0.0)) is not None:
            seen.append(m.arbitration_id)
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    r = result["r"]
    tr = truth_columns(r)
    n_periods = round(sc.duration_s / emu.period)
    assert len(tr["t"]) == n_periods + 1 and r.sim_s == pytest.approx(sc.duration_s)
    codec = Codec()
    ids = [codec.frame_id(n) for n in frames.SENSOR_SET]
    assert [seen.count(i) for i in ids] == [n_periods + 1] * 3  # one set per period
    # the command acts from the first step starting at or after its arrival: row k (plant
    # time t_k) holds it iff it arrived by t0 + t_k - dt (its last step's start)
    assert emu.t0_mono is not None and emu.inbox.last_rx is not None
    arrival = emu.inbox.last_rx - emu.t0_mono  # in plant time [s]
    dt = emu.plant.dt
    has_it = tr["i_a_mA"] == 450.0
    assert has_it.any() and not has_it[0]
    k = int(np.argmax(has_it))
    assert has_it[k:].all()
    assert tr["t"][k] - dt >= arrival - 1e-9 and tr["t"][k - 1] - dt < arrival + 1e-9
    assert np.all(np.diff(tr["t"]) == pytest.approx(emu.period))
