"""``hil replay``: the committed reference log (a lockstep run of hil controller + hil emulator
with --log, paper-flat, 10 s) replays through today's controller within one LSB; a change of
the controller is found and located; the log survives a format conversion."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.harness.replay import REFERENCE_LOG, ReplayError, read_controller_log, replay


def test_reference_log_is_committed_and_small() -> None:
    assert REFERENCE_LOG.is_file(), "record it with: hil replay --update-ref"
    assert REFERENCE_LOG.stat().st_size < 300_000
    log = read_controller_log(REFERENCE_LOG)
    assert len(log.ticks) == 2001 and log.stop is not None  # 10 s at 200 Hz + the stop
    assert log.ticks[1].t == pytest.approx(0.005, abs=1e-6)
    assert sum(1 for t in log.ticks if t.valve["enable"]) > 1900  # it really swung


def test_replay_of_the_reference_is_within_one_lsb(capsys: pytest.CaptureFixture) -> None:
    rc = main(["replay", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    assert out["ok"] and out["ticks_replayed"] == 2001
    assert max(out["max_abs_di_mA"].values()) <= 0.02 + 1e-9, out


def test_a_different_controller_is_found_and_located(capsys: pytest.CaptureFixture) -> None:
    rc = main(["replay", str(REFERENCE_LOG), "--params", "arc-paper"])
    text = capsys.readouterr().out
    assert rc == 1, text
    assert "DIFFERENT" in text and "first tick beyond 0.02 mA" in text
    line = next(x for x in text.splitlines() if x.startswith("i_a"))
    assert "tick " in line and "recorded" in line and "replayed" in line


def test_a_converted_log_replays_the_same(tmp_path: Path) -> None:
    asc = tmp_path / "ref.asc"
    assert main(["log", "convert", str(REFERENCE_LOG), str(asc)]) == 0
    assert len(list(can.LogReader(str(asc)))) == read_controller_log(REFERENCE_LOG).frames
    r = replay(asc)
    assert r.ok and r.replayed == 2001


def test_log_decode_prints_named_signals(capsys: pytest.CaptureFixture) -> None:
    assert main(["log", "decode", str(REFERENCE_LOG), "--limit", "6", "--json"]) == 0
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(rows) == 6
    names = {r["name"] for r in rows}
    assert {"SWING_STATE", "VALVE_CMD"} <= names
    valve = next(r for r in rows if r["name"] == "VALVE_CMD")
    assert set(valve["signals"]) >= {"i_a", "i_b", "enable"} and valve["dir"] == "Tx"


def test_a_log_without_valve_commands_is_a_clear_error(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "empty.log"
    f.write_text("(1700000000.000000) can0 0CFF2011#0011223344556677\n")
    with pytest.raises(ReplayError, match="no VALVE_CMD"):
        read_controller_log(f)
    assert main(["replay", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty.log" in err and "no VALVE_CMD" in err
    assert main(["replay", str(tmp_path / "missing.blf")]) == 2
    assert main(["log", "convert", str(f), str(tmp_path / "x.pcap")]) == 2
