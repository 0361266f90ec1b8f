"""What a rig's bus carried, kept in memory: :class:`BusTap` (a python-can wrapper around the
plant's node of a lockstep run, stamping frames on the run's virtual clock) and
:class:`BusMonitor` (a listen-only member of a real-time run's bus on its own thread).
Frames are ``(t [s], arbitration id, extended, data, "rx" | "tx")``; the rig decodes them
(CTRL_STATUS) and writes them as the test's CAN log (hil/testing/report.py)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import can

#: a real-time monitor's receive timeout: how soon it sees that it was closed [s]
MONITOR_POLL_S = 0.05
#: how often the raw frame sender reads the plant's clock off the bus [s] (its frames' period
#: is 5 ms: a frame goes out within about one)
SENDER_POLL_S = 0.002
#: plant times closer than this are the same instant [s] (sums of periods)
SEND_EPS_S = 1e-9

Frame = tuple[float, int, bool, bytes, str]


class BusTap(can.BusABC):
    """Wraps ``bus`` (shut down with it); every frame sent or received is kept, stamped by
    :attr:`clock` (set it to the run's clock before the first frame), up to ``max_frames``
    (then :attr:`not_kept` counts the rest)."""

    def __init__(self, bus: can.BusABC, max_frames: int, **kwargs: Any) -> None:
        self.bus = bus
        self.clock: Callable[[], float] = time.monotonic
        self.frames: list[Frame] = []
        self.max_frames = max_frames
        self.not_kept = 0
        self.channel_info = f"tap on {getattr(bus, 'channel_info', bus)}"
        super().__init__(channel=getattr(bus, "channel", None), **kwargs)

    def _keep(self, msg: can.Message, direction: str) -> None:
        if len(self.frames) < self.max_frames:
            self.frames.append((self.clock(), msg.arbitration_id, msg.is_extended_id,
                                bytes(msg.data), direction))
        else:
            self.not_kept += 1

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self._keep(msg, "tx")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self._keep(msg, "rx")
        return msg, False

    def fileno(self) -> int:
        return self.bus.fileno()

    def shutdown(self) -> None:
        try:
            self.bus.shutdown()
        finally:
            super().shutdown()


class _BusThread:
    """A member of the rig's bus with a thread of its own (the subclass opens both);
    :meth:`close` stops the thread and shuts the member."""

    _bus: can.BusABC | None
    _stop: threading.Event
    _thread: threading.Thread | None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None


class BusMonitor(_BusThread):
    """A member of ``interface``/``channel`` that only listens, on its own thread, from
    :meth:`start` to :meth:`close`; frames stamped with ``time.monotonic()`` [s] (the clock
    the real-time run's processes share)."""

    def __init__(self, interface: str, channel: str, max_frames: int) -> None:
        self.interface, self.channel = interface, channel
        self.frames: list[Frame] = []
        self.max_frames = max_frames
        self.not_kept = 0
        self.error: str | None = None
        self._bus: can.BusABC | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        from hil.can.bus import open_bus

        self._bus = open_bus(self.interface, self.channel)
        self._thread = threading.Thread(target=self._run, name="rig-bus-monitor", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        try:
            while not self._stop.is_set():
                msg = bus.recv(MONITOR_POLL_S)
                if msg is None:
                    continue
                if len(self.frames) < self.max_frames:
                    self.frames.append((time.monotonic(), msg.arbitration_id,
                                        msg.is_extended_id, bytes(msg.data), "rx"))
                else:
                    self.not_kept += 1
        except Exception as exc:  # noqa: BLE001 - the run goes on; the rig reports it
            self.error = f"the rig's bus monitor stopped: {exc}"


class RawSender(_BusThread):
    """Raw frames onto a real-time run's bus on the plant's timeline, from a member of its
    own on its own thread. The plant's clock is read off the bus: the plant sends each of
    ``plant_periods``' messages (id -> its cycle time [s]) once per cycle from its time 0,
    so after the n-th frame of one its time is (n - 1) cycles (the largest over the
    messages: a fault that drops one leaves the others); a frame due at ``at`` [s] goes out
    once that clock reaches it (within a cycle and the thread's wake-up; the monitor's
    stamp, mapped through the truth rows, says when it went out on the plant's clock).
    ``frames``: ``(at [s], arbitration id, data, extended)``."""

    def __init__(self, interface: str, channel: str, frames: list[tuple[float, int, bytes, bool]],
                 monitor: BusMonitor, plant_periods: dict[int, float]) -> None:
        self.interface, self.channel = interface, channel
        self.due = sorted(frames)
        self.monitor = monitor
        self.plant_periods = plant_periods
        self.sent: list[tuple[float, int]] = []  #: (monotonic [s], id) of each frame sent
        self.error: str | None = None
        self._bus: can.BusABC | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seen = 0
        self._counts = dict.fromkeys(plant_periods, 0)

    def start(self) -> None:
        from hil.can.bus import open_bus

        self._bus = open_bus(self.interface, self.channel)
        self._thread = threading.Thread(target=self._run, name="rig-raw-frames", daemon=True)
        self._thread.start()

    def plant_time(self) -> float:
        """The plant's time as its frames on the bus tell it so far [s] (-inf: none yet)."""
        frames = self.monitor.frames
        counts = self._counts
        for f in frames[self._seen:]:
            if f[1] in counts:
                counts[f[1]] += 1
        self._seen = len(frames)
        return max(((n - 1) * self.plant_periods[i] for i, n in counts.items() if n),
                   default=-math.inf)

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        try:
            for at, fid, data, ext in self.due:
                while self.plant_time() < at - SEND_EPS_S:
                    if self._stop.wait(SENDER_POLL_S):
                        return
                bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=ext))
                self.sent.append((time.monotonic(), fid))
        except Exception as exc:  # noqa: BLE001 - the run goes on; the rig reports it
            self.error = f"the rig's raw frame sender stopped: {exc}"
