"""State-variable filter (exact ZOH) and inertia terms (chain rule) of controller.inertia."""

from __future__ import annotations

import cmath
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import model
from controller.inertia import (
    InertiaEstimator,
    InertiaTermsFilter,
    StateVariableFilter,
    expm,
    svf_discretisation,
)
from controller.params import load_controller_params

P = load_controller_params("arc-paper")
WN, ZETA, DT = P.svf_omega_n, P.svf_zeta, P.dt_s


def _closed_form_expm(wn: float, z: float, t: float) -> np.ndarray:
    """exp(A t) for A = [[0, 1], [-wn^2, -2 z wn]], z < 1 (independent formula)."""
    s, wd = z * wn, wn * math.sqrt(1.0 - z * z)
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]])
    return math.exp(-s * t) * (math.cos(wd * t) * np.eye(2) + math.sin(wd * t) / wd
                               * (A + s * np.eye(2)))


def test_expm_matches_closed_form_and_series() -> None:
    for t in (1e-3, DT, 0.1, 1.0):
        A = np.array([[0.0, 1.0], [-WN * WN, -2.0 * ZETA * WN]])
        assert np.allclose(expm(A * t), _closed_form_expm(WN, ZETA, t), rtol=1e-12, atol=1e-13)
    # a non-normal, non-2x2 case against exp of a diagonalisable matrix
    rng = np.random.default_rng(3)
    V = rng.normal(size=(3, 3))
    lam = np.array([-2.0, 0.5, -7.0])
    M = V @ np.diag(lam) @ np.linalg.inv(V)
    assert np.allclose(expm(M), V @ np.diag(np.exp(lam)) @ np.linalg.inv(V), rtol=1e-10)


def _step_response(t: float) -> tuple[float, float, float]:
    """Unit-step response (x, x', x'') of wn^2/(s^2 + 2 z wn s + wn^2), z < 1."""
    s, wd = ZETA * WN, WN * math.sqrt(1.0 - ZETA * ZETA)
    e = math.exp(-s * t)
    x = 1.0 - e * (math.cos(wd * t) + s / wd * math.sin(wd * t))
    v = WN * WN / wd * e * math.sin(wd * t)
    acc = WN * WN / wd * e * (wd * math.cos(wd * t) - s * math.sin(wd * t))
    return x, v, acc


def test_svf_step_response_is_exact() -> None:
    f = StateVariableFilter(WN, ZETA, DT)
    f.reset((0.0, 0.0, 0.0))
    for k in range(1, 60):
        x, v, acc = f.step((1.0, 2.0, -0.5))  # step seen at t_1, held since t_0 (module doc)
        ex, ev, ea = _step_response(k * DT)
        for i, gain in enumerate((1.0, 2.0, -0.5)):
            assert math.isclose(x[i], gain * ex, rel_tol=1e-10, abs_tol=1e-12)
            assert math.isclose(v[i], gain * ev, rel_tol=1e-10, abs_tol=1e-10)
            assert math.isclose(acc[i], gain * ea, rel_tol=1e-9, abs_tol=1e-8)


def test_svf_discretisation_dc_gain() -> None:
    (a11, _, a21, _), (b1, b2) = svf_discretisation(WN, ZETA, DT)
    # the fixed point of x = Ad x + Bd q is (q, 0)
    assert math.isclose(a11 + b1, 1.0, rel_tol=1e-13)
    assert abs(a21 + b2) < 1e-12 * WN * WN


def test_svf_derivative_of_sinusoid() -> None:
    """Filtered rate of a sinusoid: amplitude and phase of s H(s), the right phase lag."""
    f_sig = 1.0
    Om = 2.0 * math.pi * f_sig
    f = StateVariableFilter(WN, ZETA, DT)
    f.reset((0.0, 0.0, 0.0))
    ts, vs = [], []
    for k in range(1, int(4.0 / DT) + 1):
        t = k * DT
        _, v, _ = f.step((math.sin(Om * t), 0.0, 0.0))
        if t > 2.0:
            ts.append(t)
            vs.append(v[0])
    ts_a, vs_a = np.array(ts), np.array(vs)
    X = np.column_stack([np.sin(Om * ts_a), np.cos(Om * ts_a)])
    (cs, cc), *_ = np.linalg.lstsq(X, vs_a, rcond=None)
    amp, phase = math.hypot(cs, cc), math.atan2(cc, cs)
    H = WN * WN / ((1j * Om) ** 2 + 2 * ZETA * WN * 1j * Om + WN * WN)
    G = 1j * Om * H  # continuous s H(s)
    # sampling the held staircase costs a few per cent of derivative gain (its ripple is seen
    # at the same phase every sample); the phase is that of s H(s), advanced by ~Om dt / 2 by
    # the held-newest-sample convention
    assert math.isclose(amp, abs(G), rel_tol=0.05)
    assert abs(phase - cmath.phase(G)) < Om * DT
    assert phase < math.pi / 2  # the filter does lag the true derivative (+90 deg)
    # exact discrete response x_k = Ad x_{k-1} + Bd q_k at z = exp(j Om dt)
    (a11, a12, a21, a22), (b1, b2) = svf_discretisation(WN, ZETA, DT)
    z = cmath.exp(1j * Om * DT)
    Ad = np.array([[a11, a12], [a21, a22]])
    Xz = np.linalg.solve(np.eye(2) - Ad / z, np.array([b1, b2], dtype=complex))
    assert math.isclose(amp, abs(Xz[1]), rel_tol=1e-6)
    assert abs(phase - cmath.phase(Xz[1])) < 1e-6


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
)
def test_fast_path_matches_model(q, qd, qdd) -> None:
    ref = model.inertia_terms(q, qd, qdd)
    got = InertiaEstimator().terms(q, qd, qdd)
    exp = (ref.I_c, ref.I_cb, ref.I_c_dot, ref.I_cb_dot, ref.I_c_ddot, ref.I_cb_ddot)
    for g, e in zip(got, exp, strict=True):
        assert math.isclose(g, e, rel_tol=1e-9, abs_tol=1e-9)


def _q_paper(t: float) -> np.ndarray:
    """Link motion of the paper's Section 4 [rad]."""
    c = 1.0 - math.cos(math.pi / 4.0 * t)
    return np.radians([30.0 + 15.0 * c, 120.0 - 30.0 * c, 90.0 - 45.0 * c])


def test_inertia_terms_vs_finite_differences() -> None:
    h = 1e-4
    est = InertiaEstimator()
    for t in (0.3, 1.7, 2.9, 5.5):
        q = _q_paper(t)
        qd = (_q_paper(t + h) - _q_paper(t - h)) / (2 * h)
        qdd = (_q_paper(t + h) - 2 * q + _q_paper(t - h)) / (h * h)
        _, _, I_c1, I_cb1, I_c2, I_cb2 = est.terms(q, qd, qdd)
        Ip = model.swing_inertia(_q_paper(t + h))
        I0 = model.swing_inertia(q)
        Im = model.swing_inertia(_q_paper(t - h))
        for k, (d1, d2) in enumerate(((I_c1, I_c2), (I_cb1, I_cb2))):
            fd1 = (Ip[k] - Im[k]) / (2 * h)
            fd2 = (Ip[k] - 2 * I0[k] + Im[k]) / (h * h)
            assert math.isclose(d1, fd1, rel_tol=1e-5, abs_tol=1e-6)
            assert math.isclose(d2, fd2, rel_tol=1e-3, abs_tol=1e-3)


def test_filter_tracks_inertia_rates_along_paper_motion() -> None:
    """Through the SVF at 200 Hz the rates of I_c follow the true ones (slow link motion)."""
    filt = InertiaTermsFilter(P)
    filt.reset(_q_paper(0.0))
    h = 1e-4
    worst = 0.0
    for k in range(1, int(6.0 / DT)):
        t = k * DT
        _, _, I_c1, _, _, _ = filt.step(_q_paper(t))
        if t > 0.5:
            true = (model.swing_inertia(_q_paper(t + h))[0]
                    - model.swing_inertia(_q_paper(t - h))[0]) / (2 * h)
            worst = max(worst, abs(I_c1 - true))
    peak = max(abs((model.swing_inertia(_q_paper(t + h))[0]
                    - model.swing_inertia(_q_paper(t - h))[0]) / (2 * h))
               for t in np.linspace(0.5, 6.0, 50))
    assert worst < 0.05 * peak  # ~3 % derivative gain of the sampled SVF, plus its lag
