"""The composition root (hil/app): a service built from a setup always has the parameter
set's supervisory limits and its control period, refuses a missing parameter set in one
line, and tears down in order (neutral command and final status before the bus is shut)."""

from __future__ import annotations

import dataclasses
import itertools
import re
import threading
from pathlib import Path

import can
import pytest

import hil.app.assembly as assembly
from controller.params import ControllerParams, load_controller_params
from controller.types import Command, Diagnostics, Measurement
from hil.app import CanLog, RunningService, ServiceSetup, TelemetrySetup, build_service, input_bus
from hil.can.bus import open_bus
from hil.can.codec import Codec
from hil.rt.clock import Clock, VirtualClock
from hil.service.config import FaultReactionError
from hil.service.service import ControllerService, ServiceConfig, State, TickRecord

ROOT = Path(__file__).resolve().parents[3]
PARAMS = load_controller_params()
#: far beyond the parameter set's i_max_mA (600) and its rate limit (200 mA per tick), inside
#: the DBC's 1000 mA range (so only the supervisory limits can cut it) [mA]
BEYOND_LIMIT_MA = 900.0
#: a control period other than the shipped sets' 5 ms [s]
OTHER_DT_S = 0.01
HANG_GUARD_S = 30.0  #: far longer than any run here: only a hang reaches it
IDLE_STOP_S = 0.3  #: lockstep: no sensor frames this long ends the run [s] (wall)

_channels = itertools.count()


class Stand:
    """A stand-in controller with a known output."""

    def __init__(self, i_a_mA: float) -> None:
        self.i_a_mA = i_a_mA

    def reset(self, m: Measurement) -> None:
        pass

    def step(self, m: Measurement) -> Command:
        return Command(i_a_mA=self.i_a_mA, i_b_mA=0.0, diag=Diagnostics(*([0.0] * 13)))


class Peers:
    """The test's side of a virtual bus: a sender of the inputs and a monitor of the
    service's frames."""

    def __init__(self) -> None:
        self.channel = f"test-app-{next(_channels)}"
        self.tx = open_bus("virtual", self.channel)
        self.mon = open_bus("virtual", self.channel)
        self.codec_tx, self.codec_mon = Codec(), Codec()
        self.k = 0

    def send_set(self) -> None:
        """One period's inputs (OPERATOR_CMD every fourth: its 20 ms cycle), at rest."""
        if self.k % 4 == 0:
            self.tx.send(self.codec_tx.encode("OPERATOR_CMD", {"omega_input": 0.0,
                                                               "enable": 1}))
        self.tx.send(self.codec_tx.encode("SWING_STATE", {"omega": 0.01, "theta": 0.0}))
        self.tx.send(self.codec_tx.encode("MOTOR_PRESSURES",
                                          {"p1": 40.0, "p2": 30.0, "Ps": 255.0}))
        self.tx.send(self.codec_tx.encode("LINK_ANGLES", {"q1": 0.5, "q2": 2.0, "q3": 1.5}))
        self.k += 1

    def frames(self, name: str) -> list[dict]:
        out = []
        while (msg := self.mon.recv(0.0)) is not None:
            f = self.codec_mon.decode(msg, 0.0)
            if f is not None and f.name == name:
                out.append(f.values)
        return out

    def close(self) -> None:
        self.tx.shutdown()
        self.mon.shutdown()


@pytest.fixture
def peers():
    p = Peers()
    yield p
    p.close()


def _tick(running: RunningService, peers: Peers) -> None:
    peers.send_set()
    svc = running.service
    svc._finish_tick(svc.tick(running.clock.now()), 0.0)
    running.clock.advance(svc.dt_s)  # type: ignore[attr-defined]  # lockstep: virtual


def test_the_limits_are_always_there(peers: Peers, monkeypatch: pytest.MonkeyPatch) -> None:
    """No limiter argument anywhere: a command beyond the parameter set's limits goes out
    rate-limited from 0 and at most i_max_mA (without the limiter it would leave as is)."""
    monkeypatch.setattr(assembly, "make_controller",
                        lambda kind, params: Stand(BEYOND_LIMIT_MA))
    running = build_service(ServiceSetup(PARAMS, lockstep=True),
                            input_bus("virtual", peers.channel))
    try:
        running.start()
        for _ in range(6):
            _tick(running, peers)
        assert running.service.state is State.ACTIVE
        sent = [v["i_a"] for v in peers.frames("VALVE_CMD") if v["enable"] == 1]
    finally:
        running.close()
    step, top = PARAMS.di_max_mA_per_tick, PARAMS.i_max_mA
    assert top < BEYOND_LIMIT_MA and sent
    assert sent[:3] == pytest.approx([step, 2 * step, top])  # 200, 400, 600 mA
    assert max(sent) == pytest.approx(top)


def test_a_missing_parameter_set_is_refused_in_one_line() -> None:
    with pytest.raises(TypeError):
        ServiceSetup()
    for build in (lambda: ServiceSetup(None),
                  lambda: ControllerService(None, Codec(), Stand(0.0), VirtualClock(), None)):
        with pytest.raises(TypeError, match="params must be a ControllerParams") as err:
            build()
        assert "\n" not in str(err.value)


def _lockstep_ticks(params: ControllerParams, peers: Peers, sets: int) -> list[float]:
    """Service time [s] of each tick of a lockstep run over ``sets`` sensor sets (the next
    set is sent once the tick of the one before ran)."""
    times: list[float] = []

    def ticked(rec: TickRecord) -> None:
        times.append(rec.t)
        if len(times) < sets:
            peers.send_set()

    running = build_service(ServiceSetup(params, lockstep=True),
                            input_bus("virtual", peers.channel), on_tick=(ticked,))
    try:
        peers.send_set()
        done = threading.Event()

        def run() -> None:
            running.run(idle_timeout_s=IDLE_STOP_S)
            done.set()

        t = threading.Thread(target=run, daemon=True)
        t.start()
        assert done.wait(HANG_GUARD_S), "the lockstep run did not end"
    finally:
        running.stop()
        running.close()
    return times


def test_the_period_is_the_parameter_sets(peers: Peers) -> None:
    other = dataclasses.replace(PARAMS, dt_s=OTHER_DT_S)
    # lockstep: virtual time advances by the set's dt_s per tick
    times = _lockstep_ticks(other, peers, sets=3)
    assert times == pytest.approx([0.0, OTHER_DT_S, 2 * OTHER_DT_S])
    # the fault reaction bound counts one period of detection
    a = build_service(ServiceSetup(PARAMS, lockstep=True), _Recording([]))
    b = build_service(ServiceSetup(other, lockstep=True), _Recording([]))
    try:
        assert a.service.dt_s == PARAMS.dt_s and b.service.dt_s == OTHER_DT_S
        assert (b.service.fault_reaction.detection_s - a.service.fault_reaction.detection_s
                == pytest.approx(OTHER_DT_S - PARAMS.dt_s))
    finally:
        a.close()
        b.close()


class _Recording(can.BusABC):
    """A bus that keeps what is sent and notes when it was shut down."""

    def __init__(self, journal: list[str]) -> None:
        self.journal = journal
        super().__init__(channel="recording")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.journal.append(f"send {msg.arbitration_id:x}")

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self.journal.append("shutdown")
        super().shutdown()


def test_close_sends_neutral_and_status_then_shuts_the_bus_then_the_tick_log(
        tmp_path: Path) -> None:
    journal: list[str] = []
    codec = Codec()
    running = build_service(ServiceSetup(PARAMS, lockstep=True, tick_log=tmp_path / "t.csv"),
                            _Recording(journal))
    assert running.ticklog is not None
    closed = running.ticklog.close

    def close_log() -> Path:
        journal.append("tick log")
        return closed()

    running.ticklog.close = close_log
    running.start()
    running.close()
    running.close()  # a second call does nothing
    valve, status, health = (f"send {codec.frame_id(n):x}"
                             for n in ("VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH"))
    assert journal == [valve, status, health, "shutdown", "tick log"]
    assert (tmp_path / "t.csv").exists()


def test_a_refused_configuration_opens_no_bus() -> None:
    opened: list[str] = []

    def bus(codec: Codec, clock: Clock) -> can.BusABC:
        opened.append("bus")
        return can.Bus("refused", interface="virtual")

    with pytest.raises(FaultReactionError, match=r"here\.toml: fault reaction time"):
        build_service(ServiceSetup(PARAMS, config=ServiceConfig(stale_cycles=150.0),
                                   config_source="here.toml"), bus)
    assert opened == []
    journal: list[str] = []  # an open bus given to the builder is shut down
    with pytest.raises(FaultReactionError):
        build_service(ServiceSetup(PARAMS, config=ServiceConfig(stale_cycles=150.0)),
                      _Recording(journal))
    assert journal == ["shutdown"]


def test_a_failed_build_shuts_the_bus(monkeypatch: pytest.MonkeyPatch) -> None:
    journal: list[str] = []

    def broken(kind: str, params: ControllerParams) -> None:
        raise ValueError("no such controller")

    monkeypatch.setattr(assembly, "make_controller", broken)
    with pytest.raises(ValueError, match="no such controller"):
        build_service(ServiceSetup(PARAMS), _Recording(journal))
    assert journal == ["shutdown"]


CONSTRUCTION = re.compile(r"\bControllerService\s*\(")


def test_only_the_composition_root_constructs_the_service() -> None:
    """hil/ and benchmarks/ build their services with hil.app.build_service (the tests of the
    service itself construct it directly)."""
    offenders = []
    for folder in ("hil", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("hil", "app"):
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if CONSTRUCTION.search(line):
                    offenders.append(f"{rel}:{n}: {line.strip()}")
    assert offenders == [], "construct the service with hil.app.build_service:\n" + \
        "\n".join(offenders)
    # the check sees a construction (it would catch one)
    assert CONSTRUCTION.search("svc = ControllerService(bus, codec, ctrl, clock, params)")


def test_the_can_log_is_written_out_with_the_closing_frames(tmp_path: Path) -> None:
    from hil.can.logtap import LoggingBus, open_reader

    journal: list[str] = []
    codec = Codec()
    path = tmp_path / "bus.asc"
    running = build_service(ServiceSetup(PARAMS, lockstep=True, can_log=CanLog(path)),
                            _Recording(journal))
    assert isinstance(running.bus, LoggingBus)
    running.start()
    running.close()
    assert running.write_error is None
    ids = [m.arbitration_id for m in open_reader(path)]
    assert ids == [codec.frame_id(n) for n in ("VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH")]
    assert journal[-1] == "shutdown"  # the wrapped bus too


def test_telemetry_opened_here_is_attached_and_closed_here() -> None:
    running = build_service(
        ServiceSetup(PARAMS, "pi", lockstep=True, telemetry=TelemetrySetup(enabled=False)),
        _Recording([]), telemetry_extra={"machine_id": "m-1"})
    tel = running.telemetry
    assert tel is not None and running.owns_telemetry and running.endpoint == "off"
    closed: list[bool] = []
    tel.close = lambda: closed.append(True)
    running.close()
    config = tel.status()["config"]
    assert config["controller"] == "pi" and config["machine_id"] == "m-1"
    assert config["dt_s"] == PARAMS.dt_s and closed == [True]


def test_a_callers_telemetry_is_attached_but_left_open() -> None:
    from hil.telemetry.publisher import NullPublisher
    from hil.telemetry.service import ServiceTelemetry

    tel = ServiceTelemetry(NullPublisher())
    closed: list[bool] = []
    tel.close = lambda: closed.append(True)
    running = build_service(ServiceSetup(PARAMS, lockstep=True), _Recording([]),
                            telemetry=tel)
    running.close()
    assert tel.service is running.service and closed == []
    journal: list[str] = []
    with pytest.raises(ValueError, match=r"either setup\.telemetry or telemetry"):
        build_service(ServiceSetup(PARAMS, telemetry=TelemetrySetup(enabled=False)),
                      _Recording(journal), telemetry=tel)
    assert journal == ["shutdown"]


def test_a_real_time_tick_log_wakes_its_writer_at_every_row(tmp_path: Path) -> None:
    """Real time: the tick log's writer is woken at every row (woken once per 200, it
    formatted a second of rows holding the GIL, and pre-empted there by a busy host's
    processes it held the tick thread back 10-25 ms once a second); lockstep batches."""
    from hil.runs.rowstream import NOTIFY_EVERY_ROWS

    for lockstep, every in ((True, NOTIFY_EVERY_ROWS), (False, 1)):
        running = build_service(ServiceSetup(PARAMS, lockstep=lockstep,
                                             tick_log=tmp_path / f"t{lockstep}.csv"),
                                _Recording([]))
        try:
            assert running.ticklog is not None
            assert running.ticklog.stream.notify_every == every
        finally:
            running.close()
