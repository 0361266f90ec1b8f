"""The XCP slave beside the controller service (a sidecar of hil/app/assembly.py).

On the tick thread it does two O(1) things, nothing more:

* the drain hands each command frame (master -> slave id) to :meth:`XcpSidecar._on_frame`,
  which appends its bytes to a bounded queue and sets an event (frames beyond the queue are
  dropped and counted);
* after each tick, while a DAQ list runs, :meth:`XcpSidecar._on_tick` appends the tick's
  record to a bounded queue of samples (a full queue drops the oldest, counted in
  :attr:`XcpSidecar.samples_dropped`).

Everything else runs on the sidecar's own thread: the command processor
(:class:`~hil.xcp.slave.XcpSlave`), packing and sending the DTOs, the session timeout (no
command for ``session_timeout_s``, or ``daq_session_timeout_s`` while DAQ runs: DAQ
stopped, resources locked), and the hand-off of an
accepted calibration write to the loop (:meth:`ControllerService.request_params`, swapped
in at the next tick's start). A slow or vanished master never blocks the tick: the tick only
appends, and the sender never waits for the master.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from controller.params import ControllerParams
from hil.can.routes import destination_of, pgn_of, source_of
from hil.service.service import ControllerService, TickRecord
from hil.xcp import protocol as P  # noqa: N812 - the standard's constants, short
from hil.xcp.a2l import A2L_NAME, a2l_sha256, a2l_text
from hil.xcp.config import XcpConfig
from hil.xcp.memory import CalPage, cal_objects, meas_objects, sample_values
from hil.xcp.seedkey import KeyFile, load_key_file
from hil.xcp.slave import SlaveInfo, XcpSlave

__all__ = ["XcpSidecar", "xcp_sidecar"]

log = logging.getLogger("hil.xcp")

_RX_QUEUE = 256  #: command frames queued for the sidecar at most
_WAIT_S = 0.02  #: [s] the thread's wait for work (the session timeout's resolution)
_US = 1e6  #: [us/s]


def slave_parts(params: ControllerParams, live: frozenset[str], cfg: XcpConfig,
                controller: str) -> tuple[CalPage, CalPage, str]:
    """The working and reference pages of ``params`` and the A2L text of that map."""
    cal = cal_objects(live)
    working, reference = CalPage(params, cal), CalPage(params, cal)
    return working, reference, a2l_text(cfg, cal, meas_objects(), working, controller)


class XcpSidecar:
    """The XCP on CAN slave of one controller service (docs/calibration.md)."""

    def __init__(self, service: ControllerService, cfg: XcpConfig,
                 controller: str = "arc") -> None:
        self.service = service
        self.cfg = cfg
        key: KeyFile | None = load_key_file(cfg.key_file) if cfg.key_file else None
        live = frozenset(getattr(service.controller, "live_fields", frozenset()))
        self.working, self.reference, self.a2l = slave_parts(service.params, live, cfg,
                                                             controller)
        sha = a2l_sha256(self.a2l)
        info = SlaveInfo(A2L_NAME, f"{A2L_NAME} {controller} {service.params.name} "
                         f"a2l-sha256:{sha}",
                         event_cycle_ms=round(service.dt_s * 1e3))
        self._latest: TickRecord | None = None
        self.slave = XcpSlave(info, self.working, self.reference, meas_objects(),
                              self._clock_us, self._apply, key, cfg.max_daq_lists,
                              cfg.max_odt_entries, latest=self._latest_values,
                              slave_block_mode=cfg.slave_block_mode)
        self.master = source_of(cfg.master_id)
        self._rx: collections.deque[bytes] = collections.deque(maxlen=_RX_QUEUE)
        self._samples: collections.deque[TickRecord] = collections.deque(
            maxlen=cfg.queue_samples)
        self._results: collections.deque[tuple[bool, str]] = collections.deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._daq_on = False
        self.rx_dropped = 0  #: command frames dropped (the queue was full)
        self.samples_dropped = 0  #: tick samples dropped before they were sent
        self.dtos_sent = 0
        self.send_errors = 0
        self.timeouts = 0  #: sessions closed by the session timeout
        self._last_rx = time.monotonic()
        if key is None:
            log.warning("XCP: no key file ([xcp] key_file): calibration and DAQ are open to "
                        "any tool on the bus")
        service.routes.add(pgn_of(cfg.master_id), self._on_frame,
                           destinations=(destination_of(cfg.master_id),))
        previous = service.on_tick

        def on_tick(rec: TickRecord) -> None:
            self._on_tick(rec)
            if previous is not None:
                previous(rec)

        service.on_tick = on_tick

    # ------------------------------------------------------------------ the tick thread
    def _on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id & 0x1FFF_FFFF != self.cfg.master_id:
            return  # the PGN and destination, but another source: not our master
        if len(self._rx) == _RX_QUEUE:
            self.rx_dropped += 1
        self._rx.append(bytes(msg.data))
        self._wake.set()

    def _on_tick(self, rec: TickRecord) -> None:
        self._latest = rec
        if self._daq_on:
            if len(self._samples) == self._samples.maxlen:
                self.samples_dropped += 1
            self._samples.append(rec)
            self._wake.set()

    # ------------------------------------------------------------------ the sidecar thread
    def _clock_us(self) -> int:
        return round(self.service.clock.now() * _US)

    def _latest_values(self) -> tuple[float, ...] | None:
        rec = self._latest
        return sample_values(rec) if rec is not None else None

    def _apply(self, params: ControllerParams) -> None:
        self.service.request_params(params, f"XCP master 0x{self.master:02X}",
                                    lambda ok, why: self._results.append((ok, why)))

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="xcp-slave", daemon=True)
        self._thread.start()
        log.info("XCP: slave up (CMD 0x%08X, RES 0x%08X, slave block mode %s; %s)",
                 self.cfg.master_id, self.cfg.slave_id,
                 "on" if self.cfg.slave_block_mode else "off", self.slave.info.id_text)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.service.routes.remove(pgn_of(self.cfg.master_id))
        bus_dropped = getattr(self.service.bus, "dropped", None)  # swinghil: full receivers
        log.info("XCP: %d parameter changes, %d DTOs sent, %d samples dropped in the queue, "
                 "%d command frames dropped, %d send errors, %d session timeouts%s",
                 self.slave.writes, self.dtos_sent, self.samples_dropped, self.rx_dropped,
                 self.send_errors, self.timeouts,
                 f"; the bus dropped {bus_dropped} frames to receivers whose queue was full"
                 if bus_dropped is not None else "")

    def _send(self, payload: bytes) -> None:
        try:
            self.service.bus.send(can.Message(arbitration_id=self.cfg.slave_id,
                                              is_extended_id=True, data=payload))
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("XCP: send failed (%d so far): %s", self.send_errors, exc)

    def _run(self) -> None:
        slave = self.slave
        while not self._stop.is_set():
            self._wake.wait(_WAIT_S)
            self._wake.clear()
            while self._rx:
                cto = self._rx.popleft()
                self._last_rx = time.monotonic()
                try:
                    answers = slave.command(cto)
                except Exception:  # a bad packet never ends the slave
                    log.exception("XCP: command %s failed", cto.hex())
                    answers = [bytes([P.PID_ERR, P.Err.GENERIC])]
                for a in answers:
                    self._send(a)
                if slave.last_refusal:
                    log.warning("XCP: write refused: %s", slave.last_refusal)
                    slave.last_refusal = ""
            while self._results:
                ok, why = self._results.popleft()
                if not ok:  # the loop refused the set: the page shows what runs
                    log.warning("XCP: the controller refused the new parameters: %s", why)
                    self.working.commit(self.service.params)
            limit = (self.cfg.daq_session_timeout_s if self._daq_on
                     else self.cfg.session_timeout_s)
            if slave.connected and time.monotonic() - self._last_rx > limit:
                self.timeouts += 1
                log.warning("XCP: no command for %.1f s: session closed (DAQ stopped, "
                            "resources locked)", limit)
                slave.close_session()
            self._daq_on = slave.connected and any(d.running for d in slave.daq)
            if not self._daq_on:
                self._samples.clear()
            while self._samples:
                rec = self._samples.popleft()
                try:
                    dtos = slave.dtos(round(rec.t_mono * _US), sample_values(rec))
                except (OverflowError, ValueError) as exc:
                    log.warning("XCP: a sample could not be packed: %s", exc)
                    continue
                for d in dtos:
                    self._send(d)
                self.dtos_sent += len(dtos)


def xcp_sidecar(cfg: XcpConfig, controller: str = "arc"
                ) -> Callable[[ControllerService], XcpSidecar]:
    """A :data:`~hil.app.assembly.SidecarFactory` of the XCP slave with settings ``cfg``."""

    def make(service: ControllerService) -> XcpSidecar:
        return XcpSidecar(service, cfg, controller)

    return make


def write_a2l(path: Path, params: ControllerParams, live: frozenset[str], cfg: XcpConfig,
              controller: str) -> str:
    """Write the A2L of the slave a service with ``params`` would run; its sha256."""
    _w, _r, text = slave_parts(params, live, cfg, controller)
    path.write_text(text, encoding="latin-1")
    return a2l_sha256(text)
