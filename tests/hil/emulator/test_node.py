"""The emulator's real-time loop (hil.emulator.node): one wake-up per period, each VALVE_CMD applied
from the first RK4 step starting at or after its arrival, frames on cycle, a slipping clock
(no catch-up burst) when the plant falls behind; the inbox's arrival bookkeeping."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from hil.can import frames
from hil.can.codec import Codec
from hil.emulator.node import (
    TRUTH_COLUMNS,
    Actuation,
    Emulator,
    EmulatorResult,
    ValveInbox,
    truth_columns,
)
from hil.runs.rowstream import RowStream
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import sensor_preset


def _valve_msg(codec: Codec, i_a: float, i_b: float = 0.0) -> can.Message:
    return codec.encode("VALVE_CMD", {"i_a": i_a, "i_b": i_b, "enable": 1}, clip=True)


def test_inbox_hands_out_commands_by_arrival_time() -> None:
    tx, inbox = Codec(), ValveInbox(Codec())
    assert inbox.take_arrived(time.monotonic()) is None
    before = time.monotonic()
    inbox.feed(_valve_msg(tx, 100.0), time.monotonic())
    first = inbox.last_rx
    inbox.feed(_valve_msg(tx, 200.0), time.monotonic())
    second = inbox.last_rx
    assert first is not None and second is not None and before <= first <= second
    assert inbox.take_arrived(before - 1.0) is None  # nothing had arrived by then
    assert inbox.take_arrived(first) == (100.0, 0.0)
    assert inbox.take_arrived(second + 1.0) == (200.0, 0.0)
    assert inbox.take_arrived(second + 1.0) is None  # taken
    assert inbox.accepted == 2
    inbox.feed(_valve_msg(tx, 300.0), time.monotonic())
    assert inbox.take() == (300.0, 0.0)  # lockstep: the newest; clears the queue too
    assert inbox.take_arrived(time.monotonic() + 1.0) is None


def test_the_inbox_says_when_the_command_it_hands_out_arrived() -> None:
    tx, inbox = Codec(), ValveInbox(Codec())
    inbox.feed(_valve_msg(tx, 100.0), 10.0)
    inbox.feed(_valve_msg(tx, 200.0), 10.002)
    assert inbox.take_arrived(10.003) == (200.0, 0.0)  # the newest by then...
    assert inbox.taken_rx == 10.002  # ...and its own arrival, not the older one's


def test_actuation_counts_each_command_by_the_step_after_the_sample_it_answers() -> None:
    """Real time: a command answers the newest set sent before it arrived; it is counted
    by the plant step it acts from after that set's sample, and its arrival after the
    sample instant (t0 + t) is kept (docs/performance.md, real time against lockstep)."""
    act = Actuation(0.0005)
    t0 = 100.0
    act.sent(t0, 0.000, t0 + 0.00016)  # set 0 out 0.16 ms after its sample
    act.sent(t0, 0.005, t0 + 0.00516)  # set 1
    act.applied(t0, 0.0060, t0 + 0.00583)  # arrived 0.83 ms after set 1's sample
    act.applied(t0, 0.0065, t0 + 0.00601)  # arrived 1.01 ms after it: the next step
    act.sent(t0, 0.010, t0 + 0.01030)
    # sent before set 2 left: it answers set 1, however late it is applied
    act.applied(t0, 0.0110, t0 + 0.01025)
    d = act.as_dict()
    assert d["applied_after_sample_ms"] == {"1": 1, "1.5": 1, "6": 1}
    assert d["applied_after_sample_mean_ms"] == pytest.approx((1.0 + 1.5 + 6.0) / 3)
    arr = d["arrival_after_sample"]
    assert arr["count"] == 3 and arr["max_ms"] == pytest.approx(5.25)
    assert d["send_after_sample"]["max_ms"] == pytest.approx(0.30)
    act.count(0)  # lockstep: at its own sample
    assert act.as_dict()["applied_after_sample_ms"]["0"] == 1


def test_frames_queued_before_the_start_do_not_set_the_counter_reference() -> None:
    """A plant that joined the bus early holds the controller's first frames (a Unix datagram
    queue keeps 10) and lost the rest. If those stale frames set the counter reference, a live
    sender whose counter sits 0-3 steps behind it looks like a replay: its first commands are
    rejected. Dropped undecoded at the start, the first live frame is a resync."""
    from hil.can.bus import open_bus

    def queued_then_live(discard: bool) -> list[bool]:
        ch = f"test-emulator-stale-{discard}"
        rx, tx = open_bus("virtual", ch), open_bus("virtual", ch)
        try:
            stale, live = Codec(), Codec()
            for _ in range(10):  # counters 0..9, queued before the plant's loop starts
                tx.send(_valve_msg(stale, 0.0))
            for _ in range(7):  # the live sender has moved on to counter 7: 2 behind 9
                _valve_msg(live, 0.0)
            inbox = ValveInbox(Codec())
            if discard:
                assert inbox.discard_queued(rx) == 10
            else:
                inbox.drain(rx)
            accepted = []
            for i in range(4):
                before = inbox.accepted
                inbox.feed(_valve_msg(live, 100.0 + i), time.monotonic())
                accepted.append(inbox.accepted > before)
            return accepted
        finally:
            rx.shutdown()
            tx.shutdown()

    assert queued_then_live(discard=False) == [False, False, False, True]  # the old start
    assert queued_then_live(discard=True) == [True, True, True, True]


class _BacklogBus:
    """A bus whose frames become readable at given times (time.monotonic() [s]), as a
    sender's backlog hands them over while the member reads (hil/can/udsbus.py)."""

    def __init__(self, frames: list[tuple[float, can.Message]]) -> None:
        self.frames = sorted(frames, key=lambda f: f[0])

    def recv(self, timeout: float | None = None) -> can.Message | None:
        now = time.monotonic()
        if not self.frames or self.frames[0][0] > now + (timeout or 0.0):
            if timeout:
                time.sleep(timeout)
            return None
        at, msg = self.frames.pop(0)
        if at > now:
            time.sleep(at - now)
        return msg


def test_a_senders_backlog_of_stale_frames_is_dropped_whole_at_the_start() -> None:
    """A ``swinghil`` sender keeps what the plant's full queue refused and hands it over as
    the plant reads: 10 frames now, 10 more every millisecond, then a frame sent after the
    plant began to drop (the live controller's). Dropping only what was queued at the start
    left the rest to go ahead of the live commands."""
    tx = Codec()

    def backlog() -> _BacklogBus:
        t, wall = time.monotonic(), time.time()
        frames = []
        for i in range(30):  # sent a while ago: their bus stamps are old
            msg = _valve_msg(tx, 0.0)
            msg.timestamp = wall - 0.5 + 1e-4 * i
            frames.append((t + 0.001 * (i // 10), msg))
        live = _valve_msg(tx, 0.0)
        # sent after the drop began, however late a loaded machine begins it (its bus stamp
        # is what the drop compares with its start)
        live.timestamp = wall + 1.0
        frames.append((t + 0.0035, live))
        frames.append((t + 0.0036, _valve_msg(tx, 100.0)))  # after it: for the plant's loop
        return _BacklogBus(frames)

    inbox, bare = ValveInbox(Codec()), ValveInbox(Codec())  # the DBC parsed before the clock
    bus = backlog()
    assert inbox.discard_queued(bus, wait_s=0.25) == 31
    assert len(bus.frames) == 1  # the stale ones and the first live one dropped, no more
    assert bare.discard_queued(backlog()) == 10  # without the wait: 10 only


def test_the_result_counts_stale_frames_and_the_plants_rejects() -> None:
    """What the plant's side of E2E saw reaches the result (and so metrics.json): frames
    dropped undecoded at the start, and VALVE_CMDs rejected, per reason."""
    sc = replace(load_scenario("const-flat"), duration_s=0.4)
    channel = f"emu-rejects-{time.monotonic_ns()}"
    plant_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ctrl_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(plant_bus, Codec(), sc)
        tx = Codec()
        for _ in range(3):  # queued before the plant's loop: stale
            ctrl_bus.send(_valve_msg(tx, 100.0))
        result: dict = {}
        th = threading.Thread(target=lambda: result.setdefault("r", emu.run_realtime()))
        th.start()
        deadline = time.monotonic() + 10.0
        while emu.t0_mono is None and time.monotonic() < deadline:  # its loop has begun
            time.sleep(0.005)
        time.sleep(0.05)
        good = _valve_msg(tx, 200.0)
        bad = bytearray(good.data)
        bad[0] ^= 0x01  # one bit flipped: the CRC no longer matches
        ctrl_bus.send(can.Message(arbitration_id=good.arbitration_id, data=bytes(bad),
                                  is_extended_id=good.is_extended_id))
        time.sleep(0.05)
        ctrl_bus.send(good)
        th.join(timeout=60)
        assert not th.is_alive()
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    r: EmulatorResult = result["r"]
    assert r.discarded_at_start == 3
    assert r.rejected is not None and r.rejected["crc"] == 1
    assert sum(r.rejected.values()) == 1
    assert r.valve_cmds == 1  # the good frame after the bad one


@pytest.mark.realtime
def test_the_realtime_loop_prepares_the_next_chunk_in_its_idle_time(monkeypatch) -> None:
    """The plant's link-motion grid for the next 0.5 s was computed by the step that crossed
    into it, between the wake-up and the sensor set: every 0.5 s that set went out ~1 ms late
    (docs/realtime.md, the sensor set late every 0.5 s). The loop now prepares it after the
    period's frames."""
    sc = replace(load_scenario("const-flat"), duration_s=0.7)
    channel = f"emu-prepare-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(bus, Codec(), sc, sensors=sensor_preset("realistic"))
        computed: list[str] = []
        real = emu.plant._compute_chunk

        def counting(c: int):
            import inspect

            computed.append(f"{inspect.stack()[1].function}:{c}")
            return real(c)

        monkeypatch.setattr(emu.plant, "_compute_chunk", counting)
        emu.run_realtime()
    finally:
        bus.shutdown()
    assert "prepare:1" in computed  # chunk 1 (from t = 0.5 s) was computed ahead ...
    assert not [c for c in computed if c.startswith("_load_chunk:") and c != "_load_chunk:0"]


def _run_with_one_command(duration_s: float, send_after_s: float, step_wall_s: float = 0.0
                          ) -> tuple[Emulator, EmulatorResult, list[int]]:
    """Run the emulator in real time on a virtual bus (const-flat cut to ``duration_s``);
    ``send_after_s`` after the start a controller stand-in sends one VALVE_CMD (i_a 450 mA).
    ``step_wall_s`` > 0 makes every RK4 step that much slower (a slow machine). Returns the
    emulator, its result and the identifiers of every frame it sent."""
    sc = replace(load_scenario("const-flat"), duration_s=duration_s)
    channel = f"emu-rt-{time.monotonic_ns()}"
    plant_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ctrl_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(plant_bus, Codec(), sc)
        if step_wall_s > 0.0:
            fast_step = emu.plant.step

            def slow_step() -> None:
                fast_step()
                time.sleep(step_wall_s)

            emu.plant.step = slow_step  # type: ignore[method-assign]
        result: dict = {}
        th = threading.Thread(target=lambda: result.setdefault("r", emu.run_realtime()))
        th.start()
        deadline = time.monotonic() + 10.0
        while emu.t0_mono is None and time.monotonic() < deadline:  # its loop has begun
            time.sleep(0.005)
        time.sleep(send_after_s)
        ctrl_bus.send(_valve_msg(Codec(), 450.0))
        th.join(timeout=60)
        assert not th.is_alive()
        seen = []
        while (m := ctrl_bus.recv(timeout=0.0)) is not None:
            seen.append(m.arbitration_id)
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    return emu, result["r"], seen


@pytest.mark.realtime
def test_realtime_applies_a_command_at_its_arrival_and_sends_each_period() -> None:
    emu, r, seen = _run_with_one_command(0.6, 0.25)
    sc = emu.scenario
    tr = truth_columns(r)
    n_periods = round(sc.duration_s / emu.period)
    assert len(tr["t"]) == n_periods + 1 and r.sim_s == pytest.approx(sc.duration_s)
    codec = Codec()
    ids = [codec.frame_id(n) for n in frames.SENSOR_SET]
    assert [seen.count(i) for i in ids] == [n_periods + 1] * 3  # one set per period
    # the command acts from the first RK4 step starting at or after its arrival (in the
    # plant clock's wall time t0 + t); row k (plant time t_k) holds it iff that step < t_k
    arrival, applied = emu.inbox.last_rx, emu.last_applied
    assert arrival is not None and applied is not None
    t_step, wall_step = applied
    assert wall_step >= arrival  # never before it arrived
    if emu.slips == 0:  # (a stall > 1 period slips the clock: then the next step takes it)
        assert wall_step - emu.plant.dt < arrival, (wall_step, arrival)
    has_it = tr["i_a_mA"] == 450.0
    assert has_it.any() and not has_it[0]
    k = int(np.argmax(has_it))
    assert has_it[k:].all()
    assert tr["t"][k - 1] <= t_step + 1e-9 < tr["t"][k], (tr["t"][k - 1], t_step, tr["t"][k])
    assert np.all(np.diff(tr["t"]) == pytest.approx(emu.period))
    assert np.all(np.diff(tr["t_mono"]) > 0.0)


@pytest.mark.realtime
def test_a_plant_behind_the_wall_clock_charges_a_command_only_its_own_delay() -> None:
    """A slow machine (each RK4 step 1 ms of wall: the plant runs ~2x slower than real time):
    the plant clock slips instead of racing to catch up, and the command acts a few periods
    of plant time after the set it answered (its own delay on that slow clock), not at its
    wall-clock time since the start, which would add the whole backlog (>= 0.2 s here) as
    loop delay."""
    emu, r, _ = _run_with_one_command(0.5, 0.4, step_wall_s=0.001)  # plant at <= 0.2 s by then
    tr = truth_columns(r)
    assert r.slips > 0 and r.slipped_s > 0.2, (r.slips, r.slipped_s)
    arrival, applied = emu.inbox.last_rx, emu.last_applied
    assert arrival is not None and applied is not None and applied[1] >= arrival
    j = int(np.searchsorted(tr["t_mono"], arrival, side="right")) - 1  # the set it followed
    k = int(np.argmax(tr["i_a_mA"] == 450.0))  # the first row holding it
    # set j went out >= 10 ms of wall before set j + 1, so the command's delay after it maps
    # to at most ~3 periods; 10 periods leave room for a loaded machine
    assert 0 < tr["t"][k] - tr["t"][j] <= 10 * emu.period + 1e-9, (tr["t"][j], tr["t"][k])


class _FakeLoop:
    """The real-time loop on a fake clock, closed by a controller stand-in: each sensor set
    (LINK_ANGLES, its last frame) is answered by a VALVE_CMD that arrives ``response_s``
    after it; every RK4 step costs ``step_s`` of the clock; ``late(deadline, spin_s)`` [s]
    is how late a sleep to ``deadline`` returns (a spin ends on time). ``ticking``: the
    stand-in instead sends a VALVE_CMD every period from ``response_s`` after the first set
    on, whatever the plant sends (a controller that ticks on while the plant stalls). No
    wall clock is read by the loop: the figures are exact."""

    def __init__(self, duration_s: float, step_s: float, response_s: float,
                 late=lambda deadline, spin_s: 0.0, ticking: bool = False) -> None:
        sc = replace(load_scenario("const-flat"), duration_s=duration_s)
        self.now = 1000.0
        self.late = late
        self.response_s = response_s
        self.queue: list[tuple[float, can.Message]] = []  # (arrival, VALVE_CMD)
        self.sets: list[float] = []  # clock time of each set's last frame
        self.ctrl = Codec()
        self.emu = Emulator(self, Codec(), sc)
        self.emu.clock = lambda: self.now
        self.emu.sleep_until = self.sleep_until
        self.emu.inbox.arrival = lambda msg: msg.timestamp
        step = self.emu.plant.step

        def costly_step() -> None:
            step()
            self.now += step_s

        self.emu.plant.step = costly_step  # type: ignore[method-assign]
        self.link_angles = self.ctrl.frame_id("LINK_ANGLES")
        self.ticking = ticking
        self.next_tick: float | None = None  # the ticking stand-in's next command [s]

    def sleep_until(self, deadline: float, stop: threading.Event,
                    spin_s: float = 0.0003) -> None:
        self.now = max(self.now, deadline + self.late(deadline, spin_s))

    # the bus the emulator sees
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.link_angles:
            self.sets.append(self.now)
            if self.ticking:
                if self.next_tick is None:
                    self.next_tick = self.now + self.response_s
                return
            cmd = _valve_msg(self.ctrl, 100.0 + len(self.sets))
            cmd.timestamp = self.now + self.response_s
            self.queue.append((cmd.timestamp, cmd))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        period = self.emu.period
        while self.next_tick is not None and self.next_tick <= self.now:
            cmd = _valve_msg(self.ctrl, 100.0)
            cmd.timestamp = self.next_tick
            self.queue.append((cmd.timestamp, cmd))
            self.next_tick += period
        if self.queue and self.queue[0][0] <= self.now:
            return self.queue.pop(0)[1]
        return None

    def run(self) -> EmulatorResult:
        return self.emu.run_realtime()


def test_the_realtime_set_leaves_at_its_sample_and_its_command_acts_one_step_later() -> None:
    """The period's RK4 steps (0.4 ms of compute here) are integrated from the start of its
    last step and the set goes out at its sample instant, not after the integration: a
    command sent back 0.7 ms after the set acts from the step 1.0 ms after the sample. With
    the integration after the instant (the loop before), the set left 0.4 ms late, the
    command arrived 1.1 ms after the sample and acted from the 1.5 ms step."""
    loop = _FakeLoop(0.2, step_s=40e-6, response_s=0.0007)
    r = loop.run()
    emu = loop.emu
    n = round(0.2 / emu.period)
    assert r.sim_s == pytest.approx(0.2) and r.slips == 0
    t0 = emu.t0_mono
    assert t0 is not None
    # every set of period k went out at its sample instant t0 + k * period, not later
    assert loop.sets == pytest.approx([t0 + k * emu.period for k in range(n + 1)], abs=1e-9)
    act = r.actuation
    assert act is not None and act["send_after_sample"]["max_ms"] == pytest.approx(0.0, abs=1e-6)
    assert act["applied_after_sample_ms"] == {"1": n}  # every answered set's command, at 1.0 ms
    assert act["arrival_after_sample"]["max_ms"] == pytest.approx(0.7)


def test_a_command_arriving_before_a_step_acts_from_it_and_one_after_from_the_next() -> None:
    """The rule is the one of a wake-up per step: a command acts from the first step that
    starts at or after its arrival, and no later (0.99 ms: the 1.0 ms step; 1.01 ms: 1.5),
    also one arriving just before or after the loop's wake at the period's last step."""
    for response_s, applied in ((0.00099, "1"), (0.00101, "1.5"), (0.0044, "4.5"),
                                (0.0046, "5")):
        loop = _FakeLoop(0.1, step_s=10e-6, response_s=response_s)
        act = loop.run().actuation
        assert act is not None and set(act["applied_after_sample_ms"]) == {applied}, response_s


def test_a_wake_less_than_a_period_late_sends_that_set_at_once_and_keeps_the_grid() -> None:
    """A wake 3 ms late (a short stall): the period is integrated and its set sent at once,
    late, and counted so (2.5 ms after its sample, and the period's 0.1 ms of steps); the
    next set goes out at its own instant (no slip, no second late set)."""
    stall_at = [None]

    def late(deadline: float, spin_s: float) -> float:
        wake = spin_s != loop.emu.plant.dt  # (the send's wait spins a whole step)
        if wake and stall_at[0] is None and deadline > loop.emu.t0_mono + 0.05:
            stall_at[0] = deadline
            return 0.003
        return 0.0

    loop = _FakeLoop(0.1, step_s=10e-6, response_s=0.0007, late=late)
    r = loop.run()
    t0, period = loop.emu.t0_mono, loop.emu.period
    assert r.slips == 0 and stall_at[0] is not None
    expected = [t0 + k * period for k in range(len(loop.sets))]
    late_sets = [i for i, (s, e) in enumerate(zip(loop.sets, expected, strict=True))
                 if s > e + 1e-9]
    assert len(late_sets) == 1 and len(loop.sets) == round(0.1 / period) + 1
    i = late_sets[0]
    assert loop.sets[i] - expected[i] == pytest.approx(0.0026, abs=1e-6)
    assert r.actuation is not None
    assert r.actuation["send_after_sample"]["max_ms"] == pytest.approx(2.6, abs=1e-3)


def test_a_stall_longer_than_a_period_slips_the_clock_once_without_a_burst() -> None:
    """A 20 ms stall (the host took the CPU): the plant does not race through four periods
    with the commands it had, sending their sets back to back; its clock slips once, counted
    with the time lost, and every set after it goes out a period apart on the new grid."""
    stalled = [False]

    def late(deadline: float, spin_s: float) -> float:
        if spin_s != loop.emu.plant.dt and not stalled[0] and deadline > loop.emu.t0_mono + 0.05:
            stalled[0] = True
            return 0.020
        return 0.0

    loop = _FakeLoop(0.15, step_s=10e-6, response_s=0.0007, late=late)
    r = loop.run()
    period = loop.emu.period
    assert r.slips == 1 and r.slipped_s == pytest.approx(0.020)
    gaps = np.diff(loop.sets)
    assert len(loop.sets) == round(0.15 / period) + 1  # every period's set, once
    assert np.sum(gaps > period + 1e-9) == 1 and gaps.max() == pytest.approx(period + 0.020)
    assert gaps.min() == pytest.approx(period)  # never two sets closer than a period
    assert r.actuation is not None
    assert set(r.actuation["applied_after_sample_ms"]) == {"1"}  # the plant's own delay


def test_a_plant_that_stalled_alone_catches_up_on_its_grid() -> None:
    """A 12 ms stall of the plant alone (the controller ticked on, its commands kept
    coming): slipping would move the plant's grid under a controller whose delay estimate
    then judged every set late by the slip for a second. The plant catches up instead:
    no slip, the stall counted, every period's set sent once (the missed ones at once,
    late), and from then on every set at its own instant on the old grid; the commands that
    came during the stall act by their arrival."""
    stalled = [False]

    def late(deadline: float, spin_s: float) -> float:
        if spin_s != loop.emu.plant.dt and not stalled[0] and deadline > loop.emu.t0_mono + 0.05:
            stalled[0] = True
            return 0.012
        return 0.0

    loop = _FakeLoop(0.15, step_s=10e-6, response_s=0.0007, late=late, ticking=True)
    r = loop.run()
    t0, period = loop.emu.t0_mono, loop.emu.period
    assert r.slips == 0 and r.slipped_s == 0.0
    assert r.caught_up == 1 and r.caught_up_s == pytest.approx(0.012)
    n = round(0.15 / period)
    assert len(loop.sets) == n + 1 and r.sim_s == pytest.approx(0.15)
    expected = np.array([t0 + k * period for k in range(n + 1)])
    late_by = np.array(loop.sets) - expected
    assert np.sum(late_by > 1e-9) == 3  # the period it woke in and the two it missed
    assert late_by[-10:] == pytest.approx(0.0, abs=1e-9)  # the old grid again
    assert r.actuation is not None
    assert r.actuation["send_after_sample"]["max_ms"] == pytest.approx(12.0 - 0.5 + 0.1)


def test_a_stall_beyond_the_catch_up_limit_slips_even_with_the_controller_sending() -> None:
    """A 200 ms stall of the plant alone is not caught up in a burst of 40 sets: it slips."""
    from hil.emulator.node import CATCH_UP_MAX_S

    stalled = [False]

    def late(deadline: float, spin_s: float) -> float:
        if spin_s != loop.emu.plant.dt and not stalled[0] and deadline > loop.emu.t0_mono + 0.05:
            stalled[0] = True
            return 0.2
        return 0.0

    assert CATCH_UP_MAX_S < 0.2
    loop = _FakeLoop(0.15, step_s=10e-6, response_s=0.0007, late=late, ticking=True)
    r = loop.run()
    assert r.slips == 1 and r.caught_up == 0 and r.slipped_s == pytest.approx(0.2)


def test_frames_held_for_the_address_claim_do_not_move_the_e2e_counter() -> None:
    """A period held (the plant's J1939 claim pending) is not encoded: the next set's
    counters follow the last sent ones, so the controller accepts them in sequence."""
    sent: list[can.Message] = []

    class Capture:
        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            sent.append(msg)

    emu = Emulator(Capture(), Codec(), replace(load_scenario("const-flat"), duration_s=0.1))
    emu._send_period(0)
    emu.tx_hold = "address claim pending"
    emu._send_period(1)
    emu.tx_hold = None
    emu._send_period(2)
    assert emu.held == 3 and len(sent) == 7  # OPERATOR_CMD (k = 0), two sets; one set held
    rx = Codec()
    for i, msg in enumerate(sent):
        rx.decode(msg, 0.001 * i)
    assert rx.reject_totals()["counter_jump"] == 0, rx.reject_totals()


def test_a_machine_too_slow_for_real_time_slips_even_with_the_controller_sending() -> None:
    """Each period's steps take 7 ms of a 5 ms period: a catch-up would fall further behind
    with every period (sets ever later), so the plant slips; its sets stay within a couple
    of periods of their instants on its clock."""
    loop = _FakeLoop(0.2, step_s=0.0007, response_s=0.0007, ticking=True)
    r = loop.run()
    assert r.slips >= 5 and r.sim_s == pytest.approx(0.2)
    assert r.actuation is not None
    assert r.actuation["send_after_sample"]["max_ms"] < 3 * loop.emu.period * 1e3


def test_the_realtime_truth_writer_is_woken_at_every_row(tmp_path) -> None:
    """Real time: the truth stream wakes its writer at every row (a writer woken once per
    second formatted a second of rows holding the GIL, and the plant's loop waited for it
    10-25 ms once a second on a busy host); lockstep keeps the stream's batched wake."""
    from hil.runs.rowstream import NOTIFY_EVERY_ROWS

    loop = _FakeLoop(0.02, step_s=10e-6, response_s=0.0007)
    emu = loop.emu
    emu._truth = RowStream(tmp_path / "truth.csv", TRUTH_COLUMNS)
    assert emu._truth.notify_every == NOTIFY_EVERY_ROWS > 1
    truth = emu._truth
    loop.run()
    assert truth.notify_every == 1 and truth.written == 5
