"""The controller's nominal model from a machine file (controller/nominal.py): the file's
inertia polynomials and Table 2 values replace the ones the parameter set builds on; Table 2
as a file changes nothing, to the bit; a bad file is refused in one line naming it and the
key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from controller.factory import make_controller
from controller.model import MACHINE_FILE, ModelDataError, default_machine, swing_inertia
from controller.nominal import apply_model, load_nominal_model, table2_model
from controller.params import ControllerParamsError, load_controller_params

TABLE2 = MACHINE_FILE.read_text()
Q = (0.5, 1.0, -0.5)  #: a link pose [rad]


def scaled_inertia_file(path: Path, scale: float) -> Path:
    """Table 2's machine file with every I_c and I_cb coefficient times ``scale``."""
    a, b = TABLE2.index("[inertia]"), TABLE2.index("[gravity]")
    body = re.sub(r"\[(-?[0-9.]+), \"", lambda m: f"[{float(m.group(1)) * scale!r}, \"",
                  TABLE2[a:b])
    path.write_text(TABLE2[:a] + body + TABLE2[b:])
    return path


def with_values(path: Path, **lines: str) -> Path:
    """Table 2's machine file with the ``key = value`` lines of ``lines`` replaced."""
    text = TABLE2
    for key, value in lines.items():
        text, n = re.subn(rf"^{key} = \S+", f"{key} = {value}", text, flags=re.M)
        assert n == 1, key
    path.write_text(text)
    return path


def test_table2_as_a_file_changes_nothing(tmp_path: Path) -> None:
    copy = tmp_path / "copy.toml"
    copy.write_text(TABLE2)
    model = load_nominal_model(copy)
    assert not model.default and model.label.startswith("copy.toml sha256 ")
    for name in ("arc-n", "arc-paper", "paper-literal"):
        params = load_controller_params(name)
        assert apply_model(params, model) is params
    assert np.array_equal(model.machine.M_Ic, default_machine().M_Ic)
    assert load_nominal_model(None) is table2_model() and table2_model().default


def test_the_models_inertia_reaches_the_controller(tmp_path: Path) -> None:
    model = load_nominal_model(scaled_inertia_file(tmp_path / "heavy.toml", 1.2))
    ic, icb = swing_inertia(Q, model.machine)
    ic0, icb0 = swing_inertia(Q)
    assert ic == pytest.approx(1.2 * ic0, rel=1e-12) and icb == pytest.approx(1.2 * icb0,
                                                                               rel=1e-12)
    ctrl = make_controller("arc", load_controller_params(), model.machine)
    assert ctrl.inertia._est._machine is model.machine  # type: ignore[attr-defined]


def test_friction_and_hydraulics_replace_table2s_in_what_the_set_builds_on(
        tmp_path: Path) -> None:
    f = with_values(tmp_path / "m.toml", b_c_kNm_per_rad_s="34.0", F_c_kNm="10.0",
                    beta_e_bar="3000.0", C_im_Lmin_per_bar="0.1", C_em1_Lmin_per_bar="0.04",
                    C_em2_Lmin_per_bar="0.06", D_m_Lmin_per_rad_s="500.0")
    model = load_nominal_model(f)
    arc_n = apply_model(load_controller_params("arc-n"), model)
    # ARC-N uses Table 2's friction and leakage as they are: the model's values
    assert (arc_n.observer_b_c, arc_n.observer_F_c) == (34.0, 10.0)
    assert arc_n.Q_loss_C_im == 0.1 and arc_n.Q_loss_C_em == pytest.approx(0.05, rel=1e-12)
    assert arc_n.D_m == 500.0 and arc_n.name == "arc-n"
    # Table 3: beta_e^ = 4 beta_e; the pressure observer's 2 beta_e / V0 (the set's 55.26,
    # rounded from Table 2's 55.2585, scaled as the bulk modulus)
    assert arc_n.beta_e_hat == pytest.approx(4 * 3000.0, rel=1e-12)
    assert arc_n.pressure_observer_beta3 == pytest.approx(55.26 * 3000.0 / 2625.0, rel=1e-12)
    # the paper's ARC leaves friction and leakage out (T_loss^ = Q_loss^ = 0): still out
    paper = apply_model(load_controller_params("arc-paper"), model)
    assert (paper.observer_b_c, paper.Q_loss_C_im, paper.Q_loss_C_em) == (0.0, 0.0, 0.0)
    assert not paper.conditioned and paper.beta_e_hat == pytest.approx(12000.0, rel=1e-12)


def test_a_file_without_hydraulics_keeps_the_sets_values(tmp_path: Path) -> None:
    from plant_emulator.machine import MACHINE_FILE as PLANT_MACHINE

    model = load_nominal_model(PLANT_MACHINE)  # the emulated machine: polynomials only
    assert model.values == {}
    params = load_controller_params()
    assert apply_model(params, model) is params


@pytest.mark.parametrize(("edit", "fragments"), [
    (lambda t: t.replace("F_c_kNm = 8.652", "F_c_kNm = -1.0"), ("motion.F_c_kNm", ">= 0")),
    (lambda t: t.replace("beta_e_bar = 2625.0", "beta_e_bar = nan"), ("motor.beta_e_bar",)),
    (lambda t: t.replace("[motion]", "[motion]\nm_L_1000kg = 3.0"),
     ("motion.m_L_1000kg", "allowed in [motion]")),
    (lambda t: t.replace("[motor]", "[motors]"), ("[motors]", "did you mean 'motor'")),
    (lambda t: t.replace("I_cb_m2 =", "I_cbm2 ="), ("inertia.I_cbm2", "I_cb_m2")),
    (lambda t: t.replace('[123.0, ""]', '[123.0, "C4"]'), ("inertia.I_c_1000kgm2", "C4")),
    (lambda t: t.replace("g_m_s2 = 9.81", ""), ("gravity.g_m_s2",)),
    (lambda t: t + "\n[[", ()),
])
def test_a_bad_file_is_refused_in_one_line_naming_it_and_the_key(
        tmp_path: Path, edit, fragments: tuple[str, ...]) -> None:
    bad = tmp_path / "machine.toml"
    bad.write_text(edit(TABLE2))
    with pytest.raises(ModelDataError) as info:
        load_nominal_model(bad)
    msg = str(info.value)
    assert str(bad) in msg and "\n" not in msg, msg
    for frag in fragments:
        assert frag in msg, (frag, msg)
    assert getattr(info.value, "user_error", False)


def test_no_such_file_says_what_to_give(tmp_path: Path) -> None:
    with pytest.raises(ModelDataError, match=r"no such machine file .*hil identify"):
        load_nominal_model(tmp_path / "nowhere.toml")


def test_a_model_that_would_switch_the_conditioning_is_refused(tmp_path: Path) -> None:
    """A set conditioned by its leakage estimate alone: a model without leakage would turn
    ARC-N into the paper's ARC behind the user's back."""
    leak_only = tmp_path / "leak.toml"
    leak_only.write_text('base = "arc-paper"\nname = "leak"\n[noise]\n'
                         "Q_loss_C_im_Lmin_per_bar = 0.0584\n")
    params = load_controller_params(leak_only)
    assert params.conditioned
    model = load_nominal_model(with_values(tmp_path / "m.toml", C_im_Lmin_per_bar="0.0"))
    with pytest.raises(ControllerParamsError, match="conditioning"):
        apply_model(params, model)
