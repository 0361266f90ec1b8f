"""The diagnostics beside the control loop: one :class:`DiagSidecar` per service (a sidecar
of :class:`~hil.app.assembly.ServiceSetup`, docs/spec/diagnostics.md).

It feeds the fault memory from the service's ticks (:class:`~hil.diag.feed.FaultFeed`: the
tick thread only compares and hands over) and, when a J1939 node runs, serves DM1/DM2/DM3/
DM11 on it (:class:`~hil.diag.dm.DiagnosticMessages`). The memory is shared: UDS reads the
same one (``sidecar.memory``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hil.diag.dm import DiagnosticMessages, Node
from hil.diag.feed import FaultFeed, FeedSettings
from hil.diag.memory import FaultMemory
from hil.service.service import ControllerService
from hil.service.ticklog import fanout

__all__ = ["DiagSidecar", "diag_sidecar"]


class DiagSidecar:
    """The fault feed (and the DMs on a J1939 node) of ``service``; made before the service
    runs, it adds its tick sink to the service's. The node: ``node``, or ``node_of(service)``
    asked at :meth:`start` (so a J1939 sidecar made after this one is found too)."""

    def __init__(self, service: ControllerService, memory: FaultMemory,
                 node: Node | None = None, settings: FeedSettings | None = None,
                 node_of: Callable[[ControllerService], Node | None] | None = None) -> None:
        self.service = service
        self.memory = memory
        self._node_of = node_of
        self.dm = DiagnosticMessages(node, memory) if node is not None else None
        self.feed = FaultFeed(service, memory, settings=settings, dm=self.dm)
        service.on_tick = fanout(service.on_tick, self.feed.on_tick)

    def start(self) -> None:
        if self.dm is None and self._node_of is not None:
            node = self._node_of(self.service)
            if node is not None:
                self.dm = self.feed.dm = DiagnosticMessages(node, self.memory)
        self.feed.start()

    def close(self) -> None:
        self.feed.close()


def diag_sidecar(memory: FaultMemory | Path | None,
                 node_of: Callable[[ControllerService], Node | None] | None = None
                 ) -> Callable[[ControllerService], DiagSidecar]:
    """A sidecar factory: the fault memory (a :class:`FaultMemory`, shared with UDS, or
    its file, or None: in memory only) fed from the service; ``node_of(service)``: the
    J1939 node the DMs go on (asked when the sidecars start, so the J1939 sidecar may be
    made before or after this one; None: no DMs)."""

    def make(service: ControllerService) -> DiagSidecar:
        mem = memory if isinstance(memory, FaultMemory) else FaultMemory(memory)
        return DiagSidecar(service, mem, node_of=node_of)

    return make
