"""The ARC law (eqs. 14-28, 23) of controller.arc and controller.arc_law."""

from __future__ import annotations

import dataclasses
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arc import ARCController
from controller.arc_law import step1, step2
from controller.model import swing_inertia
from controller.params import load_controller_params
from controller.types import Measurement

P = load_controller_params("arc-paper")
LIT = load_controller_params("paper-literal")
Q0 = (math.radians(30.0), math.radians(120.0), math.radians(90.0))

angles = st.tuples(st.floats(0.2, 1.2), st.floats(1.0, 2.5), st.floats(0.5, 2.0))
states = st.fixed_dictionaries({
    "omega": st.floats(-0.6, 0.6),
    "p1": st.floats(1.0, 250.0),
    "p2": st.floats(1.0, 250.0),
    "q": angles,
    "omega_input": st.floats(-0.6, 0.6),
})


def _m(t: float, s: dict) -> Measurement:
    return Measurement(t, s["omega"], s["p1"], s["p2"], 255.0, s["q"], s["omega_input"])


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(20.0, 60.0), st.floats(20.0, 60.0), angles)
def test_theorem1c_first_sample(omega: float, p1: float, p2: float, q) -> None:
    """With eq. (27) e_w(0) = 0, P_Lda(0) = P_L(0) and so e_p(0) = 0 (Theorem 1c)."""
    ctrl = ARCController(P)
    m = Measurement(0.0, omega, p1, p2, 255.0, q, 0.3)
    ctrl.reset(m)
    I_c, _ = swing_inertia(q)
    if abs(P.D_mp * (p1 - p2) / I_c) >= P.A:  # eq. (27) clipped: 1c needs an unclipped init
        return
    d = ctrl.step(m).diag
    assert d.e_w == 0.0
    assert d.P_Lds == 0.0
    assert math.isclose(d.P_Ld, p1 - p2, rel_tol=1e-12, abs_tol=1e-10)  # P_Lda(0) = P_L(0)
    assert abs(d.e_p) < 1e-10


def test_first_sample_not_zero_without_eq27() -> None:
    """Control: the same check fails when the trajectory is not initialised by eq. (27)."""
    ctrl = ARCController(P)
    m = Measurement(0.0, 0.1, 50.0, 30.0, 255.0, Q0, 0.3)
    ctrl.reset(m)
    ctrl.traj.reset(0.1, 0.0)  # w_d'(0) = 0 instead of eq. (27)
    assert abs(ctrl.step(m).diag.e_p) > 1.0


def _random_controller(data, params) -> tuple[ARCController, Measurement]:
    ctrl = ARCController(params)
    s0 = data.draw(states)
    ctrl.reset(_m(0.0, s0))
    ctrl.beta_hat = [
        data.draw(st.floats(lo, hi)) for lo, hi in zip(P.beta_min, P.beta_max, strict=True)
    ]
    ctrl.traj.reset(data.draw(st.floats(-0.6, 0.6)), data.draw(st.floats(-0.2, 0.2)))
    n = data.draw(st.integers(1, 4))
    m = _m(0.0, s0)
    for k in range(1, n + 1):
        m = _m(k * P.dt_s, data.draw(states))
        ctrl.step(m)
    return ctrl, _m((n + 1) * P.dt_s, data.draw(states))


@settings(max_examples=80, deadline=None)
@given(st.data())
def test_robust_terms_passive(data) -> None:
    params = dataclasses.replace(P, include_Cs4=data.draw(st.booleans()))
    ctrl, m = _random_controller(data, params)
    d = ctrl.step(m).diag
    assert d.e_w * d.P_Lds <= 0.0  # eq. (15) ii
    if params.include_Cs4:
        # e_p Q_Lds <= C_s4 I_c e_p^2: only the printed -C_s4 I_c term may be non-passive
        I_c = ctrl._terms[0]  # the I_c this step used
        assert d.e_p * d.Q_Lds <= params.C_s4 * I_c * d.e_p * d.e_p * (1 + 1e-12)
    else:
        assert d.e_p * d.Q_Lds <= 0.0


@settings(max_examples=60, deadline=None)
@given(st.data(), st.sampled_from(["arc-paper", "paper-literal"]))
def test_projection_keeps_estimates_in_bounds(data, name) -> None:
    params = load_controller_params(name)
    ctrl = ARCController(params)
    wild = st.fixed_dictionaries({
        "omega": st.floats(-5.0, 5.0),
        "p1": st.floats(-50.0, 400.0),
        "p2": st.floats(-50.0, 400.0),
        "q": st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
        "omega_input": st.floats(-2.0, 2.0),
    })
    ctrl.reset(_m(0.0, data.draw(wild)))
    for k in range(1, data.draw(st.integers(2, 30))):
        cmd = ctrl.step(_m(k * params.dt_s, data.draw(wild)))
        for b, lo, hi in zip(ctrl.beta_hat, params.beta_min, params.beta_max, strict=True):
            assert lo <= b <= hi
        assert math.isfinite(cmd.i_a_mA) and math.isfinite(cmd.i_b_mA)
        assert 0.0 <= cmd.i_a_mA <= params.i_saturation_mA
        assert -1.0 <= cmd.diag.u <= 1.0


def test_adaptation_moves_estimates() -> None:
    """Control for the DRC test: ARC's estimates do change under a tracking error."""
    ctrl = ARCController(P)
    ctrl.reset(Measurement(0.0, 0.0, 30.0, 30.0, 255.0, Q0, 0.5))
    b0 = list(ctrl.beta_hat)
    for k in range(1, 50):
        ctrl.step(Measurement(k * P.dt_s, 0.0, 30.0, 30.0, 255.0, Q0, 0.5))
    assert ctrl.beta_hat != b0


def test_initial_estimates() -> None:
    ctrl = ARCController(P)
    ctrl.reset(Measurement(0.0, 0.0, 30.0, 30.0, 255.0, Q0, 0.0))
    b = ctrl.beta_hat
    assert b[0] == 0.0 and b[1] == 0.0 and b[3] == 0.0 and b[5] == 0.0
    assert math.isclose(b[2], min(4 * 2625.0 / 95.008, P.beta_max[2]))  # 4 beta_e/V0 -> 110.5
    assert b[4] == b[0] * b[2]


def test_robust_gain_is_the_braces_of_eq28() -> None:
    ctrl = ARCController(LIT)
    ctrl.reset(Measurement(0.0, 0.2, 60.0, 30.0, 255.0, Q0, 0.5))
    ctrl.step(Measurement(0.0, 0.2, 60.0, 30.0, 255.0, Q0, 0.5))
    d = ctrl.step(Measurement(LIT.dt_s, 0.21, 61.0, 30.0, 255.0, Q0, 0.5)).diag
    assert math.isclose(d.Q_Lds, -d.robust_gain * d.e_p, rel_tol=1e-12)
    assert d.robust_gain > 0.0


def test_paper_literal_Cs5_group_magnitude() -> None:
    """docs/spec/arc.md: at a typical state the C_s5 group of paper-literal is ~600 (L/min)/bar."""
    groups = {}
    for name in ("paper-literal", "arc-paper"):
        params = load_controller_params(name)
        ctrl = ARCController(params)
        # typical cruise: w = w_d = 0.5 rad/s, ~100 bar load pressure, paper link pose
        m = Measurement(0.0, 0.5, 130.0, 30.0, 255.0, Q0, 0.5)
        ctrl.reset(m)
        terms, (w_d, wd1, wd2) = ctrl.advance_front(m)
        b = tuple(ctrl.beta_hat)
        g = ctrl.gains
        s1 = step1(m.omega, w_d, wd1, wd2, terms, b[0], b[1], g.D_mp, g.k_w, g.C_s1)
        phi_p = step2(s1, m.omega, m.p1 - m.p2, terms, b, g).phi_p
        bM = params.beta_M
        s = sum(abs(f) * b for f, b in zip(phi_p, bM, strict=True))
        groups[name] = params.C_s5 * s * s  # C_s5 (|phi_p|^T beta_M)^2, eq. (28)
    assert 100.0 < groups["paper-literal"] < 5000.0  # order of magnitude of docs/spec/arc.md's ~600
    assert groups["arc-paper"] < 7.0  # below the ~1-7 stable limit at 200 Hz (docs/spec/arc.md)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6),
    st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    st.floats(-1e6, 1e6),
)
def test_step_never_raises_for_finite_inputs(w, p1, p2, Ps, q, w_in) -> None:
    ctrl = ARCController(P)
    ctrl.reset(Measurement(0.0, w, p1, p2, Ps, q, w_in))
    for k in range(3):
        ctrl.step(Measurement(k * P.dt_s, w, p1, p2, Ps, q, w_in))
    for b, lo, hi in zip(ctrl.beta_hat, P.beta_min, P.beta_max, strict=True):
        assert lo <= b <= hi
