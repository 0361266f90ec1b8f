"""What the demo reports of a plant process that ended without its summary: the counts its
truth file holds, and "not known" (never a sentinel number) for the frames it sent."""

from __future__ import annotations

import json
from pathlib import Path

from hil.commands.demo import _frames_sent
from hil.emulator.node import TRUTH_COLUMNS
from hil.harness.demo import _partial_plant_result
from plant_emulator.scenario import load_scenario


def _truth(path: Path, valve_cmds: list[int]) -> Path:
    lines = [",".join(TRUTH_COLUMNS)]
    for k, n in enumerate(valve_cmds):
        row = dict.fromkeys(TRUTH_COLUMNS, 0.0)
        row.update(t=k * 0.005, valve_cmds=float(n))
        lines.append(",".join(repr(row[c]) for c in TRUTH_COLUMNS))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_plant_without_summary_reports_what_its_truth_holds(tmp_path: Path) -> None:
    truth = _truth(tmp_path / "truth.csv", [0, 1, 2, 3])
    res = _partial_plant_result(load_scenario("paper-flat"), truth, None)
    assert res.truth_rows == 4 and res.valve_cmds == 3
    assert res.frames_sent is None  # its summary holds that count, and there is none
    shown = _frames_sent({"frames_sent_controller": 168,
                          "frames_sent_emulator": res.frames_sent})
    assert shown.startswith("168 + ") and "-1" not in shown and "?" in shown
    assert json.dumps(res.frames_sent) == "null"


def test_a_plant_that_never_wrote_a_row(tmp_path: Path) -> None:
    res = _partial_plant_result(load_scenario("paper-flat"), tmp_path / "truth.csv", 1)
    assert res.truth_rows == 0 and res.valve_cmds == 0 and res.frames_sent is None
    assert res.failed == "plant emulator process exited with 1"
