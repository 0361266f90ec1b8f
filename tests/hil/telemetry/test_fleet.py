"""Fleet telemetry on loopback, every process separate: a Zenoh router (``hil telemetry
router`` with the shipped fleet config: mutual TLS for gateways, read-only TCP for
subscribers, access control) and three real ``hil controller`` processes with different
``--machine-id`` that connect to it over TLS with throw-away certificates made here;
subscribers select machines by key expression; outsiders are denied."""

from __future__ import annotations

import json
import subprocess
import time

import pytest
import zenoh

from hil.telemetry.status import query_status_replies
from hil.telemetry.zenoh_config import ZenohOptions, build_config, build_config_dict
from tests.hil.telemetry.test_fleet_support import (
    PY,
    free_port,
    hil,
    loopback_config,
    make_certs,
    outsider,
    router_config,
    stop,
    tls_client_config,
    wait_for,
)

MACHINES = ("exc-1", "exc-2", "exc-3")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("fleet")
    certs = make_certs(tmp / "tls", ("swing-hil-controller", "someone-else"))
    tls_port, tcp_port = free_port(), free_port()
    router = hil("telemetry", "router", "--zenoh-config",
                 str(router_config(tmp, certs, tls_port, tcp_port)), "--duration", "120",
                 log=tmp / "router.log")
    gateway = tls_client_config(tmp, certs, "swing-hil-controller", tls_port, "gateway")
    procs = [router]
    try:
        wait_for(lambda: "router running" in (tmp / "router.log").read_text()
                 or router.poll() is not None, 60, "the router")
        assert router.poll() is None, (tmp / "router.log").read_text()
        for m in MACHINES:
            procs.append(hil("controller", "--interface", "virtual", "--channel", f"fleet-{m}",
                             "--machine-id", m, "--zenoh-config", str(gateway),
                             "--duration", "120", log=tmp / f"{m}.log"))
        reader = zenoh.open(build_config(ZenohOptions(connect=(f"tcp/127.0.0.1:{tcp_port}",))))
        try:
            def all_ticking() -> bool:
                for p, m in zip(procs[1:], MACHINES, strict=True):
                    assert p.poll() is None, (tmp / f"{m}.log").read_text()[-2000:]
                ticking = set()
                for r in reader.get("swing-hil/*/controller/status", timeout=2.0,
                                    target=zenoh.QueryTarget.ALL,
                                    consolidation=zenoh.ConsolidationMode.NONE):
                    doc = json.loads(r.ok.payload.to_string()) if r.ok else {}
                    if doc.get("counters", {}).get("ticks"):
                        ticking.add(doc["machine_id"])
                return ticking == set(MACHINES)
            wait_for(all_ticking, 120, "three controllers ticking", step_s=0.5)
            yield {"tmp": tmp, "certs": certs, "tls_port": tls_port, "tcp_port": tcp_port,
                   "reader": reader}
        finally:
            reader.close()
    finally:
        stop(*procs)


def collect(session: zenoh.Session, key: str, seconds: float) -> list[tuple[str, str]]:
    got: list[tuple[str, str]] = []
    sub = session.declare_subscriber(key, lambda s: got.append(
        (str(s.key_expr), s.payload.to_string())))
    time.sleep(seconds)
    sub.undeclare()
    return list(got)


def test_subscribers_select_machines_by_key_expression(fleet) -> None:
    reader = fleet["reader"]
    every = collect(reader, "swing-hil/*/controller/telemetry", 1.0)
    machines = {k.split("/")[1] for k, _ in every}
    assert machines == set(MACHINES)
    assert all(json.loads(p)["state"] == "INIT" for _, p in every)
    one = collect(reader, "swing-hil/exc-2/**", 0.6)
    assert one and {k.split("/")[1] for k, _ in one} == {"exc-2"}
    alive = sorted(str(r.ok.key_expr) for r in
                   reader.liveliness().get("swing-hil/*/controller/alive", timeout=2.0) if r.ok)
    assert alive == [f"swing-hil/{m}/controller/alive" for m in MACHINES]


def test_each_machine_answers_its_status_once_from_its_own_session(fleet) -> None:
    zids = set()
    for m in MACHINES:
        replies = query_status_replies(fleet["reader"], m, 3.0, settle_s=0.0)
        assert len(replies) == 1 and replies[0].doc["machine_id"] == m
        assert replies[0].source == replies[0].doc["session"]["zid"]
        zids.add(replies[0].source)
    assert len(zids) == 3


def test_the_recorder_follows_one_machine_through_the_router(fleet) -> None:
    out = fleet["tmp"] / "exc-3.jsonl"
    res = subprocess.run([PY, "-m", "hil.cli", "telemetry", "record", "--connect",
                          f"tcp/127.0.0.1:{fleet['tcp_port']}", "--mode", "client",
                          "--machine-id", "exc-3", "--out", str(out), "--count", "100",
                          "--duration", "30", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["records"] == 100 and summary["refused_foreign"] == 0
    assert summary["controller_session"] and len(summary["sources"]) == 1


@pytest.mark.parametrize("door", ["tcp", "tls-other-cert"])
def test_outsiders_may_not_publish_or_answer_for_a_machine(fleet, door: str) -> None:
    certs, tmp = fleet["certs"], fleet["tmp"]
    if door == "tcp":
        cfg = loopback_config("peer", [f"tcp/127.0.0.1:{fleet['tcp_port']}"],
                              [f"tcp/127.0.0.1:{free_port()}"])
    else:  # authenticated by TLS, but not as a controller
        path = tls_client_config(tmp, certs, "someone-else", fleet["tls_port"], "outsider")
        cfg = build_config_dict(ZenohOptions(config_file=path))
    p = outsider(cfg, "exc-1", 3.0)
    try:
        assert json.loads(p.stdout.readline())["connected"]
        got = collect(fleet["reader"], "swing-hil/exc-1/**", 1.5)
        replies = query_status_replies(fleet["reader"], "exc-1", 3.0, settle_s=0.5)
        alive = [str(r.ok.key_expr) for r in
                 fleet["reader"].liveliness().get("swing-hil/exc-1/**", timeout=1.0) if r.ok]
        counts = json.loads(p.stdout.readline())
    finally:
        stop(p)
    assert counts["puts"] > 100  # it tried
    assert got and not any("forged" in payload for _, payload in got)  # never arrived
    assert len(replies) == 1 and "forged" not in replies[0].doc
    assert alive == ["swing-hil/exc-1/controller/alive"]


@pytest.mark.slow  # its module's fleet of processes: the unit starts early
def test_tls_door_needs_a_client_certificate(fleet) -> None:
    path = tls_client_config(fleet["tmp"], fleet["certs"], None, fleet["tls_port"], "nocert")
    p = outsider(build_config_dict(ZenohOptions(config_file=path)), "exc-1", 1.0)
    hello = json.loads(p.stdout.readline())
    p.wait(timeout=30)
    assert hello["connected"] is False  # mutual TLS: no certificate, no session
