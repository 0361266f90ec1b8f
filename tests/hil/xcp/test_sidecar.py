"""The XCP sidecar on a running controller service (in this process, python-can's virtual
bus): pyxcp sets up a DAQ list and every tick arrives as one DTO set, 5 ms apart on the tick's
clock, none dropped; a calibration write is taken at a tick boundary; random and malformed
command packets, out-of-sequence DAQ set-up among them, never move the service out of ACTIVE
and the slave still answers afterwards; a vanished master's session times out."""

from __future__ import annotations

import itertools
import logging
import random
import struct
import time

import can
import pytest

pytest.importorskip("pyxcp")


from pyxcp.config import create_application_from_config
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.master import Master

from controller.factory import make_controller
from hil.can.bus import open_bus
from hil.service.service import State
from hil.xcp.config import XcpConfig
from hil.xcp.memory import dto_layout, meas_objects
from hil.xcp.protocol import Cmd
from hil.xcp.sidecar import XcpSidecar
from tests.hil.service.test_service import PARAMS, Rig

CFG = XcpConfig(session_timeout_s=0.5)
MEAS = {m.name: m for m in meas_objects()}
_EXT = 0x8000_0000


class _Collect(DaqOnlinePolicy):
    def __init__(self, lists: list) -> None:
        super().__init__(lists, logger=logging.getLogger("pyxcp.daq_stim"))
        self.pid_off = False
        self.rows: list[tuple[int, int, list]] = []

    def initialize(self) -> None:
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list
                    ) -> None:
        self.rows.append((daq_list, timestamp1, list(payload)))


def _rig(cfg: XcpConfig = CFG) -> tuple[Rig, XcpSidecar]:
    rig = Rig()
    rig.svc.controller = make_controller("arc", PARAMS)
    side = XcpSidecar(rig.svc, cfg)
    # what build_service does for a sidecar: its routes pass the input bus's filters (this
    # virtual bus has none: hil.can.bus filters only where the kernel or swinghil does)
    if rig.bus_svc.filters:
        rig.bus_svc.set_filters([*rig.bus_svc.filters, *rig.svc.routes.filters()])
    side.start()
    return rig, side


def _master(channel: str, policy=None) -> tuple[Master, can.BusABC]:
    bus = open_bus("virtual", channel)
    app = create_application_from_config({"Transport": {"CAN": {
        "interface": "custom", "channel": channel,
        "can_id_master": _EXT | CFG.master_id, "can_id_slave": _EXT | CFG.slave_id}}},
        log_level=logging.WARNING)
    app.transport.layer = "CAN"
    app.transport.timeout = 5.0
    app.general.disable_error_handling = True
    return Master("can", config=app, policy=policy, transport_layer_interface=bus), bus


class Ticker:
    """Ticks the rig on a thread (every ~2 ms of wall time) while the master talks: the
    service hands command frames to the sidecar only from a tick's drain."""

    def __init__(self, rig: Rig) -> None:
        import threading

        self.rig, self.stop = rig, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.rig.tick()
            time.sleep(0.002)

    def __enter__(self) -> Ticker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()


def _drain(side: XcpSidecar, within_s: float = 10.0) -> None:
    deadline = time.monotonic() + within_s
    while side._samples and time.monotonic() < deadline:
        time.sleep(0.002)


def test_every_tick_is_one_dto_set_5_ms_apart_none_dropped() -> None:
    rig, side = _rig()
    lists = [DaqList(name="loop", event_num=0, stim=False, enable_timestamps=True,
                     measurements=[(n, MEAS[n].address, 0, "F32")
                                   for n in ("omega", "omega_d", "e_w")])]
    policy = _Collect(lists)
    recs: list[list[float]] = []  # what each tick sent, as FLOAT32, in tick order
    sidecar_tap = rig.svc.on_tick

    def tap(rec) -> None:
        d = rec.command.diag if rec.command is not None else None
        if d is not None:
            recs.append([struct.unpack("<f", struct.pack("<f", v))[0]
                         for v in (rec.measurement.omega, d.omega_d, d.e_w)])
        sidecar_tap(rec)

    rig.svc.on_tick = tap
    x, bus = _master(_channel(rig), policy)
    try:
        with x:
            policy.xcp_master = x
            with Ticker(rig):
                x.connect()
                policy.setup()
                policy.start()
            rows0 = len(policy.rows)  # the DTO sets of the ticks while it was set up
            n = 2000  # 10 s of loop time
            for k in range(n):
                rig.tick()
                assert rig.svc.state is State.ACTIVE
                if k % 50 == 0:
                    _drain(side)
            deadline = time.monotonic() + 30.0
            while len(policy.rows) < rows0 + n and time.monotonic() < deadline:
                time.sleep(0.01)
            with Ticker(rig):
                policy.stop()
                x.disconnect()
    finally:
        side.close()
        rig.close()
        bus.shutdown()
    assert side.samples_dropped == 0 and side.send_errors == 0
    # the DTO frames per sample the bus-load budget counts (hil dbc busload --xcp-daq) are
    # the ones pyxcp's own packing of this list made the slave send
    per_sample = len(dto_layout([MEAS[n] for n in ("omega", "omega_d", "e_w")]))
    assert side.dtos_sent == per_sample * len(policy.rows)
    rows = policy.rows[rows0:rows0 + n]
    assert len(rows) == n
    stamps = [ts for _l, ts, _p in rows]
    assert {b - a for a, b in itertools.pairwise(stamps)} == {5_000_000}  # [ns]
    # pyxcp's timestamps count from the first DTO; the values are the ticks' own, in order
    j = recs.index(rows[0][2])
    assert [p for _l, _t, p in rows] == recs[j:j + n]


def _channel(rig: Rig) -> str:
    """The rig's virtual channel (python-can's VirtualBus keeps it as ``channel_id``)."""
    return rig.bus_svc.channel_id


def _cto(bus: can.BusABC, *data: int) -> None:
    bus.send(can.Message(arbitration_id=CFG.master_id, is_extended_id=True, data=bytes(data)))


def _answers(bus: can.BusABC, within_s: float = 2.0) -> list[bytes]:
    out, deadline = [], time.monotonic() + within_s
    while time.monotonic() < deadline:
        m = bus.recv(0.05)
        if m is not None and m.arbitration_id == CFG.slave_id:
            out.append(bytes(m.data))
        elif m is None and out:
            break
    return out


def test_a_write_is_taken_at_a_tick_boundary() -> None:
    rig, side = _rig()
    tool = open_bus("virtual", _channel(rig))
    try:
        rig.tick()
        kw = next(o for o in side.working.objects if o.field == "k_w")
        raw = struct.pack("<d", 90.0)
        for cto in ((Cmd.CONNECT, 0), (Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", kw.address)),
                    (Cmd.DOWNLOAD, 6, *raw[:6]), (Cmd.DOWNLOAD, 2, *raw[6:])):
            _cto(tool, *cto)
        rig.tick()  # its drain hands the four packets to the sidecar
        answers = _answers(tool)
        assert [a[0] for a in answers] == [0xFF] * 4 and answers[1:] == [b"\xff"] * 3
        assert rig.svc.params.k_w == PARAMS.k_w  # handed over, not yet taken
        rig.tick()
        assert rig.svc.params.k_w == 90.0 and rig.svc.controller.nominal.k_w == 90.0
    finally:
        side.close()
        rig.close()
        tool.shutdown()


def test_random_and_malformed_commands_never_move_the_loop_out_of_active() -> None:
    rig, side = _rig()
    tool = open_bus("virtual", _channel(rig))
    rng = random.Random(29)
    codes = [int(c) for c in Cmd] + [0x00, 0x10, 0xC0, 0xF1, 0xF2]
    try:
        for k in range(600):
            rig.tick()
            if k > 0:
                assert rig.svc.state is State.ACTIVE, rig.svc.reason
            for _ in range(rng.randint(0, 3)):
                n = rng.randint(0, 8)
                data = [rng.choice(codes)] + [rng.randint(0, 255) for _ in range(n - 1)]
                _cto(tool, *data[:n] if n else [])
            if k % 40 == 0:  # DAQ set-up in a wrong order, a list started half-written
                for cto in ((Cmd.CONNECT, 0), (Cmd.ALLOC_ODT, 0, 0, 0, 1),
                            (Cmd.FREE_DAQ,), (Cmd.ALLOC_DAQ, 0, 1, 0),
                            (Cmd.ALLOC_ODT, 0, 0, 0, 2), (Cmd.ALLOC_DAQ, 0, 1, 0),
                            (Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 1, 3),
                            (Cmd.START_STOP_DAQ_LIST, 1, 0, 0),
                            (Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 0, 0, 1, 0),
                            (Cmd.START_STOP_DAQ_LIST, 1, 0, 0),
                            (Cmd.START_STOP_SYNCH, 1)):
                    _cto(tool, *cto)
            time.sleep(0.0005)
        rig.tick()
        time.sleep(0.3)
        while tool.recv(0.0) is not None:
            pass
        _cto(tool, Cmd.CONNECT, 0)
        _cto(tool, Cmd.GET_STATUS)
        rig.tick()
        answers = _answers(tool)
        assert answers[0][0] == 0xFF and answers[-1][0] == 0xFF and len(answers[-1]) == 6
        assert rig.svc.state is State.ACTIVE and rig.svc.params is not None
    finally:
        side.close()
        rig.close()
        tool.shutdown()


def test_a_vanished_master_s_session_times_out() -> None:
    rig, side = _rig()
    tool = open_bus("virtual", _channel(rig))
    try:
        _cto(tool, Cmd.CONNECT, 0)
        rig.tick()
        assert _answers(tool)[0][0] == 0xFF and side.slave.connected
        deadline = time.monotonic() + 5.0
        while side.slave.connected and time.monotonic() < deadline:
            rig.tick()
            time.sleep(0.01)
        assert not side.slave.connected and side.timeouts == 1
    finally:
        side.close()
        rig.close()
        tool.shutdown()
