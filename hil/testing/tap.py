"""What a rig's bus carried, kept in memory: :class:`BusTap` (a python-can wrapper around the
plant's node of a lockstep run, stamping frames on the run's virtual clock) and
:class:`BusMonitor` (a listen-only member of a real-time run's bus on its own thread).
Frames are ``(t [s], arbitration id, extended, data, "rx" | "tx")``; the rig decodes them
(CTRL_STATUS) and writes them as the test's CAN log (hil/testing/report.py)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can

#: a real-time monitor's receive timeout: how soon it sees that it was closed [s]
MONITOR_POLL_S = 0.05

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


class BusMonitor:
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

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
