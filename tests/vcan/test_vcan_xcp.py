"""The pyxcp session of tests/hil/xcp/test_xcp_session.py, then UDS over the kernel's ISO-TP
(the ``can-isotp`` module), on a real SocketCAN vcan0.

Run: ``tools/vcan-vm -- python -m pytest -m vcan tests/vcan/test_vcan_xcp.py -q
-p no:hypothesispytest``. Process starts are what the VM can carry (Python is ~40x slower
there, ``import can`` ~10 s; docs/vcan-vm.md): one controller (lockstep, ``--xcp`` with a key
file, on python-can's ``socketcan`` interface) and one plant emulator; the test process is the
calibration tool, pyxcp's CAN transport on ``socketcan`` vcan0 (a master no one here wrote),
and runs ``hil xcp a2l`` and ``hil xcp freeze`` in-process (``hil.cli.main``). The restart
from the frozen file is the second controller start, without the emulator (the slave answers
without ticks), and with the diagnostic server on: its ``CAN_ISOTP`` sockets on vcan0 and a
SecurityAccess key file. It never ticks, so it starts without the compiled kernels
(``SWING_HIL_JIT=0``: importing numba costs tens of seconds in the VM). The UDS tester is
udsoncan over the kernel's ISO-TP socket too (``IsoTPSocketConnection``), so both ends'
segmentation, flow control and STmin are the kernel's.

In file order: CONNECT and GET_ID (the A2L's name and sha256), the key's UNLOCK, an upload of
``k_w``, a download inside its limits that the loop's next ticks use (its log names the tick
the set ran from), one outside them (ERR_OUT_OF_RANGE, nothing changes), a DAQ list of
omega, omega_d, e_w on the tick event, freeze, restart from the file; then the client
session of tests/hil/uds (a few services): identity and a multi-frame read, a negative
response, a functional request, SecurityAccess with a wrong key then the right one, the fault
memory, a hard reset (exit 75).

Relaxed for the VM, and why: the DAQ list runs with prescaler 2 (every other tick) for 200
DTO sets (2 s of loop time): the emulator manages one plant period every ~15 ms of wall
there, so lockstep ticks come at ~65 Hz and pyxcp's Python reader, at the VM's speed, keeps
up with half the DTOs with room. The checks are the host's: no set lost, each timestamp
exactly one prescaled period (10 ms of the tick's clock) after the one before, omega_d moving.
pyxcp's and the tool's timeouts are 30 s (a command's answer waits for the controller's
XCP thread in the slow VM).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import itertools
import logging
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.hil.scenarios import still_links_scenario

pytestmark = pytest.mark.vcan

PY = sys.executable
CHANNEL = "vcan0"
SECRET = bytes(range(100, 132))
_EXT = 0x8000_0000  #: pyxcp's flag of a 29-bit identifier
TIMEOUT_S = 30.0  #: [s] pyxcp's and hil xcp freeze's wait for an answer in the VM
START_S = 600.0  #: [s] a process start in the VM, at most
PRESCALER = 2  #: DAQ every other tick (module doc)
SETS = 200  #: DTO sets the DAQ list must deliver
DT_NS = 5_000_000  #: the tick [ns]

SCENARIO = still_links_scenario(
    "vcan-xcp", "a slow swing back and forth, long enough for the session (lockstep)",
    "[[0.0, 0.0], [2.0, 0.3], [6.0, -0.3], [10.0, 0.3], [600.0, 0.3]]",
    duration_s=600.0, interpolation="linear")
UP = "XCP: slave up"  #: the controller's log line once its slave answers
UDS_UP = "through the kernel's ISO-TP sockets"  #: the log line of its UDS server on vcan0
UDS_SECRET = bytes(range(32))  #: the SecurityAccess key file's secret
UDS_LEVEL = 1
RESET_EXIT = 75  #: the controller's exit code after a UDS hard reset (EX_TEMPFAIL)


@dataclass
class Session:
    tmp: Path
    key_file: Path
    controller: subprocess.Popen
    emulator: subprocess.Popen | None
    master: object

    def log(self) -> str:
        return (self.tmp / "controller.log").read_text()

    def start_controller(self, *extra: str, uds: bool = False) -> subprocess.Popen:
        """The controller with its XCP slave; ``uds``: also its UDS server (the settings of
        :func:`_uds_settings`), and no compiled kernels (it never ticks: module doc)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        if uds:
            env["SWING_HIL_JIT"] = "0"
        diag = ["--config", str(_uds_settings(self.tmp))] if uds else ["--no-uds"]
        return subprocess.Popen(
            [PY, "-m", "hil.cli", "controller", "--interface", "socketcan", "--channel",
             CHANNEL, "--lockstep", "--no-telemetry", "--xcp", "--xcp-key-file",
             str(self.key_file), *diag, *extra],
            stdout=(self.tmp / "controller.log").open("a"), stderr=subprocess.STDOUT,
            env=env)


def uds_key_for(level: int, seed: bytes, params: object = None) -> bytes:
    """The SecurityAccess key of ``seed`` (the key file's hmac-sha256, 4 bytes)."""
    return hmac.new(UDS_SECRET, bytes(seed), hashlib.sha256).digest()[:4]


def _uds_settings(tmp: Path) -> Path:
    """Service settings with the UDS key file and a fault memory file."""
    key = tmp / "uds-key.toml"
    key.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{UDS_SECRET.hex()}"\n'
                   f"level = {UDS_LEVEL}\n")
    settings = tmp / "service.toml"
    settings.write_text(f'[uds]\nkey_file = "{key}"\nsecurity_attempts_max = 3\n'
                        f'[diagnostics]\nfault_memory_file = "{tmp / "faults.json"}"\n')
    return settings


def _modprobe_isotp() -> None:
    """Load the kernel's ISO-TP module (root in the VM); skip where it cannot be loaded."""
    if shutil.which("modprobe") is not None:
        subprocess.run(["modprobe", "can-isotp"], capture_output=True, check=False)
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_ISOTP).close()
    except (OSError, AttributeError) as exc:
        msg = f"the kernel's can-isotp module is not available: {exc}"
        if os.environ.get("VCAN_VM_GUEST") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def _policy():
    """pyxcp's on-line DAQ decoder (pyxcp imported here: the module loads without it)."""
    from pyxcp.daq_stim import DaqOnlinePolicy
    from pyxcp.transport.transport_ext import FrameCategory

    class Collect(DaqOnlinePolicy):
        """Keeps (list, timestamp [ns], values) per DTO set. DAQ frames before the lists are
        set up (``lists_set``) are counted and dropped: python-can applies a socket's kernel
        filter after binding it, so the master's socket may hold some of the bus's other
        frames from that moment (the emulator sends all the time, and the VM is slow), and
        pyxcp takes a frame whose first byte is below 0xFC for DAQ, which its decoder
        cannot take before its lists exist (a segmentation fault in pyxcp's C++ code)."""

        def __init__(self) -> None:
            super().__init__([], logger=logging.getLogger("pyxcp.daq_stim"))
            self.pid_off = False
            self.rows: list[tuple[int, int, list]] = []
            self.lists_set = False
            self.early_daq = 0

        def feed(self, category, counter: int, timestamp: int, payload: bytes) -> None:
            if category == FrameCategory.DAQ and not self.lists_set:
                self.early_daq += 1
                return
            super().feed(category, counter, timestamp, payload)

        def initialize(self) -> None:
            pass

        def finalize(self) -> None:
            pass

        def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int,
                        payload: list) -> None:
            self.rows.append((daq_list, timestamp1, list(payload)))

    return Collect()


def _master(key_file: Path):
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master

    from hil.xcp.config import XcpConfig
    from hil.xcp.seedkey import load_key_file

    cfg = XcpConfig()
    app = create_application_from_config({"Transport": {"CAN": {
        "interface": "socketcan", "channel": CHANNEL,
        "can_id_master": _EXT | cfg.master_id, "can_id_slave": _EXT | cfg.slave_id}}},
        log_level=logging.WARNING)
    app.transport.layer = "CAN"
    app.transport.timeout = TIMEOUT_S
    app.general.disable_error_handling = True
    key = load_key_file(key_file)
    app.general.seed_n_key_function = lambda resource, seed: key.key(resource, seed)
    return Master("can", config=app, policy=_policy(), transport_layer_interface=None)


def _connect(session: Session, starts: int = 1):
    """A connected pyxcp master once the controller's log says its slave is up (the
    ``starts``-th time)."""
    deadline = time.monotonic() + START_S
    while session.log().count(UP) < starts:
        assert session.controller.poll() is None, session.log()[-3000:]
        assert time.monotonic() < deadline, session.log()[-3000:]
        time.sleep(1.0)
    m = _master(session.key_file)
    m.transport.connect()
    m.connect()
    return m


def _stop(p: subprocess.Popen | None) -> None:
    if p is not None and p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    pytest.importorskip("pyxcp")
    tmp = tmp_path_factory.mktemp("vcan-xcp")
    key_file = tmp / "xcp-key.toml"
    key_file.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{SECRET.hex()}"\n')
    (tmp / "scenario.toml").write_text(SCENARIO)
    s = Session(tmp, key_file, None, None, None)  # type: ignore[arg-type]
    s.controller = s.start_controller()
    s.emulator = subprocess.Popen(
        [PY, "-m", "hil.cli", "emulator", "--interface", "socketcan", "--channel", CHANNEL,
         "--realtime", "--scenario", str(tmp / "scenario.toml"), "--out",
         str(tmp / "truth.csv")],
        stdout=(tmp / "emulator.log").open("w"), stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        s.master = _connect(s)
        yield s
    finally:
        if s.master is not None:
            with contextlib.suppress(Exception):  # the session may be gone already
                s.master.close()
        _stop(s.emulator)
        _stop(s.controller)


def _cal(name: str):
    from controller.retune import ARC_LIVE_FIELDS
    from hil.xcp.memory import cal_objects

    return next(o for o in cal_objects(ARC_LIVE_FIELDS) if o.field == name)


def _write(x, address: int, data: bytes) -> None:
    """DOWNLOAD, 6 bytes per packet, each answered (docs/calibration.md on pyxcp's push)."""
    x.setMta(address)
    for i in range(0, len(data), 6):
        x.download(data[i:i + 6])


def _k_w(x) -> float:
    x.setMta(_cal("k_w").address)
    return struct.unpack("<d", x.fetch(8))[0]  # one UPLOAD in slave block mode


def test_get_id_names_the_a2l(session: Session, capsys: pytest.CaptureFixture) -> None:
    from hil.cli import main

    a2l = session.tmp / "swing-hil.a2l"
    assert main(["xcp", "a2l", "--out", str(a2l)]) == 0
    sha = re.search(r"sha256 ([0-9a-f]{64})", capsys.readouterr().out).group(1)
    x = session.master
    assert x.identifier(1) == "swing-hil"
    assert x.identifier(0).endswith(f"a2l-sha256:{sha}")
    assert x.slaveProperties.slaveBlockMode


def test_unlock_upload_and_a_download_the_next_ticks_use(session: Session) -> None:
    from pyxcp.types import XcpResponseError

    from controller.params import load_controller_params

    x = session.master
    st = x.getStatus().resourceProtectionStatus
    assert st.calpag and st.daq  # the key file protects both
    with pytest.raises(XcpResponseError, match="ACCESS_LOCKED"):
        _write(x, _cal("k_w").address, struct.pack("<d", 95.0))
    x.cond_unlock()
    assert _k_w(x) == load_controller_params().k_w
    _write(x, _cal("k_w").address, struct.pack("<d", 95.0))
    deadline = time.monotonic() + START_S
    while "parameters changed by XCP master 0xF1" not in session.log():
        assert time.monotonic() < deadline, session.log()[-3000:]
        time.sleep(1.0)
    line = next(ln for ln in session.log().splitlines() if "parameters changed" in ln)
    assert "k_w 80.0 -> 95.0" in line and re.search(r"from tick \d+ on", line)
    assert _k_w(x) == 95.0


def test_a_value_outside_its_limits_is_refused_and_nothing_changes(session: Session) -> None:
    from pyxcp.types import XcpResponseError

    x = session.master
    with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
        _write(x, _cal("k_w").address, struct.pack("<d", -5.0))
    assert _k_w(x) == 95.0
    assert session.log().count("parameters changed by") == 1


def test_a_daq_list_on_the_tick_loses_nothing(session: Session) -> None:
    from pyxcp.daq_stim import DaqList

    from hil.xcp.memory import meas_objects

    meas = {m.name: m for m in meas_objects()}
    x = session.master
    policy = x.transport.policy
    policy.daq_lists = [DaqList(name="loop", event_num=0, stim=False, enable_timestamps=True,
                                measurements=[(n, meas[n].address, 0, "F32")
                                              for n in ("omega", "omega_d", "e_w")],
                                prescaler=PRESCALER)]
    policy.is_predefined = [False]
    policy.xcp_master = x
    policy.setup()
    policy.lists_set = True
    policy.start()
    deadline = time.monotonic() + START_S
    while len(policy.rows) < SETS and time.monotonic() < deadline:
        assert session.controller.poll() is None, session.log()[-3000:]
        time.sleep(0.5)
    policy.stop()
    rows = policy.rows[:SETS]
    assert len(rows) == SETS, f"{len(policy.rows)} DTO sets of {SETS}"
    steps = [b - a for (_l, a, _p), (_m, b, _q) in itertools.pairwise(rows)]
    assert all(d == PRESCALER * DT_NS for d in steps), sorted(set(steps))[:5]
    assert all(len(p) == 3 for _l, _t, p in rows)
    assert any(abs(p[1]) > 1e-3 for _l, _t, p in rows), "omega_d never moved"


def test_freeze_then_restart_from_the_frozen_file(session: Session) -> None:
    from controller.params import load_controller_params
    from hil.cli import main

    frozen = session.tmp / "frozen.toml"
    assert main(["xcp", "freeze", "--interface", "socketcan", "--channel", CHANNEL, "--out",
                 str(frozen), "--timeout", str(TIMEOUT_S)]) == 0
    p = load_controller_params(frozen)
    assert p.k_w == 95.0 and p.name == "arc-n-xcp"
    session.master.disconnect()
    session.master.close()
    session.master = None
    _stop(session.emulator)  # the restarted slave answers without ticks
    session.emulator = None
    _stop(session.controller)
    # the first controller's account at its stop: nothing dropped on the way to the tool
    summary = next(ln for ln in session.log().splitlines() if "samples dropped" in ln)
    assert re.search(r" 0 samples dropped", summary), summary
    _modprobe_isotp()  # the restarted controller's UDS server opens CAN_ISOTP sockets
    session.controller = session.start_controller("--params", str(frozen), uds=True)
    x = session.master = _connect(session, starts=2)
    assert "arc-n-xcp" in x.identifier(0)
    assert _k_w(x) == 95.0


def test_a_client_session_through_the_kernels_iso_tp(session: Session) -> None:
    """UDS on the restarted controller (no plant: INIT), through the kernel's ISO-TP."""
    import isotp
    import udsoncan
    from udsoncan.client import Client
    from udsoncan.connections import IsoTPSocketConnection
    from udsoncan.exceptions import NegativeResponseException

    from hil import version

    proc = session.controller
    assert UDS_UP in session.log(), session.log()[-3000:]  # logged before XCP's "slave up"

    class Ascii(udsoncan.DidCodec):
        def decode(self, data: bytes) -> str:
            return bytes(data).decode()

        def __len__(self) -> int:
            raise udsoncan.DidCodec.ReadAllRemainingData

    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {0xF195: Ascii, 0xF18C: Ascii, 0x0100: udsoncan.AsciiCodec(33)}
    cfg["security_algo"] = uds_key_for
    cfg["request_timeout"] = cfg["p2_timeout"] = 20.0  # Python is ~40x slower in the VM
    cfg["use_server_timing"] = False
    address = isotp.Address(isotp.AddressingMode.NormalFixed_29bits, source_address=0xF1,
                            target_address=0x21)
    conn = IsoTPSocketConnection(CHANNEL, address)
    with Client(conn, config=cfg) as c:
        assert c.change_session(3).service_data.session_echo == 3
        c.tester_present()
        assert c.read_data_by_identifier([0xF195]).service_data.values[0xF195] == version()
        assert c.read_data_by_identifier([0xF18C]).service_data.values[0xF18C] == "excavator-1"
        state = c.read_data_by_identifier([0x0100]).service_data.values[0x0100]  # 36 bytes
        assert state[0] == "\x00" and len(state) == 33  # INIT (no plant: no tick), reason
        conn.send(bytes([0x85, 0x01]))  # an unknown service
        assert conn.wait_frame(timeout=20) == bytes([0x7F, 0x85, 0x11])
        # a functional TesterPresent on 0x18DB33F1, answered physically
        func = isotp.socket()
        func.bind(CHANNEL, isotp.Address(isotp.AddressingMode.Normal_29bits,
                                         txid=0x18DB33F1, rxid=0x18DBF133))
        conn.empty_rxqueue()
        func.send(bytes([0x3E, 0x00]))
        assert conn.wait_frame(timeout=20) == bytes([0x7E, 0x00])
        func.close()
        seed = c.request_seed(UDS_LEVEL).service_data.seed
        with pytest.raises(NegativeResponseException) as e:
            c.send_key(UDS_LEVEL + 1, bytes(b ^ 0xFF for b in uds_key_for(UDS_LEVEL, seed)))
        assert e.value.response.code == 0x35
        c.unlock_security_access(UDS_LEVEL)
        assert c.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count >= 0
        c.ecu_reset(1)  # not ACTIVE (no plant): the hard reset is granted
    assert proc.wait(timeout=120) == RESET_EXIT, session.log()[-3000:]
