"""The plant emulator process: the plant on a CAN bus.

It integrates the plant with fixed-step RK4, sends the sensor frames (SWING_STATE,
MOTOR_PRESSURES, LINK_ANGLES every control period) and OPERATOR_CMD (from the scenario, at its
own cycle) through the sensor model — the DBC's scaling then quantises — and applies each
accepted VALVE_CMD through the valve dynamics (the plant's watchdog springs the spool back to
neutral when commands stop). Two clocks, same code paths:

* real time (:meth:`Emulator.run_realtime`): the plant follows the wall clock; it wakes once
  per control period, at the start of the period's last RK4 step, integrates the steps that
  have begun (applying each VALVE_CMD from the first step starting at or after its arrival),
  and sends the sensor set at its sample instant, not after the period's integration; a
  plant that falls more than a period behind while the controller kept sending (the plant
  alone stalled) catches up, else (the loop as a whole stalled) it slips its clock instead
  of catching up in a burst;
* lockstep (:meth:`Emulator.run_lockstep`): virtual time; exactly one control period is
  integrated per accepted VALVE_CMD, so the loop is deterministic.

The plant's ground truth (true spool opening and port flows included) is recorded per control
period: streamed to a CSV as it runs (``truth_path``, written by a background thread, so
memory stays bounded and a crash leaves the rows so far), and the newest
``KEEP_ROWS`` rows are kept in memory for callers (:func:`truth_columns`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from hil.can import frames
from hil.can.bus import recv_until
from hil.can.codec import Codec
from hil.can.routes import Routes
from hil.common.logs import RateLimited
from hil.faults.inject import FaultInjectingBus
from hil.faults.plan import FaultPlan, PlantFaults, SensorFaults, fault_record
from hil.rt.clock import wall_to_clock
from hil.rt.realtime import RealtimeReport, RealtimeSettings, realtime_setup
from hil.rt.stats import Histogram
from hil.runs.rowstream import RowStream
from plant_emulator.plant import Plant, PlantTruth
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig, SensorModel, SensorReading

log = logging.getLogger("hil.emulator.node")

TRUTH_COLUMNS = (
    "t", "t_mono", "omega_input", "theta", "omega", "p1", "p2", "Ps", "P_L", "x_v", "x_cmd",
    "Q1", "Q2", "Q_L", "T_g", "I", "q1", "q2", "q3", "i_a_mA", "i_b_mA", "valve_cmds",
    "relief_open",
)


class ValveInbox:
    """Accepted VALVE_CMDs with their arrival times (time.monotonic() [s]), drained from the
    bus by the emulator's own loop (no receive thread competes with the plant for the GIL):
    the newest one for lockstep (:meth:`take`), all of them by arrival for real time
    (:meth:`take_arrived`). Arrival times come from the frames' receive timestamps where the
    interface gives them (mapped from wall to monotonic time), else the drain time."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        #: protocol frames (the plant's J1939 node, hil/emulator/j1939.py) handed to their
        #: thread before decoding
        self.routes = Routes()
        self._pending: tuple[float, float] | None = None
        self._arrived: deque[tuple[float, tuple[float, float]]] = deque()
        self.accepted = 0
        self.last_rx: float | None = None  #: time.monotonic() of the newest accepted one [s]
        #: arrival (time.monotonic() [s]) of the command :meth:`take_arrived` last returned
        self.taken_rx = 0.0
        #: a frame's arrival on the monotonic clock [s] (replaced by tests with a fake clock)
        self.arrival: Callable[[can.Message], float] = _arrival

    def feed(self, msg: can.Message, t_rx: float) -> bool:
        """Decode one frame received at ``t_rx``; True if it was an accepted VALVE_CMD."""
        if self.routes and self.routes.dispatch(msg):
            return False
        frame = self.codec.decode(msg, t_rx)
        if frame is None or frame.name != "VALVE_CMD":
            return False
        self._pending = frames.valve_currents(frame)
        self._arrived.append((t_rx, self._pending))
        self.last_rx = t_rx
        self.accepted += 1
        return True

    def drain(self, bus: can.BusABC, limit: int = 1000) -> int:
        """Read every queued frame (real time); return the accepted VALVE_CMDs."""
        n = 0
        for _ in range(limit):
            msg = bus.recv(timeout=0.0)
            if msg is None:
                break
            n += self.feed(msg, self.arrival(msg))
        return n

    def discard_queued(self, bus: can.BusABC, limit: int = 100_000,
                       wait_s: float = 0.0) -> int:
        """Drop every frame already queued, undecoded, and forget the counter references:
        what was sent before the plant's time began is stale. With ``wait_s`` [s], frames
        are also waited for, at most that long, until one sent after the drop began arrives
        (its own timestamp; dropped too): on a transport that delivers in order, what was
        held back for this member is then through. Returns the frames dropped.

        Why: a bus's receive queue may hold only a few frames (a ``swinghil`` member's Unix
        datagram socket: ``net.unix.max_dgram_qlen``, 10 by default), so a plant that joins
        the bus seconds before its loop starts holds the controller's first few frames and
        loses the rest. Decoded, those set the E2E counter reference; in a quarter of the
        starts the live sender's counter then fell 0-3 steps behind it, a "repeat", and its
        first 1-4 commands after going ACTIVE were rejected (docs/realtime.md, the plant
        rejecting the first commands). A transport that keeps what a full queue refused
        (``swinghil``'s backlog in the sender, hil/can/udsbus.py) hands those frames over,
        in order, only as this member reads: not waited for, hundreds of them came after
        the start, ahead of the live commands, which reached the valve 15-20 ms late (a
        start-up transient of up to 25 x lockstep's whole squared error in second 0,
        docs/performance.md, real time against lockstep)."""
        wall0 = time.time()
        deadline = time.monotonic() + wait_s
        n = 0
        for _ in range(limit):
            msg = bus.recv(timeout=max(deadline - time.monotonic(), 0.0))
            if msg is None:
                break
            n += 1
            if wait_s and msg.timestamp >= wall0:  # sent since: the held-back ones are through
                break
        self.codec.reset_rx()
        return n

    def wait(self, bus: can.BusABC, timeout_s: float) -> bool:
        """Lockstep: block until an accepted VALVE_CMD (True) or ``timeout_s`` passed."""
        return recv_until(bus, lambda msg: self.feed(msg, time.monotonic()), timeout_s)

    def kept_sending(self, since: float, now: float, max_gap_s: float) -> bool:
        """Whether the sender went on sending from ``since`` to ``now`` (time.monotonic()
        [s]): at least one command not yet taken arrived after ``since``, and no gap
        between arrivals (from the last command taken, up to ``now``) that overlaps that
        time is longer than ``max_gap_s`` [s]."""
        prev, after = self.taken_rx, False
        for t, _ in self._arrived:
            if t > since:
                if t - prev > max_gap_s:
                    return False
                after = True
            prev = t
        return after and now - prev <= max_gap_s

    def take_arrived(self, t_mono: float) -> tuple[float, float] | None:
        """The newest command received at or before ``t_mono`` (time.monotonic() [s]) that
        was not taken yet; the older ones are dropped. None: none arrived by then."""
        q = self._arrived
        if not q or q[0][0] > t_mono:  # the common case per RK4 step: nothing new
            return None
        cmd = None
        while q and q[0][0] <= t_mono:
            self.taken_rx, cmd = q.popleft()
        if cmd is not None:
            self._pending = None
        return cmd

    def take(self) -> tuple[float, float] | None:
        """The newest command since the last take (None: none)."""
        cmd, self._pending = self._pending, None
        self._arrived.clear()
        return cmd


def _arrival(msg: can.Message) -> float:
    """A frame's receive time on the monotonic clock: its own (wall) timestamp mapped to it
    (:func:`~hil.rt.clock.wall_to_clock`), else now."""
    t = wall_to_clock(msg.timestamp, time.monotonic)
    return time.monotonic() if t is None else t


def sleep_until(deadline: float, stop: threading.Event, spin_s: float = 0.0003) -> None:
    """Return at ``deadline`` (time.monotonic() [s]) or when ``stop`` is set: sleep most of
    the way, spin the last ``spin_s``."""
    while not stop.is_set():
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return
        if remaining > spin_s:
            time.sleep(min(remaining - spin_s, 0.05))


#: truth rows kept in memory (the newest; one minute at 200 Hz); the CSV holds them all
KEEP_ROWS = 12_000

#: at the real-time start, queued frames are dropped until one sent after the drop began
#: arrives, waiting at most this long [s] (:meth:`ValveInbox.discard_queued`): a controller
#: sends a frame every 5 ms control period, so one ends the wait a period after a sender's
#: backlog is through; with no controller on the bus the plant starts this much later
START_BACKLOG_WAIT_S = 0.25

#: a plant that woke more than a period late while the controller went on sending (no gap
#: between its commands longer than CATCH_UP_GAP periods) catches up, up to this late [s]:
#: the host takes the CPU from one vCPU for 10-30 ms at a time (docs/realtime.md, "Stalls
#: of the host"); later than this, or with the controller stalled too, the plant's clock slips
CATCH_UP_MAX_S = 0.05
#: the longest gap between the controller's commands [periods] that still counts as sending
CATCH_UP_GAP = 1.5

#: sensor sets remembered to find the sample a VALVE_CMD answers (the newest sent before it
#: arrived; a command is never more than a few periods late without the plant slipping)
RECENT_SETS = 8


class Actuation:
    """Where the loop's delay goes, on the plant's side (real time): per sensor set, how long
    after its sample instant (``t0 + k dt`` on the monotonic clock) it went out; per applied
    VALVE_CMD, how long after the sample it answers it arrived, and the plant step it acts
    from, in whole RK4 steps after that sample (lockstep: 0, the command acts at its sample).
    The sample a command answers is the newest set sent before it arrived. docs/performance.md,
    "Real time against lockstep", says what these figures explained."""

    def __init__(self, plant_dt: float) -> None:
        self.plant_dt = plant_dt
        self.send_after_sample = Histogram()  #: set sent - its sample instant [s]
        self.arrival_after_sample = Histogram()  #: VALVE_CMD arrival - its sample instant [s]
        #: applied commands by the plant step they act from, in steps after their sample
        self.steps: dict[int, int] = {}
        self._sets: deque[tuple[float, float]] = deque(maxlen=RECENT_SETS)  # (sent, t [s])

    def sent(self, t0: float, t: float, sent_mono: float) -> None:
        """The set of plant time ``t`` [s] went out at ``sent_mono`` (clock origin ``t0``)."""
        self._sets.append((sent_mono, t))
        self.send_after_sample.add(max(sent_mono - (t0 + t), 0.0))

    def applied(self, t0: float, t_apply: float, rx_mono: float) -> None:
        """A command that arrived at ``rx_mono`` acts from the step at plant time
        ``t_apply`` [s]."""
        for sent_mono, t in reversed(self._sets):
            if sent_mono <= rx_mono:
                self.arrival_after_sample.add(max(rx_mono - (t0 + t), 0.0))
                n = round((t_apply - t) / self.plant_dt)
                self.steps[n] = self.steps.get(n, 0) + 1
                return

    def count(self, steps: int) -> None:
        """A command applied ``steps`` plant steps after its sample (lockstep: 0)."""
        self.steps[steps] = self.steps.get(steps, 0) + 1

    def as_dict(self) -> dict[str, object]:
        """For the plant's summary: the histograms in ms, the step counts by delay [ms]."""
        total = sum(self.steps.values())
        return {
            "send_after_sample": self.send_after_sample.summary_ms(),
            "arrival_after_sample": self.arrival_after_sample.summary_ms(),
            "applied_after_sample_ms": {f"{n * self.plant_dt * 1e3:g}": c
                                        for n, c in sorted(self.steps.items())},
            "applied_after_sample_mean_ms": (sum(n * c for n, c in self.steps.items())
                                             * self.plant_dt * 1e3 / total
                                             if total else None),
        }


@dataclass
class EmulatorResult:
    rows: list[tuple[float, ...]]  #: the newest truth rows (<= KEEP_ROWS), TRUTH_COLUMNS order
    scenario: str
    frames_sent: int | None  #: None: not known (a plant process that ended without a summary)
    valve_cmds: int
    relief_open_s: float
    wall_s: float
    sim_s: float
    slips: int = 0  #: real time: times the plant clock slipped (lost > 1 period)
    slipped_s: float = 0.0  #: real time: wall time lost to slips [s]
    #: real time: times the plant woke more than a period late while the controller went on
    #: sending, and caught up instead of slipping; and how late it had woken [s] in all
    caught_up: int = 0
    caught_up_s: float = 0.0
    clipped: dict[str, int] | None = None  #: sends saturated to the DBC range, MESSAGE.signal
    truth_path: Path | None = None  #: the streamed truth CSV (every row)
    truth_rows: int = 0  #: rows recorded in all
    realtime: dict | None = None  #: what the plant loop's real-time set-up applied
    failed: str = ""  #: the plant process died: why (what it streamed before is kept)
    #: every fault edge injected, as :func:`hil.faults.plan.fault_record` s
    faults: list[dict] = field(default_factory=list)
    #: frames the plant's codec rejected, per reason (crc, counter_repeat, ...; None: not known)
    rejected: dict[str, int] | None = None
    #: frames found queued when the real-time loop began, dropped undecoded (stale)
    discarded_at_start: int = 0
    #: the truth CSV could not be written (a full disk): why, one line; the run stopped there
    write_error: str = ""
    #: where the loop's delay went on the plant's side (:meth:`Actuation.as_dict`; None:
    #: not known)
    actuation: dict | None = None


class Emulator:
    """The plant, its sensors and its frames on one bus."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        scenario: Scenario,
        sensors: SensorConfig | None = None,
        plant_dt: float = 0.0005,
        seed: int = 0,
        on_truth: object = None,
        truth_path: Path | None = None,
        realtime: RealtimeSettings | None = None,
        faults: FaultPlan | None = None,
    ) -> None:
        self.bus = bus
        self.codec = codec
        self.scenario = scenario
        self.plant = Plant.from_scenario(scenario, dt=plant_dt)
        self.sensors = SensorModel(sensors if sensors is not None else scenario.sensors, seed=seed)
        self.period = codec.cycle_time_s("SWING_STATE")
        #: RK4 steps per control period (what Plant.prepare looks ahead by)
        self._steps_per_period = max(1, round(self.period / self.plant.dt))
        self.op_every = max(1, round(codec.cycle_time_s("OPERATOR_CMD") / self.period))
        self.inbox = ValveInbox(codec)
        self.rows: deque[tuple[float, ...]] = deque(maxlen=KEEP_ROWS)
        self.truth_rows = 0
        self.truth_path = Path(truth_path) if truth_path is not None else None
        self._truth = RowStream(truth_path, TRUTH_COLUMNS) if truth_path is not None else None
        if self._truth is not None:  # the truth cannot be written (a full disk): stop the run
            self._truth.on_error = lambda _why: self.stop_event.set()
        #: the faults it injects (hil/faults/plan.py): frame and bus faults through a
        #: FaultInjectingBus on plant time, sensor faults on the reading, plant faults at
        #: the period boundaries
        self.faults = faults or FaultPlan()
        self._fault_bus: FaultInjectingBus | None = None
        if self.faults.frame:
            self._fault_bus = FaultInjectingBus(bus, self.faults.frame,
                                                clock=lambda: self.plant.t, db=codec.db,
                                                owns_bus=False)  # the caller shuts ``bus``
            self.bus = self._fault_bus
        self._sensor_faults = (SensorFaults(self.faults.sensor, seed=seed)
                               if self.faults.sensor else None)
        #: sensor faults: the reading and the plant time in, the reading that is sent out
        self.reading_filter: Callable[[SensorReading, float], SensorReading] | None = (
            self._sensor_faults)
        self._plant_changes = PlantFaults(self.faults.plant) if self.faults.plant else None
        #: called with each fault edge ``(t, kind, target, "begin"|"end")`` as it happens
        self.on_fault: Callable[[tuple[float, str, str | None, str]], None] | None = None
        self._fault_seen = [0, 0, 0]
        #: real-time set-up of the plant loop (pinning, SCHED_FIFO, ...), applied at its start
        self.realtime_settings = realtime
        self.realtime: RealtimeReport | None = None
        self.frames_sent = 0
        self.send_errors = 0
        #: why no frame may be sent now (the plant's J1939 address claim pending or lost,
        #: hil/emulator/j1939.py), or None; held frames are counted in ``held``
        self.tx_hold: str | None = None
        self.held = 0
        self._warn = RateLimited(log)
        self.stop_event = threading.Event()
        self.on_truth = on_truth
        self._currents = (0.0, 0.0)
        self._sent_wall = 0.0  #: time.monotonic() when the newest sensor set went out
        #: real time: the clock origin, plant time t is time.monotonic() t0 + t [s]; it moves
        #: forward when the plant clock slips
        self.t0_mono: float | None = None
        self.slips = 0  #: times the plant clock slipped (it lost more than a period)
        #: frames queued before the real-time loop began, dropped undecoded
        self.discarded_at_start = 0
        self.slipped_s = 0.0  #: wall time the plant clock lost to slips [s]
        self.caught_up = 0  #: stalls of the plant alone it caught up (run_realtime)
        self.caught_up_s = 0.0  #: how late it had woken at those [s]
        self.last_applied: tuple[float, float] | None = None
        self.actuation = Actuation(self.plant.dt)
        #: the real-time loop's clock [s] and its sleep to a deadline on it (``sleep_until``'s
        #: signature); tests replace both with a fake clock
        self.clock: Callable[[], float] = time.monotonic
        self.sleep_until: Callable[..., None] = sleep_until
        self._created = time.perf_counter()

    # ------------------------------------------------------------------ frames
    def _encode(self, name: str, values: dict[str, float]) -> can.Message | None:
        """One frame of plant time ``plant.t`` (None: held, or it could not be encoded; both
        counted). A held frame is not encoded: its E2E counter does not move, so the first
        frame after the hold follows the last one sent."""
        if self.tx_hold is not None:
            self.held += 1
            return None
        try:
            return self.codec.encode(name, values, timestamp=self.plant.t, clip=True)
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self._warn.warning(f"send {name}", "send %s failed: %s", name, exc)
            return None

    def _send(self, name: str, msg: can.Message | None) -> None:
        if msg is None:
            return
        if self.tx_hold is not None:
            self.held += 1
            return
        try:
            self.bus.send(msg)
            self.frames_sent += 1
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self._warn.warning(f"send {name}", "send %s failed: %s", name, exc)

    def _send_period(self, k: int, at: float | None = None) -> None:
        """OPERATOR_CMD when due, then the sensor set (LINK_ANGLES last); plant faults
        begin and end here, at the period boundary. The frames are read and encoded first;
        with ``at`` (the sample's instant on :attr:`clock` [s]) they go out once it has
        come, never before (real time: the period's integration and encoding happen ahead
        of the instant, so the set leaves at its sample, docs/realtime.md, the plant's
        sensor set at its sample instant)."""
        t = self.plant.t
        if self._plant_changes is not None:
            self._plant_changes.step(self.plant, t)
        operator = (self._encode("OPERATOR_CMD",
                                 frames.operator_values(self.scenario.omega_input(t), True))
                    if k % self.op_every == 0 else None)
        reading = self.sensors.read(self.plant)
        if self.reading_filter is not None:  # sensor faults (hil.harness.cosim)
            reading = self.reading_filter(reading, t)
        sensor = [(name, self._encode(name, values))
                  for name, values in frames.sensor_values(reading).items()]
        if at is not None:
            # spun, not slept: the instant is at most a step away, and a sleep that short
            # gives the vCPU back to a busy host, which may take milliseconds to return it
            self.sleep_until(at, self.stop_event, spin_s=self.plant.dt)
        if k % self.op_every == 0:
            self._send("OPERATOR_CMD", operator)
        self._sent_wall = self.clock()
        for name, msg in sensor:
            self._send(name, msg)
        if self.faults:
            self._report_faults()

    def _fault_logs(self) -> tuple[list[tuple[float, str, str | None, str]], ...]:
        return (self._fault_bus.log if self._fault_bus is not None else [],
                self._sensor_faults.log if self._sensor_faults is not None else [],
                self._plant_changes.log if self._plant_changes is not None else [])

    def _report_faults(self) -> None:
        for i, lg in enumerate(self._fault_logs()):
            while self._fault_seen[i] < len(lg):
                edge = lg[self._fault_seen[i]]
                self._fault_seen[i] += 1
                log.info("fault %s %s%s at t = %.3f s", edge[3], edge[1],
                         f" ({edge[2]})" if edge[2] else "", edge[0])
                if self.on_fault is not None:
                    try:
                        self.on_fault(edge)
                    except Exception:
                        log.exception("fault sink failed")

    @property
    def fault_log(self) -> list[tuple[float, str, str | None, str]]:
        """Every fault edge so far ``(t [s], kind, target, "begin"|"end")``, in time order."""
        return sorted((e for lg in self._fault_logs() for e in lg), key=lambda e: e[0])

    def _apply(self, cmd: tuple[float, float] | None) -> None:
        if cmd is not None:
            #: (plant time [s], its wall time t0 + t [s]) of the newest applied command
            self.last_applied = (self.plant.t, (self.t0_mono or 0.0) + self.plant.t)
            self._currents = cmd
            self.plant.set_valve_currents(*cmd)

    def _record(self, valve_cmds: int) -> None:
        tr: PlantTruth = self.plant.truth()
        row = (
            tr.t, self._sent_wall, self.scenario.omega_input(tr.t), tr.theta, tr.omega, tr.p1,
            tr.p2, tr.Ps, tr.P_L, tr.x_v, tr.x_cmd, tr.Q1, tr.Q2, tr.Q_L, tr.T_g, tr.I,
            tr.q[0], tr.q[1], tr.q[2], self._currents[0], self._currents[1], float(valve_cmds),
            float(tr.relief_open),
        )
        self.rows.append(row)
        self.truth_rows += 1
        if self._truth is not None:
            self._truth.append(row)
        if self.on_truth is not None:
            try:
                self.on_truth(tr)  # type: ignore[operator]
            except Exception:
                log.exception("truth sink failed")

    # ------------------------------------------------------------------ run loops
    def run_lockstep(self, resend_after_s: float = 0.5, give_up_s: float = 30.0) -> EmulatorResult:
        """Virtual time: send a sensor set, wait for one VALVE_CMD, integrate one period."""
        n = round(self.scenario.duration_s / self.period)
        wall0 = time.perf_counter()
        inbox = self.inbox
        for k in range(n + 1):
            if self.stop_event.is_set():
                break
            self._send_period(k)
            waited = 0.0
            got = inbox.wait(self.bus, resend_after_s)
            while not got and not self.stop_event.is_set():
                waited += resend_after_s
                if waited >= give_up_s:
                    raise TimeoutError(
                        f"no VALVE_CMD for {give_up_s:.0f} s at t = {self.plant.t:.3f} s: "
                        "is the controller running on the same bus (hil controller --lockstep)?"
                    )
                self._send_period(k)  # the controller may have started late: resend
                got = inbox.wait(self.bus, resend_after_s)
            cmd = inbox.take()
            if cmd is not None:
                self.actuation.count(0)  # it acts at its own sample's instant
            self._apply(cmd)
            self._record(inbox.accepted)
            if k < n:
                self.plant.advance(self.period)
        return self._result(time.perf_counter() - wall0)

    def run_realtime(self) -> EmulatorResult:
        """Real time: plant time t runs on the wall clock as ``t0 + t``; the sensor set of
        period k goes out once the plant has reached ``k * period``.

        The loop sleeps until the start of the period's last RK4 step, ``t0 + (k+1)*period
        - dt``, drains the bus, then integrates every step that has begun on the wall clock,
        applying before each the newest VALVE_CMD received (monotonic receive time) by the
        step's start ``t0 + n*dt``: a command acts from the first step starting at or after
        its arrival, exactly as with a wake-up per step, with a tenth of the wake-ups. By
        then every command that can act within the period has arrived, so the period's
        state, its sample and its frames are computed ahead of the sample's instant and the
        set goes out at ``t0 + (k+1)*period``, never early. Integrating after the instant
        instead (the steps that had *ended*) sent each set 0.2-0.3 ms (p50) after its
        sample, and that moved a quarter to 85 % of the commands from the plant step 1.0 ms
        after their sample to the one at 1.5 ms (docs/realtime.md, the plant's sensor set
        at its sample instant).

        A wake up to a period late integrates the period and sends its set at once; the
        next set keeps the grid. A wake more than a period (and at most ``CATCH_UP_MAX_S``)
        late while the controller went on sending VALVE_CMDs (the plant alone stalled:
        :meth:`ValveInbox.kept_sending`) catches up: each missed period is integrated with
        the commands by their arrival and its set sent at once, late; the grid stays, so
        the controller's delay estimate and trajectory stay with it (counted in
        ``caught_up`` / ``caught_up_s``). Slipping there moved the plant's grid under a
        controller that had ticked on: its delay estimate judged every later set late by
        the slip for a second (docs/realtime.md, stalls of the host). Otherwise (the loop
        as a whole stalled, or a machine too slow for real time) the plant does not race
        to catch up with a burst of sensor sets: its clock slips (``t0`` moves forward by
        the time lost beyond the period being integrated), which is counted in ``slips`` /
        ``slipped_s`` and reported.
        """
        if self._truth is not None:
            # the writer woken at every row, its work one row at a time: woken once per
            # second, it formatted a second of rows holding the GIL, and whenever the host's
            # other processes pre-empted it there the loop waited for the GIL 10-25 ms, once
            # a second (docs/realtime.md, stalls of the host)
            self._truth.notify_every = 1
        if self.realtime_settings is not None:
            self.realtime = realtime_setup(self.realtime_settings, "plant loop")
        try:
            return self._step_realtime()
        finally:
            if self.realtime is not None:
                self.realtime.restore()  # the process's threads as they were

    def _step_realtime(self) -> EmulatorResult:
        """The loop of :meth:`run_realtime` (after the real-time set-up)."""
        n = round(self.scenario.duration_s / self.period)
        dt = self.plant.dt
        wall0 = time.perf_counter()
        inbox = self.inbox
        stale = self.discarded_at_start = inbox.discard_queued(self.bus,
                                                               wait_s=START_BACKLOG_WAIT_S)
        if stale:
            log.debug("dropped %d frames queued before the plant's start", stale)
        clock = self.clock
        t0 = self.t0_mono = clock()
        k = 0
        catching_up = False  # in a stall being caught up
        behind = 0.0  # how late the last wake was [s]
        act = self.actuation
        self._send_period(0)
        act.sent(t0, 0.0, self._sent_wall)
        self._record(inbox.accepted)
        while k < n and not self.stop_event.is_set():
            # wake at the start of the period's last step: every command that can act within
            # the period has arrived by then (a command acts from a step starting after it).
            # The sleep's last 0.3 ms are spun (sleep_until), as the wake before the send was
            wake = t0 + self.plant.t + self.period - dt
            self.sleep_until(wake, self.stop_event)
            inbox.drain(self.bus)
            now = clock()
            lost = now - wake  # later than the wake; more than a period is a stall
            slip = lost > self.period
            if slip and (lost < behind if catching_up else lost <= CATCH_UP_MAX_S) and (
                    inbox.kept_sending(wake, now, CATCH_UP_GAP * self.period)):
                # the plant alone stalled, and a catch-up gains on the clock (a machine too
                # slow for real time falls further behind with each period: it slips)
                slip = False
                if not catching_up:
                    self.caught_up += 1
                    self.caught_up_s += lost
            catching_up = lost > self.period and not slip
            behind = lost
            while k < n and not self.stop_event.is_set():  # the period's steps: all begun
                cmd = inbox.take_arrived(t0 + self.plant.t)
                if cmd is not None:
                    act.applied(t0, self.plant.t, inbox.taken_rx)
                    self._apply(cmd)
                self.plant.step()
                if self.plant.t + 1e-9 >= (k + 1) * self.period:
                    break
            else:
                break
            k += 1
            if slip:
                # slip (keep the one period) instead of a burst; after the period's steps,
                # which take the commands by their arrival on the clock before the stall
                t0 = self.t0_mono = t0 + lost
                self.slips += 1
                self.slipped_s += lost
            self._send_period(k, at=t0 + k * self.period)  # at its sample instant
            act.sent(t0, k * self.period, self._sent_wall)
            self._record(inbox.accepted)
            # idle time, the period's frames out: what the next period's steps and sample
            # would otherwise compute between the wake-up and the sensor set, which then went out
            # late (docs/realtime.md, the sensor set late every 0.5 s)
            self.plant.prepare(self._steps_per_period)
            self.sensors.prepare()
        if self.slips:
            log.warning("plant clock slipped %d times, %.3f s in total (stalls, or a machine "
                        "too slow for real time)", self.slips, self.slipped_s)
        if self.caught_up:
            log.warning("plant woke more than a period late %d times (%.3f s in all) while "
                        "the controller went on sending, and caught up", self.caught_up,
                        self.caught_up_s)
        return self._result(time.perf_counter() - wall0)

    def partial_result(self) -> EmulatorResult:
        """What was recorded so far (after an aborted run)."""
        return self._result(time.perf_counter() - self._created)

    def close(self) -> None:
        """Finish the truth CSV (idempotent)."""
        if self._truth is not None:
            self._truth.close()
        if self._fault_bus is not None:
            self._fault_bus.shutdown()

    def _result(self, wall: float) -> EmulatorResult:
        self.close()
        return EmulatorResult(
            rows=list(self.rows), scenario=self.scenario.name,
            frames_sent=self.frames_sent,
            valve_cmds=self.inbox.accepted, relief_open_s=self.plant.relief_open_time_s,
            wall_s=wall, sim_s=self.plant.t, slips=self.slips, slipped_s=self.slipped_s,
            caught_up=self.caught_up, caught_up_s=self.caught_up_s,
            clipped=self.codec.clip_totals(), truth_path=self.truth_path,
            # the rows on disk when streamed (a full disk or a slow one loses some)
            truth_rows=self._truth.written if self._truth is not None else self.truth_rows,
            realtime=self.realtime.as_dict() if self.realtime is not None else None,
            faults=[fault_record(e) for e in self.fault_log],
            rejected=self.codec.reject_totals(), discarded_at_start=self.discarded_at_start,
            write_error=(self._truth.error or "") if self._truth is not None else "",
            actuation=self.actuation.as_dict(),
        )


def truth_columns(result: EmulatorResult) -> dict[str, np.ndarray]:
    """The truth as columns: every row from the CSV when one was streamed, else the newest
    rows kept in memory."""
    if result.truth_path is not None and result.truth_path.is_file():
        from hil.runs.join import read_csv

        return read_csv(result.truth_path)
    arr = np.asarray(result.rows, dtype=float).reshape(-1, len(TRUTH_COLUMNS))
    return {name: arr[:, k] for k, name in enumerate(TRUTH_COLUMNS)}
