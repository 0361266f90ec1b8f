"""sd_notify over $NOTIFY_SOCKET without a dependency: READY=1 once the service ticks,
WATCHDOG=1 only while the tick counter advances (a hung loop starves systemd's watchdog),
STOPPING=1 at the end; a real ``hil controller`` process under a stand-in for systemd."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil.deploy.sdnotify import ServiceNotifier, notify, watchdog_period_s


@pytest.fixture
def notify_socket():
    """A datagram socket standing in for systemd's (abstract namespace: no file)."""
    name = f"swing-hil-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(0.0)
    yield "@" + name, s
    s.close()


def received(s: socket.socket, wait_s: float = 0.0) -> list[str]:
    deadline = time.monotonic() + wait_s
    out: list[str] = []
    while True:
        try:
            out.append(s.recv(4096).decode())
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return out
            time.sleep(0.02)


def test_notify_is_a_no_op_outside_systemd() -> None:
    assert notify("READY=1", env={}) is False
    assert watchdog_period_s({}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_period_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) is None


def test_ready_once_ticking_and_watchdog_only_while_ticks_advance(notify_socket) -> None:
    addr, s = notify_socket
    svc = SimpleNamespace(stats=SimpleNamespace(ticks=0))
    n = ServiceNotifier(svc, env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "400000"},
                        state=lambda: "ACTIVE")
    assert n.period_s == pytest.approx(0.1)
    n.round()
    assert received(s) == []  # not ticking yet: no READY
    svc.stats.ticks = 5
    n.round()
    first = received(s)
    assert "READY=1" in first[0].splitlines()  # (with the first WATCHDOG=1: it moved)
    assert "STATUS=ACTIVE ticks=5" in first[0]
    for k in (6, 7):
        svc.stats.ticks = k
        n.round()
        assert [m.splitlines()[0] for m in received(s)] == ["WATCHDOG=1"]
    for _ in range(3):  # the tick loop hangs: nothing goes out, systemd will kill and restart
        n.round()
        assert received(s) == []
    assert n.starved == 3
    svc.stats.ticks = 8
    n.round()
    assert [m.splitlines()[0] for m in received(s)] == ["WATCHDOG=1"]
    n.stop()
    assert received(s) == ["STOPPING=1"]


def test_controller_process_under_a_stand_in_for_systemd(notify_socket, tmp_path: Path) -> None:
    addr, s = notify_socket
    env = dict(os.environ, NOTIFY_SOCKET=addr, WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "controller", "--interface",
                          "virtual", "--channel", "sdnotify-test", "--no-telemetry"],
                         env=env, stderr=subprocess.PIPE, text=True)
    try:
        got = received(s, wait_s=0.0)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            got += received(s, wait_s=0.2)
            if sum(m.startswith("WATCHDOG=1") for m in got) >= 3:
                break
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    got += received(s, wait_s=0.3)
    assert p.returncode == 0, err
    heads = [m.splitlines()[0] for m in got]
    assert heads[0] == "READY=1", heads
    assert heads.count("WATCHDOG=1") >= 3 and heads[-1] == "STOPPING=1"
    assert any("STATUS=INIT ticks=" in m for m in got)
