"""The measurement conditioning of ARC-N (controller/observer.py): pole placement, Kalman
gains, exactness on noise-free model data, convergence of the payload EKF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.observer import (
    PairAverage,
    PayloadObserver,
    PressureObserver,
    VelocityObserver,
    kalman_gains3,
    observer_gains,
    observer_gains3,
)

DT = 0.005


def _error_matrix(K: np.ndarray) -> np.ndarray:
    n = len(K)
    A = np.eye(n)
    if n == 2:
        A[0, 1] = DT
    else:
        A[0, 1], A[0, 2], A[1, 2] = DT, 0.5 * DT * DT, DT
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return (np.eye(n) - np.outer(K, C)) @ A


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0, 5.0])
def test_double_pole_is_where_asked(f_hz: float) -> None:
    z0 = math.exp(-2 * math.pi * f_hz * DT)
    eig = np.linalg.eigvals(_error_matrix(np.array(observer_gains(2 * math.pi * f_hz, DT))))
    np.testing.assert_allclose(np.abs(eig), z0, rtol=1e-6)


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0, 5.0])
def test_triple_pole_is_where_asked(f_hz: float) -> None:
    z0 = math.exp(-2 * math.pi * f_hz * DT)
    M = _error_matrix(np.array(observer_gains3(2 * math.pi * f_hz, DT)))
    # characteristic polynomial (z - z0)^3
    np.testing.assert_allclose(np.poly(M), np.poly([z0, z0, z0]), atol=1e-9)


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0, 5.0])
def test_kalman_gains_are_stable_and_quieter_than_the_triple_pole(f_hz: float) -> None:
    K = np.array(kalman_gains3(2 * math.pi * f_hz, DT))
    assert np.max(np.abs(np.linalg.eigvals(_error_matrix(K)))) < 1.0
    # the direct feed-through of measurement noise is smaller than the triple pole's
    assert K[0] < observer_gains3(2 * math.pi * f_hz, DT)[0]


def test_bad_bandwidth_is_refused() -> None:
    for f in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError):
            observer_gains(f, DT)
        with pytest.raises(ValueError):
            kalman_gains3(f, DT)


def _model_run(order: int, kalman: bool, d_true: float) -> float:
    """Noise-free data of eq. (1) with a constant disturbance; returns the final error."""
    obs = VelocityObserver(2 * math.pi * 2.0, DT, order=order, kalman=kalman)
    Ih, Ih1, D_mp = 400.0, 0.0, 0.8185
    w = 0.0
    obs.reset(w)
    for k in range(4000):
        P_L = 60.0 * math.sin(0.5 * k * DT)
        w += DT * (D_mp * P_L / Ih + d_true)  # forward Euler: the observer's own model
        obs.step(w, P_L, Ih, Ih1, D_mp)
    return abs(obs.w_hat - w)


@pytest.mark.parametrize(("order", "kalman"), [(2, False), (3, False), (3, True)])
def test_observer_is_exact_on_model_data(order: int, kalman: bool) -> None:
    assert _model_run(order, kalman, 0.0) < 1e-12
    assert _model_run(order, kalman, 0.02) < 1e-9  # a constant disturbance is learnt


def test_payload_observer_learns_the_payload() -> None:
    I_c, I_cb, D_mp, m_true = 300.0, 40.0, 0.8185, 2.0
    obs = PayloadObserver(2 * math.pi * 1.0, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)
    w = 0.0
    obs.reset(w)
    terms = (I_c, I_cb, 0.0, 0.0, 0.0, 0.0)
    for k in range(4000):
        P_L = 80.0 * math.sin(1.5 * k * DT)
        w += DT * D_mp * P_L / (I_c + I_cb * m_true)
        obs.step(w, P_L, terms, D_mp)
    assert abs(obs.m_hat - m_true) < 0.1, obs.m_hat
    assert abs(obs.w_hat - w) < 1e-5


def test_payload_observer_keeps_the_bounds() -> None:
    obs = PayloadObserver(2 * math.pi * 1.0, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)
    obs.reset(0.0)
    terms = (300.0, 40.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(2000):  # velocity far above what the pressure explains: payload -> 0
        obs.step(0.01 * k, 10.0, terms, 0.8185)
        assert 0.0 <= obs.m_hat <= 3.4


def test_pair_average_cancels_a_nyquist_alternation() -> None:
    f = PairAverage()
    f.reset(100.0 + 2.0)
    out = [f.step(100.0 + 2.0 * (-1) ** k) for k in range(1, 20)]
    assert out == [100.0] * 19
    assert math.isnan(f.step(math.nan))
    assert f.step(101.0) == 0.5 * (101.0 + 98.0)  # the NaN was not kept


def _pressure_model(obs_like: PressureObserver, P: float, x: float, v: float, u: float,
                    p_mean: float, Ps: float, w: float) -> tuple[float, float, float]:
    """One period of the observer's own model (a copy, no correction)."""
    twin = PressureObserver(1.0, DT, obs_like.beta3, obs_like.D_m, obs_like.Kq,
                            obs_like.p_ref, obs_like.lin, C_loss=obs_like.C_loss)
    twin.l = 0.0
    twin.P_hat, twin.x, twin.v = P, x, v
    twin.command(u)
    twin.step(0.0, p_mean, Ps, w)
    return twin.P_hat, twin.x, twin.v


def _pressure_observer() -> PressureObserver:
    return PressureObserver(1.6, DT, 55.26, 491.1, 65.75, 1.0, 0.5, C_loss=0.0863)


def test_pressure_observer_is_exact_on_model_data() -> None:
    obs = _pressure_observer()
    P, x, v = 20.0, 0.0, 0.0
    obs.reset(P)
    for k in range(600):
        u = 0.3 * math.sin(0.01 * k)
        w = 0.2 * math.sin(0.004 * k)
        obs.command(u)
        P, x, v = _pressure_model(obs, P, x, v, u, 100.0, 255.0, w)
        est = obs.step(P, 100.0, 255.0, w)
        assert abs(est - P) < 1e-9


def test_pressure_observer_cuts_measurement_noise() -> None:
    rng = np.random.default_rng(0)
    obs = _pressure_observer()
    P, x, v = 20.0, 0.0, 0.0
    obs.reset(P)
    err, raw = [], []
    for k in range(2000):
        u = 0.05 * math.sin(0.02 * k)
        obs.command(u)
        P, x, v = _pressure_model(obs, P, x, v, u, 100.0, 255.0, 0.0)
        meas = P + rng.standard_normal() * 1.4
        err.append(obs.step(meas, 100.0, 255.0, 0.0) - P)
        raw.append(meas - P)
    assert float(np.std(err[200:])) < 0.3 * float(np.std(raw[200:]))


def test_pressure_observer_refuses_bad_settings() -> None:
    with pytest.raises(ValueError):
        PressureObserver(0.0, DT, 55.26, 491.1, 65.75, 1.0, 0.5)


def test_payload_observer_reset_does_no_iteration(monkeypatch: pytest.MonkeyPatch) -> None:
    """The reset covariance is computed at construction: the service resets the controller
    inside a 5 ms tick when its inputs first arrive, and iterating the covariance there took
    ~30 ms, six periods: every input went stale and a real-time ``hil demo --params
    arc-n`` went SAFE at its start (0.5-50 % of the ticks ACTIVE)."""
    from controller import observer

    obs = PayloadObserver(2 * math.pi * 1.0, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)
    obs.step(0.01, 10.0, (300.0, 40.0, 0.0, 0.0, 0.0, 0.0), 0.8185)
    first = obs.P.copy()

    def boom(*_a: object, **_k: object) -> None:
        raise AssertionError("reset iterated the covariance")

    monkeypatch.setattr(observer, "_steady_covariance", boom)
    obs.reset(0.0)
    assert obs.x[0] == 0.0 and obs.x[3] == 3.4
    assert obs.P[3, 3] == 1e7 and not np.array_equal(obs.P, first)
    obs.P[0, 0] += 1.0  # the reset state is a copy: stepping never changes what reset restores
    obs.reset(0.0)
    assert obs.P[0, 0] == obs._P_reset[0, 0]


def test_payload_observer_iterates_the_covariance_once_per_process(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Every run of a campaign builds its controller: the ~30 ms iteration of the reset
    covariance is done once for a given ``(Q, dt)``, with the same numbers."""
    from controller import observer

    calls: list[int] = []
    real = observer._steady_covariance

    def counted(Q3: np.ndarray, dt: float) -> np.ndarray:
        calls.append(1)
        return real(Q3, dt)

    monkeypatch.setattr(observer, "_steady_covariance", counted)
    observer._steady_covariance_of.cache_clear()
    a = PayloadObserver(2 * math.pi * 1.3, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)
    b = PayloadObserver(2 * math.pi * 1.3, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)
    assert len(calls) == 1
    assert np.array_equal(a.P, b.P)
    assert np.array_equal(a.P[:3, :3], real(a.Q[:3, :3], DT))
    PayloadObserver(2 * math.pi * 1.7, DT, 0.0, 3.4, 0.0, 3.4, p_m0=1e7)  # another Q
    assert len(calls) == 2
