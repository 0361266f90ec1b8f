"""``hil simulate --sensors PRESET``: a sensor preset in place of the scenario's [sensors]."""

from __future__ import annotations

import json
from pathlib import Path

from hil.cli import main


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def test_the_machine_preset_with_arc_n_meets_the_issue_15_bound(tmp_path: Path) -> None:
    """ARC-N is the default set: on machine sensors it keeps the bound, the paper's ARC
    (``--params arc-paper``) does not."""
    runs = {}
    for name, extra in (("default", []),
                        ("machine-arc", ["--sensors", "machine", "--params", "arc-paper"]),
                        ("machine-arcn", ["--sensors", "machine"])):
        out = tmp_path / name
        assert main(["simulate", "--scenario", "paper-flat", "--delay-ms", "2", "--seed", "1",
                     *extra, "--out", str(out)]) == 0
        runs[name] = _metrics(out)
    assert runs["default"]["sensors"] == "scenario"
    assert runs["machine-arcn"]["sensors"] == "machine"
    assert runs["machine-arcn"]["params"] == "arc-n"
    assert runs["machine-arc"]["params"] == "arc-paper"
    # the paper's ARC on machine sensors chatters (docs/tuning.md §5); ARC-N keeps the bound
    assert runs["machine-arc"]["rms_e_w"] > 3 * runs["default"]["rms_e_w"]
    assert runs["machine-arcn"]["rms_e_w"] <= 3.5e-4
    assert runs["machine-arcn"]["relief_open_s"] == 0.0
