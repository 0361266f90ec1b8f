"""The emulator's real-time loop (hil.emulator): one wake-up per period, each VALVE_CMD applied
from the RK4 step its arrival maps to (its delay after the newest sensor set, exact whatever the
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
    # the command acts from the first RK4 step n whose wall time (the newest set's send time
    # s_j plus the plant time since that set) is at or after its arrival; row k (plant time
    # t_k) holds it iff n < k * steps_per_period
    arrival = emu.inbox.last_rx
    assert arrival is not None
    dt, per = emu.plant.dt, round(emu.period / emu.plant.dt)
    n_applied = next(n for n in range(len(tr["t"]) * per)
                     if tr["t_mono"][n // per] + (n % per) * dt >= arrival)
    has_it = tr["i_a_mA"] == 450.0
    assert has_it.any() and not has_it[0]
    k = int(np.argmax(has_it))
    assert has_it[k:].all()
    assert k == n_applied // per + 1, (k, n_applied)
    # it came ~0.25 s after the start: the plant time of its step is its delay after the set
    assert 0.2 < n_applied * dt < 0.5
    assert np.all(np.diff(tr["t"]) == pytest.approx(emu.period))


def test_a_plant_behind_the_wall_clock_charges_a_command_only_its_own_delay() -> None:
    """A slow machine (each RK4 step 1 ms of wall: the plant runs ~2x slower than real time):
    the command acts within a period of plant time after the set it answered, not at its
    wall-clock time since the start (that would add the whole backlog as loop delay)."""
    sc = replace(load_scenario("const-flat"), duration_s=0.4)
    channel = f"emu-slow-{time.monotonic_ns()}"
    plant_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ctrl_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(plant_bus, Codec(), sc)
        fast_step = emu.plant.step

        def slow_step() -> None:
            fast_step()
            time.sleep(0.001)

        emu.plant.step = slow_step  # type: ignore[method-assign]
        result: dict = {}
        th = threading.Thread(target=lambda: result.setdefault("r", emu.run_realtime()))
        th.start()
        time.sleep(0.3)  # the plant is at ~0.15 s by now
        ctrl_bus.send(_valve_msg(Codec(), 450.0))
        th.join(timeout=60)
        assert not th.is_alive()
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    tr = truth_columns(result["r"])
    arrival = emu.inbox.last_rx
    assert arrival is not None and emu.t0_mono is not None
    j = int(np.searchsorted(tr["t_mono"], arrival, side="right")) - 1  # the set it followed
    k = int(np.argmax(tr["i_a_mA"] == 450.0))  # the first row holding it
    assert arrival - emu.t0_mono - tr["t"][j] > 0.05  # the plant really was behind
    assert 0 < tr["t"][k] - tr["t"][j] <= 2 * emu.period + 1e-9, (tr["t"][j], tr["t"][k])
