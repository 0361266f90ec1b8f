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


def test_replay_of_the_reference_is_within_one_lsb(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    rc = main(["replay", "--json", "--no-plot", "--out", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    assert out["ok"] and out["ticks_replayed"] == 2001
    assert max(out["max_abs_di_mA"].values()) <= 0.02 + 1e-9, out
    assert out["open_loop"] is True and out["plot"] is None
    assert out["delta_csv"] == str(tmp_path / "replay_delta.csv")


def test_a_different_controller_is_found_and_located(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    """Another parameter set replays DIFFERENT, located per solenoid; the output says the
    replay is open-loop, that DIFFERENT is what a deliberate change gives, and where to judge
    the change closed-loop; the per-tick table and the plot are written."""
    rc = main(["replay", str(REFERENCE_LOG), "--params", "arc-paper", "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert rc == 1, text
    assert "DIFFERENT" in text and "first tick beyond 0.02 mA" in text
    line = next(x for x in text.splitlines() if x.startswith("i_a"))
    assert "tick " in line and "recorded" in line and "replayed" in line
    assert "Open-loop replay: the recorded inputs" in text
    assert "DIFFERENT is expected when the controller, its parameters or the service " \
           "changed on purpose" in text
    assert "hil compare --params OLD --params NEW" in text and "hil sweep" in text
    assert str(tmp_path / "replay_delta.csv") in text
    assert (tmp_path / "replay_currents.png").stat().st_size > 10_000


def test_a_parameter_file_is_named_by_its_path(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    """A file based on a shipped set keeps that set's name: the result names the file too."""
    kw = tmp_path / "kw40.toml"
    kw.write_text('base = "arc-n"\n[arc]\nk_w = 40.0\n')
    assert main(["replay", "--params", str(kw), "--no-plot", "--out", str(tmp_path)]) == 1
    assert f"params {kw} (set arc-n)," in capsys.readouterr().out


def test_the_delta_csv_holds_each_tick_recorded_and_replayed(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture
                                                             ) -> None:
    from hil.harness.replay import DELTA_COLUMNS

    assert main(["replay", "--params", "arc-paper", "--json", "--no-plot",
                 "--out", str(tmp_path)]) == 1
    res = json.loads(capsys.readouterr().out)
    lines = (tmp_path / "replay_delta.csv").read_text().splitlines()
    assert lines[0].split(",") == list(DELTA_COLUMNS) == [
        "tick", "t_s", "recorded_i_a_mA", "recorded_i_b_mA", "replayed_i_a_mA",
        "replayed_i_b_mA", "delta_i_a_mA", "delta_i_b_mA"]
    assert len(lines) == 1 + 2001 + 1  # every tick and the stop command
    assert not (tmp_path / "replay_currents.png").exists()  # --no-plot
    rows = [dict(zip(DELTA_COLUMNS, map(float, x.split(",")), strict=True)) for x in lines[1:]]
    log = read_controller_log(REFERENCE_LOG)  # the recorded side, read independently
    for k in (0, 1, 1000, 2000):
        r = rows[k]
        assert r["tick"] == k and r["t_s"] == pytest.approx(log.ticks[k].t, abs=1e-6)
        for s in ("i_a", "i_b"):
            assert r[f"recorded_{s}_mA"] == pytest.approx(log.ticks[k].valve[s], abs=0.005)
            assert r[f"delta_{s}_mA"] == pytest.approx(
                r[f"replayed_{s}_mA"] - r[f"recorded_{s}_mA"], abs=0.011)
    # the row of the first difference is the one the result names
    fd = res["first_diff"]["i_a"]
    row = rows[fd["tick"]]
    assert (row["recorded_i_a_mA"], row["replayed_i_a_mA"]) == pytest.approx(
        (fd["recorded_mA"], fd["replayed_mA"]), abs=0.005)
    assert max(abs(r["delta_i_b_mA"]) for r in rows) == pytest.approx(
        res["max_abs_di_mA"]["i_b"], abs=0.005)
    assert rows[-1]["tick"] == 2001  # the stop command: neutral on both sides
    assert rows[-1]["recorded_i_a_mA"] == rows[-1]["replayed_i_a_mA"] == 0.0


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
