"""The fault reaction time (last fresh input frame -> neutral VALVE_CMD) is bounded for every
configuration: service settings, a gateway file, the command line and the DBC's cycle times;
above the safety limit (hil/configs/safety.toml) the start is refused in one line, unless a
test bench passes the test-only switch, which is loud (WARNING, CTRL_STATUS, status answer)
and refused with a gateway configuration."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from dbc import DEFAULT_DBC
from hil.can import dbc as dbc_module
from hil.can import frames
from hil.can.codec import Codec
from hil.can.dbc import DbcError
from hil.cli import main
from hil.common.safety import SAFETY_FILE, read_safety_limits, safety_limits
from hil.service.config import FaultReactionError, check_fault_reaction, fault_reaction
from hil.service.service import ControllerService, ServiceConfig
from tests.hil.service.test_service import FixedController, Rig

REPO = Path(__file__).resolve().parents[3]
GATEWAY = REPO / "deploy" / "gateway.toml"
CYCLES = {"SWING_STATE": 0.005, "MOTOR_PRESSURES": 0.005, "LINK_ANGLES": 0.005,
          "OPERATOR_CMD": 0.020}
DT = 0.005


def run_cli(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
            *args: str) -> tuple[int, list[str]]:
    """``hil ARGS`` in this process: exit code and the ``error:`` lines on stderr (the
    controller's logging set-up is left out: it would replace pytest's handlers)."""
    import hil.commands.controller as controller_cmd

    monkeypatch.setattr(controller_cmd, "setup_logging", lambda level: None)
    rc = main(list(args))
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return rc, [line for line in err.splitlines() if ": error: " in line]


def _controller(*extra: str) -> list[str]:
    return ["controller", "--interface", "virtual", "--channel", "fault-reaction-test",
            "--no-telemetry", "--duration", "0.05", *extra]


def _dbc_variant(tmp_path: Path, message_id: int, cycle: str) -> Path:
    old = f'BA_ "GenMsgCycleTime" BO_ {message_id} '
    text = DEFAULT_DBC.read_text()
    assert text.count(old) == 1
    new = re.sub(rf'{re.escape(old)}\d+;', f"{old}{cycle};", text)
    path = tmp_path / "variant.dbc"
    path.write_text(new)
    return path


OPERATOR_CMD_ID = 2365534257
SWING_STATE_ID = 2365530129


# -- the bound itself ----------------------------------------------------------------------

def test_the_limit_comes_from_the_data_file() -> None:
    lim = safety_limits()
    assert lim == read_safety_limits(SAFETY_FILE)
    assert (lim.fault_reaction_max_ms, lim.input_cycle_min_ms, lim.input_cycle_max_ms) == (
        250.0, 1.0, 100.0)


def test_bad_safety_file_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "safety.toml"
    bad.write_text("[fault_reaction]\nmax_ms = nan\n[input_cycle]\nmin_ms = 1\nmax_ms = 100\n")
    with pytest.raises(ValueError, match=r"fault_reaction\.max_ms"):
        read_safety_limits(bad)


@pytest.mark.parametrize(("content", "words"), [
    (b"fault_reaction = 3\n[input_cycle]\nmin_ms = 1\nmax_ms = 100\n",
     "fault_reaction.max_ms: missing key"),
    (b"[fault_reaction]\nmax_ms = 250\n[input_cycle]\nmin_ms = 1\n",
     "input_cycle.max_ms: missing key"),
    (b"\xff\xfe\x00", "not a text file"),
])
def test_a_safety_file_missing_a_key_or_not_text_is_one_line(tmp_path: Path, content: bytes,
                                                              words: str) -> None:
    bad = tmp_path / "safety.toml"
    bad.write_bytes(content)
    with pytest.raises(ValueError) as info:
        read_safety_limits(bad)
    msg = str(info.value)
    assert msg.startswith(f"{bad}: ") and words in msg and "\n" not in msg, msg


def test_the_shipped_policy_reacts_within_the_slowest_input_plus_the_detection() -> None:
    r = fault_reaction(ServiceConfig(), CYCLES, DT)
    # 3 x OPERATOR_CMD's 20 ms + one period + the phase lock's largest deadline move (its
    # acquisition jump: offset 0.5 ms + wait 2 ms) and its wait for a late set (2 ms)
    assert r.input == "OPERATOR_CMD"
    assert r.stale_s == pytest.approx(0.060)
    assert r.detection_s == pytest.approx(0.0095)
    assert r.bound_s == pytest.approx(0.0695) and r.ok
    free = fault_reaction(ServiceConfig(sync_enabled=False), CYCLES, DT)
    assert free.detection_s == pytest.approx(DT)


def test_twelve_cycles_fit_thirteen_do_not() -> None:
    assert fault_reaction(ServiceConfig(stale_cycles=12.0), CYCLES, DT).ok  # 249.5 ms
    r = fault_reaction(ServiceConfig(stale_cycles=13.0), CYCLES, DT)  # 269.5 ms
    assert not r.ok
    with pytest.raises(FaultReactionError) as exc:
        check_fault_reaction(ServiceConfig(stale_cycles=13.0), CYCLES, DT, "here.toml")
    msg = str(exc.value)
    assert "\n" not in msg
    for part in ("here.toml", "269.5 ms", "250 ms", "stale_cycles = 13", "OPERATOR_CMD",
                 "20 ms", "at most 12.02"):
        assert part in msg, (part, msg)


def test_the_service_refuses_a_slow_reaction_unless_the_test_switch_is_on() -> None:
    with pytest.raises(FaultReactionError, match=r"3009\.5 ms exceeds the limit of 250 ms"):
        Rig(ServiceConfig(stale_cycles=150.0))
    rig = Rig(ServiceConfig(stale_cycles=150.0, test_slow_fault_reaction=True))
    try:
        assert rig.svc.fault_reaction.bound_s == pytest.approx(3.0095)
    finally:
        rig.close()


def _status_frames(rig: Rig) -> list[dict]:
    return [v for name, v in rig.valve_frames() if name == "CTRL_STATUS"]


def test_the_test_switch_warns_at_start_and_shows_in_ctrl_status(
        caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="hil.service.service"):
        rig = Rig(ServiceConfig(stale_cycles=1000.0, test_slow_fault_reaction=True))
    try:
        warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert any("--test-slow-fault-reaction" in m and "20010 ms" in m for m in warned), warned
        rig.tick()
        status = _status_frames(rig)
        assert status and all(s["test_slow_fault_reaction"] == 1 for s in status)
    finally:
        rig.close()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="hil.service.service"):
        plain = Rig()
    try:
        # the service's own warnings only: a bus another test left open may log its
        # "not properly shut down" from the garbage collector inside this window
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING
                    and r.name.startswith("hil.service")]
        plain.tick()
        status = _status_frames(plain)
        assert status and all(s["test_slow_fault_reaction"] == 0 for s in status)
    finally:
        plain.close()


def test_the_status_answer_carries_the_switch_and_the_bound() -> None:
    from controller.params import load_controller_params
    from hil.telemetry.publisher import NullPublisher
    from hil.telemetry.service import ServiceTelemetry

    params = load_controller_params()
    for switch in (False, True):
        rig = Rig(ServiceConfig(stale_cycles=500.0 if switch else 3.0,
                                test_slow_fault_reaction=switch))
        try:
            tel = ServiceTelemetry(NullPublisher())
            tel.attach(rig.svc, params, "arc", DEFAULT_DBC)
            doc = tel.status()
            assert doc["test_slow_fault_reaction"] is switch
            reaction = doc["config"]["fault_policy"]["fault_reaction"]
            assert reaction["limit_ms"] == 250.0
            assert reaction["bound_ms"] == pytest.approx(10009.5 if switch else 69.5)
            assert reaction["slowest_input"] == "OPERATOR_CMD"
        finally:
            rig.close()


# -- every way of configuring the service, through the command line ----------------------------

def test_service_settings_with_large_stale_cycles_are_refused_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "service.toml"
    f.write_text("[fault_policy]\nstale_cycles = 1000\n")
    rc, errors = run_cli(capsys, monkeypatch, *_controller("--config", str(f)))
    assert rc == 2 and len(errors) == 1, errors
    for part in (str(f), "20009.5 ms", "limit of 250 ms", "OPERATOR_CMD", "20 ms"):
        assert part in errors[0], (part, errors[0])


def test_gateway_file_with_large_stale_cycles_is_refused_by_check_and_controller(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    text = GATEWAY.read_text()
    assert "\nstale_cycles = 3.0" in text
    gw = tmp_path / "gateway.toml"
    gw.write_text(text.replace("\nstale_cycles = 3.0", "\nstale_cycles = 13.0"))
    rc, errors = run_cli(capsys, monkeypatch, "config", "check", str(gw))
    assert rc == 2 and len(errors) == 1, errors
    assert str(gw) in errors[0] and "269.5 ms" in errors[0]
    rc, errors = run_cli(capsys, monkeypatch, *_controller("--config", str(gw)))
    assert rc == 2 and len(errors) == 1 and "269.5 ms" in errors[0], errors
    ok = tmp_path / "ok.toml"
    ok.write_text(text.replace("\nstale_cycles = 3.0", "\nstale_cycles = 12.0"))
    rc, errors = run_cli(capsys, monkeypatch, "config", "check", str(ok))
    assert rc == 0, errors


def test_a_dbc_whose_cycle_times_make_the_reaction_slow_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    # 100 ms is an allowed cycle time, but 3 of them + 9.5 ms is beyond 250 ms
    slow = _dbc_variant(tmp_path, OPERATOR_CMD_ID, "100")
    rc, errors = run_cli(capsys, monkeypatch, *_controller("--dbc", str(slow)))
    assert rc == 2 and len(errors) == 1, errors
    for part in ("309.5 ms", "OPERATOR_CMD's cycle time 100 ms", str(slow)):
        assert part in errors[0], (part, errors[0])


def test_the_switch_lets_a_test_bench_start_and_a_gateway_file_refuses_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "service.toml"
    f.write_text("[fault_policy]\nstale_cycles = 1000\n")
    rc, errors = run_cli(capsys, monkeypatch,
                         *_controller("--config", str(f), "--test-slow-fault-reaction"))
    assert rc == 0, errors
    gw = tmp_path / "gateway.toml"
    gw.write_text(GATEWAY.read_text().replace('channel = "can0"', 'channel = "x"')
                  .replace('interface = "socketcan"', 'interface = "virtual"'))
    rc, errors = run_cli(capsys, monkeypatch, "controller", "--config", str(gw),
                         "--no-telemetry", "--duration", "0.05", "--test-slow-fault-reaction")
    assert rc == 2 and len(errors) == 1, errors
    assert str(gw) in errors[0] and "--test-slow-fault-reaction" in errors[0]
    assert "gateway configuration" in errors[0]


# -- input cycle times in the DBC ------------------------------------------------------------

def test_the_input_list_is_the_controllers() -> None:
    assert dbc_module.CONTROLLER_INPUTS == frames.INPUTS


@pytest.mark.parametrize(("message_id", "name", "cycle", "shown"), [
    (OPERATOR_CMD_ID, "OPERATOR_CMD", "65535", "65535 ms"),
    (SWING_STATE_ID, "SWING_STATE", "101", "101 ms"),
    (SWING_STATE_ID, "SWING_STATE", "0.5", "got 0.5"),
])
def test_input_cycle_times_outside_1_to_100_ms_are_refused(
        tmp_path: Path, message_id: int, name: str, cycle: str, shown: str) -> None:
    path = _dbc_variant(tmp_path, message_id, cycle)
    with pytest.raises(DbcError) as exc:
        Codec(path)
    msg = str(exc.value)
    assert "\n" not in msg
    for part in (str(path), name, shown):
        assert part in msg, (part, msg)


def test_input_cycle_time_limits_are_inclusive_and_outputs_are_not_checked(
        tmp_path: Path) -> None:
    for cycle in ("1", "100"):
        assert Codec(_dbc_variant(tmp_path, SWING_STATE_ID, cycle)).cycle_time_s(
            "SWING_STATE") == pytest.approx(int(cycle) / 1000)
    status_id = 2566864929  # CTRL_STATUS: a controller output, any positive cycle time
    assert Codec(_dbc_variant(tmp_path, status_id, "1000")).cycle_time_s(
        "CTRL_STATUS") == pytest.approx(1.0)


def test_the_service_uses_the_codecs_cycle_times() -> None:
    # a sanity check of the wiring: the service's bound is the one of its codec
    codec = Codec()
    rig = Rig()
    try:
        cycles = {n: codec.cycle_time_s(n) for n in frames.INPUTS}
        assert rig.svc.fault_reaction == fault_reaction(rig.svc.config, cycles, DT)
        assert isinstance(rig.svc, ControllerService)
        assert isinstance(rig.svc.controller, FixedController)
    finally:
        rig.close()
