"""Loopback is not a trust boundary: a real ``hil controller`` process and an unauthenticated
outsider process on 127.0.0.1 that forges telemetry records (and 64 KB blobs), a status
queryable and a liveliness token for the controller's machine.

- ``secure`` profile: none of it reaches ``hil telemetry record`` (not even in the outsider's
  own peer mesh: the recorder runs as a peer) or the status tool, which gets exactly one
  answer, from the controller's session; an authenticated (mTLS) writer is admitted.
- ``open`` profile (the loopback default): the forgeries do arrive; the recorder refuses the
  foreign records (kept apart, counted per source) and the status tool reports two answers
  as an error instead of picking one.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from hil.telemetry.status import query_status, query_status_replies
from hil.telemetry.wire import TelemetryToolError
from hil.telemetry.zenoh_config import ZenohOptions, build_config
from tests.hil.telemetry.test_fleet_support import (
    PY,
    free_port,
    hil,
    loopback_config,
    make_certs,
    outsider,
    shipped,
    stop,
    wait_for,
    write_config,
)

MACHINE = "sec-machine"


def start_controller(tmp: Path, profile: str, port: int, *extra: str) -> tuple[Any, str]:
    """A real controller on a virtual bus (it ticks in INIT and publishes every tick);
    returns the process and its session's zid once its status answers."""
    proc = hil("controller", "--interface", "virtual", "--channel", f"sec-{port}",
               "--machine-id", MACHINE, "--zenoh-listen", f"tcp/127.0.0.1:{port}",
               "--duration", "40", *extra, *(("--zenoh-profile", profile) if profile else ()),
               log=tmp / f"controller-{profile or 'file'}.log")

    def answered() -> dict | None:
        if proc.poll() is not None:
            raise AssertionError((tmp / f"controller-{profile or 'file'}.log").read_text())
        try:
            doc = query_status(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",)), MACHINE, 1.0)
        except TelemetryToolError:
            return None
        return doc if doc.get("counters", {}).get("ticks") else None  # ticking

    doc = wait_for(answered, 90, "the controller's status")
    return proc, doc["session"]["zid"]


def recorder(tmp: Path, port: int, seconds: float) -> subprocess.Popen:
    return subprocess.Popen(
        [PY, "-m", "hil.cli", "telemetry", "record", "--connect", f"tcp/127.0.0.1:{port}",
         "--machine-id", MACHINE, "--out", str(tmp / "rec.jsonl"), "--foreign-out",
         str(tmp / "foreign.jsonl"), "--duration", str(seconds), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def status_tool(port: int) -> subprocess.Popen:
    """``hil telemetry status --json`` started (read it with ``communicate``)."""
    return subprocess.Popen([PY, "-m", "hil.cli", "telemetry", "status", "--connect",
                             f"tcp/127.0.0.1:{port}", "--machine-id", MACHINE, "--json",
                             "--timeout", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def attack(port: int, what: str, seconds: float = 12.0) -> subprocess.Popen:
    """The outsider as a peer that listens itself (so that gossip could introduce it)."""
    cfg = loopback_config("peer", [f"tcp/127.0.0.1:{port}"], [f"tcp/127.0.0.1:{free_port()}"])
    p = outsider(cfg, MACHINE, seconds, what)
    hello = json.loads(p.stdout.readline())
    assert hello["connected"], hello
    time.sleep(0.5)  # declarations propagate
    return p


def replies_now(port: int) -> list:
    s = zenoh.open(build_config(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",))))
    try:
        return query_status_replies(s, MACHINE, 3.0)
    finally:
        s.close()


def test_secure_profile_keeps_forgeries_from_recorder_and_status(tmp_path: Path) -> None:
    port = free_port()
    ctrl, zid = start_controller(tmp_path, "secure", port)
    bad = None
    try:
        bad = attack(port, "put,status,token")
        rec = recorder(tmp_path, port, 2.5)  # the tools run side by side
        tool = status_tool(port)
        replies = replies_now(port)
        s = zenoh.open(build_config(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",))))
        try:
            tokens = [str(r.ok.key_expr) for r in
                      s.liveliness().get(f"swing-hil/{MACHINE}/**", timeout=1.0) if r.ok]
        finally:
            s.close()
        out, err = rec.communicate(timeout=60)
        tool_out, tool_err = tool.communicate(timeout=60)
    finally:
        stop(ctrl, *([bad] if bad else []))
    # the status: one answer, the controller's
    assert [r.source for r in replies] == [zid], [r.describe() for r in replies]
    assert "forged" not in replies[0].doc
    assert replies[0].doc.get("config", {}).get("zenoh_profile") == "secure", replies[0].doc
    assert tool.returncode == 0, tool_err
    assert json.loads(tool_out)["session"]["zid"] == zid and zid in tool_err
    # the recording: only the controller's records; nothing forged even arrived
    assert rec.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["records"] > 100 and summary["controller_session"] == zid
    assert set(summary["sources"]) == {zid} and summary["refused_foreign"] == 0, summary
    text = (tmp_path / "rec.jsonl").read_text()
    assert "forged" not in text and (tmp_path / "foreign.jsonl").read_text() == ""
    assert tokens == [f"swing-hil/{MACHINE}/controller/alive"]  # one token, the controller's
    log = (tmp_path / "controller-secure.log").read_text()
    assert "telemetry=secure" in log


def test_open_profile_lets_forgeries_in_and_the_tools_say_so(tmp_path: Path) -> None:
    port = free_port()
    ctrl, zid = start_controller(tmp_path, "open", port)
    bad = None
    try:
        bad = attack(port, "put")  # forged records only: the status still names the controller
        rec = recorder(tmp_path, port, 2.5)
        out, err = rec.communicate(timeout=60)
        stop(bad)
        bad = attack(port, "status")
        tool = status_tool(port)
        replies = replies_now(port)
        _, tool_err = tool.communicate(timeout=60)
    finally:
        stop(ctrl, *([bad] if bad else []))
    assert rec.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["controller_session"] == zid
    assert len(summary["sources"]) == 2 and summary["refused_foreign"] > 0, summary
    assert "forged" not in (tmp_path / "rec.jsonl").read_text()  # refused ...
    assert "forged" in (tmp_path / "foreign.jsonl").read_text()  # ... and kept apart
    assert "refused" in err
    # two answers for one machine are an error, naming both sessions
    assert len(replies) == 2 and zid in {r.source for r in replies}
    assert tool.returncode == 2
    assert "2 answers" in tool_err and zid[:8] in tool_err and "secure" in tool_err


def test_an_authenticated_writer_may_publish_in_the_secure_profile(tmp_path: Path) -> None:
    """The secure profile plus a TLS listener: a writer with the right client certificate
    publishes under swing-hil/**, one with another certificate does not."""
    certs = make_certs(tmp_path / "tls", ("swing-hil-writer", "someone-else"))
    port, tls_port = free_port(), free_port()
    cfg = shipped("zenoh-secure-gateway.json5")
    cfg["listen"]["endpoints"] = [f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{tls_port}"]
    cfg["transport"] = {"link": {"tls": {
        "root_ca_certificate": str(certs["ca"]), "listen_certificate": str(certs["router.pem"]),
        "listen_private_key": str(certs["router.key"]), "enable_mtls": True}}}
    conf = write_config(tmp_path / "secure-tls.json5", cfg)
    ctrl = hil("controller", "--interface", "virtual", "--channel", f"sec-{port}",
               "--machine-id", MACHINE, "--zenoh-config", str(conf), "--duration", "40",
               log=tmp_path / "controller.log")
    procs = [ctrl]
    try:
        wait_for(lambda: [r for r in replies_now(port) if r.doc and r.doc.get("counters")],
                 90, "the controller's status")
        reader = zenoh.open(build_config(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",))))
        got: list[str] = []
        sub = reader.declare_subscriber(f"swing-hil/{MACHINE}/controller/telemetry",
                                        lambda smp: got.append(smp.payload.to_string()))
        for cn in ("swing-hil-writer", "someone-else"):
            client = loopback_config("client", [f"tls/127.0.0.1:{tls_port}"], transport={
                "link": {"tls": {"root_ca_certificate": str(certs["ca"]),
                                 "connect_certificate": str(certs[f"{cn}.pem"]),
                                 "connect_private_key": str(certs[f"{cn}.key"]),
                                 "enable_mtls": True}}})
            p = outsider(client, MACHINE, 1.5, "put")
            procs.append(p)
            assert json.loads(p.stdout.readline())["connected"]
            p.wait(timeout=30)
            forged = sum("forged" in g for g in got)
            if cn == "swing-hil-writer":
                assert forged > 50, forged  # admitted
                admitted = forged
            else:
                time.sleep(0.3)
                assert forged == admitted  # the other certificate: nothing more arrived
        sub.undeclare()
        reader.close()
    finally:
        stop(*procs)
    assert any('"state":"INIT"' in g for g in got)  # the controller's own records flow too


@pytest.mark.parametrize("name", ["zenoh-secure-gateway.json5", "zenoh-router-fleet-tls.json5"])
def test_shipped_access_control_denies_by_default(name: str) -> None:
    cfg = shipped(name)
    acl = cfg["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert cfg["scouting"]["gossip"]["enabled"] is False
    everyone = next(s["id"] for s in acl["subjects"] if set(s) == {"id"})
    rules = {r["id"]: r for r in acl["rules"]}
    granted = {m for p in acl["policies"] if everyone in p["subjects"] for r in p["rules"]
               for m in (rules[r]["messages"] if "ingress" in rules[r]["flows"] else [])}
    # what everyone may send in: subscribing and querying, nothing that writes or answers
    assert granted == {"declare_subscriber", "query", "declare_liveliness_subscriber",
                       "liveliness_query"}
