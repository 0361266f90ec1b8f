"""A bus that fails, tick by tick on virtual time: error frames of every class, the CAN state
warning -> passive -> bus-off -> SAFE -> recovery, a full transmit queue (ENOBUFS) that never
raises out of the tick, SAFE after ``tx_stall_cycles`` without a sent VALVE_CMD, an interface
that goes down and up (ENETDOWN), and CTRL_HEALTH saying all of it (docs/faults.md, "Bus
failures")."""

from __future__ import annotations

import errno
import time

import can
import pytest

from hil.can import frames
from hil.can.canstate import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CNT,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
    ERROR_CLASSES,
    error_frame_data,
)
from hil.service import service as service_mod
from hil.service.config import ServiceConfig
from hil.service.health import BusState, tx_error_kind
from hil.service.service import State
from tests.hil.service import test_service as ts

ENOBUFS = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
ENETDOWN = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)


class FailingBus:
    """The service's bus with a transmit side that can refuse (a full queue, a down
    interface) and a receive side that can raise once, as python-can's socketcan does."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.refuse: can.CanOperationError | None = None  #: every send raises this
        self.refuse_next = 0  #: ... or only the next n sends
        self.recv_raises: can.CanOperationError | None = None  #: the next recv raises this
        self.attempts: list[str] = []  #: names of the frames tried, in order

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts.append(CODEC.name_of(msg.arbitration_id) or "?")
        if self.refuse is not None:
            raise self.refuse
        if self.refuse_next:
            self.refuse_next -= 1
            raise ENOBUFS
        self.inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.recv_raises is not None:
            exc, self.recv_raises = self.recv_raises, None
            raise exc
        return self.inner.recv(timeout)


CODEC = ts.Codec()


class BusRig(ts.Rig):
    def __init__(self, **config: object) -> None:
        super().__init__(ServiceConfig(hold_time_s=0.1, **config))  # type: ignore[arg-type]
        self.fbus = FailingBus(self.bus_svc)
        self.svc.bus = self.fbus  # type: ignore[assignment]

    def error_frame(self, class_bits: int, **fields: int) -> None:
        self.bus_tx.send(can.Message(arbitration_id=class_bits, is_extended_id=False,
                                     is_error_frame=True, dlc=8,
                                     data=error_frame_data(class_bits, **fields)))

    def frames_of(self, name: str) -> list[dict]:
        return [v for n, v in self.valve_frames() if n == name]


@pytest.fixture
def rig():
    r = BusRig()
    yield r
    r.close()


def _active(rig: BusRig) -> None:
    for _ in range(3):
        rig.tick()
    assert rig.svc.state is State.ACTIVE
    rig.valve_frames()


def test_error_frames_of_every_class_are_counted_by_class_not_as_unknown_ids(
        rig: BusRig) -> None:
    _active(rig)
    for _name, bit in ERROR_CLASSES:
        if bit not in (CAN_ERR_BUSOFF, CAN_ERR_CRTL):  # state changes: the next test
            rig.error_frame(bit)
    rig.tick()
    h = rig.svc.health
    counted = {k: v for k, v in h.error_classes.items() if v}
    assert counted == {n: 1 for n, b in ERROR_CLASSES if b not in (CAN_ERR_BUSOFF,
                                                                   CAN_ERR_CRTL)}
    assert h.error_frames == len(counted)
    assert rig.codec_svc.rejects["<unknown>"]["unknown_id"] == 0
    assert rig.svc.state is State.ACTIVE  # a bus error alone changes nothing
    for _ in range(20):  # CTRL_HEALTH at its cycle carries the count
        rig.tick()
    health = rig.frames_of("CTRL_HEALTH")
    assert health and health[-1]["err_frames"] == len(counted)
    assert health[-1]["bus_state"] == int(BusState.ERROR_ACTIVE)


def test_warning_passive_bus_off_safe_then_recovery_as_the_policy_allows(rig: BusRig) -> None:
    rig.omega_input = 0.3  # the operator holds the lever: recovery must wait for neutral
    _active(rig)
    rig.error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CAN_ERR_CRTL_TX_WARNING, tec=100, rec=2)
    rig.tick()
    h = rig.svc.health
    assert h.bus_state is BusState.ERROR_WARNING and (h.tx_err, h.rx_err) == (100, 2)
    assert rig.svc.state is State.ACTIVE
    health = rig.frames_of("CTRL_HEALTH")  # at once on the change, not at its cycle
    assert health[-1]["bus_state"] == 1 and health[-1]["tx_err"] == 100

    rig.error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CAN_ERR_CRTL_TX_PASSIVE, tec=140, rec=2)
    rig.tick()
    assert h.bus_state is BusState.ERROR_PASSIVE
    assert rig.svc.state is State.ACTIVE  # error-passive alone is no reason for SAFE
    assert rig.svc.faults & frames.FAULT_ERROR_PASSIVE
    health = rig.frames_of("CTRL_HEALTH")
    assert health[-1]["flt_error_passive"] == 1 and health[-1]["bus_state"] == 2

    rig.error_frame(CAN_ERR_BUSOFF)
    assert rig.tick() is None  # the same tick: neutral
    assert rig.svc.state is State.SAFE and "CAN bus-off" in rig.svc.reason
    assert h.bus_off and h.bus_off_episodes == 1
    sent = rig.valve_frames()
    health = [v for n, v in sent if n == "CTRL_HEALTH"]
    assert health[-1]["flt_bus_off"] == 1 and health[-1]["bus_state"] == 3
    assert [v for n, v in sent if n == "VALVE_CMD"][-1]["enable"] == 0
    for _ in range(40):  # bus-off holds: SAFE
        assert rig.tick() is None

    rig.error_frame(CAN_ERR_RESTARTED)  # the kernel's restart-ms restarted the controller
    rig.tick()
    assert h.bus_state is BusState.ERROR_ACTIVE and (h.tx_err, h.rx_err) == (0, 0)
    for _ in range(40):  # hold time long past, but the lever is not at neutral
        assert rig.tick() is None
    assert rig.svc.state is State.SAFE and rig.svc.faults & frames.FAULT_RECOVERY_PENDING
    rig.omega_input = 0.0
    rig.tick()
    rig.tick()
    assert rig.svc.state is State.ACTIVE
    assert rig.frames_of("CTRL_HEALTH")[-1]["flt_bus_off"] == 0

    rig.error_frame(CAN_ERR_BUSOFF)  # again, the lever at neutral: the hold time counts
    rig.tick()
    assert rig.svc.state is State.SAFE and h.bus_off_episodes == 2
    rig.error_frame(CAN_ERR_RESTARTED)
    n = 0
    while rig.svc.state is not State.ACTIVE:
        rig.tick()
        n += 1
        assert n < 100
    assert n >= round(rig.svc.config.hold_time_s / ts.DT)  # from the restart on


class FakeTime:
    """The service module's ``time`` with a perf_counter that advances ``step_s`` per read
    and a sleep that only records: the retry budget without wall-clock timing."""

    def __init__(self, step_s: float = 0.0) -> None:
        self.t = 1000.0
        self.step_s = step_s
        self.slept: list[float] = []

    def perf_counter(self) -> float:
        self.t += self.step_s
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s

    def __getattr__(self, name: str) -> object:
        return getattr(time, name)


@pytest.fixture
def fake_time(monkeypatch: pytest.MonkeyPatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(service_mod, "time", fake)
    return fake


def test_a_full_queue_is_retried_within_the_tick_and_counted(rig: BusRig,
                                                            fake_time: FakeTime) -> None:
    _active(rig)
    rig.fbus.attempts.clear()
    rig.fbus.refuse_next = 2  # refused twice, the third try goes out (tx_retries = 2)
    cmd = rig.tick()
    assert cmd is not None and rig.svc.state is State.ACTIVE
    assert rig.fbus.attempts[:3] == ["VALVE_CMD"] * 3
    wait_s = rig.svc.config.tx_retry_wait_ms * 1e-3
    assert fake_time.slept == [pytest.approx(wait_s)] * 2  # waited before each retry
    h = rig.svc.health
    assert h.tx_full == 2 and not h.tx_queue_full and h.tx_fail_cycles == 0
    counters = [m.data[4] & 0x0F for m in _drain(rig.bus_mon)
                if m.arbitration_id == CODEC.frame_id("VALVE_CMD")]
    assert counters and len(set(counters)) == len(counters)  # one frame, no duplicate


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


@pytest.mark.parametrize(("budget_ms", "step_ms", "tries"), [
    (0.0, 0.0, 1),  # no budget: no retry
    (1.0, 0.45, 2),  # every clock read 0.45 ms on: a second try fits, a third would not
    (2.5, 0.0, 3),  # room for every retry (tx_retries = 2)
])
def test_retries_stay_within_the_budget(fake_time: FakeTime, budget_ms: float, step_ms: float,
                                        tries: int) -> None:
    rig = BusRig(tx_retry_budget_ms=budget_ms, tx_retry_wait_ms=0.1)
    try:
        _active(rig)
        rig.fbus.attempts.clear()
        rig.fbus.refuse_next = 5
        fake_time.step_s = step_ms * 1e-3
        rig.tick()
        assert rig.fbus.attempts.count("VALVE_CMD") == tries
        assert rig.svc.health.tx_queue_full and rig.svc.health.tx_fail_cycles == 1
        assert rig.svc.health.tx_full >= tries
    finally:
        rig.close()


def test_tx_stalled_after_n_cycles_goes_safe_and_recovers_without_a_counter_gap(
        rig: BusRig, fake_time: FakeTime) -> None:
    _active(rig)
    rig.tick()
    last = [m for m in _drain(rig.bus_mon) if m.arbitration_id == CODEC.frame_id("VALVE_CMD")]
    n_stall = rig.svc.config.tx_stall_cycles
    rig.fbus.refuse = ENOBUFS
    cycles = 0
    while rig.svc.state is State.ACTIVE:
        rig.fbus.attempts.clear()
        rig.tick()  # never raises
        cycles += 1
        # bounded: one try and tx_retries retries of VALVE_CMD, never more
        assert rig.fbus.attempts.count("VALVE_CMD") <= 1 + rig.svc.config.tx_retries
        assert cycles <= n_stall + 1
    assert cycles == n_stall + 1  # flt_tx_stalled after n cycles; SAFE the tick after
    h = rig.svc.health
    assert h.tx_stalled and h.tx_queue_full and "no VALVE_CMD sent" in rig.svc.reason
    assert rig.svc.faults & frames.FAULT_TX_STALLED
    assert rig.svc.faults & frames.FAULT_TX_QUEUE_FULL
    assert h.tx_full >= n_stall * (1 + rig.svc.config.tx_retries)
    assert not [m for m in _drain(rig.bus_mon)
                if m.arbitration_id == CODEC.frame_id("VALVE_CMD")]  # nothing went out
    rig.fbus.refuse = None
    rig.tick()
    resumed = [m for m in _drain(rig.bus_mon)
               if m.arbitration_id == CODEC.frame_id("VALVE_CMD")]
    assert resumed and last
    # the refused frames gave their counter back: the receiver sees the next one, no gap
    assert resumed[0].data[4] & 0x0F == ((last[-1].data[4] & 0x0F) + 1) % 16
    assert not h.tx_stalled and h.tx_fail_cycles == 0
    rig.tick()  # CTRL_HEALTH at once on the change
    health = [v for n, v in rig.valve_frames() if n == "CTRL_HEALTH"]
    assert health and health[-1]["flt_tx_stalled"] == 0 and health[-1]["tx_full"] >= n_stall
    n = 0
    while rig.svc.state is not State.ACTIVE:  # then the fault policy's recovery
        rig.tick()
        n += 1
        assert n < 100


def test_interface_down_is_bus_off_safe_and_up_again_recovers(rig: BusRig) -> None:
    _active(rig)
    rig.fbus.refuse = ENETDOWN
    rig.fbus.recv_raises = can.CanOperationError("Error receiving: Network is down",
                                                 errno.ENETDOWN)
    rig.tick()  # the drain's receive raises: caught, the tick goes on
    rig.tick()
    h = rig.svc.health
    assert h.bus_state is BusState.BUS_OFF and rig.svc.state is State.SAFE
    assert "CAN interface down" in rig.svc.reason
    for _ in range(10):
        assert rig.tick() is None
    rig.fbus.refuse = None  # ip link set up: sends go out again
    rig.tick()
    assert h.bus_state is BusState.ERROR_ACTIVE
    n = 0
    while rig.svc.state is not State.ACTIVE:
        rig.tick()
        n += 1
        assert n < 100
    assert h.bus_off_episodes == 1


def test_address_lost_is_safe_and_ctrl_health_carries_the_j1939_fields(rig: BusRig) -> None:
    _active(rig)
    h = rig.svc.health
    h.rej_source += 5  # what a J1939 node writes from its thread
    h.addr_lost, h.j1939_address = True, 254
    assert rig.tick() is None
    assert rig.svc.state is State.SAFE and "J1939 address lost" in rig.svc.reason
    health = rig.frames_of("CTRL_HEALTH")
    assert health[-1]["flt_addr_lost"] == 1 and health[-1]["j1939_address"] == 254
    assert health[-1]["rej_source"] == 5


def test_ctrl_health_every_100_ms_never_in_a_tick_with_ctrl_status(rig: BusRig) -> None:
    for _ in range(3):
        rig.tick()
    rig.valve_frames()
    both = 0
    for _ in range(100):  # 0.5 s of unchanged health
        rig.fbus.attempts.clear()
        rig.tick()
        both += {"CTRL_STATUS", "CTRL_HEALTH"} <= set(rig.fbus.attempts)
    assert len(rig.frames_of("CTRL_HEALTH")) == 5
    assert both == 0  # half a status period apart: no tick pays for both


@pytest.mark.parametrize(("exc", "kind"), [
    (ENOBUFS, "full"),
    (can.CanOperationError("Transmit buffer full"), "full"),  # python-can socketcan, no errno
    (OSError(errno.EAGAIN, "Resource temporarily unavailable"), "full"),
    (ENETDOWN, "down"),
    (OSError(errno.ENODEV, "No such device"), "down"),
    (can.CanOperationError("Failed to transmit: Invalid argument", errno.EINVAL), "other"),
])
def test_tx_error_kind(exc: Exception, kind: str) -> None:
    assert tx_error_kind(exc) == kind


def test_status_answer_and_events_carry_the_bus_health(rig: BusRig) -> None:
    """The status queryable's ``health`` and the ``bus`` events (telemetry, the dashboard's
    markers) say the CAN state, the counters and the error classes."""
    from hil.telemetry.publisher import NullPublisher
    from hil.telemetry.service import ServiceTelemetry

    events: list[tuple[str, dict]] = []
    rig.svc.on_event = lambda kind, fields: events.append((kind, fields))
    tel = ServiceTelemetry(NullPublisher())
    tel.attach(rig.svc, ts.PARAMS, "fixed", rig.codec_svc.path)
    _active(rig)
    rig.error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CAN_ERR_CRTL_TX_PASSIVE, tec=150, rec=7)
    rig.error_frame(CAN_ERR_BUSOFF)
    rig.tick()
    st = tel.status()
    assert st["health"]["bus_state"] == "bus_off" and st["health"]["tx_err"] == 150
    assert st["health"]["error_classes"]["bus_off"] == 1
    assert st["health"]["error_classes"]["controller"] == 1
    assert "bus_off" in st["faults"] and st["state"] == "SAFE"
    bus = [f for k, f in events if k == "bus"]
    assert [f["new"] for f in bus] == ["error_passive", "bus_off"]
    assert any(k == "state" and f["new"] == "SAFE" and "bus-off" in f["reason"]
               for k, f in events)


def test_the_interface_poller_hands_its_reading_to_the_tick(rig: BusRig) -> None:
    """hil/service/linkpoll.py: a reading (netlink/sysfs on SocketCAN) of an interface that
    went down is bus-off at the next tick; a real CAN device's state and counters go to
    CTRL_HEALTH; up again, the fault policy's recovery."""
    from hil.can.linkstate import LinkState
    from hil.service.linkpoll import LinkPoller

    link = [LinkState(up=True, carrier=True, kind="vcan")]
    poller = LinkPoller(rig.svc, "can9", read=lambda ch: link[0])
    _active(rig)
    poller.poll_once()
    rig.tick()
    assert rig.svc.state is State.ACTIVE and rig.svc.health.bus_state is BusState.ERROR_ACTIVE
    link[0] = LinkState(up=False, kind="vcan")  # ip link set can9 down
    poller.poll_once()
    assert rig.tick() is None
    assert rig.svc.state is State.SAFE and "CAN interface down" in rig.svc.reason
    link[0] = LinkState(up=True, carrier=True, kind="can", state=BusState.ERROR_PASSIVE,
                        tx_err=133, rx_err=4, restart_ms=100)
    poller.poll_once()
    rig.tick()
    h = rig.svc.health
    assert h.bus_state is BusState.ERROR_PASSIVE and (h.tx_err, h.rx_err) == (133, 4)
    assert rig.frames_of("CTRL_HEALTH")[-1]["tx_err"] == 133
    n = 0
    while rig.svc.state is not State.ACTIVE:  # error-passive: no reason to stay SAFE
        rig.tick()
        n += 1
        assert n < 100
    assert poller.polls == 3


def test_receive_timestamps_on_the_hosts_clock_are_used_others_replaced() -> None:
    """A receive timestamp on the host's wall clock (SocketCAN's kernel stamp, the hardware
    stamps python-can's PCAN/Kvaser/Vector drivers convert to it) is the frame's arrival; a
    stamp on another time base (a device's own counter since its power-up) is replaced by the
    drain time instead of moving the arrival by hours."""
    from hil.service.inputs import InputStore

    mono = [500.0]
    store = InputStore(ts.Codec(), lambda: mono[0], wall_timestamps=True)
    tx = ts.Codec()
    msg = tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}, timestamp=time.time() - 0.003)
    store.feed(msg, 499.0)
    assert store.latest["SWING_STATE"].t_rx == pytest.approx(500.0 - 0.003, abs=5e-4)
    msg = tx.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}, timestamp=5123.25)  # uptime
    store.feed(msg, 499.5)
    assert store.latest["SWING_STATE"].t_rx == 499.5


def test_the_poller_warns_once_when_the_kernel_never_restarts_after_bus_off(
        rig: BusRig, caplog: pytest.LogCaptureFixture) -> None:
    from hil.can.linkstate import LinkState
    from hil.service.linkpoll import LinkPoller

    link = LinkState(up=True, carrier=True, kind="can", state=BusState.ERROR_ACTIVE,
                     tx_err=0, rx_err=0, restart_ms=0)
    poller = LinkPoller(rig.svc, "can0", read=lambda ch: link)
    with caplog.at_level("INFO", logger="hil.service.linkpoll"):
        poller.poll_once()
        poller.poll_once()
    warned = [r for r in caplog.records if "restart-ms 0" in r.getMessage()]
    assert len(warned) == 1 and warned[0].levelname == "WARNING"
    assert "ip link set can0 type can restart-ms" in warned[0].getMessage()
