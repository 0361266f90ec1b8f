"""controller/model.py against Table 2 written out independently, finite differences, physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import model

# The paper's Table 2, typed in again from the printed formula (independent of the TOML data).


def I_c_table2(q: tuple[float, float, float]) -> float:
    q1, q2, q3 = q
    C1, S1 = math.cos(q1), math.sin(q1)
    C12, S12 = math.cos(q1 + q2), math.sin(q1 + q2)
    C123, S123 = math.cos(q1 + q2 + q3), math.sin(q1 + q2 + q3)
    return (123 + 15.7 * C1 - S1 + 206.2 * C1**2 - 15.1 * C1 * S1 + 1.5 * S1**2 + 3.66 * C12
            - 0.17 * S12 + 115 * C1 * C12 - 5.4 * C1 * S12 + 25 * C12**2 - 0.75 * C12 * S12
            + 0.2 * S12**2 + 0.69 * C123 - 0.01 * S123 + 21.6 * C1 * C123 - 0.34 * C1 * S123
            + 10.8 * C12 * C123 - 0.17 * C12 * S123 + 1.23 * C123**2 - 0.04 * C123 * S123
            + 0.0003 * S123**2)


def I_cb_table2(q: tuple[float, float, float]) -> float:
    q1, q2, q3 = q
    C1 = math.cos(q1)
    C12 = math.cos(q1 + q2)
    C123, S123 = math.cos(q1 + q2 + q3), math.sin(q1 + q2 + q3)
    return (0.053 + 3.3 * C1 + 1.65 * C12 + 0.38 * C123 - 0.006 * S123 + 51.8 * C1**2
            + 51.8 * C1 * C12 + 11.85 * C1 * C123 - 0.19 * C1 * S123 + 12.96 * C12**2
            + 5.93 * C12 * C123 - 0.09 * C12 * S123 + 0.68 * C123**2 - 0.02 * C123 * S123
            + 0.00017 * S123**2)


def T_g_table2(q, theta, alpha, m_L):
    q1, q2, q3 = q
    C1, S1 = math.cos(q1), math.sin(q1)
    C12, S12 = math.cos(q1 + q2), math.sin(q1 + q2)
    C123, S123 = math.cos(q1 + q2 + q3), math.sin(q1 + q2 + q3)
    A = 35.2 + 34.3 * C1 - 2.2 * S1 + 8 * C12 - 0.37 * S12 + 1.5 * C123 - 0.024 * S123
    B = 0.23 + 7.2 * C1 + 3.6 * C12 + 0.82 * C123 - 0.01 * S123
    return ((A + m_L * B) * math.sin(theta) + (0.2 + 0.03 * m_L) * math.cos(theta)) \
        * 9.81 * math.sin(alpha)


DEG = math.pi / 180
POSES = [
    (0.5236, 2.0944, 1.5708),  # the paper's initial pose (30, 120, 90) deg
    (60 * DEG, 60 * DEG, 0.0),  # the pose at t = 4 s of Section 4
    (0.0, 0.0, 0.0),
    (-0.3, 1.1, -0.7),
]


@pytest.mark.parametrize("q", POSES)
def test_inertia_matches_table2(q):
    I_c, I_cb = model.swing_inertia(q)
    assert I_c == pytest.approx(I_c_table2(q), rel=1e-12, abs=1e-12)
    assert I_cb == pytest.approx(I_cb_table2(q), rel=1e-12, abs=1e-12)


def test_inertia_at_zero_pose_by_hand():
    # q = 0: every C = 1, every S = 0, so I_c is the sum of the C-only coefficients.
    by_hand_Ic = 123 + 15.7 + 206.2 + 3.66 + 115 + 25 + 0.69 + 21.6 + 10.8 + 1.23
    by_hand_Icb = 0.053 + 3.3 + 1.65 + 0.38 + 51.8 + 51.8 + 11.85 + 12.96 + 5.93 + 0.68
    I_c, I_cb = model.swing_inertia((0.0, 0.0, 0.0))
    assert I_c == pytest.approx(by_hand_Ic, rel=1e-12)
    assert I_cb == pytest.approx(by_hand_Icb, rel=1e-12)


def _fd_grad(f, q, h=1e-6):
    q = np.asarray(q, float)
    g = np.zeros(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        g[i] = (f(q + e) - f(q - e)) / (2 * h)
    return g


@pytest.mark.parametrize("q", POSES)
def test_gradient_and_hessian_vs_finite_differences(q):
    gc, gb = model.swing_inertia_gradient(q)
    Hc, Hb = model.swing_inertia_hessian(q)
    for k, (g, H, f) in enumerate(((gc, Hc, I_c_table2), (gb, Hb, I_cb_table2))):
        fd = _fd_grad(lambda x, f=f: f(tuple(x)), q)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6, err_msg=f"gradient {k}")
        grad_fn = (lambda x: model.swing_inertia_gradient(x)[0]) if k == 0 else \
            (lambda x: model.swing_inertia_gradient(x)[1])
        h = 1e-5
        fdH = np.zeros((3, 3))
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            fdH[:, i] = (grad_fn(np.asarray(q) + e) - grad_fn(np.asarray(q) - e)) / (2 * h)
        np.testing.assert_allclose(H, fdH, rtol=1e-5, atol=1e-5, err_msg=f"hessian {k}")
        np.testing.assert_allclose(H, H.T, atol=1e-12)


def test_inertia_terms_chain_rule_along_cosine_motion():
    q0, a, w = np.array([30, 120, 90]) * DEG, np.array([15, -30, -45]) * DEG, math.pi / 4

    def q_of(t):
        return q0 + a * (1 - math.cos(w * t))

    t, h = 1.3, 1e-4
    qd = a * w * math.sin(w * t)
    qdd = a * w * w * math.cos(w * t)
    terms = model.inertia_terms(q_of(t), qd, qdd)
    Ic = lambda s: I_c_table2(tuple(q_of(s)))  # noqa: E731
    Ib = lambda s: I_cb_table2(tuple(q_of(s)))  # noqa: E731
    assert terms.I_c == pytest.approx(Ic(t), rel=1e-12)
    assert terms.I_c_dot == pytest.approx((Ic(t + h) - Ic(t - h)) / (2 * h), rel=1e-6)
    assert terms.I_cb_dot == pytest.approx((Ib(t + h) - Ib(t - h)) / (2 * h), rel=1e-6)
    assert terms.I_c_ddot == pytest.approx((Ic(t + h) - 2 * Ic(t) + Ic(t - h)) / h**2, rel=1e-4)
    assert terms.I_cb_ddot == pytest.approx((Ib(t + h) - 2 * Ib(t) + Ib(t - h)) / h**2,
                                            rel=1e-4)
    # the vectorised path agrees with the scalar one
    Ics, Ibs, Icd, Ibd = model.inertia_along(np.array([q_of(t)]), np.array([qd]))
    assert Ics[0] == pytest.approx(terms.I_c) and Icd[0] == pytest.approx(terms.I_c_dot)
    assert Ibs[0] == pytest.approx(terms.I_cb) and Ibd[0] == pytest.approx(terms.I_cb_dot)


@pytest.mark.parametrize("q", POSES)
@pytest.mark.parametrize("theta", [0.0, 0.7, -2.0])
def test_gravity_torque_zero_on_flat_ground(q, theta):
    assert model.gravity_torque(q, theta, 0.0, 3.0) == 0.0


@pytest.mark.parametrize("q", POSES)
@pytest.mark.parametrize("theta", [0.0, 0.7, math.pi / 2, -2.0])
def test_gravity_torque_on_slope_matches_table2(q, theta):
    alpha = 7 * DEG
    assert model.gravity_torque(q, theta, alpha, 3.0) == pytest.approx(
        T_g_table2(q, theta, alpha, 3.0), rel=1e-12, abs=1e-12)


def test_gravity_torque_sign_and_value_by_hand():
    # q = 0, theta = pi/2: A = 35.2+34.3+8+1.5 = 79, B = 0.23+7.2+3.6+0.82 = 11.85
    alpha = 7 * DEG
    tg = model.gravity_torque((0.0, 0.0, 0.0), math.pi / 2, alpha, 3.0)
    assert tg == pytest.approx((79.0 + 3 * 11.85) * 9.81 * math.sin(alpha), rel=1e-9)
    assert tg > 0
    assert model.gravity_torque((0.0, 0.0, 0.0), -math.pi / 2, alpha, 3.0) == pytest.approx(-tg)
    # theta = 0: only the cos(theta) term, (0.2 + 0.03 m_L) g sin(alpha)
    assert model.gravity_torque((0.0, 0.0, 0.0), 0.0, alpha, 3.0) == pytest.approx(
        0.29 * 9.81 * math.sin(alpha), rel=1e-9)


def test_friction_and_leakage():
    assert model.friction_torque(0.0, 28.4, 8.652) == 0.0
    assert model.friction_torque(0.5, 28.4, 8.652) == pytest.approx(28.4 * 0.5 + 8.652)
    assert model.friction_torque(-0.5, 28.4, 8.652) == pytest.approx(-(28.4 * 0.5 + 8.652))
    assert model.friction_torque(1e-3, 0.0, 1.0) == pytest.approx(math.tanh(1.0))
    qi, qe1, qe2 = model.leakage_flows(200.0, 50.0, 0.0584, 0.05572, 0.05572, 1.0)
    assert (qi, qe1, qe2) == pytest.approx((0.0584 * 150, 0.05572 * 199, 0.05572 * 49))
    assert model.load_flow_loss(200.0, 50.0, 0.0584, 0.05572, 0.05572, 1.0) == pytest.approx(
        0.0584 * 150 + 0.5 * 0.05572 * (199 - 49))
