"""UDS over the kernel's ISO-TP (the ``can-isotp`` module) on a real SocketCAN vcan0.

Run: ``tools/vcan-vm -- python -m pytest -m vcan tests/vcan/test_vcan_uds.py -q
-p no:hypothesispytest``. One controller process (lockstep, no plant: the diagnostic server
does not need one) opens its ``CAN_ISOTP`` sockets on vcan0; the tester is udsoncan over the
kernel's ISO-TP socket too (``IsoTPSocketConnection``), so both ends' segmentation, flow
control and STmin are the kernel's. The same client session as tests/hil/uds (a few
services): identity and a multi-frame read, a negative response, a functional request,
SecurityAccess with a wrong key then the right one, the fault memory, a hard reset (exit 75).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

SECRET = bytes(range(32))
LEVEL = 1


def key_for(level: int, seed: bytes, params: object = None) -> bytes:
    return hmac.new(SECRET, bytes(seed), hashlib.sha256).digest()[:4]


def _modprobe() -> None:
    """Load the kernel's ISO-TP module (root in the VM); skip where it cannot be loaded."""
    import socket

    if shutil.which("modprobe") is not None:
        subprocess.run(["modprobe", "can-isotp"], capture_output=True, check=False)
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_ISOTP).close()
    except (OSError, AttributeError) as exc:
        msg = f"the kernel's can-isotp module is not available: {exc}"
        if os.environ.get("VCAN_VM_GUEST") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture(scope="module")
def controller(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[object, Path]]:
    _modprobe()
    tmp = tmp_path_factory.mktemp("vcan-uds")
    key = tmp / "key.toml"
    key.write_text(f'algorithm = "hmac-sha256"\nsecret_hex = "{SECRET.hex()}"\nlevel = 1\n')
    settings = tmp / "service.toml"
    settings.write_text(f'[uds]\nkey_file = "{key}"\nsecurity_attempts_max = 3\n'
                        f'[diagnostics]\nfault_memory_file = "{tmp / "faults.json"}"\n')
    log = tmp / "controller.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "controller", "--interface", "socketcan",
         "--channel", "vcan0", "--lockstep", "--no-telemetry", "--config", str(settings)],
        stdout=log.open("w"), stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        deadline = time.monotonic() + 600
        while "through the kernel's ISO-TP sockets" not in log.read_text():
            assert proc.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.5)
        yield proc, log
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_a_client_session_through_the_kernels_iso_tp(controller) -> None:
    import isotp
    import udsoncan
    from udsoncan.client import Client
    from udsoncan.connections import IsoTPSocketConnection
    from udsoncan.exceptions import NegativeResponseException

    from hil import version

    proc, log = controller

    class Ascii(udsoncan.DidCodec):
        def decode(self, data: bytes) -> str:
            return bytes(data).decode()

        def __len__(self) -> int:
            raise udsoncan.DidCodec.ReadAllRemainingData

    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {0xF195: Ascii, 0xF18C: Ascii, 0x0100: udsoncan.AsciiCodec(33)}
    cfg["security_algo"] = key_for
    cfg["request_timeout"] = cfg["p2_timeout"] = 20.0  # Python is ~40x slower in the VM
    cfg["use_server_timing"] = False
    address = isotp.Address(isotp.AddressingMode.NormalFixed_29bits, source_address=0xF1,
                            target_address=0x21)
    conn = IsoTPSocketConnection("vcan0", address)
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
        func.bind("vcan0", isotp.Address(isotp.AddressingMode.Normal_29bits,
                                         txid=0x18DB33F1, rxid=0x18DBF133))
        conn.empty_rxqueue()
        func.send(bytes([0x3E, 0x00]))
        assert conn.wait_frame(timeout=20) == bytes([0x7E, 0x00])
        func.close()
        seed = c.request_seed(LEVEL).service_data.seed
        with pytest.raises(NegativeResponseException) as e:
            c.send_key(LEVEL + 1, bytes(b ^ 0xFF for b in key_for(LEVEL, seed)))
        assert e.value.response.code == 0x35
        c.unlock_security_access(LEVEL)
        assert c.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count >= 0
        c.ecu_reset(1)  # not ACTIVE (no plant): the hard reset is granted
    assert proc.wait(timeout=120) == 75, log.read_text()[-3000:]
