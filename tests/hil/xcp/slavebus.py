"""pyxcp (the master, an implementation no one here wrote) against the XCP slave in this
process: a python-can bus whose sends go to :class:`hil.xcp.slave.XcpSlave` and whose
receives are its answers and DTOs. pyxcp takes a user-supplied bus
(``Master(..., transport_layer_interface=bus)``), its documented way to use any driver."""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path

import can

from controller.params import ControllerParams, load_controller_params
from controller.retune import ARC_LIVE_FIELDS
from hil.xcp.config import XcpConfig
from hil.xcp.memory import meas_objects
from hil.xcp.seedkey import KeyFile
from hil.xcp.sidecar import slave_parts
from hil.xcp.slave import SlaveInfo, XcpSlave

KEY = KeyFile(Path("test-key.toml"), bytes(range(32)))
CFG = XcpConfig()
_EXT = 0x8000_0000  #: pyxcp's flag of a 29-bit identifier


class SlaveBus(can.BusABC):
    """One XCP slave behind a python-can bus (answers at once, in the sender's thread)."""

    def __init__(self, slave: XcpSlave, cfg: XcpConfig = CFG, **kw: object) -> None:
        super().__init__(channel="xcp-slave", **kw)
        self.slave, self.cfg = slave, cfg
        self.q: collections.deque[can.Message] = collections.deque()
        self.ready = threading.Event()
        self._filters = None
        self.ctos: list[bytes] = []

    def _put(self, payload: bytes) -> None:
        self.q.append(can.Message(arbitration_id=self.cfg.slave_id, is_extended_id=True,
                                  data=payload, timestamp=time.time()))
        self.ready.set()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.cfg.master_id:
            self.ctos.append(bytes(msg.data))
            for a in self.slave.command(bytes(msg.data)):
                self._put(a)

    def sample(self, t_us: int, values: tuple[float, ...]) -> int:
        """One tick sample through the slave's DAQ lists; the DTOs queued."""
        dtos = self.slave.dtos(t_us, values)
        for d in dtos:
            self._put(d)
        return len(dtos)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.q:
            self.ready.wait(min(timeout if timeout is not None else 0.01, 0.01))
            self.ready.clear()
        return (self.q.popleft() if self.q else None), False

    def set_filters(self, filters=None) -> None:
        self._filters = filters

    @property
    def filters(self):
        return self._filters

    @property
    def state(self) -> can.BusState:
        return can.BusState.ACTIVE


def make_slave(params: ControllerParams | None = None, key: KeyFile | None = KEY,
               applied: list | None = None, block: bool = True) -> XcpSlave:
    p = params or load_controller_params()
    working, reference, _a2l = slave_parts(p, ARC_LIVE_FIELDS, CFG, "arc")
    sink = applied if applied is not None else []
    clock = {"t": 0}
    slave = XcpSlave(SlaveInfo("swing-hil", "swing-hil arc arc-n a2l-sha256:test"), working,
                     reference, meas_objects(), lambda: clock["t"], sink.append, key,
                     CFG.max_daq_lists, CFG.max_odt_entries, slave_block_mode=block)
    slave.test_clock = clock  # type: ignore[attr-defined]
    return slave


def pyxcp_master(bus: SlaveBus, policy=None):
    """A pyxcp Master on ``bus`` (XCP on CAN, our ids, the test key, errors raised)."""
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master

    app = create_application_from_config({"Transport": {"CAN": {
        "interface": "custom", "channel": "xcp-slave",
        "can_id_master": _EXT | bus.cfg.master_id, "can_id_slave": _EXT | bus.cfg.slave_id}}},
        log_level=logging.WARNING)
    app.transport.layer = "CAN"
    app.transport.timeout = 1.0
    app.general.disable_error_handling = True
    app.general.seed_n_key_function = lambda resource, seed: KEY.key(resource, seed)
    return Master("can", config=app, policy=policy, transport_layer_interface=bus)
