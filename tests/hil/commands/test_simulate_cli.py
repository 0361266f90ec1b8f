"""``hil simulate --sensors PRESET``: a sensor preset in place of the scenario's [sensors]."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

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


def test_every_command_that_runs_the_plant_has_one_sensor_default() -> None:
    """hil demo, hil emulator, hil simulate and hil compare default to the scenario's own
    [sensors]: one scenario gives comparable figures on every command (a preset is one
    --sensors away, and each summary says which sensors ran)."""
    from hil.cli import build_parser

    for command in ("demo", "emulator", "simulate", "compare"):
        assert build_parser(command).parse_args([command]).sensors == "scenario", command


def test_the_sensors_a_run_used_are_named() -> None:
    import dataclasses

    from hil.commands.args import sensors_label
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sensors import sensor_preset

    sc = load_scenario("paper-flat")
    assert sensors_label("scenario", sc) == "scenario (ideal)"
    assert sensors_label("machine", sc) == "machine"
    noisy = dataclasses.replace(sc, sensors=sensor_preset("realistic"))
    assert sensors_label("scenario", noisy) == "scenario (realistic)"
    own = dataclasses.replace(sc, sensors=dataclasses.replace(sensor_preset("ideal"),
                                                              sigma_omega=5e-4))
    assert sensors_label("scenario", own) == "scenario (own values)"


def test_a_parameter_file_is_named_with_its_path(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    """A file based on arc-n without a name of its own loads as 'arc-n': the summary names
    the file as well, so it is never mistaken for the shipped set."""
    from hil.commands.args import params_text
    from tests.hil.commands.test_demo_cli import short_scenario

    assert params_text("arc-n", "arc-n") == "arc-n"
    assert params_text("swing-hil-machine", "arc-n") == "arc-n"  # a former name: the set
    kw = tmp_path / "kw40.toml"
    kw.write_text('base = "arc-n"\n[arc]\nk_w = 40.0\n')
    sc = short_scenario(tmp_path, 0.3)
    assert main(["simulate", "--scenario", str(sc), "--params", str(kw),
                 "--out", str(tmp_path / "s")]) == 0
    assert f"(parameter set arc-n from {kw})" in capsys.readouterr().out
