"""Scenario files: the built-ins, the format, and one clear message for every bad file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from plant_emulator.links import ConstantLinks, CosineLinks, WaypointLinks
from plant_emulator.scenario import (
    SCENARIO_DIR,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
)

DEG = math.pi / 180

GOOD = """
name = "mine"
duration_s = 4.0
slope_deg = 3.0
m_L_1000kg = 1.5
beta_e_bar = 3000.0

[operator]
interpolation = "linear"
points = [[0.0, 0.0], [1.0, 0.4], [3.0, 0.4], [3.5, 0.0]]

[links]
kind = "waypoints"
points_deg = [[0.0, 30.0, 120.0, 90.0], [2.0, 40.0, 100.0, 60.0], [4.0, 30.0, 120.0, 90.0]]

[initial]
p1_bar = 40.0

[sensors]
preset = "realistic"
sigma_p = 0.5
rate_hz = 500.0
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_builtins():
    assert {"paper-flat", "paper-slope", "const-flat"} <= set(builtin_scenarios())
    for name in ("paper-flat", "paper-slope"):
        sc = load_scenario(name)
        assert sc.name == name and sc.duration_s == 10.0 and sc.m_L == 3.0
        assert sc.omega_input(0.0) == 0.5 and sc.omega_input(4.99) == 0.5
        assert sc.omega_input(5.0) == 0.0 and sc.omega_input(9.0) == 0.0
        assert isinstance(sc.links, CosineLinks)
        assert sc.links.q(0.0) == pytest.approx((30 * DEG, 120 * DEG, 90 * DEG))
        assert sc.links.q(4.0) == pytest.approx((60 * DEG, 60 * DEG, 0.0), abs=1e-12)
        assert sc.links.omega == pytest.approx(math.pi / 4)
        assert sc.sensors.sigma_omega == 0.0 and sc.beta_e is None
        assert sc.initial == {"theta": 0.0, "omega": 0.0, "p1": 30.0, "p2": 30.0}
    assert load_scenario("paper-flat").slope_rad == 0.0
    assert load_scenario("paper-slope").slope_rad == pytest.approx(7 * DEG)
    const = load_scenario("const-flat")
    assert isinstance(const.links, ConstantLinks) and const.slope_rad == 0.0


def test_load_by_path_and_format(tmp_path):
    sc = load_scenario(write(tmp_path, GOOD))
    assert sc.name == "mine" and sc.m_L == 1.5 and sc.beta_e == 3000.0
    assert sc.slope_rad == pytest.approx(3 * DEG)
    assert sc.omega_input(0.5) == pytest.approx(0.2)  # a ramp
    assert sc.omega_input(3.25) == pytest.approx(0.2)
    assert sc.omega_input(10.0) == 0.0
    assert isinstance(sc.links, WaypointLinks)
    assert sc.links.q(2.0) == pytest.approx((40 * DEG, 100 * DEG, 60 * DEG))
    assert sc.initial == {"p1": 40.0}
    assert sc.sensors.sigma_p == 0.5 and sc.sensors.sigma_omega == 2e-4
    assert sc.sensors.rate_hz == 500.0
    assert load_scenario(SCENARIO_DIR / "paper-flat.toml").name == "paper-flat"


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (("duration_s = 4.0", "duraton_s = 4.0"),
         ["duraton_s", "unknown key", "did you mean 'duration_s'", "allowed:"]),
        (("duration_s = 4.0", 'duration_s = "long"'),
         ["duration_s must be a finite number", "got 'long'"]),
        (("duration_s = 4.0", "duration_s = -1.0"), ["duration_s must be a finite number > 0"]),
        (('preset = "realistic"', 'preset = "noisy"'),
         ["sensors.preset", "unknown preset 'noisy'", "allowed: ideal, realistic"]),
        (("sigma_p = 0.5", "sigma_px = 0.5"), ["sensors.sigma_px", "did you mean 'sigma_p'"]),
        (('kind = "waypoints"', 'kind = "spline"'),
         ["links.kind", "allowed: cosine, constant, waypoints"]),
        (('interpolation = "linear"', 'interpolation = "cubic"'),
         ["operator.interpolation", "allowed: step, linear"]),
        (("[1.0, 0.4], [3.0, 0.4]", "[3.0, 0.4], [1.0, 0.4]"),
         ["operator.points[2]", "strictly increasing"]),
        (("p1_bar = 40.0", "p1 = 40.0"), ["initial.p1", "did you mean 'p1_bar'"]),
        (("slope_deg = 3.0", "slope_deg = 95.0"), ["slope_deg", "must be in (-90, 90) deg"]),
        (("m_L_1000kg = 1.5", "m_L_1000kg = true"),
         ["m_L_1000kg must be a finite number", "got True"]),
        (("[2.0, 40.0, 100.0, 60.0]", "[2.0, 40.0, 100.0]"),
         ["links.points_deg[1]", "[t_s, q1_deg, q2_deg, q3_deg]"]),
    ],
)
def test_bad_files_give_one_clear_message(tmp_path, edit, needles):
    old, new = edit
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, msg
    assert "\n" not in msg


def test_missing_tables_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="links: missing required table"):
        load_scenario(write(tmp_path, GOOD.split("[links]")[0]))
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
    with pytest.raises(ScenarioError, match=r"no such scenario.*did you mean 'paper-flat'"):
        load_scenario("paper-flt")
    cos = GOOD.replace('kind = "waypoints"\npoints_deg = [[0.0, 30.0, 120.0, 90.0], '
                       '[2.0, 40.0, 100.0, 60.0], [4.0, 30.0, 120.0, 90.0]]',
                       'kind = "cosine"\nq0_deg = [30.0, 120.0, 90.0]\n'
                       'amplitude_deg = [1.0, 1.0, 1.0]')
    assert cos != GOOD
    with pytest.raises(ScenarioError, match="exactly one of period_s or omega_rad_s"):
        load_scenario(write(tmp_path, cos))
    assert ScenarioError.user_error is True


def test_cli_prints_one_line_for_a_bad_scenario(tmp_path, capsys):
    from hil.cli import main

    path = write(tmp_path, GOOD.replace("duration_s", "duraton_s"))
    rc = main(["plant", "step", "--scenario", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("hil plant: error: ") and "duraton_s" in err
    assert err.count("\n") == 1 and "Traceback" not in err
