"""XCP on CAN against ``hil controller --xcp`` in its own process, with pyxcp as the master.

One module-scoped session: the plant emulator in real time (its sensor sets at 200 Hz of
wall time) and the controller in lockstep (one tick per set on its virtual clock, so a DTO's
timestamp is exactly the tick's 5 ms grid) on a ``swinghil`` bus; the test process is the
calibration tool: pyxcp's CAN transport opens the ``swinghil`` interface through python-can
(pyxcp takes an interface it does not know through its ``CanCustom`` settings). In file order:
connect and GET_ID (the A2L's name and the sha256 of what ``hil xcp a2l`` writes), unlock with
the key file, upload a gain, download a new value (the loop's log names the tick it ran from;
the upload shows it), a value outside its limits (ERR_OUT_OF_RANGE, nothing changes), the
whole calibration page in slave block mode (255 bytes, 37 packets, an UPLOAD), a DAQ list of
omega, omega_d, e_w at the tick for 10 s (every tick one DTO set, none lost, timestamps
exactly 5 ms apart), freeze the working page with ``hil xcp freeze`` and restart the
controller from that file.

A realtime module (it runs alone: the plant's wall clock paces the loop). The kernel queues
at most 10 datagrams per ``swinghil`` receiver (``net.unix.max_dgram_qlen``), fewer than a
block's packets; the bus keeps the rest in the sender's backlog until pyxcp's reader takes
them (hil/can/udsbus.py), so neither a block nor a DTO may be missing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import os
import re
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("pyxcp")


from pyxcp.config import create_application_from_config
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.master import Master
from pyxcp.types import XcpResponseError

from controller.params import load_controller_params
from controller.retune import ARC_LIVE_FIELDS
from hil.xcp.config import XcpConfig
from hil.xcp.memory import cal_objects, meas_objects
from hil.xcp.seedkey import load_key_file
from tests.hil.scenarios import still_links_scenario

pytestmark = pytest.mark.realtime  # the plant's wall clock paces the session

PY = sys.executable
SECRET = bytes(range(100, 132))
CFG = XcpConfig()
CAL = {o.field: o for o in cal_objects(ARC_LIVE_FIELDS)}
MEAS = {m.name: m for m in meas_objects()}
_EXT = 0x8000_0000  #: pyxcp's flag of a 29-bit identifier
DAQ_S = 10.0  #: [s] of loop time the DAQ list runs
DT_US = 5000  #: the tick's period [us]

SCENARIO = still_links_scenario(
    "xcp-session",
    "a slow swing back and forth, long enough for the session (lockstep)",
    "[[0.0, 0.0], [2.0, 0.3], [6.0, -0.3], [10.0, 0.3], [600.0, 0.3]]",
    duration_s=600.0, interpolation="linear")


@dataclass
class Session:
    tmp: Path
    channel: str
    env: dict
    key_file: Path
    controller: subprocess.Popen
    emulator: subprocess.Popen
    master: Master

    def log(self) -> str:
        return (self.tmp / "controller.log").read_text()

    def start_controller(self, *extra: str) -> subprocess.Popen:
        log = (self.tmp / "controller.log").open("a")
        return subprocess.Popen(
            [PY, "-m", "hil.cli", "controller", "--interface", "swinghil", "--channel",
             self.channel, "--lockstep", "--no-telemetry", "--xcp", "--xcp-key-file",
             str(self.key_file), "--no-uds", *extra],
            stdout=log, stderr=subprocess.STDOUT, env=self.env)


def pyxcp_master(channel: str, key_file: Path) -> Master:
    app = create_application_from_config({"Transport": {"CAN": {
        "interface": "swinghil", "channel": channel,
        "can_id_master": _EXT | CFG.master_id, "can_id_slave": _EXT | CFG.slave_id}}},
        log_level=logging.WARNING)
    app.transport.layer = "CAN"
    app.transport.timeout = 5.0  # a loaded test machine
    app.general.disable_error_handling = True
    key = load_key_file(key_file)
    app.general.seed_n_key_function = lambda resource, seed: key.key(resource, seed)
    return Master("can", config=app, policy=_Collect(), transport_layer_interface=None)


class _Collect(DaqOnlinePolicy):
    """pyxcp's on-line DAQ decoder; keeps (list, timestamp [ns], values) per DTO set."""

    def __init__(self) -> None:
        super().__init__([], logger=logging.getLogger("pyxcp.daq_stim"))
        self.pid_off = False  # (what pyxcp reads from its application's CAN settings)
        self.rows: list[tuple[int, int, list]] = []

    def initialize(self) -> None:
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list
                    ) -> None:
        self.rows.append((daq_list, timestamp1, list(payload)))


def _connect(channel: str, key_file: Path, within_s: float, log: Path) -> Master:
    deadline = time.monotonic() + within_s
    while True:
        m = pyxcp_master(channel, key_file)
        m.transport.connect()
        try:
            m.connect()
            return m
        except Exception as exc:
            m.close()
            if time.monotonic() > deadline:
                raise AssertionError(f"no CONNECT answer within {within_s:g} s ({exc}); the "
                                     f"controller's log:\n{log.read_text()[-3000:]}") from exc
            time.sleep(0.5)


def _stop(p: subprocess.Popen | None) -> None:
    if p is not None and p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    tmp = tmp_path_factory.mktemp("xcp")
    channel = f"xcp-{os.getpid()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", SWINGHIL_BUS_DIR=str(tmp / "bus"))
    key_file = tmp / "xcp-key.toml"
    key_file.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{SECRET.hex()}"\n')
    (tmp / "scenario.toml").write_text(SCENARIO)
    mp = pytest.MonkeyPatch()
    mp.setenv("SWINGHIL_BUS_DIR", str(tmp / "bus"))
    s = Session(tmp, channel, env, key_file, None, None, None)  # type: ignore[arg-type]
    s.controller = s.start_controller()
    time.sleep(1.0)
    s.emulator = subprocess.Popen(
        [PY, "-m", "hil.cli", "emulator", "--interface", "swinghil", "--channel", channel,
         "--realtime", "--scenario", str(tmp / "scenario.toml"), "--out",
         str(tmp / "truth.csv")],
        stdout=(tmp / "emulator.log").open("w"), stderr=subprocess.STDOUT, env=env)
    try:
        s.master = _connect(channel, key_file, 120.0, tmp / "controller.log")
        yield s
    finally:
        if s.master is not None:
            with contextlib.suppress(Exception):  # the session may be gone already
                s.master.close()
        _stop(s.emulator)
        _stop(s.controller)
        mp.undo()


def _write(x: Master, address: int, data: bytes) -> None:
    """pyxcp's DOWNLOAD, 6 bytes per packet, each answered (its push() on CAN with more than
    6 bytes reads a packet's answer as the next one's: docs/calibration.md)."""
    x.setMta(address)
    for i in range(0, len(data), 6):
        x.download(data[i:i + 6])


def _k_w(x: Master) -> float:
    x.setMta(CAL["k_w"].address)
    return struct.unpack("<d", x.fetch(8))[0]  # one UPLOAD of 8 bytes: slave block mode


def test_get_id_names_the_a2l_hil_xcp_a2l_writes(session: Session) -> None:
    x = session.master
    a2l = session.tmp / "swing-hil.a2l"
    out = subprocess.run([PY, "-m", "hil.cli", "xcp", "a2l", "--out", str(a2l)],
                         capture_output=True, text=True, env=session.env, timeout=120)
    assert out.returncode == 0, out.stderr
    sha = re.search(r"sha256 ([0-9a-f]{64})", out.stdout).group(1)
    assert x.identifier(1) == "swing-hil"
    assert x.identifier(0).endswith(f"a2l-sha256:{sha}")
    assert x.slaveProperties.slaveBlockMode  # the default, as CONNECT and the A2L say
    assert "COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE" in a2l.read_text(encoding="latin-1")


def test_unlock_upload_and_a_download_the_next_ticks_use(session: Session) -> None:
    x = session.master
    st = x.getStatus().resourceProtectionStatus
    assert st.calpag and st.daq  # the key file protects both
    with pytest.raises(XcpResponseError, match="ACCESS_LOCKED"):
        _write(x, CAL["k_w"].address, struct.pack("<d", 95.0))
    x.cond_unlock()
    assert _k_w(x) == load_controller_params().k_w
    _write(x, CAL["k_w"].address, struct.pack("<d", 95.0))
    deadline = time.monotonic() + 30.0
    while "parameters changed by XCP master 0xF1" not in session.log():
        assert time.monotonic() < deadline, session.log()[-3000:]
        time.sleep(0.2)
    line = next(ln for ln in session.log().splitlines() if "parameters changed" in ln)
    assert "k_w 80.0 -> 95.0" in line and re.search(r"from tick \d+ on", line)
    assert _k_w(x) == 95.0


def test_a_value_outside_its_limits_is_refused_and_nothing_changes(session: Session) -> None:
    x = session.master
    with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
        _write(x, CAL["k_w"].address, struct.pack("<d", -5.0))
    with pytest.raises(XcpResponseError, match="WRITE_PROTECTED"):
        _write(x, CAL["dt_s"].address, struct.pack("<d", 0.01))
    assert _k_w(x) == 95.0
    assert session.log().count("parameters changed by") == 1


def test_the_whole_page_in_slave_block_mode_arrives_whole(session: Session) -> None:
    x = session.master
    start = min(o.address for o in CAL.values())
    size = max(o.address + o.size for o in CAL.values()) - start
    x.setMta(start)
    page = x.fetch(size)  # UPLOADs of 255 bytes: bursts of 37 answer packets on the bus
    want = dataclasses.replace(load_controller_params(), k_w=95.0)  # as downloaded above
    assert len(page) == size
    for o in CAL.values():
        off = o.address - start
        assert page[off:off + o.size] == o.encode(getattr(want, o.field)), o.name


def test_a_daq_list_at_the_tick_loses_nothing_and_is_5_ms_apart(session: Session) -> None:
    x = session.master
    policy: _Collect = x.transport.policy
    policy.daq_lists = [DaqList(name="loop", event_num=0, stim=False, enable_timestamps=True,
                                measurements=[(n, MEAS[n].address, 0, "F32")
                                              for n in ("omega", "omega_d", "e_w")])]
    policy.is_predefined = [False]
    policy.xcp_master = x
    policy.setup()
    policy.start()
    want = int(DAQ_S * 1e6 / DT_US)
    deadline = time.monotonic() + 300.0
    while len(policy.rows) < want and time.monotonic() < deadline:
        time.sleep(0.05)
    policy.stop()
    rows = policy.rows[:want]
    assert len(rows) == want, f"{len(policy.rows)} DTO sets of {want}"
    stamps = [ts for _l, ts, _p in rows]
    steps = [b - a for a, b in itertools.pairwise(stamps)]
    # every set one tick after the one before: none lost on the bus, exactly 5 ms apart
    assert all(d > 0 and d % (DT_US * 1000) == 0 for d in steps), sorted(set(steps))[:5]
    gaps = sum(d // (DT_US * 1000) - 1 for d in steps)
    assert gaps == 0, f"{gaps} of {want} DTO sets lost"
    values = [p for _l, _t, p in rows]
    assert all(len(v) == 3 for v in values)
    assert any(abs(v[1]) > 1e-3 for v in values), "omega_d never moved: the loop did not run"


def test_freeze_then_restart_from_the_frozen_file(session: Session) -> None:
    frozen = session.tmp / "frozen.toml"
    out = subprocess.run([PY, "-m", "hil.cli", "xcp", "freeze", "--interface", "swinghil",
                          "--channel", session.channel, "--out", str(frozen), "--timeout",
                          "5"], capture_output=True, text=True, env=session.env, timeout=120)
    assert out.returncode == 0, out.stderr
    p = load_controller_params(frozen)
    assert p.k_w == 95.0 and p.name == "arc-n-xcp"
    session.master.disconnect()
    session.master.close()
    session.master = None  # type: ignore[assignment]
    _stop(session.controller)
    session.controller = session.start_controller("--params", str(frozen))
    x = session.master = _connect(session.channel, session.key_file, 120.0,
                                  session.tmp / "controller.log")
    assert "arc-n-xcp" in x.identifier(0)
    assert _k_w(x) == 95.0
    # the first controller's account at its stop: no sample dropped before it was sent, no
    # frame dropped by the bus (no receiver's backlog overflowed)
    summary = next(ln for ln in session.log().splitlines() if "samples dropped" in ln)
    dropped = re.search(r"(\d+) samples dropped", summary).group(1)
    lost = re.search(r"the bus dropped (\d+) frames", summary).group(1)
    assert dropped == "0" and lost == "0", summary
