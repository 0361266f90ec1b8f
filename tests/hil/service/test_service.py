"""The controller service's fault policy, driven tick by tick on virtual time over a real
python-can (virtual) bus. The controller is a stand-in with a known output so the tests look at
the service only; the closed loop with ARC is in tests/integration/."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time

import can
import pytest

from controller.params import ControllerParams, load_controller_params
from controller.types import Command, Diagnostics, Measurement
from hil.can import frames
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.rt.clock import VirtualClock
from hil.service.service import ControllerService, ServiceConfig, State

NAN = float("nan")
#: a parameter set whose current limits never bind on the stand-in's output (the service
#: always applies the supervisory limits; these tests look at its fault policy, so what the
#: controller outputs is what goes out; the pressure limit stays away below the relief)
WIDE_OPEN_MA = 1e4  #: i_max_mA and di_max_mA_per_tick [mA]: the parameter files' upper end
PARAMS: ControllerParams = dataclasses.replace(
    load_controller_params(), i_max_mA=WIDE_OPEN_MA, di_max_mA_per_tick=WIDE_OPEN_MA)
DT = PARAMS.dt_s  #: the control period [s]


class FixedController:
    """Outputs i_a = 300 mA always (or raises / returns NaN when told to)."""

    def __init__(self) -> None:
        self.resets: list[Measurement] = []
        self.steps = 0
        self.fail: str | None = None
        self.i_a = 300.0  #: [mA]

    def reset(self, m: Measurement) -> None:
        self.resets.append(m)

    def step(self, m: Measurement) -> Command:
        self.steps += 1
        if self.fail == "raise":
            raise ZeroDivisionError("boom")
        i_a = NAN if self.fail == "nan" else self.i_a
        diag = Diagnostics(*([0.0] * 13))
        return Command(i_a_mA=i_a, i_b_mA=0.0, diag=diag)


_channels = itertools.count()


#: the sensor set every input test sends: fresh, valid, the machine at rest
INPUT_VALUES = {
    "SWING_STATE": {"omega": 0.01, "theta": 0.0},
    "MOTOR_PRESSURES": {"p1": 40.0, "p2": 30.0, "Ps": 255.0},
    "LINK_ANGLES": {"q1": 0.5, "q2": 2.0, "q3": 1.5},
}


def input_frames(codec: Codec, k: int, omega_input: float = 0.0,
                 skip: tuple[str, ...] = ()) -> list[can.Message]:
    """Period ``k``'s input frames from ``codec`` (its E2E counters move): OPERATOR_CMD
    every 4th period (its 20 ms cycle), then the sensor set; ``skip`` names frames left out."""
    msgs = []
    if k % 4 == 0 and "OPERATOR_CMD" not in skip:
        msgs.append(codec.encode("OPERATOR_CMD", {"omega_input": omega_input, "enable": 1}))
    msgs += [codec.encode(n, v) for n, v in INPUT_VALUES.items() if n not in skip]
    return msgs


class Rig:
    """A service on a virtual bus plus a test-side sender and a monitor of its output."""

    def __init__(self, config: ServiceConfig | None = None) -> None:
        channel = f"test-service-{next(_channels)}"
        self.codec_svc = Codec()
        self.codec_tx = Codec()
        self.codec_mon = Codec()
        ids = [self.codec_svc.frame_id(n) for n in frames.INPUTS]
        self.bus_svc = open_bus("virtual", channel, can_filters=id_filters(ids))
        self.bus_tx = open_bus("virtual", channel)
        self.bus_mon = open_bus("virtual", channel)
        self.clock = VirtualClock()
        self.ctrl = FixedController()
        self.svc = ControllerService(self.bus_svc, self.codec_svc, self.ctrl, self.clock,
                                     PARAMS, config=config or ServiceConfig(hold_time_s=0.1))
        self.svc.start()
        self.omega_input = 0.0
        self.k = 0

    def send_inputs(self, skip: tuple[str, ...] = ()) -> None:
        for msg in input_frames(self.codec_tx, self.k, self.omega_input, skip):
            self.bus_tx.send(msg)

    def tick(self, skip: tuple[str, ...] = ()) -> Command | None:
        self.send_inputs(skip)  # the virtual bus queues them at once; the tick drains them
        rec = self.svc.tick(self.clock.now())
        self.svc._finish_tick(rec, 0.0)  # what the run loops do after a tick (stats, sinks)
        self.clock.advance(DT)
        self.k += 1
        return self.svc.last_command

    def run_realtime(self, svc: ControllerService, duration_s: float) -> None:
        """``svc`` (a service on this rig's bus) started, run on its real-time loop for
        ``duration_s`` [s] and closed, then the rig's sender and monitor shut."""
        svc.start()
        try:
            svc.run_realtime(duration_s=duration_s)
        finally:
            svc.close()
            for b in (self.bus_tx, self.bus_mon):
                b.shutdown()

    def valve_frames(self) -> list[dict]:
        out = []
        while (msg := self.bus_mon.recv(0.0)) is not None:
            f = self.codec_mon.decode(msg, 0.0)
            if f is not None:
                out.append((f.name, f.values))
        return out

    def close(self) -> None:
        self.svc.close()
        for b in (self.bus_svc, self.bus_tx, self.bus_mon):
            b.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_init_goes_active_when_all_inputs_fresh(rig: Rig) -> None:
    assert rig.svc.state == State.INIT
    cmd = rig.tick()
    assert rig.svc.state == State.ACTIVE
    assert cmd is not None and cmd.i_a_mA == 300.0
    assert len(rig.ctrl.resets) == 1
    m = rig.ctrl.resets[0]
    assert m.p1 == pytest.approx(40.0) and m.q == pytest.approx((0.5, 2.0, 1.5))


def test_missing_pressures_go_safe_within_three_cycles_and_status_says_why(rig: Rig) -> None:
    for _ in range(8):
        rig.tick()
    assert rig.svc.state == State.ACTIVE
    rig.valve_frames()
    neutral_after = None
    for n in range(1, 6):
        cmd = rig.tick(skip=("MOTOR_PRESSURES",))
        if cmd is None and neutral_after is None:
            neutral_after = n
    assert neutral_after is not None and neutral_after <= 4  # stale after > 3 cycles (15 ms)
    assert rig.svc.state == State.SAFE
    assert "MOTOR_PRESSURES stale" in rig.svc.reason
    assert rig.svc.faults & frames.fault_bit("MOTOR_PRESSURES", "stale")
    sent = rig.valve_frames()
    valve = [v for name, v in sent if name == "VALVE_CMD"]
    assert valve[-1]["i_a"] == 0.0 and valve[-1]["enable"] == 0
    status = [v for name, v in sent if name == "CTRL_STATUS"]
    assert status and status[-1]["state"] == int(State.SAFE)
    assert status[-1]["flt_motor_pressures_stale"] == 1


def test_recovery_needs_hold_time_and_operator_neutral(rig: Rig) -> None:
    rig.omega_input = 0.3
    for _ in range(4):
        rig.tick()
    for _ in range(5):
        rig.tick(skip=("MOTOR_PRESSURES",))
    assert rig.svc.state == State.SAFE
    # inputs back but the operator still holds the lever: stays SAFE well past the hold time
    for _ in range(40):
        assert rig.tick() is None
    assert rig.svc.state == State.SAFE
    assert rig.svc.faults & frames.FAULT_RECOVERY_PENDING
    # lever back to neutral: recovery only after the hold time of fresh inputs
    rig.omega_input = 0.0
    n = 0
    while rig.svc.state != State.ACTIVE:
        rig.tick()
        n += 1
        assert n < 100
    assert len(rig.ctrl.resets) == 2  # re-initialised (eq. 27) on recovery


def test_hold_time_counts_from_fresh_inputs(rig: Rig) -> None:
    rig.tick()
    for _ in range(5):
        rig.tick(skip=("SWING_STATE",))
    assert rig.svc.state == State.SAFE
    ticks_to_active = 0
    while rig.svc.state != State.ACTIVE:
        rig.tick()
        ticks_to_active += 1
        assert ticks_to_active < 200
    hold_ticks = math.ceil(rig.svc.config.hold_time_s / DT)
    assert hold_ticks <= ticks_to_active <= hold_ticks + 2


@pytest.mark.parametrize("fail", ["raise", "nan"])
def test_step_error_goes_safe_never_crashes_then_latches_fault(rig: Rig, fail: str) -> None:
    rig.tick()
    rig.ctrl.fail = fail
    assert rig.tick() is None
    assert rig.svc.state == State.SAFE
    assert rig.svc.step_errors == 1
    assert rig.svc.faults & frames.FAULT_STEP_ERROR
    for _ in range(200):
        rig.tick()
    assert rig.svc.state == State.FAULT  # recovered twice more, failed again: latched
    assert rig.svc.step_errors == rig.svc.config.max_step_errors


def test_bad_crc_frames_are_dropped_counted_and_control_goes_on(rig: Rig) -> None:
    rig.tick()
    intruder = Codec()  # its own counters: the good sender's sequence is not disturbed
    for _ in range(6):
        msg = intruder.encode("MOTOR_PRESSURES", {"p1": 41.0, "p2": 30.0, "Ps": 255.0})
        data = bytearray(msg.data)
        data[0] ^= 0x01
        rig.bus_tx.send(can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                                    is_extended_id=True))
        cmd = rig.tick()
        assert cmd is not None  # the good frames keep it ACTIVE
    time.sleep(0.01)
    assert rig.codec_svc.reject_totals()["crc"] == 6
    assert rig.svc.state == State.ACTIVE


def test_out_of_range_reading_makes_input_invalid_at_once(rig: Rig) -> None:
    for _ in range(3):
        rig.tick()
    # a raw value beyond the DBC's [min|max] (pressure below -50 bar cannot be encoded: patch raw)
    spec = rig.codec_tx.signal("MOTOR_PRESSURES", "p1")
    if spec.raw_max >= (1 << 16) - 1:
        pytest.skip("p1 raw range covers the whole field: nothing is out of range")
    msg = rig.codec_tx.encode("MOTOR_PRESSURES", {"p1": 40.0, "p2": 30.0, "Ps": 255.0})
    raw = bytearray(msg.data)
    raw[0], raw[1] = 0xFF, 0xFF  # p1 raw = 65535 > raw_max
    from hil.can.e2e import crc8_j1850

    did = rig.codec_tx.data_id("MOTOR_PRESSURES")
    raw[-1] = crc8_j1850(bytes([did & 0xFF, did >> 8]) + bytes(raw[:-1]))
    rig.send_inputs(skip=("MOTOR_PRESSURES",))
    rig.bus_tx.send(can.Message(arbitration_id=msg.arbitration_id, data=bytes(raw),
                                is_extended_id=True))
    rig.svc.tick(rig.clock.now())
    assert rig.svc.state == State.SAFE
    assert "MOTOR_PRESSURES out of range or implausible" in rig.svc.reason


def test_operator_disable_is_neutral(rig: Rig) -> None:
    rig.tick()
    rig.bus_tx.send(rig.codec_tx.encode("OPERATOR_CMD", {"omega_input": 0.0, "enable": 0}))
    rig.svc.tick(rig.clock.now())
    assert rig.svc.last_command is None
    assert rig.svc.faults & frames.FAULT_OPERATOR_DISABLED


def test_close_sends_neutral_and_final_status(rig: Rig) -> None:
    for _ in range(3):
        rig.tick()
    rig.valve_frames()
    rig.svc.close()
    sent = rig.valve_frames()
    assert sent[0][0] == "VALVE_CMD" and sent[0][1]["enable"] == 0 and sent[0][1]["i_a"] == 0
    assert [name for name, _v in sent[-2:]] == ["CTRL_STATUS", "CTRL_HEALTH"]
    rig.svc.close = lambda: None  # type: ignore[method-assign]  # fixture's close: done


def test_stalled_telemetry_never_stalls_the_loop_and_drops_show_in_status(monkeypatch) -> None:
    """The service's telemetry sink over a publisher whose network put blocks forever: every
    tick still completes, the records that did not fit are counted as dropped in the status."""
    import threading

    import zenoh

    from hil.telemetry.publisher import TelemetryPublisher
    from hil.telemetry.service import ServiceTelemetry
    from hil.telemetry.zenoh_config import ZenohOptions, build_config

    session = zenoh.open(build_config(ZenohOptions()))  # isolated: no endpoints, no multicast
    release = threading.Event()
    entered = threading.Event()

    callers: set[str] = set()

    class StuckPut:
        def put(self, payload: str) -> None:
            callers.add(threading.current_thread().name)
            entered.set()
            release.wait(30)

    pub = TelemetryPublisher(session, "test", queue_size=8, owns_session=True)
    monkeypatch.setattr(pub, "_publisher", lambda suffix: StuckPut())
    tel = ServiceTelemetry(pub)
    rig = Rig()
    rig.svc.on_tick = tel.on_tick
    rig.svc.on_event = tel.on_event
    from controller.params import load_controller_params
    from dbc import DEFAULT_DBC

    tel.attach(rig.svc, load_controller_params("arc-paper"), "fixed", DEFAULT_DBC)
    try:
        for _ in range(60):
            assert rig.tick() is not None  # each tick completes and commands the valve
        assert entered.wait(10)
        assert callers and threading.main_thread().name not in callers  # never in the loop
        status = tel.status()
        assert status["counters"]["ticks"] == 60
        assert status["counters"]["telemetry_dropped"] >= 60 - 8 - 1
        assert status["state"] == "ACTIVE"
    finally:
        release.set()
        tel.close()
        rig.close()


def test_a_spoofed_frame_makes_its_input_invalid_and_the_genuine_repeat_changes_nothing(
        rig: Rig) -> None:
    """A foreign node sends MOTOR_PRESSURES with a correct CRC and the genuine sender's next
    counter, but an implausible value: SAFE at once; the genuine sender's frame with that
    same counter is then a repeat and must not make the input valid again."""
    for _ in range(4):
        rig.tick()
    assert rig.svc.state == State.ACTIVE
    genuine = rig.codec_tx.sender
    spoof = Codec()
    nxt = genuine._tx["MOTOR_PRESSURES"].peek
    rig.send_inputs(skip=("MOTOR_PRESSURES",))
    rig.bus_tx.send(spoof.encode("MOTOR_PRESSURES", {"p1": 590.0, "p2": 30.0, "Ps": 255.0},
                                 counter=nxt))
    rig.svc.tick(rig.clock.now())
    rig.clock.advance(DT)
    assert rig.svc.state == State.SAFE
    assert "MOTOR_PRESSURES out of range or implausible" in rig.svc.reason
    assert rig.svc.inputs.implausible == 1
    # the genuine sender's frame carrying the counter the spoof used: a repeat, rejected
    rig.send_inputs()  # its MOTOR_PRESSURES has counter `nxt`
    rig.svc.tick(rig.clock.now())
    assert rig.codec_svc.rejects["MOTOR_PRESSURES"]["counter_repeat"] == 1
    assert rig.svc.faults & frames.fault_bit("MOTOR_PRESSURES", "invalid")
    assert rig.svc.state == State.SAFE


class _DyingBus(can.BusABC):
    """A bus whose interface goes down at ``down`` (send raises, nothing is received)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.down = False
        super().__init__(channel="dying")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("Network is down [Errno 100]")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.down:
            return None, False
        return self.inner.recv(timeout), False


def test_an_interface_that_goes_down_at_run_time_means_safe_not_a_crash(
        caplog: pytest.LogCaptureFixture) -> None:
    import logging

    rig = Rig()
    dying = _DyingBus(rig.bus_svc)
    rig.svc.bus = dying
    try:
        for _ in range(4):
            rig.tick()
        assert rig.svc.state == State.ACTIVE
        dying.down = True
        with caplog.at_level(logging.WARNING, logger="hil.service.service"):
            for _ in range(200):  # one second of ticks with the interface down
                rig.tick()
        assert rig.svc.state == State.SAFE  # inputs went stale: neutral (could not be sent)
        assert rig.svc.send_errors >= 200
        warnings = [r for r in caplog.records if "send" in r.getMessage()]
        assert 1 <= len(warnings) <= 4  # rate-limited: about one a second per frame, counted
    finally:
        rig.close()


def test_clipped_valve_commands_reach_ctrl_status() -> None:
    """With current limits beyond it (PARAMS), a current beyond the DBC's 1000 mA is clipped on
    the bus; CTRL_STATUS cmd_clipped counts those frames (the status queryable and the
    telemetry read the same counter)."""
    rig = Rig()
    rig.ctrl.i_a = 1500.0
    for _ in range(30):
        rig.tick()
    assert rig.svc.state == State.ACTIVE
    sent = rig.valve_frames()
    valve = [v for name, v in sent if name == "VALVE_CMD" and v["enable"] == 1]
    assert valve and all(v["i_a"] == 1000.0 for v in valve)
    assert rig.svc.cmd_clipped == len(valve)
    status = [v for name, v in sent if name == "CTRL_STATUS"]
    counts = [v["cmd_clipped"] for v in status]  # every 50 ms: the count at that moment
    assert counts == sorted(counts) and 0 < counts[-1] <= rig.svc.cmd_clipped
    assert frames.status_values(0, 0, 0, {}, 1000)["cmd_clipped"] == 63  # saturates



class _SteppingClock:
    """A wall-clock stand-in for the real-time loop: it has the spin margin of
    :class:`hil.rt.clock.MonotonicClock` (so the loop receives while it waits) and its
    ``sleep_until`` jumps to the deadline."""

    spin_s = 0.0003

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float, stop: object = None) -> None:
        self.t = max(self.t, deadline)


def test_realtime_loop_decodes_the_frames_that_arrive_while_it_waits(monkeypatch) -> None:
    """Frames that arrive before a deadline are decoded in the wait before it, not by the
    tick after it (the tick that follows a sensor set then sends its command sooner)."""
    from hil.service.inputs import InputStore

    rig = Rig()
    rig.svc.close()
    clock = _SteppingClock()
    svc = ControllerService(rig.bus_svc, rig.codec_svc, rig.ctrl, clock, PARAMS,
                            config=ServiceConfig(hold_time_s=0.1))
    ticks: list[object] = []

    def after_tick(rec: object) -> None:
        ticks.append(rec)
        if len(ticks) == 1:
            rig.send_inputs()  # after tick 0: they arrive while the loop waits for tick 1

    svc.on_tick = after_tick
    seen: list[int] = []
    real = InputStore.receive_until

    def counting(self, bus, until, stop=None, limit=1000):  # type: ignore[no-untyped-def]
        before = self.frames
        sets = real(self, bus, until, stop, limit)
        seen.append(self.frames - before)
        return sets

    monkeypatch.setattr(InputStore, "receive_until", counting)
    rig.run_realtime(svc, 2.5 * DT)
    assert seen and sum(seen) >= 3, seen  # the set sent after tick 0, decoded in the wait
    assert svc.inputs.sets >= 1


def test_a_locked_tick_receives_once_the_loops_check_for_a_late_set(monkeypatch) -> None:
    """While locked, the real-time loop drains the bus at the deadline to see whether the set
    is late; the tick then starts from that drain instead of receiving again (an empty
    receive fewer per tick). After a wait for a late set the tick drains as before, and the
    ticks see the same sets."""
    from hil.rt.phaselock import PhaseLock
    from hil.service import service as service_mod
    from hil.service.inputs import InputStore

    class Locked(PhaseLock):
        """Locked from the start, the grid never moved (the test's clock jumps)."""

        def after_tick(self, deadline: float, arrival: float | None, now: float) -> None:
            self.locked = True

    monkeypatch.setattr(service_mod, "PhaseLock", Locked)
    rig = Rig()
    rig.svc.close()
    clock = _SteppingClock()
    svc = ControllerService(rig.bus_svc, rig.codec_svc, rig.ctrl, clock, PARAMS,
                            config=ServiceConfig(hold_time_s=0.1, sync_wait_s=1e-3))
    drains: list[int] = [0]  # InputStore.drain calls since the last tick ended
    per_tick: list[tuple[int, int]] = []  # (drains, sets seen) per tick
    real = InputStore.drain

    def counting(self, bus, now, limit=1000):  # type: ignore[no-untyped-def]
        drains[0] += 1
        return real(self, bus, now, limit)

    def after_tick(rec: object) -> None:
        per_tick.append((drains[0], svc.inputs.sets))
        drains[0] = 0
        if len(per_tick) != 4:  # no set after tick 4: tick 5 waits for it in vain
            rig.send_inputs()

    monkeypatch.setattr(InputStore, "drain", counting)
    svc.on_tick = after_tick
    rig.run_realtime(svc, 6.5 * DT)
    assert len(per_tick) == 7, per_tick
    # tick 0, not locked yet: the tick's own drain; then one drain a tick, the loop's,
    # except in tick 4, which waited for its set in vain and drained after the wait
    assert [d for d, _ in per_tick] == [1, 1, 1, 1, 2, 1, 1], per_tick
    assert [s for _, s in per_tick] == [0, 1, 2, 3, 3, 4, 5], per_tick
    assert svc.stats.late_sets == 1 and svc.stats.late_sets_caught == 0


def test_valve_cmd_is_encoded_from_its_values_positionally(rig: Rig, monkeypatch) -> None:
    """With the DBC's VALVE_CMD signal order, the tick hands the codec a tuple
    (Sender.encode_args), not a dict, and so it does for CTRL_STATUS and CTRL_HEALTH; the
    frames are those of the dict path, a status whose values change included."""
    from hil.can.codec import Sender

    dict_names: list[str] = []
    real = Sender.encode

    def counting(self, name, values, *a, **kw):  # type: ignore[no-untyped-def]
        dict_names.append(name)
        return real(self, name, values, *a, **kw)

    monkeypatch.setattr(Sender, "encode", counting)
    sent: list[can.Message] = []
    send = rig.svc.bus.send

    def keep(msg: can.Message, timeout: float | None = None) -> None:
        sent.append(msg)
        send(msg, timeout)

    rig.svc.bus.send = keep  # type: ignore[method-assign]
    for k in range(45):
        rig.ctrl.i_a = 300.0 + 7.31 * k  # a new command every tick, as in ACTIVE
        # LINK_ANGLES stale from tick 30: SAFE, a new status at once
        rig.tick(skip=("LINK_ANGLES",) if k >= 30 else ())
    assert rig.svc.state == State.SAFE
    assert not {"VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH"} & set(dict_names), dict_names
    valve_id = rig.codec_svc.frame_id("VALVE_CMD")
    valve = [m for m in sent if m.arbitration_id == valve_id]
    assert len(valve) == 45
    ref, seen = Codec(), set()
    for msg in valve:  # the dict path's frame of the same values and counter, byte for byte
        frame = ref.decode(msg, 0.0)
        assert frame is not None
        seen.add(frame.values["i_a"])
        again = Codec().encode("VALVE_CMD", dict(frame.values), counter=msg.data[4] & 0x0F)
        assert bytes(again.data) == bytes(msg.data)
    assert len(seen) > 2  # the command changed: new payloads
    for name in ("CTRL_STATUS", "CTRL_HEALTH"):  # (both: Counter in bits 52-55)
        fid = rig.codec_svc.frame_id(name)
        msgs = [m for m in sent if m.arbitration_id == fid]
        assert len(msgs) >= 2, name
        states = set()
        for msg in msgs:
            frame = ref.decode(msg, 0.0)
            assert frame is not None, name
            states.add(frame.values.get("state"))
            again = Codec().encode(name, dict(frame.values), counter=msg.data[6] >> 4)
            assert bytes(again.data) == bytes(msg.data), name
        if name == "CTRL_STATUS":
            assert {State.ACTIVE, State.SAFE} <= states  # the values changed on the way


def test_receive_until_stops_at_once_when_asked() -> None:
    import threading

    rig = Rig()
    try:
        rig.send_inputs()
        stop = threading.Event()
        stop.set()
        inputs = rig.svc.inputs
        assert inputs.receive_until(rig.bus_svc, rig.clock.now() + 10.0, stop) == 0
        assert inputs.drain(rig.bus_svc, rig.clock.now()) == 1  # the set is still queued
    finally:
        rig.close()


def test_set_to_command_is_stamped_when_valve_cmd_leaves_not_after_ctrl_status(
        rig: Rig) -> None:
    """sample_to_command ends at VALVE_CMD's send: a CTRL_STATUS sent after it in the same
    tick (every tenth tick, and at once on a change) is not part of the latency."""
    sends: list[str] = []
    send = rig.svc.bus.send

    def slow_send(msg: can.Message, timeout: float | None = None) -> None:
        sends.append(rig.codec_svc.name_of(msg.arbitration_id) or "?")
        send(msg, timeout)
        rig.clock.advance(1e-3)  # a bus that takes 1 ms a frame

    rig.svc.bus.send = slow_send  # type: ignore[method-assign]
    rig.tick()  # INIT -> ACTIVE: VALVE_CMD, then CTRL_STATUS at once (a change)
    assert sends == ["VALVE_CMD", "CTRL_STATUS"]
    hist = rig.svc.stats.set_to_send
    assert hist.count == 1
    assert hist.max == pytest.approx(1e-3, abs=1e-9)  # not 2 ms


def test_ticks_count_how_they_used_the_sensor_sets(rig: Rig) -> None:
    """metrics.json's ticks_without_new_set / sets_unused: a tick that sends a command
    without a new set reused the previous sample; a set superseded before any tick used it
    is unused. Sets before the first tick are not counted."""
    rig.send_inputs()  # a set before the first tick: the first tick uses the newest
    for _ in range(3):
        rig.tick()
    st = rig.svc.stats
    assert rig.svc.state == State.ACTIVE
    assert (st.ticks_without_new_set, st.sets_unused) == (0, 0)
    cmd = rig.tick(skip=("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES"))
    assert cmd is not None  # not stale yet (3 cycles): a command from the previous sample
    assert (st.ticks_without_new_set, st.sets_unused) == (1, 0)
    rig.send_inputs()
    rig.send_inputs()
    rig.tick()  # three sets since the last tick: the newest drives it, two were never used
    assert (st.ticks_without_new_set, st.sets_unused) == (1, 2)
    cmds = [rig.tick(skip=("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES"))
            for _ in range(6)]  # no sets: SAFE once stale; a neutral SAFE tick is no reuse
    assert rig.svc.state == State.SAFE
    sent = sum(c is not None for c in cmds)
    assert 1 <= sent < len(cmds)
    assert st.ticks_without_new_set == 1 + sent


def test_a_frames_arrival_is_mapped_through_both_clocks_read_together() -> None:
    """A frame's wall timestamp is mapped to the service clock with both clocks read when
    the frame is taken, not with a ``now`` read earlier (the start of a drain): that moved
    the arrivals of frames drained late in a tick earlier by the time since, so sets
    seemed to arrive before the plant sent them."""
    from hil.service.inputs import InputStore

    mono = [1000.0]
    store = InputStore(Codec(), lambda: mono[0], wall_timestamps=True)
    tx = Codec()
    msg = tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}, timestamp=time.time() - 0.002)
    store.feed(msg, 999.9)  # a 'now' read 100 ms before this frame was taken
    t_rx = store.latest["SWING_STATE"].t_rx
    assert t_rx == pytest.approx(1000.0 - 0.002, abs=5e-4)
    # no usable timestamp (or a virtual clock): the given 'now', as before
    msg = tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}, timestamp=0.0)
    store.feed(msg, 999.95)
    assert store.latest["SWING_STATE"].t_rx == 999.95


class DelayPredictingController(FixedController):
    """The stand-in with ARC-N's set_loop_delay: records what it is told [s]."""

    def __init__(self) -> None:
        super().__init__()
        self.told: list[float] = []

    def set_loop_delay(self, delay_s: float) -> None:
        self.told.append(delay_s)


def test_a_law_that_predicts_over_the_loop_delay_is_told_each_ticks_estimate(rig: Rig) -> None:
    """ARC-N's delay prediction (docs/tuning.md, "The delay prediction"): after every tick
    with an estimate the controller is told it, for its next command; no estimate (no set
    yet), nothing told."""
    ctrl = DelayPredictingController()
    rig.svc.controller = ctrl  # type: ignore[assignment]
    rig.svc.tick(rig.clock.now())  # no sensor set yet: no estimate
    assert ctrl.told == [] and math.isnan(rig.svc.delay.estimate_s)
    rig.clock.advance(DT)
    for k in range(5):
        rig.send_inputs()
        rig.clock.advance(0.0005 * k)  # the tick later after its set each time
        rig.svc.tick(rig.clock.now())
        rig.clock.advance(DT - 0.0005 * k)
        assert len(ctrl.told) == k + 1
        assert ctrl.told[-1] == rig.svc.delay.estimate_s and math.isfinite(ctrl.told[-1])
    assert ctrl.told[-1] > ctrl.told[0]


def test_an_active_tick_leaves_active_for_a_hold_or_a_lost_address(rig: Rig) -> None:
    """While ACTIVE with every input fine (the tick's steady state, decided without the
    state machine), a diagnostic routine's hold and a J1939 node without an address still
    take it to SAFE at the next tick, neutral, with their reason; released, the usual
    recovery (hold time, operator neutral) brings it back with a reset."""
    hold_ticks = math.ceil(rig.svc.config.hold_time_s / DT) + 2
    for release, why in ((rig.svc.hold_neutral.clear, "diagnostic routine"),
                         (lambda: setattr(rig.svc, "tx_hold", None), "address lost")):
        for _ in range(3):
            assert rig.tick() is not None and rig.svc.state is State.ACTIVE
        resets = len(rig.ctrl.resets)
        if why == "address lost":
            rig.svc.tx_hold = why
        else:
            rig.svc.hold_neutral.set()
        assert rig.tick() is None
        assert rig.svc.state is State.SAFE and rig.svc.reason == why
        release()
        for _ in range(hold_ticks):
            rig.tick()
        assert rig.svc.state is State.ACTIVE and len(rig.ctrl.resets) == resets + 1


def test_each_input_is_stale_exactly_past_its_own_stale_time(rig: Rig) -> None:
    """The input checks (each input's stale time from its own cycle, computed once) at and
    around each input's stale time (where ``now - t_rx`` meets the limit up to rounding):
    an input's stale bit exactly when its frame is older than its stale time; with no frames
    at all every input is missing."""
    rig.tick()
    svc = rig.svc
    latest = svc.inputs.latest
    for name, stale_s in svc._stale_checks:
        t = latest[name].t_rx + stale_s
        for now in (t, math.nextafter(t, -math.inf), math.nextafter(t, math.inf),
                    t + 0.5 * DT, t - 0.5 * DT):
            faults = svc._check_inputs(now)[0]
            for n, s in svc._stale_checks:
                want = now - latest[n].t_rx > s
                assert bool(faults & frames.fault_bit(n, "stale")) is want, (name, now, n)
    fresh = ControllerService(rig.bus_svc, rig.codec_svc, rig.ctrl, rig.clock, PARAMS)
    faults, why, _neutral, m = fresh._check_inputs(rig.clock.now())
    assert m is None and all(faults & frames.fault_bit(n, "stale") for n in frames.INPUTS)
    assert why == [f"{n} missing" for n in frames.INPUTS]
