"""hil.telemetry.zenoh_config: config building, forced rules, endpoint checks, shipped configs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import json5
import pytest

from hil.commands.args import add_zenoh_arguments, options_from_args
from hil.telemetry.zenoh_config import (
    ZenohConfigError,
    ZenohOptions,
    build_config,
    build_config_dict,
    check_endpoint,
    is_loopback_endpoint,
    loopback_violations,
    shipped_configs,
)


def test_three_shipped_configs_exist() -> None:
    names = {p.name for p in shipped_configs()}
    assert names >= {"zenoh-peer-loopback.json5", "zenoh-client-loopback.json5",
                     "zenoh-router-loopback.json5"}


@pytest.mark.parametrize("path", shipped_configs(), ids=lambda p: p.name)
def test_shipped_config_is_loopback_only_with_multicast_off(path: Path) -> None:
    cfg = json5.loads(path.read_text())
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert loopback_violations(cfg) == []
    # and Zenoh itself accepts it as it will be used
    build_config(ZenohOptions(config_file=path))


def test_router_config_is_router_mode() -> None:
    path = next(p for p in shipped_configs() if p.name == "zenoh-router-loopback.json5")
    assert json5.loads(path.read_text())["mode"] == "router"


def test_violations_are_found() -> None:
    assert loopback_violations({"listen": {"endpoints": ["tcp/127.0.0.1:1"]}}) == [
        "scouting/multicast/enabled is not false"]
    bad = {"scouting": {"multicast": {"enabled": False}},
           "listen": {"endpoints": {"peer": ["tcp/0.0.0.0:7447"]}},
           "connect": {"endpoints": ["tcp/[::1]:7447", "tcp/192.168.1.5:7447"]}}
    problems = loopback_violations(bad)
    assert len(problems) == 2
    assert "0.0.0.0" in problems[0] and "192.168.1.5" in problems[1]


def test_multicast_forced_off_even_if_file_enables_it(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{mode: "peer", scouting: {multicast: {enabled: true}}, '
                 'listen: {endpoints: ["tcp/127.0.0.1:0"]}}')
    cfg = build_config_dict(ZenohOptions(config_file=f))
    assert cfg["scouting"]["multicast"]["enabled"] is False
    z = build_config(ZenohOptions(config_file=f))
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False


def test_listen_defaults_to_nothing_not_all_interfaces() -> None:
    z = build_config(ZenohOptions(connect=("tcp/127.0.0.1:7447",)))
    assert json.loads(z.get_json("listen/endpoints")) == []
    assert json.loads(z.get_json("mode")) == "peer"


def test_shortcuts_replace_file_endpoints(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{mode: "peer", connect: {endpoints: ["tcp/127.0.0.1:1000"]}}')
    cfg = build_config_dict(ZenohOptions(config_file=f, mode="router",
                                         connect=("tcp/127.0.0.1:2000",),
                                         listen=("tcp/127.0.0.1:3000",)))
    assert cfg["mode"] == "router"
    assert cfg["connect"]["endpoints"] == ["tcp/127.0.0.1:2000"]
    assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:3000"]


def test_user_file_may_listen_on_a_non_loopback_address(tmp_path: Path) -> None:
    f = tmp_path / "fleet.json5"
    f.write_text('{mode: "router", listen: {endpoints: ["tcp/0.0.0.0:7447"]}}')
    cfg = build_config_dict(ZenohOptions(config_file=f))
    assert cfg["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]


@pytest.mark.parametrize("text, needle", [
    ("{mode: peer", "not valid JSON5"),
    ("[1, 2]", "top level must be an object"),
    ('{mode: "bridge"}', "mode 'bridge'"),
    ('{connect: {endpoints: ["tcp/127.0.0.1"]}}', "host:port"),
    ('{connect: {endpoints: ["foo/127.0.0.1:7447"]}}', "unknown protocol"),
    ('{listen: {endpoints: ["tcp/127.0.0.1:99999"]}}', "outside 0..65535"),
    ('{mode: "client"}', "at least one connect endpoint"),
    ('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:1"]},'
     ' listen: {endpoints: ["tcp/127.0.0.1:2"]}}', "a client only connects"),
])
def test_bad_file_gives_one_clear_error_naming_the_file(tmp_path: Path, text: str,
                                                        needle: str) -> None:
    f = tmp_path / "bad.json5"
    f.write_text(text)
    with pytest.raises(ZenohConfigError) as info:
        build_config_dict(ZenohOptions(config_file=f))
    assert str(f) in str(info.value) and needle in str(info.value)
    assert info.value.user_error is True


def test_missing_file() -> None:
    with pytest.raises(ZenohConfigError, match="cannot read"):
        build_config_dict(ZenohOptions(config_file=Path("/nonexistent/z.json5")))


def test_bad_command_line_endpoint_names_the_command_line() -> None:
    with pytest.raises(ZenohConfigError, match=r"command line.*connect/endpoints"):
        build_config_dict(ZenohOptions(connect=("tcp/127.0.0.1:0",)))


@pytest.mark.parametrize("ep, loop", [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.1.2.3:1", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("tcp/0.0.0.0:7447", False), ("tcp/[::]:0", False),
    ("tcp/10.0.0.1:7447", False), ("tcp/example.com:7447", False),
    ("tcp/127.0.0.1:7447#iface=lo", True),
])
def test_is_loopback(ep: str, loop: bool) -> None:
    check_endpoint(ep, listen=True)
    assert is_loopback_endpoint(ep) is loop


def test_argparse_aliases() -> None:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p, short_aliases=True)
    ns = p.parse_args(["--connect", "tcp/127.0.0.1:1", "--zenoh-connect", "tcp/127.0.0.1:2",
                       "--listen", "tcp/127.0.0.1:3", "--mode", "client"])
    o = options_from_args(ns)
    assert o.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert o.listen == ("tcp/127.0.0.1:3",) and o.mode == "client" and o.config_file is None
    p2 = argparse.ArgumentParser()
    add_zenoh_arguments(p2)
    with pytest.raises(SystemExit):
        p2.parse_args(["--connect", "tcp/127.0.0.1:1"])
