"""``hil controller`` with ``[j1939] enabled`` in its own process on a ``swinghil`` bus, and
python-can-j1939 (PyPI ``can-j1939``) as a second ECU in this one: it sees the controller's
address claim, requests Software and ECU Identification and gets them (RTS/CTS to its
address, BAM to global), and wins the contention with a lower NAME, after which the
controller claims its next address. Beside them ``hil emulator --j1939`` claims the plant's
address and closes the loop with the controller. One controller and one emulator process for
the module."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import j1939
import pytest

from hil.app.j1939 import name_of
from hil.can.codec import Codec
from hil.service.config import load_service_config

PGN_SOFT, PGN_ECUID, PGN_AC = 65242, 64965, 60928
MACHINE = "excavator-j1939"


def wait_for(cond, timeout_s: float = 30.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.02)
    return cond()


class SeeingCA(j1939.ControllerApplication):
    """python-can-j1939's controller application, noting each Address Claimed it parses."""

    def __init__(self, name: j1939.Name, address: int) -> None:
        super().__init__(name, address)
        self.claims: list[tuple[int, bytes]] = []

    def _process_addressclaim(self, mid, data, timestamp):
        self.claims.append((mid.source_address, bytes(data)))
        super()._process_addressclaim(mid, data, timestamp)


class Peer:
    def __init__(self, channel: str) -> None:
        self.ecu = j1939.ElectronicControlUnit(max_cmdt_packets=2)
        self.ecu.connect(interface="swinghil", channel=channel)
        self.got: list[tuple[int, int, bytes]] = []
        self.lock = threading.Lock()
        self.ecu.subscribe(self._rx)
        self.cas: list[SeeingCA] = []

    def _rx(self, priority, pgn, sa, timestamp, data) -> None:
        with self.lock:
            self.got.append((pgn, sa, bytes(data)))

    def received(self, pgn: int, source: int) -> list[bytes]:
        with self.lock:
            return [d for p, s, d in self.got if p == pgn and s == source]

    def add(self, name: j1939.Name, address: int) -> SeeingCA:
        ca = SeeingCA(name, address)
        self.ecu.add_ca(controller_application=ca)
        ca.start()
        self.cas.append(ca)
        return ca

    def close(self) -> None:
        for ca in self.cas:
            ca.stop()
        self.ecu.disconnect()
        self.ecu.stop()


@pytest.fixture(scope="module")
def setting(tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[tuple[str, Peer, Path, subprocess.Popen, Path]]:
    tmp = tmp_path_factory.mktemp("j1939-ctl")
    channel = f"j1939-ctl-{uuid.uuid4().hex[:8]}"
    cfg = tmp / "service.toml"
    cfg.write_text("[j1939]\nenabled = true\n")
    peer = Peer(channel)
    peer.add(j1939.Name(identity_number=7), 0x30)  # before the controller: sees its claim
    log = tmp / "controller.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "controller", "--interface", "swinghil",
         "--channel", channel, "--lockstep", "--no-telemetry", "--config", str(cfg),
         "--machine-id", MACHINE, "--duration", "120"],
        stdout=log.open("w"), stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    truth = tmp / "truth.csv"
    scenario = tmp / "short.toml"  # const-flat, 2 s of plant time
    shipped = Path(__file__).resolve().parents[3] / "plant_emulator/scenarios/const-flat.toml"
    scenario.write_text(shipped.read_text().replace("duration_s = 10.0", "duration_s = 2.0"))
    emu = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "emulator", "--interface", "swinghil",
         "--channel", channel, "--lockstep", "--j1939", "--scenario", str(scenario),
         "--out", str(truth)],
        stdout=(tmp / "emulator.log").open("w"), stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        yield channel, peer, cfg, emu, truth
    finally:
        if emu.poll() is None:
            emu.kill()
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        peer.close()
    assert proc.returncode == 0, log.read_text()[-3000:]


def test_the_claim_and_the_identification(setting: tuple[str, Peer, Path]) -> None:
    _channel, peer, cfg, _emu, _truth = setting
    ca = peer.cas[0]
    ours = name_of(load_service_config(cfg), MACHINE).to_bytes()
    assert wait_for(lambda: (0x21, ours) in ca.claims, 60.0)
    assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
    time.sleep(0.3)  # the claim holds after 250 ms
    ca.send_request(0, PGN_SOFT, 0x21)  # to us: RTS/CTS, two packets per CTS
    assert wait_for(lambda: peer.received(PGN_SOFT, 0x21))
    ca.send_request(0, PGN_SOFT, 0xFF)  # to everyone: BAM
    assert wait_for(lambda: len(peer.received(PGN_SOFT, 0x21)) == 2)
    soft = peer.received(PGN_SOFT, 0x21)
    assert soft[0] == soft[1] and len(soft[0]) > 8
    fields = soft[0][1:].split(b"*")
    digest = hashlib.sha256(Codec().path.read_bytes()).hexdigest()
    assert soft[0][0] == 3 and fields[1] == f"dbc-sha256 {digest}".encode()
    assert fields[2] == b"params arc-n"
    ca.send_request(0, PGN_ECUID, 0x21)
    assert wait_for(lambda: peer.received(PGN_ECUID, 0x21))
    assert peer.received(PGN_ECUID, 0x21)[0].split(b"*")[1] == MACHINE.encode()


def test_a_lower_name_wins_and_the_controller_moves(setting: tuple[str, Peer, Path]) -> None:
    _channel, peer, cfg, _emu, _truth = setting
    seer = peer.cas[0]
    ours = name_of(load_service_config(cfg), MACHINE)
    assert wait_for(lambda: (0x21, ours.to_bytes()) in seer.claims, 60.0)
    winner = peer.add(j1939.Name(identity_number=1), 0x21)  # lower than ours: it wins
    assert wait_for(lambda: (0x80, ours.to_bytes()) in seer.claims)
    assert wait_for(lambda: winner.state == j1939.ControllerApplication.State.NORMAL)
    assert winner.device_address == 0x21
    time.sleep(0.3)
    seer.send_request(0, PGN_SOFT, 0x80)  # the controller answers from its new address
    assert wait_for(lambda: peer.received(PGN_SOFT, 0x80))


def test_the_emulator_claims_the_plants_address_and_closes_the_loop(
        setting: tuple[str, Peer, Path, subprocess.Popen, Path]) -> None:
    _channel, peer, _cfg, emu, truth = setting
    assert wait_for(lambda: any(s == 0x11 for s, _n in peer.cas[0].claims), 60.0)
    emu.wait(timeout=120)
    summary = json.loads(truth.with_suffix(".json").read_text())
    assert emu.returncode == 0, summary
    assert summary["j1939"]["state"] == "claimed" and summary["j1939"]["address"] == 0x11
    assert summary["j1939"]["frames_held"] > 0  # nothing went out before the claim stood
    assert summary["valve_cmds_accepted"] > 100  # the controller answered: a closed loop
