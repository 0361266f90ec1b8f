"""The UDS server's parts in one process, fast: the key file, the attempt counter and its
delay, the S3 session timeout, the [uds] settings, single-frame parsing and the rate limit.
(The protocol itself is tested against udsoncan and can-isotp in test_uds_session.py.)"""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service
from hil.deploy.gateway import GatewayConfigError, load_gateway_config
from hil.service.config import ConfigError, UdsConfig
from hil.uds.dids import Identity
from hil.uds.security import KeyFile, KeyFileError, SecurityAccess, compute_key, load_key_file
from hil.uds.server import UdsServer
from hil.uds.transport import single_frame_payload

SECRET_HEX = "00112233445566778899aabbccddeeff"


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_key_file_is_checked_in_one_line(tmp_path: Path) -> None:
    good = tmp_path / "key.toml"
    good.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{SECRET_HEX}"\nlevel = 3\n')
    k = load_key_file(good)
    assert k.level == 3 and k.secret == bytes.fromhex(SECRET_HEX)
    assert SECRET_HEX not in repr(k)  # never printed
    for body, words in ((f'secret_hex = "{SECRET_HEX[:10]}"', "16..64 bytes"),
                        ('secret_hex = "zz"', "hex digits"),
                        (f'secret_hex = "{SECRET_HEX}"\nlevel = 2', "must be odd"),
                        (f'secret_hex = "{SECRET_HEX}"\nlevle = 1', "did you mean"),
                        (f'algorithm = "xor"\nsecret_hex = "{SECRET_HEX}"', "one of")):
        bad = tmp_path / "bad.toml"
        bad.write_text(body + "\n")
        with pytest.raises(KeyFileError) as e:
            load_key_file(bad)
        msg = str(e.value)
        assert str(bad) in msg and words in msg and "\n" not in msg, msg


def test_invalid_keys_then_the_delay() -> None:
    clock = Clock()
    sec = SecurityAccess(KeyFile("hmac-sha256", bytes(16)), attempts_max=2, delay_s=10.0,
                         clock=clock)
    seed = sec.request_seed()
    assert sec.send_key(b"\0\0\0\0" if compute_key(sec.key_file, seed) != bytes(4)
                        else b"\1\1\1\1") == "invalid"
    assert not sec.delay_active()
    sec.request_seed()
    assert sec.send_key(b"\xff\xff\xff\xff") in ("exceeded", "ok")
    assert sec.delay_active() and not sec.unlocked
    clock.t += 9.9
    assert sec.delay_active()
    clock.t += 0.2
    assert not sec.delay_active()
    seed = sec.request_seed()
    assert sec.send_key(compute_key(sec.key_file, seed)) == "ok" and sec.unlocked
    assert sec.request_seed() == bytes(4)  # unlocked: a zero seed


@pytest.fixture(scope="module")
def running():
    r = build_service(ServiceSetup(load_controller_params(), lockstep=True),
                      can.Bus(interface="virtual", channel="uds-parts"))
    yield r
    r.close()


def _server(running, clock: Clock, **cfg: object) -> UdsServer:
    identity = Identity("0", "m", "00" * 32, "p", "00" * 32)
    c = UdsConfig(**cfg)  # type: ignore[arg-type]
    return UdsServer(running.service, identity, c,
                     SecurityAccess(None, c.security_attempts_max, c.security_delay_s),
                     clock=clock, sleep=lambda s: None)


def test_the_session_times_out_and_releases_the_neutral_hold(running) -> None:
    running.service.hold_neutral.clear()
    clock = Clock()
    srv = _server(running, clock, s3_server_s=5.0)
    assert srv.handle(bytes([0x10, 0x03]))[:2] == bytes([0x50, 0x03])
    assert srv.handle(bytes([0x31, 0x01, 0x02, 0x01])) == bytes([0x71, 0x01, 0x02, 0x01, 1])
    assert running.service.hold_neutral.is_set()
    clock.t += 4.0
    srv.handle(bytes([0x3E, 0x00]))  # TesterPresent keeps the session
    clock.t += 4.0
    srv.poll()
    assert running.service.hold_neutral.is_set() and srv.session == 0x03
    clock.t += 1.1
    srv.poll()  # S3 expired: default session, the hold released
    assert srv.session == 0x01 and not running.service.hold_neutral.is_set()
    assert srv.counters.session_timeouts == 1


def test_requests_beyond_the_rate_are_dropped_and_counted(running) -> None:
    clock = Clock()
    srv = _server(running, clock, max_requests_per_s=10.0)
    answers = [srv.handle(bytes([0x3E, 0x00])) for _ in range(25)]
    assert answers.count(bytes([0x7E, 0x00])) == 10 and srv.counters.rate_limited == 15
    clock.t += 0.5  # half a second refills five
    answers = [srv.handle(bytes([0x3E, 0x00])) for _ in range(10)]
    assert answers.count(bytes([0x7E, 0x00])) == 5


def test_without_a_key_file_security_access_is_refused(running) -> None:
    srv = _server(running, Clock())
    srv.handle(bytes([0x10, 0x03]))
    assert srv.handle(bytes([0x27, 0x01])) == bytes([0x7F, 0x27, 0x22])


def test_single_frames_are_parsed_by_their_length() -> None:
    assert single_frame_payload(bytes([0x02, 0x3E, 0x00, 0xCC])) == bytes([0x3E, 0x00])
    for bad in (b"", bytes([0x00]), bytes([0x08, 1, 2, 3, 4, 5, 6, 7]), bytes([0x03, 1]),
                bytes([0x10, 0x08, 1, 2, 3, 4, 5, 6]), bytes([0x21, 1])):
        assert single_frame_payload(bad) is None, bad.hex()


def test_the_uds_settings_come_from_the_configuration(tmp_path: Path) -> None:
    f = tmp_path / "service.toml"
    f.write_text('[uds]\nkey_file = "keys/k.toml"\ns3_server_s = 2.5\n'
                 '[diagnostics]\nfault_memory_file = "faults.json"\n')
    cfg = load_gateway_config(f)
    assert cfg.uds.key_file == str(tmp_path / "keys" / "k.toml")  # relative to the file
    assert cfg.uds.s3_server_s == 2.5 and cfg.fault_memory_path() == tmp_path / "faults.json"
    assert not cfg.is_gateway  # a bench's settings with diagnostics: still a bench file
    f.write_text("[uds]\ns3_server = 2.5\n")
    with pytest.raises(GatewayConfigError, match="did you mean"):
        load_gateway_config(f)
    f.write_text("[uds]\naddress = 300\n")
    with pytest.raises(GatewayConfigError, match=r"uds\.address must be an integer"):
        load_gateway_config(f)
    with pytest.raises(ConfigError):
        UdsConfig(s3_server_s=float("nan"))


def test_the_server_follows_the_controllers_claimed_address() -> None:
    """With a J1939 node, requests are served at the address it holds now (a lost claim
    moves the controller to another): udsoncan over can-isotp as the tester."""
    import threading

    import isotp
    import udsoncan
    from udsoncan.client import Client
    from udsoncan.connections import PythonIsoTpConnection
    from udsoncan.exceptions import TimeoutException

    from hil.uds.sidecar import uds_sidecar

    claimed = [0x21]
    made: list = []
    channel = "uds-follow"
    setup = ServiceSetup(load_controller_params(), lockstep=True, sidecars=(uds_sidecar(
        UdsConfig(), machine_id="m", dbc_sha256="00" * 32, made=made,
        address_of=lambda _s: (lambda: claimed[0])),))
    r = build_service(setup, can.Bus(interface="virtual", channel=channel))
    r.start()
    loop = threading.Thread(target=r.run, daemon=True)
    loop.start()
    bus = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(bus, [])
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["request_timeout"] = cfg["p2_timeout"] = 2.0

    def client(target: int) -> Client:
        return Client(PythonIsoTpConnection(isotp.NotifierBasedCanStack(
            bus, notifier, address=isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                                 source_address=0xF1,
                                                 target_address=target))), config=cfg)

    try:
        with client(0x21) as c:
            c.tester_present()
        claimed[0] = 0x85  # the node lost 0x21 and claimed 0x85
        time.sleep(0.3)
        with client(0x85) as c:
            c.tester_present()
        with client(0x21) as c, pytest.raises(TimeoutException):
            c.tester_present()
        assert made[0].address == 0x85 and made[0].counters["other_destination"] >= 1
    finally:
        notifier.stop()
        bus.shutdown()
        r.stop()
        loop.join(timeout=5)
        r.close()


def test_a_frame_flood_is_cut_on_the_tick_thread_before_it_wakes_the_server() -> None:
    from hil.can.routes import Routes
    from hil.uds.transport import RoutedTransport

    routes = Routes()
    tp = RoutedTransport(routes, lambda m: None, address=0x21, tester_address=0xF1,
                         functional_address=0x33, stmin_ms=0, block_size=8,
                         queue_frames=10_000, max_frames_per_s=100.0)
    msg = can.Message(arbitration_id=0x18DA21F1, is_extended_id=True,
                      data=bytes([0x02, 0x3E, 0x00]))
    for _ in range(1000):  # far faster than 100 frames/s
        assert routes.dispatch(msg)
    assert 100 <= len(tp._queue) <= 110 and tp.rate_dropped == 1000 - len(tp._queue)
