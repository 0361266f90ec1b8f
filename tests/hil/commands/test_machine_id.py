"""One machine id rule for every place an id enters: every command's --machine-id, the
gateway configuration's [machine] id, the telemetry key, the dashboard (the rule:
hil.telemetry.record.MACHINE_ID_PATTERN)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main
from hil.dashboard.live import machine_of
from hil.dashboard.recording import machine_id_for
from hil.deploy.gateway import GatewayConfigError, load_gateway_config
from hil.telemetry.publisher import key_for
from hil.telemetry.record import MACHINE_ID_RULE, MachineIdError, is_machine_id

#: ids the rule refuses: empty, blanks, a newline (forges a log line), 65 characters,
#: wildcards and separators, an escape, Zenoh's verbatim chunk
BAD_IDS = ["", "two words", "tab\there", "a\nINFO forged line", "x" * 65, "*", "**", "a/b",
           "ex$1", "what?", "#1", "esc\x1b[31m", "@admin"]
#: every command that takes --machine-id, with the other arguments it needs
COMMANDS = [["demo"], ["controller"], ["emulator"], ["telemetry", "watch"],
            ["telemetry", "record", "--out", "{tmp}/r.jsonl"], ["telemetry", "status"],
            ["dashboard"]]


def test_the_rule() -> None:
    assert is_machine_id("excavator-1") and is_machine_id("x" * 64)
    assert is_machine_id("bagger-süd") and is_machine_id("a@b")
    for bad in BAD_IDS:
        assert not is_machine_id(bad), bad


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c[:2]))
@pytest.mark.parametrize("bad", BAD_IDS, ids=repr)
def test_every_command_refuses_a_bad_machine_id_in_one_line(
        command: list[str], bad: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in command]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--machine-id", bad])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "--machine-id" in last and MACHINE_ID_RULE in last, err
    assert repr(bad) in last  # shown escaped: a newline in the id cannot forge a line
    assert not (tmp_path / "r.jsonl").exists()


@pytest.mark.parametrize("bad", ["two words", "a\nb", "x" * 65, "@admin", "esc\x1b"], ids=repr)
def test_the_gateway_file_uses_the_same_rule(bad: str, tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    escaped = bad.replace("\n", "\\n").replace("\x1b", "\\u001b")
    f.write_text(f'[machine]\nid = "{escaped}"\n')
    with pytest.raises(GatewayConfigError) as info:
        load_gateway_config(f)
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg and "machine.id" in msg and MACHINE_ID_RULE in msg


def test_the_telemetry_key_and_the_dashboard_use_the_same_rule() -> None:
    for bad in BAD_IDS:
        with pytest.raises(MachineIdError, match="use 1-64 characters"):
            key_for(bad, "controller/telemetry")
    assert key_for("x" * 64, "t") == f"swing-hil/{'x' * 64}/t"
    # the live dashboard ignores keys with ids no swing-hil publisher can send
    assert machine_of("swing-hil/excavator-1/controller/telemetry") == "excavator-1"
    assert machine_of("swing-hil/two words/controller/telemetry") is None
    assert machine_of("swing-hil/@admin/controller/telemetry") is None
    # a replay's id from its file name follows the rule
    mid = machine_id_for(Path("/x/" + "r" * 80 + " tab\t.jsonl"))
    assert is_machine_id(mid) and mid == "r" * 64


def test_the_dashboard_refuses_a_bad_id_for_a_replay_too(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    rec = tmp_path / "r.jsonl"
    rec.write_text("")
    with pytest.raises(SystemExit):
        main(["dashboard", "--replay", str(rec), "--machine-id", "a b"])
    assert MACHINE_ID_RULE in capsys.readouterr().err
