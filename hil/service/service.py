"""The 200 Hz controller service: CAN inputs -> one controller step -> VALVE_CMD, with the
fault policy of docs/spec/architecture.md.

Time-triggered against absolute deadlines (real time) or one step per received sensor set
(lockstep, virtual time); both run the same :meth:`ControllerService.tick`, which

1. drains and decodes every queued frame on the tick thread (:mod:`hil.service.inputs`; no receive
   thread competes with the tick);
2. checks the inputs (stale: newest valid frame older than ``stale_cycles`` of its cycle;
   invalid: the newest frame was out of range; operator disabled);
3. asks the pure state machine (:func:`hil.service.state.next_state`) what to do;
4. resets / steps the controller, then applies the supervisory limits
   (:class:`controller.limits.CommandLimiter`);
5. updates the loop-delay estimate and, beyond the nominal gains' delay margin, switches the
   controller to its long-delay gains (:mod:`hil.service.delay`; CTRL_STATUS ``flt_input_delay``);
6. sends VALVE_CMD (neutral outside ACTIVE) and CTRL_STATUS (at its cycle and at once on a
   change), and hands a :class:`TickRecord` to the sinks (telemetry, tick log).

Nothing per tick is kept without bound: timing goes into fixed-size histograms
(:mod:`hil.rt.stats`); a failing send is logged at most once a second with a count.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from controller.limits import CommandLimiter
from controller.params import ControllerParams
from controller.retune import changed_fields
from controller.types import Command, Measurement, SwingController
from hil.can import frames
from hil.can.canstate import CAN_ERR_FLAG, ErrorFrameCounter
from hil.can.codec import Codec, Frame
from hil.can.routes import Routes, source_of
from hil.common.logs import RateLimited
from hil.rt.clock import Clock
from hil.rt.phaselock import PhaseLock
from hil.rt.realtime import RealtimeReport, realtime_setup
from hil.rt.stats import Histogram
from hil.service.config import FaultReaction, ServiceConfig, check_fault_reaction
from hil.service.delay import DelayMonitor
from hil.service.health import BusState, Health, tx_error_kind
from hil.service.inputs import InputStore, Plausibility
from hil.service.state import Checks, Decision, Machine, State, next_state, step_failed
from purekit.records import fast_constructor

__all__ = ["ControllerService", "ServiceConfig", "State", "TickRecord", "TickStats"]

log = logging.getLogger("hil.service.service")
_new_checks = fast_constructor(Checks)  #: Checks(now, faults, why, neutral), every tick
_ACTIVE = State.ACTIVE  #: (a module constant: read every tick)
_NOT_SAFE_HEALTH = ~frames.HEALTH_SAFE_FAULTS  #: the CTRL_HEALTH bits that do not force SAFE

#: the reason in status while a diagnostic routine holds the valve neutral
HOLD_NEUTRAL_REASON = "diagnostic routine"


@dataclass(frozen=True)
class ParamsRequest:
    """A new parameter set for the running loop (:meth:`ControllerService.request_params`)."""

    params: ControllerParams
    who: str  #: the writer (a calibration tool's session), named in the event and the log
    done: Callable[[bool, str], None] | None = None  #: (taken, why not), on the tick thread


@dataclass
class TickStats:
    """Tick timing [s] and counters of the service (bounded memory, any run length)."""

    ticks: int = 0
    overruns: int = 0
    missed_deadlines: int = 0
    last_lateness_s: float = 0.0
    last_compute_s: float = 0.0
    max_lateness_s: float = 0.0
    max_compute_s: float = 0.0
    lateness: Histogram = field(default_factory=Histogram)
    compute: Histogram = field(default_factory=Histogram)
    #: newest sensor set received -> VALVE_CMD sent, per tick that used a new set [s]
    set_to_send: Histogram = field(default_factory=Histogram)
    #: time a locked tick waited past its deadline for a late sensor set [s]
    waited: Histogram = field(default_factory=Histogram)
    late_sets: int = 0  #: ticks that waited for a set; of them, the set came in time:
    late_sets_caught: int = 0
    #: ticks that sent a controller command without a new sensor set since the tick before
    #: (the controller used the previous sample again)
    ticks_without_new_set: int = 0
    #: complete sensor sets that no tick used: a newer one had arrived by the next tick
    sets_unused: int = 0

    def record(self, lateness: float, compute: float) -> None:
        self.ticks += 1
        self.last_lateness_s, self.last_compute_s = lateness, compute
        self.max_lateness_s = max(self.max_lateness_s, lateness)
        self.max_compute_s = max(self.max_compute_s, compute)
        self.lateness.add(max(lateness, 0.0))
        self.compute.add(compute)


@dataclass
class TickRecord:
    """What one tick saw and did (for telemetry and the tick log)."""

    seq: int
    t: float  #: service time since start [s]
    t_mono: float  #: clock reading at tick start [s]
    state: State
    faults: int
    measurement: Measurement | None
    command: Command | None
    lateness_s: float
    compute_s: float
    loop_delay_s: float = math.nan  #: the loop-delay estimate of this tick [s]
    long_delay: bool = False  #: the long-delay gains were in use
    #: when the measurement's SWING_STATE frame arrived (service clock) [s]; NaN without a
    #: measurement. It names the sensor sample the tick used (the tick log's join pairs
    #: the tick with the plant's truth at that sample, whenever the tick ran)
    sample_t_mono: float = math.nan


class ControllerService:
    """Orchestrates inputs, the controller, the state machine and the output frames."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        controller: SwingController,
        clock: Clock,
        params: ControllerParams,
        config: ServiceConfig | None = None,
        on_tick: Callable[[TickRecord], None] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
    ) -> None:
        """``params``: the controller's parameter set; the control period is its ``dt_s``
        [s] and the supervisory limits (:class:`~controller.limits.CommandLimiter`) are its
        ``[limits]``, always applied. Build a service with :func:`hil.app.build_service`
        (the composition root); construct it directly only in tests of the service."""
        if not isinstance(params, ControllerParams):
            raise TypeError("ControllerService: params must be a ControllerParams (the "
                            "parameter set: controller.params.load_controller_params()), "
                            f"got {type(params).__name__}")
        self.bus = bus
        self.codec = codec
        self.controller = controller
        self.params = params
        self.clock = clock
        self.config = cfg = config or ServiceConfig()
        self.on_tick = on_tick
        self.on_event = on_event
        self.limiter = CommandLimiter(params)
        #: protocol frames (J1939, UDS, XCP) the tick's drain hands to their own threads
        self.routes = Routes()
        #: why the application frames (VALVE_CMD, CTRL_STATUS, CTRL_HEALTH) are held, or None:
        #: a J1939 node (hil/app/j1939.py) sets it until its address claim holds and whenever
        #: it has no address (lost, Cannot Claim); the state is then INIT or SAFE with it
        self.tx_hold: str | None = None
        self.held: dict[str, int] = {}  #: frames not sent while held, per message
        #: bus and J1939 network health (CTRL_HEALTH); a J1939 node writes rej_source,
        #: j1939_address and addr_lost (hil.service.health)
        self.health = Health(j1939_address=source_of(codec.frame_id("VALVE_CMD")))
        self.errors = ErrorFrameCounter()  #: error frames by class, the state they report
        self.health.error_classes = self.errors.by_class
        #: CTRL_HEALTH fault bits from the bus (bus-off, error-passive, TX queue full, TX
        #: stalled); flt_addr_lost comes from health.addr_lost each tick
        self._bus_faults = 0
        self._link_down_io = False  #: a send or receive failed with the interface down
        #: (state, tx_err, rx_err, link down) as the interface poller last read it (any thread
        #: writes the tuple whole; None: not polled)
        self.polled: tuple[BusState | None, int | None, int | None, bool] | None = None
        self._polled_seen: object = None
        self._reported_state = BusState.ERROR_ACTIVE  #: the newest state a source reported
        self._tx_fail_cycles = 0
        self._health_period = (codec.cycle_time_s("CTRL_HEALTH")
                               if "CTRL_HEALTH" in codec.message_names else None)
        self._next_health = 0.0
        self._health_bits = 0  #: this tick's CTRL_HEALTH fault bits
        self._health_dirty = False  #: CTRL_HEALTH changed: send it at once
        self._tx_trouble = False  #: a send was refused since the last VALVE_CMD went out
        self._tx_refused_kind = ""  #: why the last refused frame was (tx_error_kind)
        self._tick_wall0 = 0.0  #: perf_counter at this tick's start (the retry budget's base)
        #: a full queue is retried until this long after the tick's start [s] (never past
        #: the period)
        self._tx_retry_budget_s = min(cfg.tx_retry_budget_ms * 1e-3, params.dt_s)
        self._health_key: tuple | None = None  #: what the last CTRL_HEALTH values were built of
        #: CTRL_HEALTH's values as a tuple in the DBC's signal order (Sender.encode_args: the
        #: same object until a change, so a repeat is an identity check and a lookup)
        self._health_values: tuple[float, ...] = ()
        self._health_order: tuple[str, ...] = (
            tuple(codec.sender.db.spec("CTRL_HEALTH").signal_map)
            if "CTRL_HEALTH" in codec.message_names else ())
        self.inputs = InputStore(codec, clock.now,
                                 wall_timestamps=hasattr(clock, "sleep_until"),
                                 plausibility=Plausibility(cfg.omega_max_rad_s, cfg.p_min_bar,
                                                           cfg.p_max_bar, cfg.q_max_rad),
                                 routes=self.routes)
        self.inputs.on_error_frame = self._on_error_frame
        self.inputs.on_bus_error = self._on_bus_error
        self.machine = Machine()
        self.safe_episodes = 0  #: times the service went SAFE from ACTIVE
        self.faults = 0
        self.stats = TickStats()
        self.sent: dict[str, int] = {}
        #: VALVE_CMD's values as a tuple (frames.valve_args: no dict) when the DBC orders its
        #: data signals as frames.VALVE_SIGNALS; else the dict of frames.valve_values
        self._valve_of = (frames.valve_args if tuple(codec.sender.db.spec("VALVE_CMD").signal_map)
                          == frames.VALVE_SIGNALS else frames.valve_values)
        self.send_errors = 0
        self._warn = RateLimited(log)
        self._t0: float | None = None
        self._next_status = 0.0
        self._status_period = codec.cycle_time_s("CTRL_STATUS")
        #: built again only on a change; a tuple in the DBC's order (Sender.encode_args)
        self._status_values = frames.StatusValues(
            tuple(codec.sender.db.spec("CTRL_STATUS").signal_map))
        # their frames repeat between changes: kept per alive counter value (Sender.encode_args)
        codec.sender.reuse_frames(n for n in ("CTRL_STATUS", "CTRL_HEALTH")
                                  if n in codec.message_names)
        #: (input, stale after [s]) in frames.INPUTS order, what each tick checks
        self._stale_checks = tuple((n, cfg.stale_cycles * codec.cycle_time_s(n))
                                   for n in frames.INPUTS)
        #: the fault reaction bound of this configuration (refused above the safety limit
        #: unless the test-bench switch allows it)
        self.fault_reaction: FaultReaction = check_fault_reaction(
            cfg, {n: codec.cycle_time_s(n) for n in frames.INPUTS}, params.dt_s,
            "controller service settings", str(codec.path))
        self.delay = DelayMonitor(
            codec.cycle_time_s("SWING_STATE"), cfg.delay_margin_ms * 1e-3,
            window=cfg.delay_window_ticks, trigger_fraction=cfg.delay_trigger_fraction,
            recover_s=cfg.delay_recover_s,
            # what a real-time loop cannot observe of its delay; on virtual time (lockstep)
            # the plant acts at the sample: nothing (hil/service/delay.py)
            unobserved_s=cfg.delay_unobserved_ms * 1e-3 if hasattr(clock, "sleep_until")
            else 0.0)
        self._sets_seen = 0
        self.stop_event = threading.Event()
        #: set once a run loop finished its start-up (affinity, scheduler, gc) and ticks
        self.ready = threading.Event()
        self.last_command: Command | None = None
        self.realtime: RealtimeReport | None = None
        self.lock: PhaseLock | None = None  #: the tick grid's phase lock (real time only)
        #: a new parameter set handed over by a calibration tool (:meth:`request_params`), taken
        #: at the start of the next tick; a newer request replaces one not yet taken
        self._param_requests: collections.deque[ParamsRequest] = collections.deque(maxlen=1)
        #: set by a diagnostic routine (any thread): the tick holds the valve neutral (SAFE,
        #: :data:`HOLD_NEUTRAL_REASON`); cleared, the usual recovery to ACTIVE follows
        self.hold_neutral = threading.Event()
        #: a payload estimate m_L_hat [1000 kg] written by diagnostics, taken at the next tick
        self._pending_payload: float | None = None

    # ------------------------------------------------------------------ state (read-only)
    @property
    def state(self) -> State:
        return self.machine.state

    @property
    def reason(self) -> str:
        return self.machine.reason

    @property
    def step_errors(self) -> int:
        return self.machine.step_errors

    @property
    def long_delay(self) -> bool:
        return self.delay.long_delay

    @property
    def dt_s(self) -> float:
        """The control period [s]: the parameter set's ``dt_s``."""
        return self.params.dt_s

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Announce the start (kept for symmetry with :meth:`close`; nothing to spawn); with
        the test-bench switch, a WARNING with the fault reaction bound."""
        if self.config.test_slow_fault_reaction:
            r = self.fault_reaction
            log.warning("TEST BENCH ONLY: --test-slow-fault-reaction: fault reaction time up "
                        "to %.0f ms (limit %.0f ms; %s stale after %.0f ms): never on a "
                        "machine", r.bound_s * 1e3, r.limit_s * 1e3, r.input, r.stale_s * 1e3)
        self._event("start", state=self.state.name)

    def close(self) -> None:
        """Neutral valve command and a final status (CTRL_STATUS, CTRL_HEALTH)."""
        self._send_valve(None)
        self._send_status()
        if self._health_period is not None:
            self._send_health()
        self._event("stop", state=self.state.name, reason=self.reason)

    # ------------------------------------------------------------------ helpers
    def _event(self, kind: str, **fields: object) -> None:
        if self.on_event is not None:
            try:
                self.on_event(kind, dict(fields))
            except Exception:
                log.exception("event sink failed")

    def _set_machine(self, new: Machine, faults: int | None = None) -> None:
        """Take the state machine's new state; ``faults``: the CTRL_STATUS fault bits that
        go with it (the state event carries them)."""
        old = self.machine
        if new.state != old.state:
            if old.state is State.ACTIVE and new.state is State.SAFE:
                self.safe_episodes += 1
            if new.state is State.ACTIVE:  # the sender's schedule learnt again (delay.py)
                self.delay.restart()
            log.info("state %s -> %s: %s", old.state.name, new.state.name, new.reason)
            self._event("state", old=old.state.name, new=new.state.name, reason=new.reason,
                        faults=self.faults if faults is None else faults)
        self.machine = new

    def _check_inputs(self, now: float) -> tuple[int, list[str], bool, Measurement | None]:
        """The input checks of the tick at ``now``: ``(faults, why, neutral, m)``, the fault
        bits (0: every input fresh and valid, the operator enabled), the faults in words,
        whether the operator command is within the neutral band, and the measurement (None
        unless every input is fresh and valid); the tick makes them a
        :class:`~hil.service.state.Checks` when the state machine has to decide."""
        latest, invalid = self.inputs.latest, self.inputs.invalid
        if self.polled is not self._polled_seen:  # the interface poller read something new
            self._take_polled()
        hb = self._bus_faults
        if self.health.addr_lost:
            hb |= frames.FAULT_ADDR_LOST
        if hb != self._health_bits:
            self._health_bits = hb
            self._health_dirty = True
        bits = hb & frames.HEALTH_SAFE_FAULTS  # bus-off, TX stalled, address lost: SAFE
        why: list[str] = [self._bus_reason(bits)] if bits else []
        # (a plain loop: a one-pass check with map over the arrivals had fewer bytecodes
        # and took longer; docs/realtime.md, "Bytecodes per tick")
        get = latest.get
        for name, stale_s in self._stale_checks:
            f = get(name)
            if invalid[name]:
                bits |= frames.fault_bit(name, "invalid")
                why.append(f"{name} out of range or implausible")
            elif f is None or now - f.t_rx > stale_s:
                bits |= frames.fault_bit(name, "stale")
                why.append(f"{name} stale" if f is not None else f"{name} missing")
        m: Measurement | None = None
        neutral = False
        if bits == 0:
            t0 = now if self._t0 is None else self._t0  # (a virtual clock starts at 0.0)
            m = frames.measurement(latest, now - t0)
            neutral = abs(m.omega_input) <= self.config.neutral_band_rad_s
            if not frames.operator_enabled(latest):
                bits |= frames.FAULT_OPERATOR_DISABLED
                why.append("operator disabled")
        return bits, why, neutral, m

    # ------------------------------------------------------------------ the tick
    def tick(self, now: float, drained: bool = False) -> TickRecord:
        """One control period at clock time ``now`` (deadline start). ``drained``: the caller
        has just drained the bus at ``now`` (the real-time loop's check for a late set), so
        the tick does not receive again (one empty receive fewer per tick: docs/realtime.md,
        "Where the time of a tick goes")."""
        wall0 = self._tick_wall0 = time.perf_counter()
        if self._t0 is None:
            self._t0 = now
            # CTRL_HEALTH half a status period after CTRL_STATUS: no tick sends both
            self._next_health = now + 0.5 * self._status_period
        if self._pending_payload is not None:  # a diagnostic write, taken at a tick boundary
            self._apply_payload_estimate()
        if self._param_requests:  # a calibration write, taken whole at a tick boundary
            self._take_params(self._param_requests.popleft())
        inputs = self.inputs
        if not drained:
            inputs.drain(self.bus, now)
        sets, seen = inputs.sets, self._sets_seen
        new_set = sets != seen
        if new_set:
            if seen and sets - seen > 1:  # (the sets before the first tick are not "unused")
                self.stats.sets_unused += sets - seen - 1
            self._sets_seen = sets
            assert inputs.set_arrival is not None
            self.delay.on_set(inputs.set_arrival, inputs.set_counter)
        state_before = self.machine.state
        faults, why, neutral, m = self._check_inputs(now)
        if (state_before is _ACTIVE and not faults and self.tx_hold is None
                and not self.hold_neutral.is_set()):
            # the steady state, as next_state decides it: ACTIVE stays ACTIVE and steps (no
            # reset, no transition; every input fine means a measurement)
            cmd = self._run_controller(False, True, m)
        else:
            checks = _new_checks(now, faults, ", ".join(why), neutral)
            decision = next_state(self.machine, checks, self.config.hold_time_s)
            if self.hold_neutral.is_set():
                decision = self._held(decision)
            if self.tx_hold is not None:
                decision = self._no_address(self.machine, decision, self.tx_hold)
            self._set_machine(decision.machine, faults)
            cmd = (self._run_controller(decision.reset, decision.step, m) if m is not None
                   else None)
        stats = self.stats
        if cmd is not None and not new_set:
            stats.ticks_without_new_set += 1
        machine = self.machine  # this tick's state from here on (read once, not per use)
        state = machine.state
        delay = self.delay
        estimate = math.nan
        if self.config.delay_monitor:
            estimate = delay.on_tick(now, state is _ACTIVE)
            self._schedule_gains()
            self._tell_loop_delay(estimate)
        long_delay = delay.long_delay
        bits = faults | (self._health_bits & _NOT_SAFE_HEALTH)
        if state is not _ACTIVE:
            if state is State.SAFE and machine.fresh_since is not None:
                bits |= frames.FAULT_RECOVERY_PENDING
            if machine.step_errors:
                bits |= frames.FAULT_STEP_ERROR
        if long_delay:
            bits |= frames.FAULT_INPUT_DELAY
        changed = state is not state_before or bits != self.faults
        self.faults = bits
        self._send_valve(cmd)
        if new_set and inputs.set_arrival is not None:  # stamped as VALVE_CMD left
            stats.set_to_send.add(max(self.clock.now() - inputs.set_arrival, 0.0))
        if now >= self._next_status or changed:  # its cycle, and at once on a change
            self._send_status()
            self._next_status = now + self._status_period
        if self._health_period is not None and (now >= self._next_health
                                                or self._health_dirty):
            self._send_health()
            self._next_health = now + self._health_period
        compute = time.perf_counter() - wall0
        sample = inputs.latest.get("SWING_STATE") if m is not None else None
        return TickRecord(stats.ticks, now - self._t0, now, self.machine.state, bits, m, cmd,
                          0.0, compute, estimate, long_delay,
                          sample.t_rx if sample is not None else math.nan)

    @staticmethod
    def _no_address(before: Machine, d: Decision, why: str) -> Decision:
        """No J1939 address to send from (claim pending, lost, Cannot Claim): INIT (the state
        ``before`` this tick) stays INIT, ACTIVE and SAFE become SAFE, with ``why`` (FAULT
        stays)."""
        m = d.machine
        if before.state is State.INIT and m.state is not State.FAULT:
            return Decision(Machine(State.INIT, why, None, m.step_errors))
        if m.state in (State.ACTIVE, State.SAFE):
            return Decision(Machine(State.SAFE, why, None, m.step_errors))
        return d

    @staticmethod
    def _held(d: Decision) -> Decision:
        """A diagnostic routine holds the valve neutral: ACTIVE and SAFE become SAFE with
        :data:`HOLD_NEUTRAL_REASON` (INIT and FAULT stay as they are)."""
        m = d.machine
        if m.state in (State.ACTIVE, State.SAFE):
            return Decision(Machine(State.SAFE, HOLD_NEUTRAL_REASON, None, m.step_errors))
        return d

    @property
    def pending_payload_estimate(self) -> float | None:
        """A written payload estimate [1000 kg] the next tick takes, or None."""
        return self._pending_payload

    def request_payload_estimate(self, m_L_hat_1000kg: float) -> bool:
        """Ask for the parameter set's payload estimate at start ``m_L_hat`` [1000 kg] (any
        thread): taken at the next tick boundary and used from the controller's next reset.
        Refused (False) while ACTIVE, where the running estimate would jump."""
        if self.state is State.ACTIVE:
            return False
        self._pending_payload = float(m_L_hat_1000kg)
        return True

    def _apply_payload_estimate(self) -> None:
        value, self._pending_payload = self._pending_payload, None
        self.params = dataclasses.replace(self.params, m_L_hat=value)
        ctrl = self.controller
        for attr in ("nominal", "params"):  # the law's nominal set and the one it runs on
            p = getattr(ctrl, attr, None)
            if isinstance(p, ControllerParams):
                setattr(ctrl, attr, dataclasses.replace(p, m_L_hat=value))
        self._event("payload_estimate", m_L_hat_1000kg=value)

    def request_params(self, params: ControllerParams, who: str,
                       done: Callable[[bool, str], None] | None = None) -> None:
        """Hand a new parameter set to the loop (any thread): the next tick swaps it in at
        its start, before the controller steps, so a tick runs wholly on the old set or
        wholly on the new one. ``params`` was checked by the caller (the file rules and
        :func:`controller.params.check_consistency`); the controller takes it without a reset
        (its ``set_params``) or refuses it and nothing changes. ``who`` names the writer in
        the ``params`` event and the log; ``done(ok, reason)`` is called on the tick thread
        (it must return at once)."""
        self._param_requests.append(ParamsRequest(params, who, done))

    def _take_params(self, req: ParamsRequest) -> None:
        old = self.params
        try:
            setter = getattr(self.controller, "set_params")  # noqa: B009 - optional method
            setter(req.params)
        except Exception as exc:  # noqa: BLE001 - a refused set never stops the loop
            log.warning("parameters from %s refused: %s", req.who, exc)
            self._event("params_refused", who=req.who, reason=str(exc))
            if req.done is not None:
                req.done(False, str(exc))
            return
        self.params = req.params
        changes = {k: [a, b] for k, (a, b) in changed_fields(old, req.params).items()
                   if k != "source"}
        log.info("parameters changed by %s from tick %d on: %s", req.who, self.stats.ticks,
                 "; ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items()))
        self._event("params", who=req.who, changes=changes, seq=self.stats.ticks)
        if req.done is not None:
            req.done(True, "")

    def _run_controller(self, reset: bool, step: bool, m: Measurement) -> Command | None:
        """What the state machine decided for the controller this tick (``reset``, ``step``:
        its :class:`~hil.service.state.Decision`): the limited command, or None."""
        if reset:
            try:
                self.controller.reset(m)
            except Exception as exc:  # noqa: BLE001 - never crash the loop
                self._step_failed(f"controller reset raised {exc!r}")
                return None
        if not step or self.machine.state is not _ACTIVE:
            return None
        try:
            cmd = self.controller.step(m)
        except Exception as exc:  # noqa: BLE001 - an exception in a step -> SAFE, never a crash
            self._step_failed(f"controller step raised {exc!r}")
            return None
        if not (math.isfinite(cmd.i_a_mA) and math.isfinite(cmd.i_b_mA)):
            self._step_failed("controller step produced a non-finite command")
            return None
        return self.limiter(cmd, m)

    def _step_failed(self, reason: str) -> None:
        log.error("step error %d: %s", self.step_errors + 1, reason)
        self._set_machine(step_failed(self.machine, reason, self.config.max_step_errors))

    def _tell_loop_delay(self, estimate_s: float) -> None:
        """A control law that predicts its states over the loop delay (ARC-N, docs/tuning.md,
        "The delay prediction") is told this tick's estimate [s] for its next command."""
        tell = getattr(self.controller, "set_loop_delay", None)
        if tell is not None and math.isfinite(estimate_s):
            tell(estimate_s)

    def _schedule_gains(self) -> None:
        want = self.config.long_delay_feedback_scale if self.delay.long_delay else 1.0
        ctrl = self.controller
        if getattr(ctrl, "feedback_scale", 1.0) == want:
            return
        setter = getattr(ctrl, "set_feedback_scale", None)
        if setter is None:
            return
        try:
            setter(want)
        except Exception as exc:  # noqa: BLE001 - a controller without the schedule
            self._warn.warning("gains", "cannot switch the controller's gains: %s", exc)
            return
        est = self.delay.estimate_s * 1e3
        if want < 1.0:
            log.warning("loop delay %.1f ms beyond the %.1f ms margin of the nominal gains: "
                        "long-delay gains (k_w, k_p x %g)", est, self.config.delay_margin_ms,
                        want)
        else:
            log.info("loop delay back within the margin (%.1f ms): nominal gains", est)
        self._event("gains", scale=want, loop_delay_ms=est)

    # ------------------------------------------------------------------ output frames
    def _send(self, name: str, values: dict[str, float] | tuple[float, ...],
              retry_until: float = 0.0) -> bool:
        """Encode and send one frame (``values``: a dict, or a tuple in the DBC's signal
        order for :meth:`~hil.can.codec.Sender.encode_args`); True when the interface took
        it. A refused frame never raises out of the tick (counted, logged at most once a
        second per frame); with ``retry_until`` (a ``time.perf_counter()`` reading) a full
        transmit queue is tried again (:meth:`_refused`)."""
        if self.tx_hold is not None:  # no J1939 address (yet): no application frame
            self.held[name] = self.held.get(name, 0) + 1
            return True  # held, not refused: no retry, no stall count
        msg = None
        try:  # (the codec's sender itself: Codec.encode only passes the call on)
            sender = self.codec.sender
            msg = (sender.encode_args if type(values) is tuple else sender.encode)(
                name, values, self.clock.now(), clip=True)  # type: ignore[arg-type]
            self.bus.send(msg)
        except (can.CanError, OSError) as exc:
            if msg is None or not self._refused(name, msg, exc, retry_until):
                return False
        sent = self.sent
        sent[name] = sent.get(name, 0) + 1
        return True

    def _refused(self, name: str, msg: can.Message, exc: Exception,
                 retry_until: float) -> bool:
        """The interface refused ``msg``: count it; a full queue (ENOBUFS) is tried again up
        to ``tx_retries`` times, ``tx_retry_wait_ms`` apart, never past ``retry_until``
        (docs/faults.md, "Bus failures"). True once it went out; a frame that never did
        gives its alive counter back, so receivers see no gap when sending resumes."""
        cfg = self.config
        tries = cfg.tx_retries if retry_until else 0
        wait_s = cfg.tx_retry_wait_ms * 1e-3
        while True:
            kind = tx_error_kind(exc)
            self._count_refused(name, kind, exc)
            if kind != "full" or tries <= 0 or time.perf_counter() + wait_s > retry_until:
                break
            tries -= 1
            if wait_s:
                time.sleep(wait_s)
            try:
                self.bus.send(msg)
                return True
            except (can.CanError, OSError) as again:
                exc = again
        self.codec.sender.retract(name)
        self._tx_refused_kind = kind
        return False

    def _count_refused(self, name: str, kind: str, exc: Exception) -> None:
        self.send_errors += 1
        self._tx_trouble = True
        if kind == "full":
            self.health.tx_full += 1
        elif kind == "down" and not self._link_down_io:
            self._link_down_io = True
            self._update_bus_state("send: the CAN interface is down")
        self._warn.warning(f"send {name}", "send %s failed: %s", name, exc)

    def _send_valve(self, cmd: Command | None) -> None:
        self.last_command = cmd
        if cmd is None:
            self.limiter.neutral()  # the current rate limit ramps up again from 0
        if self._send("VALVE_CMD", self._valve_of(cmd),
                      self._tick_wall0 + self._tx_retry_budget_s):
            if self._tx_trouble:
                self._tx_resumed()
        else:
            self._tx_failed()

    def _tx_failed(self) -> None:
        """A control cycle without a sent VALVE_CMD: flt_tx_queue_full when the queue was
        full, flt_tx_stalled (SAFE) after ``tx_stall_cycles`` of them in a row."""
        self._tx_fail_cycles += 1
        h = self.health
        h.tx_fail_cycles = self._tx_fail_cycles
        h.tx_queue_full = self._tx_refused_kind == "full"
        faults = self._bus_faults & ~frames.FAULT_TX_QUEUE_FULL
        if h.tx_queue_full:
            faults |= frames.FAULT_TX_QUEUE_FULL
        if self._tx_fail_cycles >= self.config.tx_stall_cycles and not h.tx_stalled:
            h.tx_stalled = True
            faults |= frames.FAULT_TX_STALLED
            log.warning("no VALVE_CMD sent for %d control cycles (%s): SAFE",
                        self._tx_fail_cycles, "transmit queue full" if h.tx_queue_full
                        else self._tx_refused_kind)
            self._event("bus", what="tx_stalled", cycles=self._tx_fail_cycles)
        self._bus_faults = faults

    def _tx_resumed(self) -> None:
        """VALVE_CMD went out again after refused sends."""
        self._tx_trouble = False
        h = self.health
        if h.tx_stalled:
            log.info("VALVE_CMD sent again after %d control cycles", self._tx_fail_cycles)
            self._event("bus", what="tx_resumed", cycles=self._tx_fail_cycles)
        self._tx_fail_cycles = h.tx_fail_cycles = 0
        h.tx_stalled = h.tx_queue_full = False
        self._bus_faults &= ~(frames.FAULT_TX_QUEUE_FULL | frames.FAULT_TX_STALLED)
        if self._link_down_io:
            self._link_down_io = False
            self._update_bus_state("send: the CAN interface takes frames again")

    # ------------------------------------------------------------------ bus health
    def _on_error_frame(self, msg: can.Message) -> None:
        """An error frame from the interface (tick thread, inside the drain): counted by
        class; a new CAN state or new error counters update the health."""
        e = self.errors
        before = e.state
        changed = e.feed(msg.arbitration_id & ~CAN_ERR_FLAG, bytes(msg.data or b""))
        h = self.health
        h.error_frames = e.frames
        if changed:
            h.tx_err, h.rx_err = e.tx_err, e.rx_err
            if e.state is not before:
                self._reported_state = e.state
            self._update_bus_state("error frame")

    def _on_bus_error(self, exc: Exception) -> None:
        """A receive raised (tick thread): the interface went down (SocketCAN: ENETDOWN),
        or another failure, logged at most once a second."""
        if tx_error_kind(exc) == "down" and not self._link_down_io:
            self._link_down_io = True
            self._tx_trouble = True  # the next VALVE_CMD that goes out clears it
            self._update_bus_state("receive: the CAN interface is down")
        self._warn.warning("recv", "receive failed: %s", exc)

    def _take_polled(self) -> None:
        """The interface poller's newest reading (another thread wrote the tuple whole)."""
        polled = self._polled_seen = self.polled
        if polled is None:
            return
        state, tx_err, rx_err, _down = polled
        h = self.health
        if tx_err is not None and rx_err is not None:
            h.tx_err, h.rx_err = tx_err, rx_err
        if state is not None:
            self._reported_state = state
        self._update_bus_state("interface state")

    def _update_bus_state(self, why: str) -> None:
        """The bus state from its sources: the interface down (a failed send or receive, the
        poller) is bus-off; otherwise the newest state an error frame or the poller reported."""
        h = self.health
        polled = self.polled
        down = self._link_down_io or (polled is not None and polled[3])
        state = BusState.BUS_OFF if down else self._reported_state
        faults = self._bus_faults & ~(frames.FAULT_BUS_OFF | frames.FAULT_ERROR_PASSIVE)
        if state is BusState.BUS_OFF:
            faults |= frames.FAULT_BUS_OFF
        elif state is BusState.ERROR_PASSIVE:
            faults |= frames.FAULT_ERROR_PASSIVE
        self._bus_faults = faults
        self._health_dirty = True
        old = h.bus_state
        if state is old:
            return
        h.bus_state = state
        if state is BusState.BUS_OFF:
            h.bus_off_episodes += 1
        (log.warning if state > old else log.info)(
            "CAN interface %s -> %s (%s; TEC %d, REC %d)", old.name, state.name, why,
            h.tx_err, h.rx_err)
        self._event("bus", what="state", old=old.name.lower(), new=state.name.lower(),
                    reason=why, tx_err=h.tx_err, rx_err=h.rx_err)

    def _bus_reason(self, bits: int) -> str:
        """The SAFE reason of the health fault bits ``bits`` (bus-off, TX stalled, address
        lost)."""
        why = []
        if bits & frames.FAULT_BUS_OFF:
            why.append("CAN bus-off" if not (self._link_down_io or (
                self.polled is not None and self.polled[3])) else "CAN interface down")
        if bits & frames.FAULT_TX_STALLED:
            why.append(f"no VALVE_CMD sent for {self._tx_fail_cycles} cycles")
        if bits & frames.FAULT_ADDR_LOST:
            why.append("J1939 address lost")
        return ", ".join(why)

    def _send_health(self) -> None:
        """CTRL_HEALTH; its values are built again only when what they read changed (the
        codec then reuses the payload, and the frame of a counter value sent before)."""
        h = self.health
        self._health_dirty = False
        key = (h.bus_state, self._health_bits, h.rx_err, h.tx_err, h.error_frames, h.tx_full,
               h.rej_source, h.j1939_address)
        if key != self._health_key:
            self._health_key = key
            values = frames.health_values(int(h.bus_state), *key[1:])
            self._health_values = tuple(values[n] for n in self._health_order)
        self._send("CTRL_HEALTH", self._health_values)

    def _send_status(self) -> None:
        self._send("CTRL_STATUS", self._status_values(
            int(self.state), self.faults, self.stats.overruns, self.codec.reject_totals(),
            self.cmd_clipped, test_slow_fault_reaction=self.config.test_slow_fault_reaction))

    @property
    def cmd_clipped(self) -> int:
        """VALVE_CMD frames sent with a value clipped to its DBC range (CTRL_STATUS
        ``cmd_clipped``, telemetry, the status queryable)."""
        return self.codec.sender.clipped_frames.get("VALVE_CMD", 0)

    # ------------------------------------------------------------------ run loops
    def _finish_tick(self, rec: TickRecord, lateness: float) -> None:
        rec.lateness_s = lateness
        self.stats.record(lateness, rec.compute_s)
        if self.on_tick is not None:
            try:
                self.on_tick(rec)
            except Exception:
                log.exception("tick sink failed")

    def run_realtime(self, duration_s: float | None = None) -> None:
        """Tick at absolute deadlines ``t0 + phase + k*dt`` until stopped (or ``duration_s``).

        The grid is phase-locked to the sensor schedule (:class:`~hil.rt.phaselock.PhaseLock`:
        a jump to the lock point when the schedule is first seen, then after each tick the
        phase moves by a bounded fraction of the error between the deadline and
        ``sync_offset_s`` after the newest sensor set's arrival), so the controller uses each
        sample ~0.5 ms after it was
        sent instead of up to a whole period later (loop delay eats the e_p loop's margin:
        see docs/tuning.md). While locked, a tick whose set has not arrived by its deadline
        waits for it up to ``sync_wait_s`` (blocking on the bus, so it runs the moment the set
        completes): on a jittery transport a set 1 ms late would otherwise be used a whole
        period later, which alone doubles the loop's delay. It locks only while the sets
        arrive one period (+- 20 %) apart; without sensor frames, or with a slow or irregular
        sender, the grid runs free and never waits. ``lateness`` is the wake-up's lateness
        after its deadline; the wait is reported apart (``stats.waited``).
        """
        sleep_until = getattr(self.clock, "sleep_until")  # noqa: B009 - needs a real-time clock
        self.realtime = realtime_setup(self.config)
        try:
            self.ready.set()
            self._tick_realtime(duration_s, sleep_until)
        finally:
            self.realtime.restore()  # the process's threads as they were (module realtime)

    def _tick_realtime(self, duration_s: float | None,
                       sleep_until: Callable[[float, threading.Event], object]) -> None:
        """The loop of :meth:`run_realtime` (after the real-time set-up)."""
        clock = self.clock
        cfg, dt, st, inputs = self.config, self.dt_s, self.stats, self.inputs
        t0 = clock.now()
        lock = self.lock = PhaseLock(dt, cfg.sync_offset_s, cfg.sync_gain, cfg.sync_max_step_s,
                                     enabled=cfg.sync_enabled)
        k = 0
        spin_s = getattr(clock, "spin_s", None)  # a wall clock: receive while waiting
        while not self.stop_event.is_set():
            deadline = t0 + lock.phase + k * dt
            if duration_s is not None and deadline - t0 > duration_s:
                break
            if spin_s is not None:  # decode what arrives now, not after the deadline
                inputs.receive_until(self.bus, deadline - spin_s, self.stop_event)
            sleep_until(deadline, self.stop_event)
            if self.stop_event.is_set():
                break
            start = clock.now()
            lateness = start - deadline
            if lateness > dt:  # this thread stalled (the host, the machine): a sender on
                self.delay.restart_after(deadline)  # it may have moved its grid (delay.py)
            drained = False
            if lock.locked and cfg.sync_wait_s > 0.0:
                inputs.drain(self.bus, start)
                drained = True  # the tick at start need not receive again
                if inputs.sets == self._sets_seen:  # the set is late: wait for it, briefly
                    st.late_sets += 1
                    caught = inputs.wait_for_set(self.bus, deadline + cfg.sync_wait_s - start)
                    st.late_sets_caught += caught
                    now = clock.now()
                    st.waited.add(now - start)
                    start, drained = now, False  # what came after the set: the tick drains
            rec = self.tick(start, drained)
            self._finish_tick(rec, lateness)
            k += 1
            end = clock.now()
            lock.after_tick(deadline, inputs.set_arrival, end)
            late_periods = int((end - t0 - lock.phase) / dt) - k
            if lateness > dt or late_periods > 0:
                st.overruns += 1
            if late_periods > 0:  # skip the deadlines already missed; count them
                st.missed_deadlines += late_periods
                k += late_periods

    def run_lockstep(self, idle_timeout_s: float | None = None,
                     duration_s: float | None = None) -> None:
        """One tick per complete new sensor set; virtual time advances by dt per tick.
        Stops after ``duration_s`` [s] of wall time (None: until stopped), sensor frames or
        not, and after ``idle_timeout_s`` [s] of wall time without sensor frames."""
        clock = self.clock
        advance = getattr(clock, "advance")  # noqa: B009 - needs a virtual clock
        self.ready.set()
        idle_since = started = time.monotonic()
        while not self.stop_event.is_set():
            if duration_s is not None and time.monotonic() - started >= duration_s:
                log.info("lockstep: %.1f s of wall time (--duration), stopping", duration_s)
                break
            if not self.inputs.wait_for_set(self.bus, timeout_s=0.05):
                if idle_timeout_s is not None and time.monotonic() - idle_since > idle_timeout_s:
                    log.info("lockstep: no sensor frames for %.1f s, stopping", idle_timeout_s)
                    break
                continue
            idle_since = time.monotonic()
            rec = self.tick(clock.now())
            self._finish_tick(rec, 0.0)
            advance(self.dt_s)


def latest_frames(service: ControllerService) -> dict[str, Frame]:
    """A copy of the newest valid input frames (for tools and tests)."""
    return dict(service.inputs.latest)
