"""The ARC step in the paper's pieces, each against its equation: Step 1 (eqs. 14, 16, 20),
Step 2 (eqs. 22, 24, 28) and the adaptation (eq. 23). Numbers are arbitrary but plausible
(Table 1 units); every check is to 1e-12 relative or, for derivatives, against finite
differences."""

from __future__ import annotations

import math

import pytest

from controller.arc import ARCController
from controller.arc_law import (
    T_LOSS_HAT,
    Gains,
    adapt,
    adaptation_function,
    step1,
    step2,
)
from controller.params import load_controller_params

P = load_controller_params("arc-paper")
G = Gains.of(P)
TERMS = (210.0, 8.7, -3.1, 0.4, 1.7, -0.05)  # I_c, I_cb, I_c', I_cb', I_c'', I_cb''
B = (1.2, 3.0, 60.0, 10.0, 70.0, -20.0)  # estimates inside Table 3's bounds
W, W_D, WD1, WD2 = 0.31, 0.3, 0.2, -1.5  # rad/s, rad/s^2, rad/s^3
P_L = 95.0  # bar


def close(a: float, b: float, rel: float = 1e-12) -> bool:
    return math.isclose(a, b, rel_tol=rel, abs_tol=1e-300)


def _s1(w: float = W, w_d: float = W_D, wd1: float = WD1, wd2: float = WD2,
        terms: tuple = TERMS):
    return step1(w, w_d, wd1, wd2, terms, B[0], B[1], G.D_mp, G.k_w, G.C_s1)


def test_step1_is_eqs_14_16_20() -> None:
    s1 = _s1()
    I_c, I_cb, I_c1, I_cb1 = TERMS[:4]
    Ih, Ih1 = I_c + I_cb * B[0], I_c1 + I_cb1 * B[0]
    e_w = W - W_D
    P_Lda = (Ih1 * W_D + Ih * WD1 + T_LOSS_HAT - B[1] - P.k_w * I_c * e_w) / P.D_mp  # (14)
    P_Lds = -P.C_s1 * e_w**3 / P.D_mp  # (20)
    assert close(s1.e_w, e_w)
    assert close(s1.P_Lds, P_Lds) and close(s1.P_Ld, P_Lda + P_Lds)
    assert close(s1.phi_w1, -(I_cb1 * W_D + I_cb * WD1))  # (16)
    assert close(s1.dP_db2, -1.0 / P.D_mp) and close(s1.dP_db1, -s1.phi_w1 / P.D_mp)


def test_step1_derivatives_match_finite_differences() -> None:
    h = 1e-6
    base = _s1().P_Ld
    dw = (_s1(w=W + h).P_Ld - _s1(w=W - h).P_Ld) / (2 * h)
    assert close(_s1().dP_dw, dw, rel=1e-6)

    def along(eps: float) -> float:  # every known signal moved along its rate by eps seconds
        I_c, I_cb, I_c1, I_cb1, I_c2, I_cb2 = TERMS
        terms = (I_c + eps * I_c1, I_cb + eps * I_cb1, I_c1 + eps * I_c2, I_cb1 + eps * I_cb2,
                 I_c2, I_cb2)
        return _s1(w_d=W_D + eps * WD1, wd1=WD1 + eps * WD2, terms=terms).P_Ld

    dt = (along(h) - along(-h)) / (2 * h)
    assert close(_s1().dP_dt, dt, rel=1e-6)
    assert base == _s1().P_Ld


def test_step2_is_eqs_22_24_28() -> None:
    s1 = _s1()
    s2 = step2(s1, W, P_L, TERMS, B, G)
    I_c, I_cb, I_c1, I_cb1 = TERMS[:4]
    Ih, Ih1 = I_c + I_cb * B[0], I_c1 + I_cb1 * B[0]
    e_p = P_L - s1.P_Ld
    IPLd = s1.dP_dw * (P.D_mp * P_L - Ih1 * W - T_LOSS_HAT + B[1]) + Ih * s1.dP_dt
    a2c = -(1.0 / P.w_p) * P.D_mp * s1.e_w - I_c * B[3] - I_cb * B[5] + IPLd  # (22)
    a2cq = (a2c - P.k_p * I_c * e_p) / (I_c * B[2] + I_cb * B[4])  # (22)
    phi_p = (s1.dP_dw * I_cb1 * W - I_cb * s1.dP_dt, -s1.dP_dw, I_c * a2cq, I_c,
             I_cb * a2cq, I_cb)  # (22)
    assert close(s2.e_p, e_p)
    assert all(close(a, b) for a, b in zip(s2.phi_p, phi_p, strict=True))
    assert close(s2.Q_Lda, P.D_m * W + a2cq)  # (24), Q_loss^ = 0
    g1, g2 = P.Gamma[0], P.Gamma[1]
    s_w = g1 * abs(s1.dP_db1) * abs(s1.phi_w1) + g2 * abs(s1.dP_db2)
    s_p = g1 * abs(s1.dP_db1) * abs(phi_p[0]) + g2 * abs(s1.dP_db2) * abs(phi_p[1])
    s_M = sum(abs(f) * b for f, b in zip(phi_p, P.beta_M, strict=True))
    braces = P.C_s2 * s_w**2 + P.C_s3 * s_p - P.C_s4 * I_c + P.C_s5 * s_M**2  # (28)
    assert close(s2.robust_gain, braces, rel=1e-11)
    assert close(s2.Q_Lds, -braces * e_p, rel=1e-11) and close(s2.Q_Ld, s2.Q_Lda + s2.Q_Lds)


def test_adaptation_is_eq_23_with_projection() -> None:
    s1 = _s1()
    s2 = step2(s1, W, P_L, TERMS, B, G)
    tau = adaptation_function(s1, s2, P.w_p)
    phi_w = (s1.phi_w1, 1.0, 0.0, 0.0, 0.0, 0.0)  # eq. (16)
    for i in range(6):
        assert close(tau[i], phi_w[i] * s1.e_w + P.w_p * s2.phi_p[i] * s2.e_p)
    b = list(B)
    adapt(b, tau, P.Gamma, P.dt_s, P.beta_min, P.beta_max)
    for i in range(6):
        free = B[i] + P.dt_s * P.Gamma[i] * tau[i]
        assert b[i] == min(max(free, P.beta_min[i]), P.beta_max[i])
    big = [1e30] * 6
    b = list(B)
    adapt(b, tuple(big), P.Gamma, P.dt_s, P.beta_min, P.beta_max)
    assert b == list(P.beta_max)  # projected onto the bounds
    b = list(B)
    adapt(b, (math.nan, 0.0, 0.0, 0.0, 0.0, 0.0), P.Gamma, P.dt_s, P.beta_min, P.beta_max)
    assert b == list(B)  # a non-finite tau skips the update


def test_feedback_scale_changes_only_the_feedback_gains() -> None:
    ctrl = ARCController(P)
    ctrl.set_feedback_scale(0.5)
    assert ctrl.params.k_w == P.k_w * 0.5 and ctrl.params.k_p == P.k_p * 0.5
    assert ctrl.gains.C_s2 == pytest.approx(P.C_s2 * 2.0)  # C_s2 ~ 1/k_w, eq. (28)
    assert ctrl.gains.C_s4 == pytest.approx(P.C_s4 * 0.5)  # C_s4 ~ k_p
    assert ctrl.gains.C_s3 == P.C_s3 and ctrl.gains.C_s5 == P.C_s5
    ctrl.set_feedback_scale(1.0)
    assert ctrl.params == P
    with pytest.raises(ValueError):
        ctrl.set_feedback_scale(0.0)
