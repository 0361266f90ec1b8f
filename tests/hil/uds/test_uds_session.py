"""UDS (ISO 14229) against ``hil controller`` in its own process, with udsoncan as the tester.

One module-scoped session: the controller (real time: an input goes stale only on a wall
clock) and the plant emulator run as two processes on a ``swinghil`` bus; the test process is
the tester: udsoncan's client over can-isotp's transport layer (neither written here), plus
raw ISO-TP frames where a client would refuse to send them. The tests run in file order on one
session: identification and live data, the negative responses, the routines, SecurityAccess
(a wrong key: 0x35, then 0x36 and the delay), a write, then the emulator is killed: the DTC it
leaves with its freeze frame, a hard reset (the process exits with the restart code), the
controller started again on the same fault memory (history kept), clear.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import random
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import isotp
import pytest
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException

from hil.can.codec import REASONS
from tests.hil.scenarios import still_links_scenario

pytestmark = pytest.mark.realtime  # staleness (the killed emulator) needs the wall clock

PY = sys.executable
SECRET = bytes(range(32))
LEVEL = 1
DELAY_S = 1.5  #: the key file's delay after too many invalid keys (short for the test)
CONTROLLER = 0x21
TESTER = 0xF1

SCENARIO = still_links_scenario(
    "uds-session",
    "operator neutral after a short swing; links still (a long run for diagnostics)",
    "[[0.0, 0.2], [1.0, 0.0]]",
    duration_s=300.0)


def settings_toml(key_file: Path, memory: Path) -> str:
    """The controller's settings: a bench file (no gateway section), so the test-bench switch
    may allow stale limits a loaded test machine's late frames do not reach (the plant is
    killed on purpose here; the shipped limit is tested elsewhere)."""
    # the session and ISO-TP timeouts are long: a loaded machine may starve the tester's
    # thread for seconds (the standard values are tested in test_uds_parts.py and the VM)
    return f"""
[fault_policy]
stale_cycles = 100.0
[uds]
key_file = "{key_file}"
security_attempts_max = 2
security_delay_s = {DELAY_S}
s3_server_s = 30.0
self_test_window_s = 0.3
n_bs_ms = 10000
n_cr_ms = 10000
[diagnostics]
fault_memory_file = "{memory}"
"""


class Ascii(udsoncan.DidCodec):
    """A variable-length ASCII DID (the rest of the response)."""

    def encode(self, text: str) -> bytes:
        return text.encode()

    def decode(self, data: bytes) -> str:
        return bytes(data).decode()

    def __len__(self) -> int:
        raise udsoncan.DidCodec.ReadAllRemainingData


class Raw(udsoncan.DidCodec):
    def __init__(self, n: int) -> None:
        self.n = n

    def decode(self, data: bytes) -> bytes:
        return bytes(data)

    def __len__(self) -> int:
        return self.n


class Num(udsoncan.DidCodec):
    """A big-endian struct DID: one value, or a tuple of several."""

    def __init__(self, fmt: str) -> None:
        self.st = struct.Struct(fmt)

    def encode(self, value: float) -> bytes:
        return self.st.pack(value)

    def decode(self, data: bytes):
        out = self.st.unpack(bytes(data))
        return out[0] if len(out) == 1 else out

    def __len__(self) -> int:
        return self.st.size


def key_for(level: int, seed: bytes, params: object = None) -> bytes:
    """The key the gateway's key file gives for ``seed`` (docs/spec/uds.md: HMAC-SHA256 of the
    seed under the secret, first 4 bytes)."""
    return hmac.new(SECRET, bytes(seed), hashlib.sha256).digest()[:4]


def client_config() -> dict:
    cfg = dict(udsoncan.configs.default_client_config)
    f32 = Num(">f")
    cfg["data_identifiers"] = {
        0xF195: Ascii, 0xF18C: Ascii, 0xF190: Ascii, 0xF1A1: Ascii,
        0xF1A0: Raw(32), 0xF1A2: Raw(32), 0x0100: Raw(33), 0x0101: Num(">I"),
        0x0102: Raw(4 * len(REASONS)), 0x0103: Num(">IIII"),
        0x0110: f32, 0x0111: f32, 0x0112: f32, 0x0113: f32, 0x0114: f32, 0x0115: f32,
        0x0120: f32,
        # the freeze frame's DIDs
        0xDF00: f32, 0xDF01: Num(">B"), 0xDF02: f32, 0xDF03: f32, 0xDF04: f32, 0xDF05: f32,
        0xDF06: Raw(32),
    }
    cfg["security_algo"] = key_for
    cfg["request_timeout"] = 10.0
    cfg["p2_timeout"] = 5.0
    # a loaded test machine answers later than the announced 50 ms P2server: keep ours
    cfg["use_server_timing"] = False
    return cfg


@dataclass
class Session:
    tmp: Path
    channel: str
    config: Path
    env: dict
    controller: subprocess.Popen
    emulator: subprocess.Popen | None
    bus: can.BusABC
    client: Client
    conn: PythonIsoTpConnection

    def start_controller(self) -> subprocess.Popen:
        log = (self.tmp / "controller.log").open("a")
        return subprocess.Popen([PY, "-m", "hil.cli", "controller", "--config",
                                 str(self.config), "--test-slow-fault-reaction",
                                 "--interface", "swinghil", "--channel", self.channel,
                                 "--no-telemetry", "--startup-window", "60"],
                                stdout=log, stderr=subprocess.STDOUT, env=self.env)

    def log(self) -> str:
        return (self.tmp / "controller.log").read_text()[-4000:]


def nrc(exc: pytest.ExceptionInfo) -> int:
    return exc.value.response.code


def wait_for(pred, timeout_s: float, what: str) -> None:
    """Until ``pred()`` holds; a request that timed out (a loaded machine) or met the late
    answer of an earlier one counts as not yet."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if pred():
                return
        except (udsoncan.exceptions.TimeoutException,
                udsoncan.exceptions.UnexpectedResponseException):
            pass
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def state_of(s: Session) -> tuple[int, str]:
    data = s.client.read_data_by_identifier([0x0100]).service_data.values[0x0100]
    return data[0], data[1:].rstrip(b"\0").decode()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    tmp = tmp_path_factory.mktemp("uds")
    channel = f"uds-{os.getpid()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", SWINGHIL_BUS_DIR=str(tmp / "bus"))
    key_file = tmp / "uds-key.toml"
    key_file.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{SECRET.hex()}"\n'
                        f"level = {LEVEL}\n")
    config = tmp / "service.toml"
    config.write_text(settings_toml(key_file, tmp / "faults.json"))
    (tmp / "scenario.toml").write_text(SCENARIO)
    mp = pytest.MonkeyPatch()
    mp.setenv("SWINGHIL_BUS_DIR", str(tmp / "bus"))
    bus = can.Bus(interface="swinghil", channel=channel)
    notifier = can.Notifier(bus, [])
    stack = isotp.NotifierBasedCanStack(
        bus, notifier, address=isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                             source_address=TESTER,
                                             target_address=CONTROLLER),
        params={"blocksize": 4, "stmin": 2, "tx_padding": 0x55})
    conn = PythonIsoTpConnection(stack)
    s = Session(tmp, channel, config, env, None, None, bus,  # type: ignore[arg-type]
                Client(conn, config=client_config()), conn)
    s.controller = s.start_controller()
    time.sleep(1.0)
    s.emulator = subprocess.Popen(
        [PY, "-m", "hil.cli", "emulator", "--interface", "swinghil", "--channel", channel,
         "--scenario", str(tmp / "scenario.toml"), "--out", str(tmp / "truth.csv")],
        stdout=(tmp / "emulator.log").open("w"), stderr=subprocess.STDOUT, env=env)
    s.client.open()
    try:
        # the server answers once the controller's loop runs; ACTIVE once the plant sends
        wait_for(lambda: _answers(s), 120.0, "the controller's UDS server")
        wait_for(lambda: state_of(s)[0] == 1, 120.0, "ACTIVE")
        yield s
    finally:
        s.client.close()
        notifier.stop()
        for p in (s.emulator, s.controller):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
        bus.shutdown()
        mp.undo()


def _answers(s: Session) -> bool:
    try:
        s.client.tester_present()
        return True
    except Exception:  # noqa: BLE001 - not up yet
        return False


def raw(s: Session, payload: bytes, timeout_s: float = 2.0) -> bytes | None:
    """Send ``payload`` physically and return the response (None: none came)."""
    s.conn.empty_rxqueue()
    s.conn.send(payload)
    return s.conn.wait_frame(timeout=timeout_s)


def functional(s: Session, payload: bytes, timeout_s: float = 1.0) -> bytes | None:
    """Send ``payload`` as a functional single frame on 0x18DB33F1; the physical response."""
    s.conn.empty_rxqueue()
    s.bus.send(can.Message(arbitration_id=0x18DB33F1, is_extended_id=True,
                           data=bytes([len(payload), *payload]).ljust(8, b"\x55")))
    return s.conn.wait_frame(timeout=timeout_s)


# -- identification and live data ---------------------------------------------------------

def test_identification_and_live_data(session: Session) -> None:
    from hil import version

    c = session.client
    v = c.read_data_by_identifier([0xF195]).service_data.values
    assert v[0xF195] == version()
    v = c.read_data_by_identifier([0xF18C]).service_data.values
    assert v[0xF18C] == "excavator-1"
    assert c.read_data_by_identifier([0xF190]).service_data.values[0xF190] == "excavator-1"
    v = c.read_data_by_identifier([0xF1A0]).service_data.values
    from dbc import DEFAULT_DBC

    assert v[0xF1A0] == hashlib.sha256(DEFAULT_DBC.read_bytes()).digest()
    assert c.read_data_by_identifier([0xF1A1]).service_data.values[0xF1A1] == "arc-n"
    assert len(c.read_data_by_identifier([0xF1A2]).service_data.values[0xF1A2]) == 32
    # several DIDs in one request, a multi-frame response through the tester's flow control
    v = c.read_data_by_identifier([0x0101, 0x0102, 0x0110, 0x0111, 0x0112, 0x0113, 0x0114,
                                   0x0115]).service_data.values
    time.sleep(0.3)
    later = c.read_data_by_identifier([0x0101]).service_data.values[0x0101]
    assert later - v[0x0101] >= 300  # uptime [ms]
    rejects = struct.unpack(f">{len(REASONS)}I", v[0x0102])  # E2E rejects per reason
    assert all(n >= 0 for n in rejects)
    assert 0.0 < v[0x0111] < 400.0 and 0.0 < v[0x0112] < 400.0  # the plant's pressures [bar]
    assert v[0x0113] == pytest.approx(v[0x0111] - v[0x0112], abs=20.0)
    assert abs(v[0x0110]) < 1.0  # omega [rad/s]
    assert 0.0 <= v[0x0114] <= 1000.0 and 0.0 <= v[0x0115] <= 1000.0
    assert state_of(session)[0] == 1  # ACTIVE


def test_sessions_tester_present_and_functional_requests(session: Session) -> None:
    c = session.client
    r = c.change_session(3)
    assert r.service_data.session_echo == 3
    assert r.service_data.p2_server_max == pytest.approx(0.050)
    assert r.service_data.p2_star_server_max == pytest.approx(5.0)
    c.tester_present()
    # suppressPosRspMsgIndicationBit: no response
    assert raw(session, bytes([0x3E, 0x80]), timeout_s=0.5) is None
    # functional TesterPresent answered physically; a functional unknown service is silent
    assert functional(session, bytes([0x3E, 0x00])) == bytes([0x7E, 0x00])
    assert functional(session, bytes([0x85, 0x01])) is None
    c.change_session(1)


def test_negative_responses(session: Session) -> None:
    c = session.client
    assert raw(session, bytes([0x85, 0x01])) == bytes([0x7F, 0x85, 0x11])  # not supported
    assert raw(session, bytes([0x10, 0x02])) == bytes([0x7F, 0x10, 0x12])  # programming
    assert raw(session, bytes([0x10, 0x01, 0x00])) == bytes([0x7F, 0x10, 0x13])
    assert raw(session, bytes([0x22, 0xF1])) == bytes([0x7F, 0x22, 0x13])
    c.set_config("data_identifiers", {**c.config["data_identifiers"], 0x7777: Num(">I")})
    with pytest.raises(NegativeResponseException) as e:  # a DID this server does not have
        c.read_data_by_identifier([0x7777])
    assert nrc(e) == 0x31
    # SecurityAccess only in the extended session
    assert raw(session, bytes([0x27, LEVEL])) == bytes([0x7F, 0x27, 0x7F])
    # ECUReset needs security (0x33); WriteDataByIdentifier too
    with pytest.raises(NegativeResponseException) as e:
        c.ecu_reset(1)
    assert nrc(e) == 0x33
    with pytest.raises(NegativeResponseException) as e:
        c.write_data_by_identifier(0x0120, 2.0)
    assert nrc(e) == 0x33
    # ReadDTCInformation: an unknown sub-function, a DTC not in the table
    assert raw(session, bytes([0x19, 0x42, 0xFF])) == bytes([0x7F, 0x19, 0x12])
    assert raw(session, bytes([0x19, 0x04, 0x12, 0x34, 0x56, 0x01])) == bytes([0x7F, 0x19,
                                                                              0x31])
    assert raw(session, bytes([0x14, 0x00, 0x00, 0x01])) == bytes([0x7F, 0x14, 0x31])
    assert raw(session, bytes([0x31, 0x01, 0x99, 0x99])) == bytes([0x7F, 0x31, 0x31])


def malformed_frames(rng: random.Random, n: int) -> list[bytes]:
    """ISO-TP frames that break the protocol (ISO 15765-2 N_PCI): first frames shorter than a
    single frame could carry, an escape first frame beyond 4095 bytes, consecutive frames
    without a first frame or out of sequence, flow control frames nobody waits for, single
    frames of length 0 or > 7, and random bytes."""
    fixed = [
        bytes([0x10, 0x03, 1, 2, 3, 4, 5, 6]),  # FF_DL 3: fits a single frame
        bytes([0x10, 0x00, 0x00, 0x01, 0x00, 0x00, 1, 2]),  # escape FF_DL 65536 (overflow)
        bytes([0x21, 1, 2, 3, 4, 5, 6, 7]),  # a CF with no FF
        bytes([0x10, 0x14, 0x22, 0xF1, 0x95, 0, 0, 0]),  # an FF, then the wrong sequence:
        bytes([0x23, 1, 2, 3, 4, 5, 6, 7]),
        bytes([0x30, 0x00, 0x00]),  # an FC while nothing is sent
        bytes([0x00]), bytes([0x08, 1, 2, 3, 4, 5, 6, 7]),  # SF_DL 0 and 8
        bytes([0x07, 0x22]),  # SF_DL 7 in a 2-byte frame
        b"",
    ]
    out = list(fixed)
    while len(out) < n:
        out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
    return out


def test_fuzzed_iso_tp_frames_are_dropped_and_the_loop_stays_active(session: Session) -> None:
    rng = random.Random(28)
    before = session.client.read_data_by_identifier([0x0103]).service_data.values[0x0103]
    for k, data in enumerate(malformed_frames(rng, 600)):
        fid = 0x18DB33F1 if k % 5 == 4 else 0x18DA21F1  # physical and functional ids
        session.bus.send(can.Message(arbitration_id=fid, is_extended_id=True, data=data))
        if k % 50 == 49:
            time.sleep(0.02)  # ~1000 frames/s, not a burst the sockets drop
    # the server answers again once the requests among the frames are served or dropped
    wait_for(lambda: _answers(session), 30.0, "the server after the fuzzed frames")
    after = session.client.read_data_by_identifier([0x0103]).service_data.values[0x0103]
    requests, _rate_limited, malformed, _queue_dropped = after
    assert malformed > before[2], (before, after)  # counted, dropped
    assert requests > before[0]  # the random single frames that were requests were answered
    assert state_of(session)[0] == 1  # the loop never left ACTIVE
    assert session.controller.poll() is None


def test_self_test_answers_after_response_pending(session: Session,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    c = session.client
    with caplog.at_level(logging.DEBUG):
        r = c.start_routine(0x0202)
    # the watch takes longer than P2server: udsoncan saw responsePending 0x78 first
    assert any("Server requested to wait" in m and "0x78" in m for m in caplog.messages), \
        caplog.messages[-10:]
    result = r.service_data.routine_status_record
    # overall, then one byte per input: every input fresh and valid (a loaded machine's plant
    # may skip a frame, which the receiver rejects as a counter jump: bit 0x04, then a fail)
    assert len(result) == 5 and all(b & 0x03 == 0 for b in result[1:]), result
    assert result[0] == (1 if any(result[1:]) else 0)
    assert c.get_routine_result(0x0202).service_data.routine_status_record == result


def test_hold_valve_neutral(session: Session) -> None:
    c = session.client
    with pytest.raises(NegativeResponseException) as e:  # only in the extended session
        c.start_routine(0x0201)
    assert nrc(e) == 0x22
    c.change_session(3)
    assert c.start_routine(0x0201).service_data.routine_status_record == b"\x01"
    wait_for(lambda: state_of(session) == (2, "diagnostic routine"), 10.0, "SAFE on hold")
    c.tester_present()
    assert c.stop_routine(0x0201).service_data.routine_status_record == b"\x00"
    wait_for(lambda: state_of(session)[1] != "diagnostic routine", 10.0, "the hold released")
    c.change_session(1)


def test_security_access_wrong_key_then_attempts_exceeded_and_the_delay(
        session: Session) -> None:
    c = session.client
    c.change_session(3)
    seed = c.request_seed(LEVEL).service_data.seed
    assert len(seed) == 4
    bad = bytes(b ^ 0xFF for b in key_for(LEVEL, seed))
    with pytest.raises(NegativeResponseException) as e:
        c.send_key(LEVEL + 1, bad)
    assert nrc(e) == 0x35
    seed = c.request_seed(LEVEL).service_data.seed
    with pytest.raises(NegativeResponseException) as e:
        c.send_key(LEVEL + 1, bytes(b ^ 0xFF for b in key_for(LEVEL, seed)))
    assert nrc(e) == 0x36
    t0 = time.monotonic()
    with pytest.raises(NegativeResponseException) as e:
        c.request_seed(LEVEL)
    assert nrc(e) == 0x37  # requiredTimeDelayNotExpired
    while True:  # the delay: seeds refused until it passed
        try:
            c.request_seed(LEVEL)
            break
        except NegativeResponseException as exc:
            assert exc.response.code == 0x37
            c.tester_present()
            time.sleep(0.2)
    assert time.monotonic() - t0 >= DELAY_S * 0.9
    # sendKey without a seed: requestSequenceError
    assert raw(session, bytes([0x27, LEVEL + 1, 1, 2, 3, 4])) in (
        bytes([0x7F, 0x27, 0x24]), bytes([0x7F, 0x27, 0x35]))
    c.unlock_security_access(LEVEL)
    wait_for(lambda: state_of(session)[0] == 1, 20.0, "ACTIVE again")
    # while ACTIVE: a hard reset and a payload write are refused
    with pytest.raises(NegativeResponseException) as e:
        c.ecu_reset(1)
    assert nrc(e) == 0x22
    with pytest.raises(NegativeResponseException) as e:
        c.write_data_by_identifier(0x0120, 2.0)
    assert nrc(e) == 0x22
    with pytest.raises(NegativeResponseException) as e:  # out of range
        c.write_data_by_identifier(0x0120, 1e6)
    assert nrc(e) == 0x31


def test_killed_emulator_leaves_a_dtc_with_its_freeze_frame(session: Session) -> None:
    c = session.client
    c.tester_present()
    assert session.emulator is not None
    session.emulator.kill()
    session.emulator.wait(timeout=10)
    wait_for(lambda: state_of(session)[0] == 2, 20.0, "SAFE after the plant died")
    c.tester_present()

    def count() -> int:
        return c.get_number_of_dtc_by_status_mask(0x09).service_data.dtc_count

    wait_for(lambda: count() > 0, 20.0, "a DTC")
    dtcs = c.get_dtc_by_status_mask(0x09).service_data.dtcs
    from hil.diag.dtc import dtc_by_key

    stale = dtc_by_key()["swing_state_stale"].uds_dtc
    assert stale in {d.id for d in dtcs}, [hex(d.id) for d in dtcs]
    d = next(d for d in dtcs if d.id == stale)
    assert d.status.test_failed and d.status.confirmed
    snap = c.get_dtc_snapshot_by_dtc_number(stale, record_number=1).service_data.dtcs[0]
    values = {s.did: s.data for s in snap.snapshots}
    live = c.read_data_by_identifier([0x0110, 0x0111, 0x0112]).service_data.values
    # the freeze frame holds the last inputs: the newest valid frames, which stay the latest
    assert values[0xDF04] == pytest.approx(live[0x0111], abs=5.0)
    assert values[0xDF05] == pytest.approx(live[0x0112], abs=5.0)
    assert values[0xDF02] == pytest.approx(live[0x0110], abs=0.05)
    assert values[0xDF01] in (1, 2)  # ACTIVE when the fault came, SAFE at its tick
    assert b"SWING_STATE" in values[0xDF06] or b"stale" in values[0xDF06]
    # the self-test now finds the sensor inputs stale (SWING_STATE, MOTOR_PRESSURES,
    # LINK_ANGLES; OPERATOR_CMD, 4 times slower, may not be stale yet)
    result = c.start_routine(0x0202).service_data.routine_status_record
    assert result[0] == 1 and all(b & 0x01 for b in result[1:4]), result
    c.tester_present()
    # not ACTIVE any more: the payload estimate is written (secured, from the unlock above)
    c.change_session(3)
    c.unlock_security_access(LEVEL)
    c.write_data_by_identifier(0x0120, 2.5)
    got = c.read_data_by_identifier([0x0120]).service_data.values[0x0120]
    assert got == pytest.approx(2.5)


def diag(session: Session, capsys: pytest.CaptureFixture, *words: str) -> tuple[int, str]:
    """``hil diag --json WORDS`` in this process (the tester the command line gives)."""
    from hil.cli import main

    capsys.readouterr()
    code = main(["diag", "--interface", "swinghil", "--channel", session.channel,
                 "--timeout", "5", "--json", *words])
    return code, capsys.readouterr().out


def test_hil_diag_reads_identity_dtcs_and_a_did(session: Session,
                                                capsys: pytest.CaptureFixture) -> None:
    from hil import version
    from hil.diag.dtc import dtc_by_key

    session.client.tester_present()
    levels = {n: logging.getLogger(n).level for n in ("UdsClient", "Connection")}
    code, out = diag(session, capsys, "info")
    assert code == 0
    info = json.loads(out)
    assert info["0xF195"]["value"] == version()
    assert info["0xF18C"]["value"] == "excavator-1"
    assert info["0x0100"]["value"]["state"] == "SAFE"
    code, out = diag(session, capsys, "dtc")
    rows = json.loads(out)["dtcs"]
    stale = next(r for r in rows if r["key"] == "swing_state_stale")
    d = dtc_by_key()["swing_state_stale"]
    assert (stale["spn"], stale["fmi"], stale["dtc"]) == (d.spn, d.fmi, f"0x{d.uds_dtc:06X}")
    assert stale["confirmed"] and 0.0 < stale["freeze_frame"]["p1"] < 400.0
    code, out = diag(session, capsys, "read", "0111")
    assert json.loads(out)["value"] == pytest.approx(
        session.client.read_data_by_identifier([0x0111]).service_data.values[0x0111])
    code, out = diag(session, capsys, "routine", "self-test")
    st = json.loads(out)
    assert code == 0 and not st["passed"] and st["inputs"]["SWING_STATE"]["stale_or_missing"]
    code, out = diag(session, capsys, "routine", "hold-neutral", "--hold-s", "1")
    assert code == 0 and json.loads(out)["released"]
    # a DID the server does not have: one line, exit 2, no traceback
    from hil.cli import main

    capsys.readouterr()
    code = main(["diag", "--interface", "swinghil", "--channel", session.channel, "read",
                 "7777"])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().splitlines() == [
        "hil diag: error: ReadDataByIdentifier 0x7777: negative response RequestOutOfRange "
        "(0x31)"], err
    # run in this process, the command leaves udsoncan's log levels as it found them (a
    # later test's caplog then still sees udsoncan's responsePending line)
    assert {n: logging.getLogger(n).level for n in levels} == levels


def test_hard_reset_restarts_and_the_fault_memory_keeps_its_history(session: Session) -> None:
    c = session.client
    c.tester_present()
    c.ecu_reset(1)
    assert session.controller.wait(timeout=30) == 75, session.log()
    session.controller = session.start_controller()  # what systemd does on that exit code
    wait_for(lambda: _answers(session), 120.0, "the restarted server")
    from hil.diag.dtc import dtc_by_key

    stale = dtc_by_key()["swing_state_stale"].uds_dtc
    dtcs = c.get_dtc_by_status_mask(0xFF).service_data.dtcs
    assert stale in {d.id for d in dtcs}  # kept across the restart
    assert next(d for d in dtcs if d.id == stale).status.confirmed
    c.clear_dtc(0xFFFFFF)
    assert stale not in {d.id for d in c.get_dtc_by_status_mask(0x08).service_data.dtcs}
