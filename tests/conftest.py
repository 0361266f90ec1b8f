"""Top-level pytest hooks: the `vcan` marker skips tests unless a real SocketCAN vcan0 exists.

Fixtures of individual areas live in their own conftest files (e.g. tests/vcan/conftest.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]  # tests/vcan/test_vcan_smoke.py checks the skip logic below

VCAN_CHANNEL = "vcan0"
VCAN_SKIP_REASON = (
    "needs a real SocketCAN interface vcan0; run tools/vcan-vm -- python -m pytest -m vcan "
    "tests/vcan (boots a VM with vcan0), or create vcan0 on this host: "
    "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0 (see README, "
    "docs/vcan-vm.md)"
)


def vcan_available(channel: str = VCAN_CHANNEL) -> bool:
    """True if the network interface `channel` exists (Linux sysfs)."""
    return Path("/sys/class/net", channel).exists()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every `vcan` test as skipped when vcan0 does not exist here."""
    if vcan_available(VCAN_CHANNEL):
        return
    skip = pytest.mark.skip(reason=VCAN_SKIP_REASON)
    for item in items:
        if item.get_closest_marker("vcan") is not None:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _restore_root_logging():
    """A command run in-process (``hil.cli.main``) may set up the root logger; give the next
    test the root logger's handlers and level as they were before."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
