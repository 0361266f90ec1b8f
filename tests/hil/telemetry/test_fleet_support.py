"""Helpers of the security and fleet tests (no tests here): free loopback ports, throw-away
TLS certificates, shipped Zenoh configs rewritten onto those ports and certificates, ``hil``
processes, and a stand-alone "outsider" process that tries to publish and to answer status."""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import json5
import pytest

from hil.telemetry.zenoh_config import SHIPPED_CONFIG_DIR

PY = sys.executable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str, step_s: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(step_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def make_certs(folder: Path, clients: tuple[str, ...]) -> dict[str, Path]:
    """A CA, a router certificate for 127.0.0.1/localhost and one client certificate per
    common name in ``clients``; returns name -> path (``ca``, ``router.pem``, ``router.key``,
    ``<cn>.pem``, ``<cn>.key``). Skips the test without the ``cryptography`` package."""
    x509 = pytest.importorskip("cryptography.x509", reason="needs the cryptography package "
                               "(pip install 'swing-hil[test]')")
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)

    def name(cn: str) -> Any:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def builder(subject: str, issuer: Any, key: Any) -> Any:
        return (x509.CertificateBuilder().subject_name(name(subject)).issuer_name(issuer)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(hours=2)))

    out: dict[str, Path] = {}

    def write(stem: str, key: Any, cert: Any) -> None:
        (folder / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        out[f"{stem}.pem"] = folder / f"{stem}.pem"
        if key is not None:
            (folder / f"{stem}.key").write_bytes(key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption()))
            out[f"{stem}.key"] = folder / f"{stem}.key"

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (builder("swing-hil test CA", name("swing-hil test CA"), ca_key)
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                       crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False,
                                       decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    write("ca", None, ca)
    out["ca"] = out["ca.pem"]
    for cn, server in (("router", True), *((c, False) for c in clients)):
        key = ec.generate_private_key(ec.SECP256R1())
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        cert = (builder("swing-hil-router" if server else cn, ca.subject, key)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                .add_extension(x509.SubjectAlternativeName(
                    [x509.DNSName("localhost"),
                     x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        write(cn, key, cert)
    return out


def shipped(name: str) -> dict[str, Any]:
    return json5.loads((SHIPPED_CONFIG_DIR / name).read_text())


def write_config(path: Path, cfg: dict[str, Any]) -> Path:
    path.write_text(json.dumps(cfg, indent=2))
    return path


def router_config(folder: Path, certs: dict[str, Path], tls_port: int, tcp_port: int) -> Path:
    """The shipped fleet router config on these ports with these certificates."""
    cfg = shipped("zenoh-router-fleet-tls.json5")
    cfg["listen"]["endpoints"] = [f"tls/127.0.0.1:{tls_port}", f"tcp/127.0.0.1:{tcp_port}"]
    tls = cfg["transport"]["link"]["tls"]
    tls.update(root_ca_certificate=str(certs["ca"]), listen_certificate=str(certs["router.pem"]),
               listen_private_key=str(certs["router.key"]))
    return write_config(folder / "router.json5", cfg)


def tls_client_config(folder: Path, certs: dict[str, Path], cn: str | None, port: int,
                      name: str) -> Path:
    """The shipped gateway TLS client config to 127.0.0.1:port, presenting ``cn``'s
    certificate (None: no client certificate)."""
    cfg = shipped("zenoh-gateway-tls-client.json5")
    cfg["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    tls = cfg["transport"]["link"]["tls"]
    tls["root_ca_certificate"] = str(certs["ca"])
    if cn is None:
        for k in ("connect_certificate", "connect_private_key", "enable_mtls"):
            tls.pop(k, None)
    else:
        tls.update(connect_certificate=str(certs[f"{cn}.pem"]),
                   connect_private_key=str(certs[f"{cn}.key"]))
    return write_config(folder / f"{name}.json5", cfg)


def hil(*args: str, log: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """``hil ARGS`` as a process of its own, output into ``log``."""
    return subprocess.Popen([PY, "-m", "hil.cli", *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT,
                            env=dict(env or os.environ, PYTHONUNBUFFERED="1"))


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


#: an outsider: a Zenoh session of its own that, for ``duration`` seconds, publishes forged
#: records (and 64 KB blobs) on a machine's telemetry key, declares a status queryable and a
#: liveliness token for it; prints one JSON line when set up and one with its counts at the end
OUTSIDER = r'''
import json, sys, threading, time, zenoh
cfg_text, machine, duration = sys.argv[1], sys.argv[2], float(sys.argv[3])
what = set(sys.argv[4].split(","))
try:
    session = zenoh.open(zenoh.Config.from_json5(cfg_text))
except Exception as exc:
    print(json.dumps({"connected": False, "error": str(exc)[:200]}), flush=True)
    sys.exit(0)
key = f"swing-hil/{machine}"
def answer(q):
    q.reply(f"{key}/controller/status", json.dumps({"state": "ACTIVE", "machine_id": machine,
            "forged": True}))
    q.drop()
if "status" in what:
    qbl = session.declare_queryable(f"{key}/controller/status", answer)
if "token" in what:
    tok = session.liveliness().declare_token(f"{key}/controller/alive")
pub = session.declare_publisher(f"{key}/controller/telemetry")
print(json.dumps({"connected": True, "zid": str(session.zid())}), flush=True)
n = 0
t_end = time.monotonic() + duration
blob = json.dumps({"schema": 1, "seq": 0, "t_mono": 0.0, "state": "ACTIVE", "forged": True,
                   "pad": "x" * 65000})
while time.monotonic() < t_end and "put" in what:
    pub.put(json.dumps({"schema": 1, "seq": 10**6 + n, "t_mono": 0.0, "state": "ACTIVE",
                        "forged": True}))
    if n % 10 == 0:
        pub.put(blob)
    n += 1
    time.sleep(0.005)
while time.monotonic() < t_end:
    time.sleep(0.05)
print(json.dumps({"puts": n}), flush=True)
session.close()
'''


def outsider(config: dict[str, Any], machine: str, duration_s: float,
             what: str = "put,status,token") -> subprocess.Popen:
    """Start the outsider process (see :data:`OUTSIDER`; ``what``: which of put, status,
    token it forges); read its first line to know it is set up."""
    return subprocess.Popen([PY, "-c", OUTSIDER, json.dumps(config), machine, str(duration_s),
                             what], stdout=subprocess.PIPE, text=True)


def loopback_config(mode: str, connect: list[str], listen: list[str] | None = None,
                    **extra: Any) -> dict[str, Any]:
    return {"mode": mode, "connect": {"endpoints": connect},
            "listen": {"endpoints": listen or []},
            "scouting": {"multicast": {"enabled": False}}, **extra}
