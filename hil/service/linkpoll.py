"""A sidecar that reads the CAN interface's own state every ``[bus] state_poll_ms`` and hands
it to the service (hil/can/linkstate.py: rtnetlink or sysfs on SocketCAN, python-can's
``bus.state`` where the interface has it).

The poller thread only writes :attr:`ControllerService.polled`, one tuple
``(state, tx_err, rx_err, down)`` assigned whole, and only when it changed; the tick reads it
at its next start (one identity comparison) and takes it into the bus state, CTRL_HEALTH and
the fault policy. The interface's ``restart-ms`` (the kernel's automatic restart after
bus-off, the recovery the fault policy relies on) is logged once at the start; 0 means the
kernel never restarts the controller, and a bus-off then lasts until someone does.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import can

from hil.can.linkstate import LinkState, python_can_state, read_link
from hil.service.service import ControllerService

log = logging.getLogger("hil.service.linkpoll")

_JOIN_S = 1.0


def _innermost(bus: object) -> object:
    """The python-can bus under wrappers (the CAN log's LoggingBus keeps it as ``bus``)."""
    seen = 0
    while not isinstance(bus, can.BusABC) and hasattr(bus, "bus") and seen < 4:
        bus = bus.bus  # type: ignore[attr-defined]
        seen += 1
    return bus


class LinkPoller:
    """The interface poller of one service (a :class:`hil.app.assembly.Sidecar`)."""

    def __init__(self, service: ControllerService, channel: str | None,
                 read: Callable[[str], LinkState | None] = read_link) -> None:
        """``channel``: the SocketCAN interface to read (None: none, python-can's state
        only)."""
        self.service = service
        self.channel = channel
        self.read = read
        self.period_s = service.config.state_poll_ms * 1e-3
        self.bus = _innermost(service.bus)
        self.polls = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._restart_logged = False

    def poll_once(self) -> tuple | None:
        """Read the interface once and hand a changed reading to the service."""
        self.polls += 1
        link = self.read(self.channel) if self.channel else None
        state = python_can_state(self.bus) if isinstance(self.bus, can.BusABC) else None
        if link is not None and link.state is not None:
            state = link.state
        if link is not None and not self._restart_logged and link.restart_ms is not None:
            self._restart_logged = True
            (log.warning if link.restart_ms == 0 else log.info)(
                "CAN interface %s: restart-ms %d%s", self.channel, link.restart_ms,
                " (no automatic restart after bus-off: set it, e.g. ip link set "
                f"{self.channel} type can restart-ms 100)" if link.restart_ms == 0 else "")
        reading = (state, link.tx_err if link else None, link.rx_err if link else None,
                   bool(link is not None and link.down))
        if reading != self.service.polled:
            self.service.polled = reading  # one store: the tick takes it at its next start
        return reading

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.poll_once()
            except Exception:  # the poller never takes the service down
                log.exception("reading the CAN interface's state failed")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="can-link-poll", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(_JOIN_S)


def link_poller(interface: str, channel: str) -> Callable[[ControllerService], LinkPoller]:
    """The sidecar factory for ``ServiceSetup.sidecars``: on SocketCAN it reads ``channel``;
    on other interfaces python-can's state only (where the interface has one)."""
    def make(service: ControllerService) -> LinkPoller:
        return LinkPoller(service, channel if interface == "socketcan" else None)
    return make
