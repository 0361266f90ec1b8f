"""Fixtures for tests on a real SocketCAN interface (vcan0).

These tests carry the `vcan` marker; tests/conftest.py skips them where vcan0 does not exist.
Inside tools/vcan-vm (env VCAN_VM_GUEST=1) a missing can-utils binary is a failure, not a
skip, so CI cannot silently lose coverage.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from collections.abc import Callable, Iterator

import can
import pytest

VCAN_CHANNEL = "vcan0"


@pytest.fixture
def vcan_channel() -> str:
    """Name of the real SocketCAN interface the tests use."""
    return VCAN_CHANNEL


@pytest.fixture
def socketcan_bus(vcan_channel: str) -> Iterator[Callable[..., can.BusABC]]:
    """Factory opening python-can `socketcan` buses on vcan0; all are shut down at teardown.

    Keyword arguments (e.g. ``can_filters``) are passed to ``can.Bus``.
    """
    buses: list[can.BusABC] = []

    def open_bus(**kwargs: object) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=vcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield open_bus
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def can_utils() -> dict[str, str]:
    """Absolute paths of can-utils' candump and cansend (skip, or fail inside the VM)."""
    paths = {name: shutil.which(name) for name in ("candump", "cansend")}
    missing = [name for name, path in paths.items() if path is None]
    if missing:
        msg = f"can-utils not installed ({', '.join(missing)} missing): apt-get install can-utils"
        if os.environ.get("VCAN_VM_GUEST") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return {name: str(path) for name, path in paths.items()}


@pytest.fixture(scope="module")
def j1939_module() -> None:
    """The kernel's J1939 stack (loaded here: the guest runs the tests as root)."""
    if not hasattr(socket, "CAN_J1939"):
        pytest.fail("this Python has no socket.CAN_J1939")
    subprocess.run(["modprobe", "can-j1939"], check=False, capture_output=True)
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939).close()
    except OSError as exc:
        msg = f"no CAN_J1939 socket ({exc}): modprobe can-j1939"
        if os.environ.get("VCAN_VM_GUEST") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
