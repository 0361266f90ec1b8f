"""plant_emulator.identify: the fit gives noise-free data's parameters back, reports what the
data do not excite, and the shipped excitation scenario stays inside its stated limits."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from plant_emulator import identify as ident
from plant_emulator.machine import default_machine_truth, evaluate, factors
from plant_emulator.params import load_plant_params
from plant_emulator.scenario import load_scenario

DT = 1e-3  # 1 kHz: Simpson's error on these smooth signals stays far below 1e-6
DURATION = 20.0
SMOOTH = 0.05  # the synthetic data's smooth-sign width [rad/s] (resolved by the samples)


def _truth_scales(k: tuple[float, ...]) -> dict[str, float]:
    return dict(zip((*ident.INERTIA_GROUPS, "k_Icb"), k, strict=True))


def synthetic(k: dict[str, float], b_c: float, F_c: float, T_0: float, beta: float,
              c_im: float, c_em: float, moving_links: bool = True, m_L: float | None = None
              ) -> tuple[ident.Signals, ident.Nominal]:
    """Signals generated from the model's own equations (eq. 1 solved for P_L, eq. 3 for the
    flows), on analytic omega(t), q(t) and p1 + p2; ``m_L`` the payload (default the
    nominal's), recorded in the signals."""
    p = load_plant_params()
    nominal = dataclasses.replace(ident.Nominal.from_plant(default_machine_truth(), p),
                                  omega_smooth=SMOOTH)
    true_m = ident.scaled_machine(nominal.machine, k)
    D_mp, D_m, V0 = nominal.D_mp, nominal.D_m, nominal.V0
    m_L = nominal.m_L if m_L is None else m_L

    def omega(t: np.ndarray) -> np.ndarray:
        return 0.4 * np.sin(0.7 * t) + 0.15 * np.sin(2.3 * t + 0.4)

    def links(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not moving_links:
            q = np.tile(np.radians([45.0, 90.0, 45.0]), (t.size, 1))
            return q, np.zeros_like(q)
        fr = np.array([0.21, 0.33, 0.47])
        a = np.radians([15.0, 30.0, 45.0])
        q0 = np.radians([45.0, 90.0, 45.0])
        q = q0 + a * np.sin(fr * t[:, None])
        return q, a * fr * np.cos(fr * t[:, None])

    def inertia(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, qd = links(t)
        f, fd = factors(q, qd)
        ic, icd = evaluate(true_m.I_c, f, fd)
        icb, icbd = evaluate(true_m.I_cb, f, fd)
        assert icd is not None and icbd is not None
        return ic + m_L * icb, icd + m_L * icbd

    def load_pressure(t: np.ndarray) -> np.ndarray:
        h = 1e-6
        w = omega(t)
        w_dot = (omega(t + h) - omega(t - h)) / (2 * h)
        I, I_dot = inertia(t)  # noqa: E741 - paper name
        return (I * w_dot + I_dot * w + b_c * w + F_c * np.tanh(w / SMOOTH) + T_0) / D_mp

    def p_sum(t: np.ndarray) -> np.ndarray:
        return 80.0 + 20.0 * np.sin(0.9 * t)

    t = np.arange(0.0, DURATION + DT / 2, DT)
    h = 1e-5
    PL = load_pressure(t)
    PL_dot = (load_pressure(t + h) - load_pressure(t - h)) / (2 * h)
    S = p_sum(t)
    S_dot = 20.0 * 0.9 * np.cos(0.9 * t)
    w = omega(t)
    c_t = c_im + 0.5 * c_em
    QL = PL_dot * V0 / (2 * beta) + D_m * w + c_t * PL  # Q_L = (Q1 + Q2)/2
    Qd = S_dot * V0 / beta + c_em * (S - 2 * nominal.p_ref)  # Q1 - Q2
    q, _ = links(t)
    sig = ident.Signals(t, w, 0.5 * (S + PL), 0.5 * (S - PL), q, QL + 0.5 * Qd, QL - 0.5 * Qd,
                        m_L=m_L)
    return sig, nominal


scale = st.floats(0.7, 1.3)


@settings(max_examples=5, deadline=None,
          phases=(Phase.explicit, Phase.reuse, Phase.generate))  # no shrinking: each case ~1 s
@given(k=st.tuples(scale, scale, scale, scale, scale), b=scale, F=scale, T_0=st.floats(-5, 5),
       beta=st.floats(0.7, 1.3), c_im=st.floats(0.5, 2.0), c_em=st.floats(0.5, 2.0))
def test_noise_free_data_give_the_parameters_back(k, b, F, T_0, beta, c_im, c_em) -> None:
    p = load_plant_params()
    truth = {**_truth_scales(k), "b_c": b * p.b_c, "F_c": F * p.F_c, "T_0": T_0,
             "beta_e": beta * p.beta_e, "C_im": c_im * p.C_im, "C_em": c_em * p.C_em1}
    sig, nominal = synthetic(_truth_scales(k), truth["b_c"], truth["F_c"], T_0,
                             truth["beta_e"], truth["C_im"], truth["C_em"])
    res = ident.fit(sig, nominal, window=100, rcond=ident.RCOND_NOISE_FREE)
    for name, value in truth.items():
        e = res.estimates[name]
        assert e.identifiable, name
        assert e.value == pytest.approx(value, rel=1e-6, abs=1e-6), name
    assert res.quality["eq1"].r2 > 1 - 1e-9
    assert res.quality["eq3"].r2_holdout > 1 - 1e-9


def test_links_held_still_leave_the_inertia_groups_not_identifiable_at_nominal() -> None:
    """With one pose the inertia groups are one number: the groups are reported as not
    identifiable, the data's direction is fitted (I at that pose right), friction still is."""
    k = _truth_scales((1.2, 1.2, 1.2, 1.2, 0.8))
    p = load_plant_params()
    sig, nominal = synthetic(k, 1.3 * p.b_c, 0.7 * p.F_c, 0.0, p.beta_e, p.C_im, p.C_em1,
                             moving_links=False)
    res = ident.fit(sig, nominal, window=100)
    assert res.quality["eq1"].rank < len(ident.LINEAR_NAMES)
    assert not any(res.estimates[n].identifiable for n in (*ident.INERTIA_GROUPS, "k_Icb"))
    assert all(math.isinf(res.estimates[n].std_error) for n in ident.INERTIA_GROUPS)
    assert res.estimates["b_c"].identifiable and res.estimates["F_c"].identifiable
    assert res.value("b_c") == pytest.approx(1.3 * p.b_c, rel=1e-6)
    cols = ident.inertia_columns(nominal.machine, sig.q[:1], nominal.m_L)[0]
    fitted = sum(res.value(n) * c for n, c in zip((*ident.INERTIA_GROUPS, "k_Icb"), cols,
                                                  strict=True))
    true = sum(k[n] * c for n, c in zip((*ident.INERTIA_GROUPS, "k_Icb"), cols, strict=True))
    assert fitted == pytest.approx(true, rel=1e-6)


def test_two_payloads_separate_the_payload_term_one_payload_cannot() -> None:
    """At one pose, one payload leaves I_c and I_cb as one number (k_Icb not identifiable
    alone); two logs at different payloads, fitted together, give k_Icb back exactly (the
    empty machine's groups still one number at one pose) and the friction as before."""
    k = _truth_scales((1.2, 1.2, 1.2, 1.2, 0.8))
    p = load_plant_params()
    args = (k, 1.3 * p.b_c, 0.7 * p.F_c, 0.0, p.beta_e, p.C_im, p.C_em1)
    loaded, nominal = synthetic(*args, moving_links=False, m_L=3.0)
    empty, _ = synthetic(*args, moving_links=False, m_L=0.5)
    one = ident.fit(loaded, nominal, window=100)
    assert not one.estimates["k_Icb"].identifiable
    both = ident.fit([loaded, empty], nominal, window=100)
    e = both.estimates["k_Icb"]
    assert e.identifiable and math.isfinite(e.std_error)
    assert e.value == pytest.approx(0.8, rel=1e-6)
    assert not any(both.estimates[n].identifiable for n in ident.INERTIA_GROUPS)
    assert both.value("b_c") == pytest.approx(1.3 * p.b_c, rel=1e-6)
    assert both.quality["eq1"].windows > one.quality["eq1"].windows  # both logs fitted
    mid = both.residuals["eq1"][0]
    assert np.all(np.diff(mid) > 0)  # the second log's windows after the first's


def test_the_held_out_tail_is_not_fitted_and_is_predicted() -> None:
    """``holdout_tail_s``: the last seconds change nothing in the fit (a wrong tail does not
    move the estimates) and :func:`predict` integrates the identified model there: on
    noise-free data it follows the measured omega and P_L; a wrong model drifts away."""
    p = load_plant_params()
    k = _truth_scales((1.1, 0.9, 1.0, 1.2, 0.8))
    sig, nominal = synthetic(k, p.b_c, p.F_c, 0.0, p.beta_e, p.C_im, p.C_em1)
    tail = 4.0
    res = ident.fit(sig, nominal, window=100, rcond=ident.RCOND_NOISE_FREE, holdout_tail_s=tail)
    spoilt = sig.p1.copy()
    spoilt[sig.t > sig.t[-1] - tail + 0.2] += 50.0  # a tail no model explains
    res_spoilt = ident.fit(dataclasses.replace(sig, p1=spoilt), nominal, window=100,
                           rcond=ident.RCOND_NOISE_FREE, holdout_tail_s=tail)
    for name in ("k_Icb", "b_c", "F_c", "beta_e", "C_im"):
        assert res_spoilt.value(name) == pytest.approx(res.value(name), rel=1e-9), name
    pr = ident.predict(res, nominal, sig, tail)
    assert pr.t[0] >= sig.t[-1] - tail - DT and pr.t[-1] == sig.t[-1]
    assert pr.rms_omega < 1e-3 * np.ptp(pr.omega)
    assert pr.rms_P_L < 1e-3 * np.ptp(pr.P_L)
    wrong = dataclasses.replace(res, estimates={**res.estimates, "b_c": dataclasses.replace(
        res.estimates["b_c"], value=3 * p.b_c), "beta_e": dataclasses.replace(
        res.estimates["beta_e"], value=0.5 * p.beta_e)})
    bad = ident.predict(wrong, nominal, sig, tail)
    assert bad.rms_omega > 10 * pr.rms_omega and bad.rms_P_L > 10 * pr.rms_P_L


def test_averaged_endpoints_remove_the_inertias_errors_in_variables_bias() -> None:
    """Noise on the measured omega enters eq. (1)'s regressor [I w]_a^b at the window's two
    endpoints: with plain endpoints the inertia comes out several % low (attenuation); the
    endpoints averaged over END_SAMPLES (the default) bring it within 1 %."""
    k = _truth_scales((1.2, 1.2, 1.2, 1.2, 0.8))
    p = load_plant_params()
    sig, nominal = synthetic(k, p.b_c, p.F_c, 0.0, p.beta_e, p.C_im, p.C_em1)
    rng = np.random.default_rng(2)
    noisy = dataclasses.replace(sig, omega=sig.omega + rng.normal(0.0, 5e-3, sig.t.size))
    cols = ident.inertia_columns(nominal.machine, sig.q, nominal.m_L)
    names = (*ident.INERTIA_GROUPS, "k_Icb")
    truth = cols @ np.array([k[n] for n in names])

    def inertia_error(end: int) -> float:
        r = ident.fit(noisy, nominal, window=100, end=end)
        return float(np.mean(cols @ np.array([r.value(n) for n in names]) / truth) - 1.0)

    assert inertia_error(1) < -0.02
    assert abs(inertia_error(ident.END_SAMPLES)) < 0.01


def test_too_short_and_non_uniform_data_are_refused_in_one_line() -> None:
    p = load_plant_params()
    sig, nominal = synthetic(_truth_scales((1.0,) * 5), p.b_c, p.F_c, 0.0, p.beta_e, p.C_im,
                             p.C_em1)
    short = dataclasses.replace(sig, **{f.name: getattr(sig, f.name)[:50]
                                        for f in dataclasses.fields(sig) if f.name != "m_L"})
    with pytest.raises(ident.IdentifyError, match="too short"):
        ident.fit(short, nominal)
    t = sig.t.copy()
    t[10] += 0.3 * DT
    with pytest.raises(ident.IdentifyError, match="uniform"):
        ident.fit(dataclasses.replace(sig, t=t), nominal)


def test_spool_follows_its_50_hz_lag() -> None:
    p = load_plant_params()
    t = np.arange(0.0, 0.2, 0.005)
    x = ident.spool_positions(t, t, np.full(t.size, 0.5), p)
    assert x[0] == 0.0 and x[-1] == pytest.approx(0.5, rel=1e-3)
    wn, z = p.spool_wn, p.spool_zeta
    wd = wn * math.sqrt(1 - z * z)
    tt = t[4]  # the 2nd-order step response, exactly
    exact = 0.5 * (1 - math.exp(-z * wn * tt) * (math.cos(wd * tt)
                                                 + z / math.sqrt(1 - z * z) * math.sin(wd * tt)))
    assert x[4] == pytest.approx(exact, rel=1e-6)


def test_excitation_scenario_stays_inside_the_stated_limits() -> None:
    """docs/identification.md's limits: |omega_input| <= 0.4 rad/s, q within 1 deg of q1
    30..60, q2 60..120, q3 0..90 deg; and it reverses the swing at three different poses."""
    sc = load_scenario("identify-excitation")
    t = np.arange(0.0, sc.duration_s, 0.01)
    w_in = np.array([sc.omega_input(x) for x in t])
    assert np.max(np.abs(w_in)) <= 0.4
    q = np.degrees(sc.links.sample(t)[0])
    lo, hi = np.array([30.0, 60.0, 0.0]), np.array([60.0, 120.0, 90.0])
    assert np.all(q >= lo - 1.0) and np.all(q <= hi + 1.0)
    reversals = t[1:][np.diff(np.sign(w_in)) < 0]
    poses = {tuple(np.round(np.degrees(sc.links.sample(np.array([x]))[0][0]))) for x in
             reversals}
    assert len(poses) >= 3


def test_the_valve_delay_is_found_where_the_pressure_equation_fits_best() -> None:
    """Flows that fit eq. (3) only when shifted by the true delay: the search finds it."""
    p = load_plant_params()
    sig, nominal = synthetic(_truth_scales((1.0,) * 5), p.b_c, p.F_c, 0.0, p.beta_e, p.C_im,
                             p.C_em1)
    true_delay = 0.0032

    def signals_for(d: float) -> ident.Signals:
        shift = d - true_delay  # flows seen `shift` late unless d is the true delay
        return dataclasses.replace(sig, Q1=np.interp(sig.t - shift, sig.t, sig.Q1),
                                   Q2=np.interp(sig.t - shift, sig.t, sig.Q2))

    res, delay = ident.fit_with_delay(signals_for, nominal, np.linspace(-0.005, 0.01, 7),
                                      window=100)
    assert delay == pytest.approx(true_delay, abs=2.5e-4)
    assert res.value("beta_e") == pytest.approx(p.beta_e, rel=0.01)


def test_friction_and_leakage_scales_set_the_emulated_machines_losses(tmp_path) -> None:
    """A scenario's ``friction_scale`` and ``leakage_scale`` (a machine to identify) scale
    params.toml's b_c, F_c and C_im, C_em1, C_em2 in the plant; out of range is one line."""
    from plant_emulator.plant import Plant
    from plant_emulator.scenario import ScenarioError

    src = (Path(load_scenario("identify-excitation").source)).read_text()
    f = tmp_path / "s.toml"
    f.write_text(src.replace("m_L_1000kg = 3.0",
                             "m_L_1000kg = 3.0\nfriction_scale = 1.3\nleakage_scale = 2.0"))
    p, t = load_plant_params(), Plant.scenario_params(load_scenario(f))
    assert (t.b_c, t.F_c) == pytest.approx((1.3 * p.b_c, 1.3 * p.F_c))
    assert (t.C_im, t.C_em1, t.C_em2) == pytest.approx((2 * p.C_im, 2 * p.C_em1, 2 * p.C_em2))
    assert Plant.scenario_params(load_scenario("identify-excitation")).b_c == p.b_c
    f.write_text(src.replace("m_L_1000kg = 3.0", "m_L_1000kg = 3.0\nfriction_scale = 0"))
    with pytest.raises(ScenarioError, match="friction_scale"):
        load_scenario(f)
