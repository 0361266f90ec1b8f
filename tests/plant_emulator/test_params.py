"""The plant's true parameters: Table 2 values, units, overrides, bad files."""

from __future__ import annotations

import math

import pytest

from plant_emulator.params import (
    PARAMS_FILE,
    PlantParamsError,
    PlantState,
    load_plant_params,
)


def test_table2_and_valve_defaults():
    p = load_plant_params()
    table2 = dict(m_L=3.0, D_mp=0.8185, b_c=28.4, F_c=8.652, V0=95.008, beta_e=2625.0,
                  D_m=491.1, C_im=0.0584, C_em1=0.05572, C_em2=0.05572, Ps=255.0, p_ref=1.0)
    for name, value in table2.items():
        assert getattr(p, name) == value, name
    assert p.Kq == 65.75 and p.dp_linear == 0.5 and p.p_relief == 250.0
    assert p.spool_wn == pytest.approx(2 * math.pi * 50) and p.spool_zeta == 0.71
    assert p.watchdog_s == pytest.approx(0.020) and p.alpha == 0.0
    assert p.initial == PlantState(0.0, 0.0, 30.0, 30.0, 0.0, 0.0)


def test_overrides():
    p = load_plant_params(overrides={"m_L": 1.0, "beta_e": 4000.0, "alpha": 0.1,
                                     "initial": {"p1": 55.0}})
    assert (p.m_L, p.beta_e, p.alpha) == (1.0, 4000.0, 0.1)
    assert p.initial.p1 == 55.0 and p.initial.p2 == 30.0
    with pytest.raises(PlantParamsError, match="did you mean 'beta_e'"):
        load_plant_params(overrides={"beta": 1.0})
    with pytest.raises(PlantParamsError, match="i_deadband < i_sat"):
        load_plant_params(overrides={"i_deadband": 700.0})
    with pytest.raises(PlantParamsError,
                       match=r"m_L must be a finite number >= 0 and <= 100, got -1\.0"):
        load_plant_params(overrides={"m_L": -1.0})
    with pytest.raises(PlantParamsError, match="unknown initial state 'p3'"):
        load_plant_params(overrides={"initial": {"p3": 1.0}})


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        ("beta_e_bar = 2625.0", "beta_e_bars = 2625.0",
         ["motor.beta_e_bars", "did you mean 'beta_e_bar'"]),
        ("beta_e_bar = 2625.0", 'beta_e_bar = "high"',
         ["motor.beta_e_bar must be a finite number > 0", "got 'high'"]),
        ("Ps_bar = 255.0", "", ["missing key supply.Ps_bar"]),
        ("[relief]", "[relif]", ["unknown section [relif]", "did you mean 'relief'"]),
    ],
)
def test_bad_files(tmp_path, old, new, needles):
    text = PARAMS_FILE.read_text()
    assert old in text
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(PlantParamsError) as info:
        load_plant_params(path)
    msg = str(info.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, msg
    assert PlantParamsError.user_error is True
