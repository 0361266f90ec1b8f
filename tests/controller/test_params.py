"""Controller parameter sets and their loader (controller.params)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from controller.params import (
    DEFAULT_SET,
    PARAM_ALIASES,
    PARAM_SETS,
    ControllerParams,
    ControllerParamsError,
    load_controller_params,
)


@pytest.mark.parametrize(("other", "w_p"), [("paper-literal", 4e-5), ("arc-paper-tight", 4e-8)])
def test_sets_load_and_differ_only_in_w_p(other: str, w_p: float) -> None:
    a = load_controller_params("arc-paper")
    b = load_controller_params(other)
    assert isinstance(a, ControllerParams) and set(PARAM_SETS) >= {"arc-paper", other}
    assert (a.name, b.name) == ("arc-paper", other)
    assert (a.w_p, b.w_p) == (1e-8, w_p)
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    diff = {k for k in da if da[k] != db[k]}
    assert diff == {"name", "description", "source", "w_p"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.w_p = 1.0  # type: ignore[misc]


def test_default_is_arc_n() -> None:
    """The default set is ARC-N (conditioned measurements), the paper's ARC is a named set."""
    p = load_controller_params()
    assert DEFAULT_SET == "arc-n" and p.name == "arc-n" and p.conditioned
    assert not load_controller_params("arc-paper").conditioned
    assert set(PARAM_SETS) == {"arc-n", "arc-paper", "arc-paper-tight", "paper-literal"}


@pytest.mark.parametrize(("old", "new"), [("swing-hil", "arc-paper"),
                                          ("swing-hil-tight", "arc-paper-tight"),
                                          ("swing-hil-machine", "arc-n")])
def test_former_names_load_the_renamed_set(old: str, new: str) -> None:
    """A former set name is an alias: the same parameters, labelled with the new name."""
    assert PARAM_ALIASES[old] == new and old not in PARAM_SETS
    assert load_controller_params(old) == load_controller_params(new)
    assert load_controller_params(old).name == new


def test_user_file_may_name_a_former_set_as_base(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('base = "swing-hil-machine"\nname = "mine"\n[arc]\nk_w = 70.0\n')
    p = load_controller_params(f)
    ref = load_controller_params("arc-n")
    assert (p.name, p.k_w, p.observer_f_Hz) == ("mine", 70.0, ref.observer_f_Hz)


def test_table3_values() -> None:
    p = load_controller_params("paper-literal")
    assert p.dt_s == 0.005
    assert (p.omega_t, p.zeta_t, p.A, p.J) == (18.85, 1.0, 0.2177, 5.44)
    assert (p.k_w, p.k_p, p.C_s1, p.eps_p) == (62.8, 62.8, 1.63e7, 100.0)
    assert p.Gamma == (442.0, 2e4, 1.1e4, 2.7e8, 4.26e4, 1e9)
    assert p.beta_min == (0.0, -100.0, 27.6, -4421.0, 0.0, -15030.0)
    assert p.beta_max == (3.4, 100.0, 110.5, 4421.0, 375.8, 15030.0)
    assert (p.I_max, p.I_min) == (752.0, 130.0)
    assert p.include_Cs4 is True


def test_robust_gains_follow_their_formulas() -> None:
    for name in ("arc-paper", "paper-literal"):
        p = load_controller_params(name)
        b3min, b3max = p.beta_min[2], p.beta_max[2]
        assert math.isclose(p.C_s2, p.w_p * p.I_max / (2 * p.k_w * p.I_min * b3min))
        assert math.isclose(p.C_s3, p.w_p / b3min)
        assert math.isclose(p.C_s4, p.k_p / (2 * p.I_max * b3max))
        assert math.isclose(p.C_s5, p.w_p / (4 * p.I_min * b3min * p.eps_p))
    # recomputed, not stored: changing w_p changes C_s5
    p = load_controller_params("arc-paper")
    assert math.isclose(dataclasses.replace(p, w_p=2 * p.w_p).C_s5, 2 * p.C_s5)


def _write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "ctrl.toml"
    f.write_text(text)
    return f


def test_user_file_with_base(tmp_path: Path) -> None:
    f = _write(tmp_path, 'base = "arc-paper"\nname = "mine"\n[arc]\nw_p = 1e-8\n')
    p = load_controller_params(f)
    assert (p.name, p.w_p, p.k_w) == ("mine", 1e-8, 62.8)
    assert load_controller_params(str(f)).w_p == 1e-8


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ('base = "arc-paper"\n[arc]\nw_q = 1.0\n', ["arc.w_q", "allowed", "w_p"]),
        ('base = "arc-paper"\n[arcc]\nw_p = 1.0\n', ["[arcc]", "allowed"]),
        ('base = "arc-paper"\n[arc]\nw_p = -1.0\n', ["arc.w_p", "> 0"]),
        ('base = "arc-paper"\n[arc]\nw_p = "big"\n', ["arc.w_p", "number"]),
        ('base = "arc-paper"\n[arc]\nGamma = [1, 2]\n', ["arc.Gamma", "6"]),
        ('base = "arc-paper"\n[pi]\nanti_windup = "maybe"\n', ["pi.anti_windup", "conditional"]),
        ('base = "nope"\n', ["base", "nope", "arc-paper"]),
        ('name = "x"\n[arc]\nw_p = 1e-8\n', ["missing", "timing.dt_s"]),
        ('base = "arc-paper"\n[bounds]\nbeta_min = [0, 0, 27.6, 0, 0, 20000]\n',
         ["beta_min", "element 6"]),
        ("this is = = not toml", ["TOML"]),
    ],
)
def test_bad_files_give_clear_errors(tmp_path: Path, text: str, needles: list[str]) -> None:
    f = _write(tmp_path, text)
    with pytest.raises(ControllerParamsError) as exc:
        load_controller_params(f)
    msg = str(exc.value)
    assert type(exc.value).user_error is True
    assert str(f) in msg
    for n in needles:
        assert n in msg


def test_unknown_set_name() -> None:
    with pytest.raises(ControllerParamsError) as exc:
        load_controller_params("swing-hill")
    assert "swing-hill" in str(exc.value) and "paper-literal" in str(exc.value)
