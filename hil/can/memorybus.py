"""An in-memory CAN bus for the single-threaded co-simulation (hil/harness/cosim.py).

python-can's ``virtual`` interface deep-copies every frame for every receiver and passes it
through a locked ``queue.Queue``: right for threads sharing a bus, and a third of the
co-simulation's time (profiled: 1.3 s of 7.8 s for a 20 s run in deepcopy alone). Here the
sender hands the very :class:`can.Message` object to the other buses of the channel (the
codec and the fault injector build a new message per frame and never touch it again), in a
``collections.deque`` (append and popleft are atomic). No filters: the receivers drop
foreign identifiers themselves (hil.can.bus, FILTERING_INTERFACES).
"""

from __future__ import annotations

import collections
import time
from typing import Any, ClassVar

import can


class MemoryBus(can.BusABC):
    """One node on in-memory channel ``channel``; frames sent reach every other node."""

    _channels: ClassVar[dict[str, list[MemoryBus]]] = {}

    def __init__(self, channel: str, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"memory channel {channel}"
        self._queue: collections.deque[can.Message] = collections.deque()
        self._channel = channel
        self._peers = self._channels.setdefault(channel, [])
        self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.timestamp == 0.0:
            msg.timestamp = time.time()
        for peer in self._peers:
            if peer is not self:
                peer._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The oldest frame, or None at once when there is none (never blocks: one thread
        runs every node of a co-simulation, nobody else could send meanwhile)."""
        q = self._queue
        return q.popleft() if q else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    def shutdown(self) -> None:
        if self in self._peers:
            self._peers.remove(self)
        if not self._peers:
            self._channels.pop(self._channel, None)
        super().shutdown()
