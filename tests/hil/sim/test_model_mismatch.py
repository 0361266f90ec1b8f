"""A scenario can name its own emulated machine (``machine = "file.toml"``), so the plant can
differ from the controller's nominal Table 2 model; ARC keeps tracking a 15 % heavier machine."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from controller.params import load_controller_params
from hil.sim.batch import run_batch
from plant_emulator.machine import MACHINE_FILE
from plant_emulator.plant import Plant
from plant_emulator.scenario import SCENARIO_DIR, ScenarioError, load_scenario

INERTIA_SCALE = 1.15


def _heavier_machine(path: Path) -> Path:
    """machine.toml with every inertia coefficient (I_c, I_cb) times INERTIA_SCALE."""
    text = MACHINE_FILE.read_text()
    a, b = text.index("[inertia]"), text.index("[gravity]")
    scaled = re.sub(r"\[(-?[0-9.]+), \"",
                    lambda m: f"[{float(m.group(1)) * INERTIA_SCALE!r}, \"", text[a:b])
    path.write_text(text[:a] + scaled + text[b:])
    return path


def _scenario_file(tmp: Path, machine_line: str) -> Path:
    text = (SCENARIO_DIR / "paper-flat.toml").read_text()
    text = text.replace('name = "paper-flat"', f'name = "mismatch"\n{machine_line}')
    path = tmp / "mismatch.toml"
    path.write_text(text)
    return path


def test_a_scenario_machine_file_is_the_plants_truth(tmp_path: Path) -> None:
    _heavier_machine(tmp_path / "heavier.toml")
    sc = load_scenario(_scenario_file(tmp_path, 'machine = "heavier.toml"'))  # relative
    assert sc.machine is not None
    heavy, nominal = Plant.from_scenario(sc), Plant.from_scenario(load_scenario("paper-flat"))
    for _ in range(3):
        heavy.advance(1.0)
        nominal.advance(1.0)
        ratio = heavy.truth().I / nominal.truth().I
        assert ratio == pytest.approx(INERTIA_SCALE, rel=1e-12)


@pytest.mark.parametrize(("line", "message"), [
    ('machine = "nowhere.toml"', "machine: no such file"),
    ("machine = 3", "machine: expected a machine file path"),
    ('machine = "broken.toml"', "machine: "),
])
def test_bad_machine_key_names_the_scenario_and_the_file(tmp_path: Path, line: str,
                                                         message: str) -> None:
    (tmp_path / "broken.toml").write_text(MACHINE_FILE.read_text().replace("g_m_s2 = 9.81", ""))
    path = _scenario_file(tmp_path, line)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    text = str(exc.value)
    assert str(path) in text and message in text, text
    if "broken" in line:
        assert "missing key gravity.g_m_s2" in text


def test_arc_tracks_a_machine_heavier_than_its_model(tmp_path: Path) -> None:
    """The controller keeps its nominal Table 2 model; the machine is 15 % heavier. Measured:
    ARC 3.50e-4 rad/s RMS (2.84e-4 when model and machine agree), DRC 2.12e-3, PI 3.31e-3;
    no relief opening, spool never saturated."""
    _heavier_machine(tmp_path / "heavier.toml")
    sc = load_scenario(_scenario_file(tmp_path, 'machine = "heavier.toml"'))
    params = load_controller_params("arc-paper")
    arc = run_batch(sc, "arc", params).metrics
    drc = run_batch(sc, "drc", params).metrics
    assert arc["rms_e_w"] <= 4.5e-4  # the paper-slope target; flat with a matched model: 3e-4
    assert drc["rms_e_w"] >= 5.0 * arc["rms_e_w"]
    assert arc["relief_open_s"] == 0.0 and arc["spool_saturated_fraction"] == 0.0
    beta_hat = np.asarray(arc["beta_hat_final"], dtype=float)
    assert np.all(np.isfinite(beta_hat))
