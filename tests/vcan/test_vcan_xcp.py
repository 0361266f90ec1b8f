"""The pyxcp session of tests/hil/xcp/test_xcp_session.py on a real SocketCAN vcan0.

Run: ``tools/vcan-vm -- python -m pytest -m vcan tests/vcan/test_vcan_xcp.py -q
-p no:hypothesispytest``. Process starts are what the VM can carry (Python is ~40x slower
there, ``import can`` ~10 s; docs/vcan-vm.md): one controller (lockstep, ``--xcp`` with a key
file, on python-can's ``socketcan`` interface) and one plant emulator; the test process is the
calibration tool, pyxcp's CAN transport on ``socketcan`` vcan0 (a master no one here wrote),
and runs ``hil xcp a2l`` and ``hil xcp freeze`` in-process (``hil.cli.main``). The restart
from the frozen file is the second controller start, without the emulator (the slave answers
without ticks).

In file order: CONNECT and GET_ID (the A2L's name and sha256), the key's UNLOCK, an upload of
``k_w``, a download inside its limits that the loop's next ticks use (its log names the tick
the set ran from), one outside them (ERR_OUT_OF_RANGE, nothing changes), a DAQ list of
omega, omega_d, e_w on the tick event, freeze, restart from the file.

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


@dataclass
class Session:
    tmp: Path
    key_file: Path
    controller: subprocess.Popen
    emulator: subprocess.Popen | None
    master: object

    def log(self) -> str:
        return (self.tmp / "controller.log").read_text()

    def start_controller(self, *extra: str) -> subprocess.Popen:
        return subprocess.Popen(
            [PY, "-m", "hil.cli", "controller", "--interface", "socketcan", "--channel",
             CHANNEL, "--lockstep", "--no-telemetry", "--xcp", "--xcp-key-file",
             str(self.key_file), "--no-uds", *extra],
            stdout=(self.tmp / "controller.log").open("a"), stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _policy():
    """pyxcp's on-line DAQ decoder (pyxcp imported here: the module loads without it)."""
    from pyxcp.daq_stim import DaqOnlinePolicy

    class Collect(DaqOnlinePolicy):
        """Keeps (list, timestamp [ns], values) per DTO set."""

        def __init__(self) -> None:
            super().__init__([], logger=logging.getLogger("pyxcp.daq_stim"))
            self.pid_off = False
            self.rows: list[tuple[int, int, list]] = []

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
    session.controller = session.start_controller("--params", str(frozen))
    x = session.master = _connect(session, starts=2)
    assert "arc-n-xcp" in x.identifier(0)
    assert _k_w(x) == 95.0
