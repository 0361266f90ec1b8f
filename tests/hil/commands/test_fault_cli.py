"""Faults scheduled by users: ``--fault`` on ``hil demo`` / ``hil emulator`` and a scenario's
``[[faults]]``; they reach the results (metrics.json ``faults``, faults.csv, shaded plots)
and bad ones are refused at start-up with one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from plant_emulator.scenario import load_scenario
from tests.hil.commands.test_bad_input import assert_one_line_error, scenario_file


@pytest.mark.parametrize(("args", "fragment"), [
    (("--fault", "drop:VALVE_CMD@2+0.1"), "sent by the controller"),
    (("--fault", "drop:NO_SUCH@2+0.1"), "not in the DBC"),
    (("--fault", "payload@20+1=1"), "after the scenario"),
    (("--fault", "stuck@1+1"), "name the signal"),
    (("--fault", "melt@1+1"), "allowed"),
    (("--fault", "drop:SWING_STATE"), "KIND[:TARGET]@START+DURATION"),
])
def test_bad_fault_is_refused_at_start(tmp_path: Path, args: tuple[str, ...],
                                       fragment: str, hil_cli) -> None:
    for cmd in (("demo", "--lockstep", "--no-telemetry", "--out", str(tmp_path / "d")),
                ("emulator", "--out", str(tmp_path / "t.csv"))):
        assert_one_line_error(hil_cli(*cmd, *args), fragment)


def test_bad_scenario_faults_name_the_file(tmp_path: Path, hil_cli) -> None:
    sc = scenario_file(tmp_path, "f", faults=[{"kind": "payload", "start_s": 1.0,
                                               "duration_s": 1.0, "colour": 2}])
    res = hil_cli("demo", "--lockstep", "--no-telemetry", "--scenario", str(sc),
                  "--out", str(tmp_path / "d"))
    assert_one_line_error(res, str(sc), "faults[0]", "colour")


def test_lockstep_demo_with_faults_records_them(tmp_path: Path) -> None:
    sc = scenario_file(tmp_path, "f", faults=[
        {"kind": "payload", "start_s": 3.0, "duration_s": 2.0, "param": 2.0}])
    assert load_scenario(sc).faults[0]["kind"] == "payload"
    out = tmp_path / "d"
    rc = main(["demo", "--lockstep", "--no-telemetry", "--quiet", "--scenario", str(sc),
               "--out", str(out), "--fault", "drop:SWING_STATE@2+0.1"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["co_simulation"] is True
    edges = [(f["t_s"], f["kind"], f["edge"]) for f in m["faults"]]
    assert edges == [(2.0, "drop", "begin"), (2.1, "drop", "end"), (3.0, "payload", "begin"),
                     (5.0, "payload", "end")]
    assert m["safe_episodes"] == 1  # the drop, and nothing else
    assert (out / "faults.csv").read_text().splitlines()[1] == "2.000000,drop,SWING_STATE,begin"
    for png in ("velocity.png", "pressures.png", "tracking_error.png"):
        assert (out / png).stat().st_size > 1000
