"""A scenario's ``payload_1000kg``, ``beta_e_scale`` and ``inertia_scale`` mean exactly the
campaign dimensions of the same names (same ranges, the same truth in the plant), and a
scenario's machine file is found relative to the scenario file."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil.sim.campaign_spec import DIMENSIONS, make_spec, spec_json
from hil.sim.campaign_variants import context, variant_scenario
from plant_emulator.machine import MACHINE_FILE, default_machine_truth
from plant_emulator.params import load_plant_params
from plant_emulator.scenario import TRUTH_KEYS, ScenarioError, load_scenario
from tests.hil.sim.test_campaign import short_scenario

TRUTH = {"payload_1000kg": 4.5, "beta_e_scale": 0.7, "inertia_scale": 1.3}


def _with(path: str, text: str, name: str = "truth.toml") -> Path:
    """The scenario at ``path`` with ``text`` added at its top (its own name kept)."""
    src = Path(path)
    out = src.with_name(name)
    body = src.read_text()
    if "payload_1000kg" in text:  # it replaces the scenario's m_L_1000kg
        body = body.replace("m_L_1000kg = ", "# m_L_1000kg = ")
    out.write_text(text + body)
    return out


def test_the_scenario_keys_have_the_dimensions_ranges() -> None:
    for name, key in TRUTH_KEYS.items():
        d = DIMENSIONS[name]
        assert (key.lo, key.hi, key.lo_open, key.hi_open) == (d.lo, d.hi, d.lo_open, d.hi_open)


def test_a_scenario_with_the_keys_is_the_campaigns_variant(tmp_path: Path) -> None:
    base = short_scenario(tmp_path)
    text = "".join(f"{k} = {v!r}\n" for k, v in TRUTH.items())
    sc = load_scenario(_with(base, text))
    # the same truth the campaign gives the base scenario's variant at these values
    spec = make_spec(1, 0, {k: (v, v) for k, v in TRUTH.items()}, scenario=base)
    ctx = context(spec_json(spec))
    var = variant_scenario(ctx, 0, ctx.variants[0])
    assert sc.m_L == var.m_L == 4.5
    assert sc.beta_e == var.beta_e == pytest.approx(0.7 * load_plant_params().beta_e)
    assert sc.machine == var.machine and sc.inertia_scale == var.inertia_scale == 1.3
    nominal = default_machine_truth()
    assert sc.machine.I_c[0][0] == pytest.approx(1.3 * nominal.I_c[0][0])
    assert sc.machine.A == nominal.A  # the gravity moments are not inertia


def test_a_campaign_on_such_a_scenario_starts_from_its_values(tmp_path: Path) -> None:
    text = "".join(f"{k} = {v!r}\n" for k, v in TRUTH.items())
    path = _with(short_scenario(tmp_path), text)
    spec = make_spec(1, 0, {"delay_ms": (0.0, 0.0)}, scenario=str(path))
    ctx = context(spec_json(spec))
    assert ctx.nominal["inertia_scale"] == 1.3
    assert ctx.nominal["beta_e_scale"] == pytest.approx(0.7)
    assert ctx.nominal["payload_1000kg"] == 4.5
    same = variant_scenario(ctx, 0, ctx.variants[0])  # nothing varied: the scenario itself
    assert same.machine == ctx.scenario.machine and same.beta_e == ctx.scenario.beta_e
    # varied, the dimension keeps its absolute meaning (times the machine file's inertia)
    spec2 = make_spec(1, 0, {"inertia_scale": (2.0, 2.0), "beta_e_scale": (1.0, 1.0)},
                      scenario=str(path))
    ctx2 = context(spec_json(spec2))
    v2 = variant_scenario(ctx2, 0, ctx2.variants[0])
    assert v2.machine.I_c[0][0] == pytest.approx(2.0 * default_machine_truth().I_c[0][0])
    assert v2.beta_e == pytest.approx(load_plant_params().beta_e)


@pytest.mark.parametrize("text, needle", [
    ("payload_1000kg = 1.0\nm_L_1000kg = 1.0\n", "give m_L_1000kg or payload_1000kg"),
    ("beta_e_bar = 2000.0\nbeta_e_scale = 1.0\n", "give beta_e_bar or beta_e_scale"),
    ("inertia_scale = 0.0\n", "inertia_scale must be a finite number > 0 and <= 100"),
    ("beta_e_scale = -1.0\n", "beta_e_scale must be a finite number > 0"),
    ("payload_1000kg = 101.0\n", "payload_1000kg must be a finite number >= 0 and <= 100"),
])
def test_bad_truth_keys_say_what_is_allowed(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(ScenarioError, match=needle):
        load_scenario(_with(short_scenario(tmp_path), text))


def test_a_machine_file_is_found_relative_to_its_scenario(tmp_path: Path,
                                                          monkeypatch) -> None:
    folder = tmp_path / "machines" / "kw40"
    folder.mkdir(parents=True)
    (folder / "heavy.toml").write_text(MACHINE_FILE.read_text())
    scenario = _with(short_scenario(folder), 'machine = "heavy.toml"\n', "kw40.toml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # not the scenario's folder
    assert not (Path(os.getcwd()) / "heavy.toml").exists()
    sc = load_scenario(os.path.relpath(scenario, elsewhere))
    assert sc.machine == default_machine_truth()  # the copy of the shipped machine, found
    (folder / "heavy.toml").unlink()
    with pytest.raises(ScenarioError, match=f"no such file {folder / 'heavy.toml'}"):
        load_scenario(scenario)
