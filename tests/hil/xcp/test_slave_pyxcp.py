"""The XCP slave (hil/xcp/slave.py) against pyxcp as the master, in this process (the slave
behind a python-can bus, tests/hil/xcp/slavebus.py): every command the issue names, their
error answers, and DAQ lists set up, decoded and time-stamped by pyxcp's own DAQ code."""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import struct
import time

import pytest

pytest.importorskip("pyxcp")


from pyxcp import checksum
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.types import XcpResponseError

from controller.params import load_controller_params
from controller.retune import ARC_LIVE_FIELDS
from hil.xcp.memory import CAL_BASE, cal_objects, meas_objects
from tests.hil.xcp.slavebus import SlaveBus, make_slave, pyxcp_master

PARAMS = load_controller_params()
CAL = {o.field: o for o in cal_objects(ARC_LIVE_FIELDS)}
MEAS = {m.name: m for m in meas_objects()}


def _err(exc: pytest.ExceptionInfo) -> str:
    return str(exc.value.get_error_code() if hasattr(exc.value, "get_error_code")
               else exc.value)


def _write(x, address: int, data: bytes) -> None:
    """pyxcp's DOWNLOAD in normal mode, 6 bytes per packet (each answered)."""
    x.setMta(address)
    for i in range(0, len(data), 6):
        x.download(data[i:i + 6])


@pytest.fixture
def session():
    applied: list = []
    slave = make_slave(applied=applied)
    bus = SlaveBus(slave)
    with pyxcp_master(bus) as x:
        x.connect()
        x.getCommModeInfo()
        yield x, slave, bus, applied
        if slave.connected:
            x.disconnect()


def test_connect_get_id_names_the_a2l_and_its_hash(session) -> None:
    x, _slave, _bus, _ = session
    props = x.slaveProperties
    assert props.byteOrder == "INTEL" and props.maxCto == 8 and props.maxDto == 8
    assert props.supportsCalpag and props.supportsDaq and props.slaveBlockMode
    assert x.identifier(1) == "swing-hil"
    assert "a2l-sha256:" in x.identifier(0)
    status = x.getStatus()
    assert status.resourceProtectionStatus.calpag and status.resourceProtectionStatus.daq


def test_calibration_and_daq_are_locked_until_unlocked_with_the_key(session) -> None:
    x, _slave, _bus, applied = session
    with pytest.raises(XcpResponseError, match="ACCESS_LOCKED"):
        _write(x, CAL["k_w"].address, struct.pack("<d", 81.0))
    with pytest.raises(XcpResponseError, match="ACCESS_LOCKED"):
        x.freeDaq()
    x.cond_unlock()
    st = x.getStatus().resourceProtectionStatus
    assert not st.calpag and not st.daq
    _write(x, CAL["k_w"].address, struct.pack("<d", 81.0))
    assert applied and applied[-1].k_w == 81.0


def test_a_wrong_key_is_refused_and_ends_the_session() -> None:
    slave = make_slave()
    assert slave.command(bytes([0xFF, 0]))[0][0] == 0xFF
    seed = slave.command(bytes([0xF8, 0, 0x01]))[0]
    assert seed[:2] == bytes([0xFF, 6])
    assert slave.command(bytes([0xF7, 6, 1, 2, 3, 4, 5, 6])) == [bytes([0xFE, 0x25])]
    assert not slave.connected and slave.command(bytes([0xFD])) == []
    # UNLOCK without GET_SEED first: ERR_SEQUENCE
    slave.command(bytes([0xFF, 0]))
    assert slave.command(bytes([0xF7, 6, 1, 2, 3, 4, 5, 6])) == [bytes([0xFE, 0x29])]


def test_every_parameter_uploads_as_the_running_set_has_it(session) -> None:
    x, _slave, _bus, _ = session
    for o in CAL.values():
        x.setMta(o.address)
        raw = x.upload(o.size)[:o.size]
        assert o.decode(raw) == getattr(PARAMS, o.field), o.name
    with pytest.raises(XcpResponseError, match="ACCESS_DENIED"):
        x.shortUpload(4, 0x0500_0000)


def test_a_download_in_limits_is_applied_once_whole_and_one_outside_changes_nothing(
        session) -> None:
    x, slave, _bus, applied = session
    x.cond_unlock()
    kw = CAL["k_w"]
    x.setMta(kw.address)
    x.download(struct.pack("<d", 95.0)[:6])
    assert applied == []  # half a double: nothing yet
    x.download(struct.pack("<d", 95.0)[6:])
    assert [p.k_w for p in applied] == [95.0]
    for bad in (-1.0, math.nan, 2e6):  # k_w must be > 0 and <= 1e6
        with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
            _write(x, kw.address, struct.pack("<d", bad))
    assert len(applied) == 1
    x.setMta(kw.address)
    assert struct.unpack("<d", x.upload(8)[:8]) == (95.0,)
    with pytest.raises(XcpResponseError, match="WRITE_PROTECTED"):
        _write(x, CAL["dt_s"].address, struct.pack("<d", 0.004))
    gamma = CAL["Gamma"]
    _write(x, gamma.address + 8, struct.pack("<d", 12345.0))  # one element of the block
    assert applied[-1].Gamma[1] == 12345.0 and applied[-1].Gamma[0] == PARAMS.Gamma[0]
    assert slave.writes == 2


def test_without_slave_block_mode_an_upload_is_one_packet() -> None:
    slave = make_slave(block=False)
    bus = SlaveBus(slave)
    with pyxcp_master(bus) as x:
        x.connect()
        assert not x.slaveProperties.slaveBlockMode
        x.setMta(CAL["k_w"].address)
        with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
            x.upload(8)
        x.setMta(CAL["Gamma"].address)
        assert struct.unpack("<6d", x.fetch(48)) == PARAMS.Gamma  # 7 bytes per UPLOAD
        x.disconnect()


def test_build_checksum_is_pyxcps_crc32_of_the_page(session) -> None:
    x, _slave, _bus, _ = session
    n = 64
    x.setMta(CAL_BASE)
    data = x.fetch(n)
    x.setMta(CAL_BASE)
    cs = x.buildChecksum(n)
    assert str(cs.checksumType) == "XCP_CRC_32"
    assert cs.checksum == checksum.check(data, "XCP_CRC_32")
    x.setMta(0x0700_0000)
    with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
        x.buildChecksum(16)


def test_the_reference_page_is_the_start_file_and_read_only(session) -> None:
    x, _slave, _bus, applied = session
    x.cond_unlock()
    kw = CAL["k_w"]
    _write(x, kw.address, struct.pack("<d", 70.0))
    x.setCalPage(0x02, 0, 1)  # the tool's view: the reference page
    assert x.getCalPage(0x02, 0) == 1
    x.setMta(kw.address)
    assert struct.unpack("<d", x.upload(8)[:8]) == (PARAMS.k_w,)
    with pytest.raises(XcpResponseError, match="WRITE_PROTECTED"):
        _write(x, kw.address, struct.pack("<d", 71.0))
    x.setCalPage(0x01, 0, 1)  # the controller runs on the reference page
    assert applied[-1].k_w == PARAMS.k_w
    x.setCalPage(0x03, 0, 0)
    assert applied[-1].k_w == 70.0
    with pytest.raises(XcpResponseError, match="PAGE_NOT_VALID"):
        x.setCalPage(0x03, 0, 2)
    with pytest.raises(XcpResponseError, match="SEGMENT_NOT_VALID"):
        x.getCalPage(0x01, 1)


class _Collect(DaqOnlinePolicy):
    def __init__(self, lists: list) -> None:
        # a logger given: pyxcp does not look for its command-line application (sys.argv)
        super().__init__(lists, logger=logging.getLogger("pyxcp.daq_stim"))
        self.pid_off = False  # (what pyxcp reads from its application's CAN settings)
        self.rows: list[tuple[int, int, list]] = []

    def initialize(self) -> None:
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list
                    ) -> None:
        self.rows.append((daq_list, timestamp1, list(payload)))


def test_daq_lists_set_up_and_decoded_by_pyxcp() -> None:
    slave = make_slave()
    bus = SlaveBus(slave)
    lists = [DaqList(name="loop", event_num=0, stim=False, enable_timestamps=True,
                     measurements=[(n, MEAS[n].address, 0, "F32")
                                   for n in ("omega", "omega_d", "e_w")]),
             DaqList(name="slow", event_num=0, stim=False, enable_timestamps=False,
                     measurements=[("state", MEAS["state"].address, 0, "U8"),
                                   ("u", MEAS["u"].address, 0, "F32")], prescaler=4)]
    policy = _Collect(lists)
    with pyxcp_master(bus, policy=policy) as x:
        policy.xcp_master = x
        x.connect()
        x.cond_unlock()
        policy.setup()
        policy.start()
        n = 40
        for k in range(n):
            values = tuple(float(k) * (i + 1) * 0.25 for i in range(17))
            values = (*values[:14], 1, *values[15:])  # state: a UBYTE
            bus.sample(1_000_000 + 5000 * k, values)
        deadline = time.monotonic() + 10.0
        while len(policy.rows) < n + n // 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        policy.stop()
        x.disconnect()
    fast = [r for r in policy.rows if r[0] == 0]
    slow = [r for r in policy.rows if r[0] == 1]
    assert len(fast) == n and len(slow) == n // 4  # every sample; the prescaler's share
    for k, (_l, _ts, payload) in enumerate(fast):
        assert payload == pytest.approx([k * 0.25, k * 0.5, k * 0.75])
    stamps = [ts for _l, ts, _p in fast]
    assert {b - a for a, b in itertools.pairwise(stamps)} == {5_000_000}  # [ns]
    # pyxcp packs the ODTs its own way (largest first): compare as sets
    assert [sorted(p) for _l, _t, p in slow] == [sorted([1, 3.0 * k])
                                                 for k in range(0, n, 4)]  # state, u


def test_daq_set_up_out_of_sequence_is_refused(session) -> None:
    x, _slave, _bus, _ = session
    x.cond_unlock()
    x.freeDaq()
    with pytest.raises(XcpResponseError, match="SEQUENCE"):
        x.allocOdt(0, 1)
    x.allocDaq(1)
    with pytest.raises(XcpResponseError, match="SEQUENCE"):
        x.allocDaq(1)
    with pytest.raises(XcpResponseError, match="MEMORY_OVERFLOW"):
        x.freeDaq() or x.allocDaq(100)
    x.freeDaq()
    x.allocDaq(1)
    x.allocOdt(0, 1)
    x.allocOdtEntry(0, 0, 2)
    x.setDaqPtr(0, 0, 0)
    with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
        x.writeDaq(0xFF, 4, 0, MEAS["omega"].address + 1)  # not a measurement object
    x.writeDaq(0xFF, 4, 0, MEAS["omega"].address)
    with pytest.raises(XcpResponseError, match="DAQ_CONFIG"):
        x.startStopDaqList(0x02, 0)  # no SET_DAQ_LIST_MODE, an entry left unwritten
    with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
        x.setDaqListMode(0x10, 0, 7, 1, 0)  # event channel 7 does not exist


def test_daq_clock_is_the_ticks_clock(session) -> None:
    x, slave, _bus, _ = session
    slave.test_clock["t"] = 123_456_789
    assert x.getDaqClock().timestamp == 123_456_789


def test_unknown_commands_and_short_packets() -> None:
    slave = make_slave()
    slave.command(bytes([0xFF, 0]))
    assert slave.command(bytes([0xC9])) == [bytes([0xFE, 0x20])]  # ERR_CMD_UNKNOWN
    assert slave.command(bytes([0xF6, 0, 0])) == [bytes([0xFE, 0x21])]  # SET_MTA too short
    assert slave.command(bytes([0xFC])) == [bytes([0xFE, 0x00])]  # SYNCH -> ERR_CMD_SYNCH
    assert dataclasses.is_dataclass(PARAMS)
