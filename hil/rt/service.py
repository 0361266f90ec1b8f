"""The 200 Hz controller service: CAN inputs -> one controller step -> VALVE_CMD, with the
fault policy of ARCHITECTURE.md.

Time-triggered against absolute deadlines (real time) or one step per received sensor set
(lockstep, virtual time); both run the same :meth:`ControllerService.tick`. Frames are received
by a python-can ``Notifier`` into an :class:`InputStore` (latest *valid* frame per input, stamped
with the injected clock). States::

    INIT --all inputs fresh & valid--> ACTIVE --input stale/invalid, step error--> SAFE
    SAFE --inputs fresh for hold_time_s and operator neutral--> ACTIVE
    any --max_step_errors step errors--> FAULT (latched until restart)

Outside ACTIVE the valve command is neutral (both currents 0, enable 0). Rejected frames (CRC,
counter) are dropped and counted; an input becomes *stale* when its newest valid frame is older
than ``stale_cycles`` of its cycle time; an out-of-range frame makes that input *invalid* at once.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import can

from controller.types import Command, Measurement, SwingController
from hil.can import frames
from hil.can.codec import Codec, Frame
from hil.rt.clock import Clock

log = logging.getLogger("hil.rt.service")


class State(IntEnum):
    """CTRL_STATUS state (the DBC's value table)."""

    INIT = 0
    ACTIVE = 1
    SAFE = 2
    FAULT = 3


@dataclass(frozen=True)
class ServiceConfig:
    """Fault-policy and timing settings (``hil/configs/service.toml``)."""

    stale_cycles: float = 3.0  #: an input older than this many of its cycles is stale
    hold_time_s: float = 0.5  #: inputs fresh this long before SAFE -> ACTIVE [s]
    neutral_band_rad_s: float = 0.005  #: |omega_input| below this counts as neutral [rad/s]
    max_step_errors: int = 3  #: step exceptions/non-finite results before latched FAULT
    sync_enabled: bool = True  #: phase-lock the tick grid to the sensor schedule
    sync_offset_s: float = 0.0005  #: tick this long after the sensor set arrives [s]
    sync_gain: float = 0.2  #: fraction of the phase error corrected per tick
    sync_max_step_s: float = 0.0005  #: largest phase correction per tick [s]
    realtime_priority: int = 0  #: SCHED_FIFO priority when permitted (0: off)
    cpu: int = -1  #: pin the control thread to this CPU when permitted (-1: off)

    def __post_init__(self) -> None:
        # the same rules as the settings file (hil/config.py), so no caller can build a
        # config whose NaN or inf silently disables a check
        from hil.rt.config import KEYS, ConfigError

        for section, keys in KEYS.items():
            for key, rule in keys.items():
                value = getattr(self, rule.field)
                if not rule.accepts(value):
                    raise ConfigError(f"ServiceConfig.{rule.field} ([{section}] {key}) must "
                                      f"be {rule.describe()}, got {value!r}")


@dataclass
class TickStats:
    """Tick timing [s] and counters of the service, kept for status and telemetry."""

    ticks: int = 0
    overruns: int = 0
    missed_deadlines: int = 0
    last_lateness_s: float = 0.0
    last_compute_s: float = 0.0
    max_lateness_s: float = 0.0
    max_compute_s: float = 0.0
    lateness_s: list[float] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)

    def record(self, lateness: float, compute: float, keep: bool) -> None:
        self.ticks += 1
        self.last_lateness_s, self.last_compute_s = lateness, compute
        self.max_lateness_s = max(self.max_lateness_s, lateness)
        self.max_compute_s = max(self.max_compute_s, compute)
        if keep:
            self.lateness_s.append(lateness)
            self.compute_s.append(compute)


class InputStore(can.Listener):
    """Latest valid frame of each input, decoded on the receive thread (thread-safe)."""

    def __init__(self, codec: Codec, clock: Clock, inputs: tuple[str, ...]) -> None:
        self.codec = codec
        self.clock = clock
        self.inputs = inputs
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: dict[str, Frame] = {}
        self._invalid: dict[str, bool] = dict.fromkeys(inputs, False)
        self._fresh: set[str] = set()
        self._set_names: set[str] = set()
        #: clock time when the newest complete sensor set (SENSOR_SET) had arrived [s]
        self.set_arrival: float | None = None

    def on_message_received(self, msg: can.Message) -> None:
        frame, name, reason = self.codec.decode_with_reason(msg, self.clock.now())
        with self._cond:
            if frame is None:
                if reason == "out_of_range" and name in self._invalid:
                    self._invalid[name] = True  # an implausible reading: invalid at once
                return
            if frame.name in self._invalid:
                self._latest[frame.name] = frame
                self._invalid[frame.name] = False
                self._fresh.add(frame.name)
                if frame.name in frames.SENSOR_SET:
                    self._set_names.add(frame.name)
                    if len(self._set_names) == len(frames.SENSOR_SET):
                        self.set_arrival = frame.t_rx
                        self._set_names.clear()
                self._cond.notify_all()

    def on_error(self, exc: Exception) -> None:  # pragma: no cover - bus backend errors
        log.error("CAN receive error: %s", exc)

    def snapshot(self) -> tuple[dict[str, Frame], dict[str, bool]]:
        with self._lock:
            return dict(self._latest), dict(self._invalid)

    def wait_for(self, names: tuple[str, ...], timeout: float) -> bool:
        """Wait until each of ``names`` has a new valid frame since the last call (lockstep)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: all(n in self._fresh for n in names), timeout)
            if ok:
                self._fresh.difference_update(names)
            return ok


@dataclass
class TickRecord:
    """What one tick saw and did (for telemetry and the demo's timeseries)."""

    seq: int
    t: float  #: service time since start [s]
    t_mono: float  #: clock reading at tick start [s]
    state: State
    faults: int
    measurement: Measurement | None
    command: Command | None
    lateness_s: float
    compute_s: float


class ControllerService:
    """Orchestrates inputs, the controller, the state machine and the output frames."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        controller: SwingController,
        dt_s: float,
        clock: Clock,
        config: ServiceConfig | None = None,
        on_tick: Callable[[TickRecord], None] | None = None,
        on_event: Callable[[str, dict], None] | None = None,
        keep_timing: bool = True,
    ) -> None:
        self.bus = bus
        self.codec = codec
        self.controller = controller
        self.dt_s = dt_s
        self.clock = clock
        self.config = config or ServiceConfig()
        self.on_tick = on_tick
        self.on_event = on_event
        self.keep_timing = keep_timing
        self.inputs = InputStore(codec, clock, frames.INPUTS)
        self.state = State.INIT
        self.faults = 0
        self.reason = "starting"
        self.stats = TickStats()
        self.step_errors = 0
        self.sent: dict[str, int] = {}
        self._fresh_since: float | None = None
        self._t0: float | None = None
        self._next_status = 0.0
        self._status_period = codec.cycle_time_s("CTRL_STATUS")
        self._stale_after = {
            n: self.config.stale_cycles * codec.cycle_time_s(n) for n in frames.INPUTS
        }
        self._notifier: can.Notifier | None = None
        self.stop_event = threading.Event()
        #: set once a run loop finished its start-up (affinity, scheduler, gc) and ticks
        self.ready = threading.Event()
        self.last_command: Command | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._notifier = can.Notifier(self.bus, [self.inputs], timeout=0.05)
        self._event("start", state=self.state.name)

    def close(self) -> None:
        """Neutral valve command and a final status, then stop receiving."""
        self._send_valve(None)
        self._send_status()
        self._event("stop", state=self.state.name, reason=self.reason)
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    # ------------------------------------------------------------------ state machine
    def _event(self, kind: str, **fields: object) -> None:
        if self.on_event is not None:
            try:
                self.on_event(kind, dict(fields))
            except Exception:
                log.exception("event sink failed")

    def _set_state(self, new: State, reason: str) -> None:
        if new != self.state or reason != self.reason:
            if new != self.state:
                log.info("state %s -> %s: %s", self.state.name, new.name, reason)
                self._event("state", old=self.state.name, new=new.name, reason=reason,
                            faults=self.faults)
            self.state, self.reason = new, reason

    def _check_inputs(self, now: float) -> tuple[int, dict[str, Frame], list[str]]:
        latest, invalid = self.inputs.snapshot()
        bits = 0
        why: list[str] = []
        for name in frames.INPUTS:
            f = latest.get(name)
            if invalid[name]:
                bits |= frames.fault_bit(name, "invalid")
                why.append(f"{name} out of range")
            elif f is None or now - f.t_rx > self._stale_after[name]:
                bits |= frames.fault_bit(name, "stale")
                why.append(f"{name} stale" if f is not None else f"{name} missing")
        return bits, latest, why

    def tick(self, now: float) -> TickRecord:
        """One control period at clock time ``now`` (deadline start)."""
        wall0 = time.perf_counter()
        if self._t0 is None:
            self._t0 = now
        t = now - self._t0
        state_before = self.state
        bits, latest, why = self._check_inputs(now)
        m: Measurement | None = None
        if bits == 0:
            m = frames.measurement(latest, t)
            if not frames.operator_enabled(latest):
                bits |= frames.FAULT_OPERATOR_DISABLED
                why.append("operator disabled")
        cmd: Command | None = None
        if self.state != State.FAULT:
            if bits:
                self._fresh_since = None
                reason = ", ".join(why)
                if self.state == State.INIT:
                    self.reason = f"waiting for inputs: {reason}"
                else:
                    self._set_state(State.SAFE, reason)
            else:
                assert m is not None
                if self.state == State.INIT:
                    self._activate(m, "all inputs fresh")
                elif self.state == State.SAFE:
                    if self._fresh_since is None:
                        self._fresh_since = now
                        self.reason = "recovering: waiting for hold time and operator neutral"
                    held = now - self._fresh_since >= self.config.hold_time_s
                    neutral = abs(m.omega_input) <= self.config.neutral_band_rad_s
                    if held and neutral:
                        self._activate(m, "inputs fresh for hold time and operator neutral")
                if self.state == State.ACTIVE:
                    cmd = self._step(m)
        if self.state == State.SAFE and self._fresh_since is not None:
            bits |= frames.FAULT_RECOVERY_PENDING
        if self.step_errors and self.state != State.ACTIVE:
            bits |= frames.FAULT_STEP_ERROR
        changed = self.state != state_before or bits != self.faults
        self.faults = bits
        self._send_valve(cmd)
        if now >= self._next_status or changed:  # its cycle, and at once on a change
            self._send_status()
            self._next_status = now + self._status_period
        compute = time.perf_counter() - wall0
        rec = TickRecord(self.stats.ticks, t, now, self.state, bits, m, cmd, 0.0, compute)
        return rec

    def _activate(self, m: Measurement, reason: str) -> None:
        try:
            self.controller.reset(m)
        except Exception as exc:  # noqa: BLE001 - never crash the loop
            self._step_failed(f"controller reset raised {exc!r}")
            return
        self._fresh_since = None
        self._set_state(State.ACTIVE, reason)

    def _step_failed(self, reason: str) -> None:
        self.step_errors += 1
        log.error("step error %d: %s", self.step_errors, reason)
        if self.step_errors >= self.config.max_step_errors:
            self._set_state(State.FAULT, f"{reason} ({self.step_errors} step errors)")
        else:
            self._set_state(State.SAFE, reason)
        self._fresh_since = None

    def _step(self, m: Measurement) -> Command | None:
        try:
            cmd = self.controller.step(m)
        except Exception as exc:  # noqa: BLE001 - an exception in a step -> SAFE, never a crash
            self._step_failed(f"controller step raised {exc!r}")
            return None
        if not (math.isfinite(cmd.i_a_mA) and math.isfinite(cmd.i_b_mA)):
            self._step_failed("controller step produced a non-finite command")
            return None
        return cmd

    # ------------------------------------------------------------------ output frames
    def _send(self, name: str, values: dict[str, float]) -> None:
        try:
            msg = self.codec.encode(name, values, timestamp=self.clock.now(), clip=True)
            self.bus.send(msg)
            self.sent[name] = self.sent.get(name, 0) + 1
        except (can.CanError, OSError) as exc:
            log.warning("send %s failed: %s", name, exc)

    def _send_valve(self, cmd: Command | None) -> None:
        self.last_command = cmd
        self._send("VALVE_CMD", frames.valve_values(cmd))

    def _send_status(self) -> None:
        self._send("CTRL_STATUS", frames.status_values(
            int(self.state), self.faults, self.stats.overruns, self.codec.reject_totals()))

    # ------------------------------------------------------------------ run loops
    def _finish_tick(self, rec: TickRecord, lateness: float) -> None:
        rec.lateness_s = lateness
        self.stats.record(lateness, rec.compute_s, self.keep_timing)
        if self.on_tick is not None:
            try:
                self.on_tick(rec)
            except Exception:
                log.exception("tick sink failed")

    def run_realtime(self, duration_s: float | None = None) -> None:
        """Tick at absolute deadlines ``t0 + phase + k*dt`` until stopped (or ``duration_s``).

        The grid is phase-locked to the sensor schedule: after each tick the phase moves by a
        bounded fraction of the error between the deadline and ``sync_offset_s`` after the
        newest sensor set's arrival, so the controller uses each sample ~0.5 ms after it was
        sent instead of up to a whole period later (loop delay eats the e_p loop's margin:
        see docs/tuning.md). It locks only while the sets arrive one period (+- 20 %) apart;
        without sensor frames, or with a slow or irregular sender, the grid runs free.
        """
        clock = self.clock
        sleep_until = getattr(clock, "sleep_until")  # noqa: B009 - needs a real-time clock
        _realtime_setup(self.config)
        self.ready.set()
        cfg, dt = self.config, self.dt_s
        t0 = clock.now()
        phase = 0.0
        last_arrival: float | None = None
        k = 0
        while not self.stop_event.is_set():
            deadline = t0 + phase + k * dt
            if duration_s is not None and deadline - t0 > duration_s:
                break
            sleep_until(deadline, self.stop_event)
            if self.stop_event.is_set():
                break
            start = clock.now()
            lateness = start - deadline
            rec = self.tick(start)
            self._finish_tick(rec, lateness)
            k += 1
            arrival = self.inputs.set_arrival
            if cfg.sync_enabled and arrival is not None and arrival != last_arrival:
                # lock only to a regular schedule at our period (sets arriving dt +- 20 % apart);
                # a slow or irregular sender leaves the grid free-running at exactly dt
                regular = last_arrival is not None and abs(arrival - last_arrival - dt) <= 0.2 * dt
                last_arrival = arrival
                if regular:
                    err = deadline - arrival - cfg.sync_offset_s
                    err = (err + 0.5 * dt) % dt - 0.5 * dt  # wrapped into [-dt/2, dt/2)
                    step = max(-cfg.sync_max_step_s, min(cfg.sync_max_step_s, cfg.sync_gain * err))
                    phase -= step
            late_periods = int((clock.now() - t0 - phase) / dt) - k
            if lateness > dt or late_periods > 0:
                self.stats.overruns += 1
            if late_periods > 0:  # skip the deadlines already missed; count them
                self.stats.missed_deadlines += late_periods
                k += late_periods

    def run_lockstep(self, idle_timeout_s: float | None = None) -> None:
        """One tick per complete new sensor set; virtual time advances by dt per tick."""
        clock = self.clock
        advance = getattr(clock, "advance")  # noqa: B009 - needs a virtual clock
        self.ready.set()
        idle_since = time.monotonic()
        while not self.stop_event.is_set():
            if not self.inputs.wait_for(frames.SENSOR_SET, timeout=0.05):
                if idle_timeout_s is not None and time.monotonic() - idle_since > idle_timeout_s:
                    log.info("lockstep: no sensor frames for %.1f s, stopping", idle_timeout_s)
                    break
                continue
            idle_since = time.monotonic()
            rec = self.tick(clock.now())
            self._finish_tick(rec, 0.0)
            advance(self.dt_s)


def _realtime_setup(config: ServiceConfig) -> None:
    """Optional SCHED_FIFO and CPU pinning when permitted; freeze the start-up heap for gc."""
    if config.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {config.cpu})
            log.info("pinned to CPU %d", config.cpu)
        except OSError as exc:
            log.warning("CPU pinning not permitted: %s", exc)
    if config.realtime_priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.realtime_priority))
            log.info("SCHED_FIFO priority %d", config.realtime_priority)
        except (OSError, PermissionError) as exc:
            log.warning("SCHED_FIFO not permitted: %s", exc)
    gc.collect()
    gc.freeze()
