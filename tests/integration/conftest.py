"""Shared fixtures of the integration tests: a python-can-remote server on loopback and a
helper that starts ``hil`` subcommands as separate processes."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

PY = sys.executable
#: how long the python-can-remote server may take to listen [s]: a busy machine (a parallel test
#: run beside other work) takes many seconds to start an interpreter; only readiness is waited for
SERVER_START_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = SERVER_START_S) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"python-can-remote server did not listen on 127.0.0.1:{port}")


@pytest.fixture
def remote_bus():
    port = free_port()
    server = subprocess.Popen(
        [PY, "-m", "can_remote", "-i", "virtual", "-c", f"hil-{port}", "-H", "127.0.0.1",
         "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        wait_port(port)
        yield f"127.0.0.1:{port}"
    finally:
        server.terminate()
        server.wait(timeout=10)



def hil(*args: str, log: Path) -> subprocess.Popen:
    """Start ``hil ARGS`` as its own process, output into ``log``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([PY, "-m", "hil.cli", *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT, env=env)
