"""The interface's own state over rtnetlink (hil/can/linkstate.py), checked against iproute2
(``ip -json -details link show``: the same kernel answer read by another implementation) on
every interface this machine has; the CAN attributes of a real CAN device against the kernel
in the VM (tests/vcan/test_vcan_busfail.py reads a vcan set down and up)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import can
import pytest

from hil.can.canstate import CanState
from hil.can.linkstate import LinkState, python_can_state, read_link, read_netlink, read_sysfs


def _ip_links() -> list[dict]:
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) is not installed")
    out = subprocess.run(["ip", "-json", "-details", "link", "show"], capture_output=True,
                         text=True, timeout=30)
    if out.returncode != 0:
        pytest.skip(f"ip link show failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


def test_netlink_agrees_with_iproute2_on_every_interface() -> None:
    links = _ip_links()
    assert links
    for link in links:
        name = link["ifname"]
        got = read_netlink(name)
        assert got is not None, name
        assert got.up == ("UP" in link["flags"]), name
        assert got.carrier == ("LOWER_UP" in link["flags"]), name
        assert got.kind == link.get("linkinfo", {}).get("info_kind"), name
        can_info = link.get("linkinfo", {}).get("info_data", {})
        if "state" in can_info:  # a real CAN device
            assert got.state is CanState[can_info["state"].replace("-", "_")], name
        assert read_sysfs(name) is None or read_sysfs(name).up == got.up, name


def test_no_such_interface() -> None:
    assert read_netlink("nosuchcan7") is None and read_link("nosuchcan7") is None


def test_sysfs_flags(tmp_path: Path) -> None:
    (tmp_path / "can3").mkdir()
    (tmp_path / "can3" / "flags").write_text("0x1003\n")
    (tmp_path / "can3" / "carrier").write_text("0\n")
    assert read_sysfs("can3", tmp_path) == LinkState(up=True, carrier=False)
    (tmp_path / "can3" / "flags").write_text("0x1002\n")
    assert read_sysfs("can3", tmp_path).down


def test_python_can_state_only_where_the_interface_has_one() -> None:
    bus = can.Bus(interface="virtual", channel="linkstate-test")
    try:
        assert python_can_state(bus) is None  # the base class's ACTIVE says nothing

        class Reporting(type(bus)):  # an interface that reads its controller's state
            @property
            def state(self) -> can.BusState:
                return can.BusState.ERROR

        bus.__class__ = Reporting
        assert python_can_state(bus) is CanState.BUS_OFF
    finally:
        bus.shutdown()
