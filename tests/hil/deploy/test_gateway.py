"""On the gateway: the one configuration file (every key known, every number finite and in
range), the start-up checks (DBC sha256, SocketCAN interface missing or down, input frames
missing after the start-up window), CTRL_STATUS at its cycle in every state, and the systemd
unit (``systemd-analyze verify``)."""

from __future__ import annotations

import itertools
import logging
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from controller.params import DEFAULT_SET
from hil.deploy.gateway import (
    CONTROLLER_KINDS,
    GATEWAY_KEYS,
    GatewayConfigError,
    StartupMonitor,
    check_can_interface,
    check_gateway_config,
    file_sha256,
    load_gateway_config,
)
from hil.service.config import KEYS as SERVICE_KEYS
from hil.service.service import ServiceConfig, State
from tests.hil.service.test_service import Rig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[3]
EXAMPLE = REPO / "deploy" / "gateway.toml"
UNIT = REPO / "deploy" / "swing-hil-controller.service"
HOSTILE = (float("nan"), float("inf"), 1e308, -1.0)
NEGATIVE_OK = {("realtime", "cpu"), ("plausibility", "p_min_bar"), ("j1939", "identity_number")}


def run_hil(*args: str, timeout: float = 60, env: dict | None = None
            ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def dumps(data: dict[str, Any]) -> str:
    """TOML text of nested tables of scalars and lists (NaN/inf as TOML spells them)."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else
                                                "-inf" if v == -math.inf else repr(v))
        if isinstance(v, int):
            return str(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines: list[str] = []

    def table(name: str, body: dict[str, Any]) -> None:
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {val(v)}" for k, v in body.items() if not isinstance(v, dict))
        for k, v in body.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for name, body in data.items():
        table(name, body)
    return "\n".join(lines) + "\n"


def numeric_keys(data: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in data.items():
        if isinstance(v, dict):
            out.extend(numeric_keys(v, (*prefix, k)))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append((*prefix, k))
    return out


def with_value(data: dict[str, Any], key: tuple[str, ...], value: Any) -> dict[str, Any]:
    import copy

    out = copy.deepcopy(data)
    node = out
    for part in key[:-1]:
        node = node[part]
    node[key[-1]] = value
    return out


def example() -> dict[str, Any]:
    return tomllib.loads(EXAMPLE.read_text())


# -- the file -----------------------------------------------------------------------------

def test_the_example_is_valid_and_says_what_a_gateway_runs() -> None:
    cfg = load_gateway_config(EXAMPLE)
    assert cfg.is_gateway and cfg.channel == "can0" and cfg.interface == "socketcan"
    assert cfg.zenoh_profile == "secure" and cfg.dbc_sha256 == file_sha256(REPO / "dbc" /
                                                                           "excavator_swing.dbc")
    assert cfg.service_config().lock_memory and cfg.service_config().realtime_priority == 80
    check_gateway_config(cfg)
    assert cfg.controller_params().p_relief == 250.0
    res = run_hil("config", "check", str(EXAMPLE))
    assert res.returncode == 0, res.stderr
    assert "valid gateway configuration" in res.stdout and "[zenoh]" in res.stdout
    assert 'profile = "secure"' in res.stdout and "[fault_policy]" in res.stdout


def test_the_gateway_runs_arc_n_by_default(tmp_path: Path) -> None:
    """The shipped file and a file without [controller] params run ARC-N (the default set);
    a former set name stays a set name (not a path next to the file)."""
    cfg = load_gateway_config(EXAMPLE)
    assert cfg.params == DEFAULT_SET == "arc-n" and cfg.controller_params().conditioned
    data = example()
    del data["controller"]["params"]
    f = tmp_path / "gateway.toml"
    f.write_text(dumps(data))
    assert load_gateway_config(f).params == "arc-n"
    data["controller"]["params"] = "swing-hil"
    f.write_text(dumps(data))
    cfg = load_gateway_config(f)
    assert cfg.params == "swing-hil" and cfg.controller_params().name == "arc-paper"


def test_every_section_of_the_example_is_known_and_every_key_is_there() -> None:
    data = example()
    assert set(data) <= set(GATEWAY_KEYS) | set(SERVICE_KEYS)
    for section in ("machine", "can", "dbc", "controller", "limits", "timeouts", "zenoh",
                    "logging", "can_log"):
        assert set(GATEWAY_KEYS[section]) <= set(data[section]), section
    from controller.factory import CONTROLLER_KINDS as KINDS

    assert KINDS == CONTROLLER_KINDS


def _hostile_cases() -> list[Any]:
    return [pytest.param(key, v, id=f"{'.'.join(key)}={v:g}")
            for key in numeric_keys(example()) for v in HOSTILE]


def test_the_hostile_cases_cover_the_file() -> None:
    keys = {c.values[0] for c in _hostile_cases()}
    assert len(keys) >= 18 and ("limits", "p_relief_bar") in keys
    assert ("timeouts", "startup_window_s") in keys and ("can_log", "queue_frames") in keys


@pytest.mark.parametrize(("key", "value"), _hostile_cases())
def test_hostile_number_is_refused_with_one_line(key: tuple[str, ...], value: float,
                                                 tmp_path: Path) -> None:
    bad = tmp_path / "gateway.toml"
    original = example()
    node: Any = original
    for part in key:
        node = node[part]
    if value == -1.0 and isinstance(node, int):
        value = -1  # an integer key gets the integer
    bad.write_text(dumps(with_value(original, key, value)))
    if value == -1.0 and key in NEGATIVE_OK:
        load_gateway_config(bad)
        return
    with pytest.raises(GatewayConfigError) as info:
        load_gateway_config(bad)
    msg = str(info.value)
    assert str(bad) in msg and "\n" not in msg and key[-1] in msg, msg


@pytest.mark.parametrize(("text", "fragments"), [
    ('[can]\nchanel = "can0"\n', ("can.chanel", "did you mean 'channel'")),
    ('[zenho]\nenabled = true\n', ("[zenho]", "did you mean 'zenoh'")),
    ('[controller.overrides]\nwp = 1e-8\n', ("wp", "did you mean 'w_p'")),
    ('[controller.overrides]\nw_p = nan\n', ("w_p",)),
    ('[limits]\ni_max_mA = 0.0\n', ("i_max_mA",)),
    ('[zenoh]\nprofile = "wide-open"\n', ("zenoh.profile", "'secure'")),
    ('[dbc]\nsha256 = "abc"\n', ("dbc.sha256", "64 hex digits")),
    ('[machine]\nid = "a/b"\n', ("machine.id",)),
    ('[sync]\nwait_s = 0.01\n', ("sync.wait_s",)),
    ('[logging]\nlevel = "LOUD"\n', ("logging.level", "'INFO'")),
    ('[limits]\nrelief_margin_bar = 300.0\n', ("relief_margin_bar",)),
])
def test_bad_keys_say_what_to_do(text: str, fragments: tuple[str, ...],
                                 tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(GatewayConfigError) as info:
        cfg = load_gateway_config(f)
        cfg.controller_params()
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg, msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_a_service_settings_file_keeps_its_old_meaning(tmp_path: Path) -> None:
    f = tmp_path / "service.toml"
    f.write_text("[fault_policy]\nstale_cycles = 40.0\n")
    cfg = load_gateway_config(f)
    assert not cfg.is_gateway and cfg.channel == "vcan0" and cfg.zenoh_profile == "open"
    assert cfg.service_config().stale_cycles == 40.0
    assert cfg.service_config().hold_time_s == ServiceConfig().hold_time_s


def test_config_check_refuses_with_exit_2_and_one_line(tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    f.write_text('[can]\ninterface = "virtual"\nbitrate = 500000\n')
    res = run_hil("config", "check", str(f))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.count("\n") == 1 and "can.bitrate" in res.stderr


# -- start-up checks ----------------------------------------------------------------------

def test_dbc_mismatch_refuses_to_start(tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    f.write_text('[can]\ninterface = "virtual"\nchannel = "gw-dbc"\n'
                 f'[dbc]\nsha256 = "{"0" * 64}"\n[zenoh]\nenabled = false\n')
    res = run_hil("controller", "--config", str(f), "--duration", "0.2")
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    errors = [x for x in res.stderr.splitlines() if ": error: " in x]
    assert len(errors) == 1 and "does not match dbc.sha256" in errors[0], res.stderr
    assert "hil config check" in errors[0]


def _sysfs(tmp_path: Path, name: str, flags: str | None) -> Path:
    root = tmp_path / "net"
    root.mkdir(exist_ok=True)
    if flags is not None:
        (root / name).mkdir()
        (root / name / "flags").write_text(flags + "\n")
    return root


def test_can_interface_missing_or_down_says_how_to_bring_it_up(tmp_path: Path) -> None:
    root = _sysfs(tmp_path, "can0", None)
    with pytest.raises(GatewayConfigError, match=r"'can0' does not exist.*ip link set can0 up "
                       "type can bitrate 500000"):
        check_can_interface("socketcan", "can0", root)
    root = _sysfs(tmp_path, "can1", "0x80")  # IFF_NOARP, not IFF_UP
    with pytest.raises(GatewayConfigError, match=r"'can1' is down: sudo ip link set can1 up "
                       "type can bitrate 500000"):
        check_can_interface("socketcan", "can1", root)
    root = _sysfs(tmp_path, "can2", "0xc1")
    check_can_interface("socketcan", "can2", root)  # up
    check_can_interface("virtual", "anything", root)  # only SocketCAN is checked


def test_missing_inputs_after_the_window_are_named_in_log_and_status(
        caplog: pytest.LogCaptureFixture) -> None:
    rig = Rig(ServiceConfig(hold_time_s=0.1))
    now = [0.0]
    mon = StartupMonitor(rig.svc, window_s=2.0, clock=lambda: now[0])
    try:
        for _ in range(10):
            rig.tick(skip=("MOTOR_PRESSURES", "LINK_ANGLES", "OPERATOR_CMD"))
        mon.check()
        assert not mon.reported and mon.status()["startup"]["window_passed"] is False
        now[0] = 2.5
        with caplog.at_level(logging.WARNING, logger="hil.deploy.gateway"):
            mon.check()
            mon.check()  # once only
        lines = [r.getMessage() for r in caplog.records if "start-up" in r.getMessage()]
        assert len(lines) == 1
        assert "MOTOR_PRESSURES, LINK_ANGLES, OPERATOR_CMD" in lines[0] and "INIT" in lines[0]
        st = mon.status()["startup"]
        assert st["missing_inputs"] == ["MOTOR_PRESSURES", "LINK_ANGLES", "OPERATOR_CMD"]
        assert st["window_passed"] and rig.svc.state is State.INIT
        assert "MOTOR_PRESSURES missing" in rig.svc.reason
        while rig.k % 4:  # the rig sends OPERATOR_CMD every 4th tick (20 ms)
            rig.tick()
        rig.tick()  # everything arrives
        mon.check()
        assert mon.status()["startup"]["missing_inputs"] == []
        assert mon.status()["startup"]["all_present_after_s"] == 2.5
    finally:
        rig.close()


# -- CTRL_STATUS at its cycle, whatever the state ------------------------------------------

def _status_ticks(rig: Rig, n: int, skip: tuple[str, ...] = ()) -> list[tuple[int, int]]:
    """Tick n times; (tick, state) of every CTRL_STATUS sent."""
    out = []
    for _ in range(n):
        k = rig.k
        rig.tick(skip)
        out += [(k, int(v["state"])) for name, v in rig.valve_frames() if name == "CTRL_STATUS"]
    return out


def test_ctrl_status_goes_out_at_its_cycle_in_init_safe_and_fault() -> None:
    rig = Rig(ServiceConfig(hold_time_s=0.1))
    period = round(rig.codec_svc.cycle_time_s("CTRL_STATUS") / 0.005)  # 10 ticks
    everything = ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES", "OPERATOR_CMD")
    try:
        init = _status_ticks(rig, 60, skip=everything)
        rig.tick()
        rig.valve_frames()
        assert rig.svc.state is State.ACTIVE
        _status_ticks(rig, 5)
        safe = _status_ticks(rig, 60, skip=("MOTOR_PRESSURES",))
        assert rig.svc.state is State.SAFE
        rig.ctrl.fail = "raise"
        for _ in range(200):  # recover, fail, ... until max_step_errors latches FAULT
            rig.tick()
            if rig.svc.state is State.FAULT:
                break
        rig.valve_frames()
        assert rig.svc.state is State.FAULT
        fault = _status_ticks(rig, 60)
    finally:
        rig.close()
    for name, seen, state in (("INIT", init, 0), ("SAFE", safe, 2), ("FAULT", fault, 3)):
        ticks = [k for k, s in seen if s == state]
        assert len(ticks) >= 5, (name, seen)
        gaps = [b - a for a, b in itertools.pairwise(ticks)]
        # at the first tick at or after one cycle since the last (tick granularity: a cycle
        # that ends a hair after a tick goes out with the next one)
        assert max(gaps) <= period + 1, (name, ticks)


# -- systemd -------------------------------------------------------------------------------

def test_the_unit_grants_only_what_the_service_needs() -> None:
    text = UNIT.read_text()
    keys = dict(re.findall(r"^(\w+)=(.*)$", text, flags=re.M))
    assert keys["Type"] == "notify" and keys["Restart"] == "on-failure"
    assert keys["User"] == "swing-hil" and keys["NoNewPrivileges"] == "yes"
    assert set(keys["AmbientCapabilities"].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert keys["CapabilityBoundingSet"] == keys["AmbientCapabilities"]
    assert keys["KillSignal"] == "SIGTERM" and "WatchdogSec" in keys
    assert keys["StandardOutput"] == "journal" and "--config /etc/swing-hil/gateway.toml" in \
        keys["ExecStart"]


def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd; .ci/run does)")
    hil = Path(sys.executable).with_name("hil")
    unit = tmp_path / UNIT.name
    # verify checks that ExecStart's program exists: point it at this environment's hil
    unit.write_text(UNIT.read_text().replace("/opt/swing-hil/.venv/bin/hil", str(hil)))
    res = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True,
                         timeout=60)
    out = (res.stdout + res.stderr).strip()
    if res.returncode != 0 and (("Failed to" in out and "bus" in out.lower())
                                or "Operation not permitted" in out):
        pytest.skip(f"systemd-analyze cannot run in this container: {out[:200]}")
    assert res.returncode == 0, out
    assert UNIT.name not in out, out  # no warning about our unit
