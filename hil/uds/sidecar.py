"""The UDS server beside the control loop: a :class:`~hil.app.assembly.Sidecar` with its own
thread (docs/spec/uds.md).

Made with the service (:func:`uds_sidecar` gives the factory for ``ServiceSetup.sidecars``):
on SocketCAN with the kernel's ISO-TP module it opens ``CAN_ISOTP`` sockets on the channel
and adds no route; elsewhere its :class:`~hil.uds.transport.RoutedTransport` adds the two
diagnostic PGNs to the service's routes. The thread takes one request at a time, answers it
and sends the response with ``service.bus.send`` (or the kernel socket); nothing of it runs on
the tick thread but the routes' O(1) enqueue.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from pathlib import Path

from hil import version
from hil.service.config import UdsConfig
from hil.service.service import ControllerService
from hil.uds.dids import Identity, params_sha256
from hil.uds.security import KeyFile, SecurityAccess, load_key_file
from hil.uds.server import FaultMemoryView, UdsServer
from hil.uds.transport import (
    KernelTransport,
    RoutedTransport,
    Transport,
    kernel_isotp_available,
)

__all__ = ["UdsSidecar", "uds_sidecar"]

log = logging.getLogger("hil.uds")

_POLL_S = 0.05  #: the thread's longest wait for a request (S3 checked this often) [s]


class UdsSidecar:
    """The server's thread over one transport (module doc)."""

    def __init__(self, server: UdsServer, transport: Transport,
                 on_reset: Callable[[], None] | None = None,
                 address_of: Callable[[], int | None] | None = None,
                 address: int = 0x21) -> None:
        """``address_of``: the controller's current address (a J1939 node's claimed one;
        None while it has none: the last one stays)."""
        self.server = server
        self.transport = transport
        self.on_reset = on_reset
        self.address_of = address_of
        self.address = address
        server.transport_counters = self._transport_counters
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="uds", daemon=True)
        self.errors = 0
        self.busy_dropped = 0  #: requests that completed while another was served (dropped)

    @property
    def counters(self) -> dict[str, int]:
        """Requests, responses, drops and malformed frames by kind (status, tests)."""
        c = dict(vars(self.server.counters))
        c.update(self._transport_counters())
        return c

    def _follow_address(self) -> None:
        if self.address_of is None:
            return
        new = self.address_of()
        if new is not None and new != self.address:
            log.info("UDS: the controller's address is now 0x%02X (was 0x%02X)", new,
                     self.address)
            self.transport.rebind(new)
            self.address = new

    def _transport_counters(self) -> dict[str, int]:
        c = dict(self.transport.counters)
        c["queue_dropped"] = getattr(self.transport, "dropped", 0)
        c["frames_rate_dropped"] = getattr(self.transport, "rate_dropped", 0)
        c["busy_dropped"] = self.busy_dropped
        return c

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.transport.close()

    def _run(self) -> None:
        server, tp = self.server, self.transport
        while not self._stop.is_set():
            try:
                self._follow_address()
                got = tp.recv(_POLL_S)
                server.poll()
                if got is None:
                    continue
                request, functional = got
                response = server.handle(request, functional, pending=tp.send)
                # one request at a time: those that came while it was served are not answered
                # (dropped before the response leaves: what comes after it is the next one)
                self.busy_dropped += tp.discard_pending()
                if response is not None:
                    tp.send(response)
                if server.reset_requested:
                    server.reset_requested = False
                    log.warning("UDS: ECUReset hardReset: restarting the service")
                    if self.on_reset is not None:
                        self.on_reset()
            except Exception:
                self.errors += 1
                log.exception("UDS server failed on a request")


def uds_sidecar(cfg: UdsConfig, *, machine_id: str, dbc_sha256: str,
                interface: str = "", channel: str = "",
                memory: FaultMemoryView | None = None, dtc_numbers: Iterable[int] = (),
                on_reset: Callable[[], None] | None = None,
                address_of: Callable[[ControllerService], Callable[[], int | None] | None]
                | None = None,
                made: list[UdsSidecar] | None = None
                ) -> Callable[[ControllerService], UdsSidecar]:
    """The factory of ``ServiceSetup.sidecars``. ``cfg.key_file`` is read here (a bad file:
    :class:`~hil.uds.security.KeyFileError`, one line, before anything opens);
    ``address_of(service)``: where the controller's current address comes from (a J1939
    node's claim, made by a sidecar before this one; None: ``cfg.address`` always); ``made``
    collects the sidecar when it is made (for status and tests)."""
    key_file: KeyFile | None = load_key_file(Path(cfg.key_file)) if cfg.key_file else None
    dtcs = tuple(dtc_numbers)

    def make(service: ControllerService) -> UdsSidecar:
        identity = Identity(version(), machine_id, dbc_sha256, service.params.name,
                            params_sha256(service.params))
        security = SecurityAccess(key_file, cfg.security_attempts_max, cfg.security_delay_s)
        server = UdsServer(service, identity, cfg, security, memory, dtcs)
        current = address_of(service) if address_of is not None else None
        transport: Transport
        if interface == "socketcan" and kernel_isotp_available():
            transport = KernelTransport(channel, address=cfg.address,
                                        tester_address=cfg.tester_address,
                                        functional_address=cfg.functional_address,
                                        stmin_ms=cfg.stmin_ms, block_size=cfg.block_size)
            log.info("UDS on %s through the kernel's ISO-TP sockets", channel)
        else:
            transport = RoutedTransport(service.routes, service.bus.send,
                                        address=cfg.address,
                                        tester_address=cfg.tester_address,
                                        functional_address=cfg.functional_address,
                                        stmin_ms=cfg.stmin_ms, block_size=cfg.block_size,
                                        queue_frames=cfg.queue_frames, n_bs_ms=cfg.n_bs_ms,
                                        n_cr_ms=cfg.n_cr_ms,
                                        any_destination=current is not None,
                                        max_frames_per_s=cfg.max_frames_per_s)
        sidecar = UdsSidecar(server, transport, on_reset, current, cfg.address)
        if made is not None:
            made.append(sidecar)
        return sidecar

    return make
