"""The plant's Table 2 evaluation (plant_emulator.machine) against the controller's nominal
model (controller.model): separate code and separate data files, the same machine by default."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controller import model
from plant_emulator import machine as pm

RNG = np.random.default_rng(7)
Q = RNG.uniform(-math.pi, math.pi, size=(200, 3))
QD = RNG.uniform(-1.0, 1.0, size=(200, 3))


def test_paper_pose_inertia_matches_table2_by_hand() -> None:
    """I_c, I_cb at q = (30, 120, 90) deg: the values quoted in the foundation note."""
    m = pm.default_machine_truth()
    I, _ = pm.inertia_along(m, np.array([[0.5236, 2.0944, 1.5708]]), np.zeros((1, 3)), 0.0)  # noqa: E741 - paper name
    I_pl, _ = pm.inertia_along(m, np.array([[0.5236, 2.0944, 1.5708]]), np.zeros((1, 3)), 1.0)
    assert I[0] == pytest.approx(207.27, abs=0.01)
    assert I_pl[0] - I[0] == pytest.approx(8.690, abs=0.001)


@pytest.mark.parametrize("m_L", [0.0, 1.5, 3.0])
def test_plant_inertia_equals_controller_nominal_model(m_L: float) -> None:
    I, I_dot = pm.inertia_along(pm.default_machine_truth(), Q, QD, m_L)  # noqa: E741
    I_c, I_cb, I_c_dot, I_cb_dot = model.inertia_along(Q, QD)
    np.testing.assert_allclose(I, I_c + m_L * I_cb, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(I_dot, I_c_dot + m_L * I_cb_dot, rtol=1e-12, atol=1e-10)


def test_plant_rate_is_the_time_derivative_of_the_inertia() -> None:
    """I' from the factor derivatives equals a central difference of I along q0 + q_dot t."""
    m, h = pm.default_machine_truth(), 1e-6
    I_p, _ = pm.inertia_along(m, Q + h * QD, QD, 2.0)
    I_m, _ = pm.inertia_along(m, Q - h * QD, QD, 2.0)
    _, I_dot = pm.inertia_along(m, Q, QD, 2.0)
    np.testing.assert_allclose(I_dot, (I_p - I_m) / (2 * h), rtol=1e-6, atol=1e-6)


def test_plant_gravity_torque_equals_controller_model() -> None:
    m = pm.default_machine_truth()
    for k in range(50):
        q = tuple(float(x) for x in Q[k])
        theta, alpha, m_L = RNG.uniform(-3, 3), RNG.uniform(-0.3, 0.3), RNG.uniform(0, 4)
        expect = model.gravity_torque(q, theta, alpha, m_L)
        assert pm.gravity_torque(m, q, theta, alpha, m_L) == pytest.approx(expect, rel=1e-12,
                                                                             abs=1e-12)
    assert pm.gravity_torque(m, (0.5, 2.0, 1.5), 1.0, 0.0, 3.0) == 0.0  # level ground


def test_a_different_machine_file_changes_only_the_plant(tmp_path: Path) -> None:
    """The emulated machine can differ from the controller's model (model mismatch)."""
    text = pm.MACHINE_FILE.read_text().replace("[123.0, \"\"]", "[150.0, \"\"]")
    path = tmp_path / "heavier.toml"
    path.write_text(text)
    heavy = pm.load_machine_truth(path)
    I, _ = pm.inertia_along(heavy, Q[:5], QD[:5], 0.0)  # noqa: E741 - paper name
    I_c, _, _, _ = model.inertia_along(Q[:5], QD[:5])
    np.testing.assert_allclose(I - I_c, 27.0, rtol=1e-12)


@pytest.mark.parametrize(("edit", "message"), [
    (("[123.0, \"\"]", "[123.0, \"C7\"]"), "inertia.I_c_1000kgm2: term [123.0, 'C7']"),
    (("[123.0, \"\"]", "[123.0, \"C1*S1*C12\"]"), "at most two of C1, S1"),
    (("[123.0, \"\"]", "[true, \"\"]"), "bad term [True, '']"),
    (("g_m_s2 = 9.81", ""), "missing key gravity.g_m_s2"),
    (("g_m_s2 = 9.81", "g_m_s2 = \"9.81\""),
     "gravity.g_m_s2 must be a finite number >= 0 and <= 100, got '9.81'"),
    (("[inertia]", "[inertia"), "machine.toml: "),
])
def test_bad_machine_file_names_file_and_key(tmp_path: Path, edit: tuple[str, str],
                                             message: str) -> None:
    path = tmp_path / "machine.toml"
    text = pm.MACHINE_FILE.read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(pm.MachineFileError) as exc:
        pm.load_machine_truth(path)
    assert str(path) in str(exc.value) and message in str(exc.value), str(exc.value)
