"""The service's inputs: every received frame drained and decoded on the tick thread, the
latest *valid* frame of each input kept with its arrival time.

An input whose newest frame was rejected as out of range, or that is implausible for the
machine (:class:`Plausibility`), is *invalid* until a good frame arrives; a rejected repeat
(e.g. the genuine sender's next frame after a spoofed one took its counter) changes nothing.

No receive thread: each tick starts by reading whatever the bus has queued
(``bus.recv(timeout=0)`` until empty), so nothing competes with the tick for the GIL and the
tick sees every frame that arrived before it. In real time the tick thread also decodes the
frames that arrive while it waits for its deadline (:meth:`InputStore.receive_until`), so
the tick that follows a sensor set has little left to decode before it sends its command.
Arrival times come from the frames' own receive timestamps where the interface gives them
(SocketCAN: the kernel's; python-can's virtual bus: the send time), mapped from wall to the
service's clock; otherwise, and on a virtual (lockstep) clock, the drain time. A frame whose
timestamp is off by more than :data:`hil.rt.clock.MAX_TIMESTAMP_SKEW_S` (another clock) gets the
drain time too.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import can

from hil.can import frames
from hil.can.bus import recv_until
from hil.can.codec import ERROR_FRAME, Frame, Receiver
from hil.can.routes import Routes
from hil.rt.clock import wall_to_clock


@dataclass(frozen=True)
class Plausibility:
    """Physical limits of the inputs, tighter than the DBC's ranges (which are wide so that
    sensor faults are *seen*): a frame that passes CRC, counter and range but carries a value
    this machine cannot have (a foreign node on the bus, a broken sensor) makes its input
    invalid at once, like an out-of-range frame. Units: rad/s, bar, rad."""

    omega_max_rad_s: float = 2.0  #: |omega| above this is implausible (max ~1 rad/s)
    p_min_bar: float = -10.0  #: absolute pressures below this are implausible
    p_max_bar: float = 400.0  #: ... and above this (relief 250 bar, supply 255 bar)
    q_max_rad: float = 6.28  #: |q_i| above this is implausible

    def check(self, name: str, v: dict[str, float]) -> bool:
        """True when the frame's values are plausible."""
        if name == "SWING_STATE":
            return abs(v["omega"]) <= self.omega_max_rad_s
        if name == "MOTOR_PRESSURES":
            lo, hi = self.p_min_bar, self.p_max_bar
            return lo <= v["p1"] <= hi and lo <= v["p2"] <= hi and lo <= v["Ps"] <= hi
        if name == "LINK_ANGLES":
            m = self.q_max_rad
            return abs(v["q1"]) <= m and abs(v["q2"]) <= m and abs(v["q3"]) <= m
        return True


class InputStore:
    """Latest valid frame per input, with the newest complete sensor set's arrival."""

    def __init__(self, receiver: Receiver, clock_now: Callable[[], float],
                 inputs: tuple[str, ...] = frames.INPUTS, wall_timestamps: bool = True,
                 plausibility: Plausibility | None = None,
                 routes: Routes | None = None) -> None:
        self.receiver = receiver
        #: protocol frames (J1939, UDS, XCP) handed to their threads before decoding
        self.routes = routes if routes is not None else Routes()
        self.plausibility = plausibility or Plausibility()
        self.implausible = 0  #: frames that passed the codec but not the plausibility check
        self.now = clock_now
        self.inputs = inputs
        self.wall_timestamps = wall_timestamps  #: map msg.timestamp (time.time) to the clock
        self.latest: dict[str, Frame] = {}
        self.invalid: dict[str, bool] = dict.fromkeys(inputs, False)
        self._set_names: set[str] = set()
        self._fresh: set[str] = set()
        #: clock time when the newest complete sensor set (SENSOR_SET) arrived [s]
        self.set_arrival: float | None = None
        self.set_counter = 0  #: SWING_STATE alive counter of that set
        self.sets = 0  #: complete sensor sets received
        self.frames = 0  #: frames drained
        #: error frames (bus error reports) go here (tick thread; hil.can.canstate)
        self.on_error_frame: Callable[[can.Message], None] | None = None
        #: a receive that raised (SocketCAN: ENETDOWN once the interface went down) goes here;
        #: the drain ends there and the tick goes on (the bus state is the service's business)
        self.on_bus_error: Callable[[Exception], None] | None = None

    def _arrival(self, msg: can.Message, now: float) -> float:
        """The frame's arrival on the service's clock: its wall timestamp mapped to it
        (:func:`~hil.rt.clock.wall_to_clock`); ``now`` where the frame has no usable
        timestamp, and on a virtual clock."""
        if not self.wall_timestamps:
            return now
        t = wall_to_clock(msg.timestamp, self.now)
        return now if t is None else t

    def feed(self, msg: can.Message, now: float) -> bool:
        """Decode one received frame; True if it completed a new sensor set."""
        self.frames += 1
        if self.routes.dispatch(msg):
            return False
        t_rx = self._arrival(msg, now)
        frame, name, reason = self.receiver.decode_with_reason(msg, t_rx)
        if frame is None:
            if reason == "out_of_range" and name in self.invalid:
                self.invalid[name] = True  # an implausible reading: invalid at once
            elif reason == ERROR_FRAME and self.on_error_frame is not None:
                self.on_error_frame(msg)
            return False
        fname = frame.name
        if fname not in self.invalid:
            return False
        if not self.plausibility.check(fname, frame.values):
            self.invalid[fname] = True  # implausible: invalid at once, and not kept
            self.implausible += 1
            return False
        self.latest[fname] = frame
        self.invalid[fname] = False
        self._fresh.add(fname)
        if fname in frames.SENSOR_SET:
            self._set_names.add(fname)
            if len(self._set_names) == len(frames.SENSOR_SET):
                self.set_arrival = frame.t_rx
                self.set_counter = self.latest["SWING_STATE"].counter
                self.sets += 1
                self._set_names.clear()
                return True
        return False

    def drain(self, bus: can.BusABC, now: float, limit: int = 1000) -> int:
        """Read and decode every queued frame (at most ``limit``); return the number of new
        complete sensor sets."""
        sets = 0
        try:
            for _ in range(limit):
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                sets += self.feed(msg, now)
        except (can.CanError, OSError) as exc:  # the interface failed: never out of the tick
            self._bus_error(exc)
        return sets

    def _bus_error(self, exc: Exception) -> None:
        if self.on_bus_error is not None:
            self.on_bus_error(exc)

    def receive_until(self, bus: can.BusABC, until: float,
                      stop: threading.Event | None = None, limit: int = 1000) -> int:
        """Real time, while the tick thread waits for its deadline: decode each frame as it
        arrives until clock time ``until`` [s] (at most ``limit`` frames; returns early when
        ``stop`` is set); return the number of new complete sensor sets. What arrives
        later is drained by the tick itself."""
        sets = 0
        now = self.now
        try:
            for _ in range(limit):
                remaining = until - now()
                if remaining <= 0.0 or (stop is not None and stop.is_set()):
                    break
                msg = bus.recv(timeout=remaining)
                if msg is None:
                    break
                sets += self.feed(msg, now())
        except (can.CanError, OSError) as exc:  # the interface failed: the tick still runs
            self._bus_error(exc)
        return sets

    def wait_for_set(self, bus: can.BusABC, timeout_s: float) -> bool:
        """Lockstep: block until a complete new sensor set has arrived (True) or
        ``timeout_s`` of wall time passed (False)."""
        try:
            return recv_until(bus, lambda msg: self.feed(msg, self.now()), timeout_s)
        except (can.CanError, OSError) as exc:
            self._bus_error(exc)
            return False

    def take_fresh(self, names: tuple[str, ...]) -> bool:
        """True (and forget them) when each of ``names`` got a new valid frame since the
        last call."""
        if all(n in self._fresh for n in names):
            self._fresh.difference_update(names)
            return True
        return False
