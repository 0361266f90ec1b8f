"""Physics invariants of the plant (eq. 1, eq. 3, valve), RK4 convergence, robustness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import model
from plant_emulator.links import ConstantLinks
from plant_emulator.params import PlantState, load_plant_params
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.valve import currents_for_opening
from tests.plant_emulator.reference import link_terms_along, reference_derivative

DEG = math.pi / 180
PAPER_LINKS = load_scenario("paper-flat").links
POSE = (30 * DEG, 120 * DEG, 90 * DEG)


def make(initial=None, links=PAPER_LINKS, dt=0.0005, locked=False, **over) -> Plant:
    if initial is not None:
        over["initial"] = initial
    return Plant(load_plant_params(overrides=over), links, dt, locked_rotor=locked)


def hold_opening(plant: Plant, u: float, duration: float, period: float = 0.005) -> None:
    """Command the opening u, refreshed every control period, for ``duration`` seconds."""
    i_a, i_b = currents_for_opening(u, plant.params)
    for _ in range(round(duration / period)):
        plant.set_valve_currents(i_a, i_b)
        plant.advance(period)


def test_at_rest_on_flat_ground_nothing_moves():
    plant = make()  # links move (I' != 0), valve closed, p1 = p2 = 30 bar
    plant.advance(1.0)
    s = plant.state
    assert s.omega == 0.0 and s.theta == 0.0
    assert s.x_v == 0.0 and s.v_v == 0.0
    assert s.p1 == s.p2  # symmetric external leakage: P_L stays exactly 0
    # at tank pressure the chambers are in equilibrium, too
    plant = make(initial={"p1": 1.0, "p2": 1.0})
    plant.advance(0.5)
    assert plant.state == PlantState(0.0, 0.0, 1.0, 1.0, 0.0, 0.0)


@pytest.mark.parametrize("theta0", [math.pi / 2, -math.pi / 2, 2.5])
def test_on_a_slope_the_machine_drifts_downhill(theta0):
    alpha = 7 * DEG
    plant = make(initial={"theta": theta0}, alpha=alpha)
    tr = plant.truth()
    T_g = model.gravity_torque(tr.q, theta0, alpha, 3.0)
    assert tr.T_g == pytest.approx(T_g)
    assert abs(T_g) > 20.0  # kN*m: a real drift torque
    # at rest with P_L = 0 the only torque is gravity: omega' = T_g / I, eq. (1)
    assert plant.derivative().omega == pytest.approx(T_g / tr.I, rel=1e-12)
    plant.advance(0.3)
    s = plant.state
    assert math.copysign(1.0, s.omega) == math.copysign(1.0, T_g)
    assert (s.theta - theta0) * T_g > 0  # moved the way gravity pulls
    assert (s.p1 - s.p2) * T_g < 0  # the trapped oil resists the motion
    # and on level ground the same pose does not move
    flat = make(initial={"theta": theta0})
    flat.advance(0.3)
    assert flat.state.omega == 0.0


def test_blocked_motor_pressure_rises_at_beta_over_V0_times_Q():
    u = 0.5
    plant = make(initial={"x_v": u}, locked=True, C_im=0.0, C_em1=0.0, C_em2=0.0)
    p = plant.params
    hold_opening(plant, 0.0, 0.0)
    plant.set_valve_currents(*currents_for_opening(u, p))
    tr = plant.truth()
    d = plant.derivative()
    c = p.beta_e / p.V0
    assert c == pytest.approx(27.63, abs=0.01)
    assert d.p1 == pytest.approx(c * tr.Q1, rel=1e-12)  # eq. (3), no 1/60
    assert d.p2 == pytest.approx(-c * tr.Q2, rel=1e-12)
    assert pytest.approx(p.Kq * u * math.sqrt(p.Ps - 30.0)) == tr.Q1
    hold_opening(plant, u, 0.006)
    # dp1/dt = c Kq u sqrt(Ps - p1)  =>  sqrt(Ps - p1(t)) = sqrt(Ps - p1(0)) - c Kq u t / 2
    k, t = c * p.Kq * u, plant.t
    assert plant.state.p1 == pytest.approx(p.Ps - (math.sqrt(p.Ps - 30.0) - k * t / 2) ** 2,
                                           abs=1e-6)
    # (p2 is near the sqrt's singularity at tank pressure: RK4 error 4e-6 bar, 4th order)
    assert plant.state.p2 == pytest.approx(p.p_ref + (math.sqrt(30.0 - p.p_ref) - k * t / 2) ** 2,
                                           abs=1e-5)
    assert plant.state.omega == 0.0


def test_relief_caps_braking_pressure():
    w0 = 0.5
    init = {"omega": w0, "p1": 100.0, "p2": 100.0}
    plant = make(initial=init, links=ConstantLinks(POSE))
    p = plant.params
    max_p2 = 0.0
    for _ in range(600):  # 0.3 s, valve closed: the motor pumps chamber 1 into chamber 2
        plant.step()
        max_p2 = max(max_p2, plant.state.p2)
    # relief flow can never exceed the motor's flow D_m * w0
    assert p.p_relief + 1.0 < max_p2 <= p.p_relief + p.D_m * w0 / p.G_relief
    assert plant.relief_open_time_s > 0.0
    assert plant.state.omega < 0.5 * w0  # and the machine is being braked
    no_relief = make(initial=init, links=ConstantLinks(POSE), G_relief=0.0)
    peak = 0.0
    for _ in range(600):
        no_relief.step()
        peak = max(peak, no_relief.state.p2)
    assert peak > 400.0  # so it is the relief valve that caps the pressure above
    assert no_relief.relief_open_time_s > 0.0


def test_leakage_drains_a_pressurised_chamber_at_the_rate_of_eq3():
    p1_0, p2_0 = 200.0, 30.0
    plant = make(initial={"p1": p1_0, "p2": p2_0}, locked=True)
    p = plant.params
    c = p.beta_e / p.V0
    d = plant.derivative()
    assert d.p1 == pytest.approx(c * (-p.C_im * (p1_0 - p2_0) - p.C_em1 * (p1_0 - p.p_ref)))
    assert d.p2 == pytest.approx(c * (p.C_im * (p1_0 - p2_0) - p.C_em2 * (p2_0 - p.p_ref)))
    # the linear ODE of eq. (3) with the valve closed, solved exactly (symmetric A)
    A = c * np.array([[-(p.C_im + p.C_em1), p.C_im], [p.C_im, -(p.C_im + p.C_em2)]])
    lam, V = np.linalg.eigh(A)
    t = 0.25
    plant.advance(t)
    expected = p.p_ref + V @ np.diag(np.exp(lam * t)) @ V.T @ (np.array([p1_0, p2_0]) - p.p_ref)
    assert plant.state.p1 == pytest.approx(expected[0], rel=1e-9)
    assert plant.state.p2 == pytest.approx(expected[1], rel=1e-9)
    assert plant.state.p1 < 0.6 * p1_0  # it really drained


def _blend(t: float, t0: float, t1: float, a: float, b: float) -> float:
    if t <= t0:
        return a
    if t >= t1:
        return b
    return a + (b - a) * 0.5 * (1.0 - math.cos(math.pi * (t - t0) / (t1 - t0)))


def open_loop_opening(t: float) -> float:
    """Like a closed-loop run of the paper scenario: open smoothly, brake, then neutral."""
    if t < 4.5:
        return _blend(t, 0.0, 1.0, 0.0, 0.35)
    if t < 7.0:
        return _blend(t, 4.5, 5.5, 0.35, -0.06)
    return _blend(t, 7.0, 7.5, -0.06, 0.0)


def run_open_loop(scenario: str, dt: float) -> np.ndarray:
    plant = Plant.from_scenario(load_scenario(scenario), dt=dt)
    out = np.empty(2000)
    for k in range(2000):  # 200 Hz commands, 10 s
        plant.set_valve_currents(*currents_for_opening(open_loop_opening(k * 0.005),
                                                       plant.params))
        plant.advance(0.005)
        out[k] = plant.state.omega
    return out


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_rk4_step_halving_changes_omega_by_less_than_1e6(scenario):
    w_half = run_open_loop(scenario, 0.0005)
    w_quarter = run_open_loop(scenario, 0.00025)
    assert np.max(np.abs(w_half)) > 0.4  # the run really swings
    assert np.max(np.abs(w_half - w_quarter)) < 1e-6


@settings(max_examples=25, deadline=None)
@given(
    openings=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=4),
    p1=st.floats(0.0, 250.0), p2=st.floats(0.0, 250.0), w=st.floats(-0.6, 0.6),  # to relief
    slope=st.sampled_from([0.0, 7.0, -12.0]),
)
def test_no_nan_for_any_valve_command(openings, p1, p2, w, slope):
    plant = make(initial={"p1": p1, "p2": p2, "omega": w}, alpha=slope * DEG)
    for u in openings:
        hold_opening(plant, u, 0.04)
        s = plant.state
        vals = (s.theta, s.omega, s.p1, s.p2, s.x_v, s.v_v)
        assert all(math.isfinite(v) for v in vals), vals
        assert -30.0 < s.p1 < 300.0 and -30.0 < s.p2 < 300.0
        assert -1.0 <= s.x_v <= 1.0
        tr = plant.truth()
        assert all(math.isfinite(v) for v in (tr.Q1, tr.Q2, tr.T_g, tr.I))


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1.2, 1.2), v=st.floats(-50, 50), p1=st.floats(-5.0, 270.0),
    p2=st.floats(-5.0, 270.0), w=st.floats(-0.7, 0.7), theta=st.floats(-4.0, 4.0),
    x_cmd=st.sampled_from([-1.0, -0.3, 0.0, 0.2, 1.0]), slope=st.sampled_from([0.0, 7.0]),
)
def test_fast_derivative_equals_reference_functions(x, v, p1, p2, w, theta, x_cmd, slope):
    plant = make(alpha=slope * DEG)
    plant.set_valve_currents(*currents_for_opening(x_cmd, plant.params))
    s = PlantState(theta, w, p1, p2, x, v)
    tr = plant.truth()
    fast = plant.derivative(s)
    ref = reference_derivative(plant.params, tr.I, tr.I_dot, tr.q, tr.x_cmd, s)
    for a, b in zip((fast.theta, fast.omega, fast.p1, fast.p2, fast.x_v, fast.v_v),
                    (ref.theta, ref.omega, ref.p1, ref.p2, ref.x_v, ref.v_v), strict=True):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9)


def test_inertia_and_truth_fields_follow_the_link_motion():
    plant = Plant.from_scenario(load_scenario("paper-slope"))
    hold_opening(plant, 0.3, 1.0)
    tr = plant.truth()
    assert tr.t == pytest.approx(1.0) and plant.steps == 2000
    q = PAPER_LINKS.q(1.0)
    terms = model.inertia_terms(q, PAPER_LINKS.q_dot(1.0), PAPER_LINKS.q_ddot(1.0))
    assert tr.q == pytest.approx(q)
    assert pytest.approx(terms.I_c + 3.0 * terms.I_cb) == tr.I
    assert tr.I_dot == pytest.approx(terms.I_c_dot + 3.0 * terms.I_cb_dot)
    assert pytest.approx(0.5 * (tr.Q1 + tr.Q2)) == tr.Q_L
    assert pytest.approx(tr.p1 - tr.p2) == tr.P_L
    assert tr.alpha == pytest.approx(7 * DEG) and tr.m_L == 3.0 and tr.beta_e == 2625.0
    assert tr.T_g == pytest.approx(model.gravity_torque(q, tr.theta, 7 * DEG, 3.0))
    assert tr.x_cmd == pytest.approx(0.3) and not tr.spool_saturated and not tr.relief_open
    assert tr.omega > 0.1  # positive opening drives omega > 0 (the valve convention)


def test_from_scenario_applies_payload_slope_beta_and_initial_state():
    from dataclasses import replace

    sc = replace(load_scenario("paper-flat"), m_L=1.5, beta_e=5000.0, slope_rad=0.1,
                 initial={"p1": 77.0})
    plant = Plant.from_scenario(sc)
    assert plant.params.m_L == 1.5 and plant.params.beta_e == 5000.0
    assert plant.params.alpha == 0.1 and plant.state.p1 == 77.0 and plant.state.p2 == 30.0


def test_grid_terms_equal_controller_model_along_the_paper_motion():
    t = np.linspace(0.0, 10.0, 401)
    q, qd, _ = PAPER_LINKS.sample(t)
    I, I_dot, AB = link_terms_along(q, qd, 3.0, True)  # noqa: E741
    I_c, I_cb, I_c_dot, I_cb_dot = model.inertia_along(q, qd)
    A, B = model.gravity_moments(q)
    np.testing.assert_allclose(I, I_c + 3.0 * I_cb, rtol=1e-12)
    np.testing.assert_allclose(I_dot, I_c_dot + 3.0 * I_cb_dot, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(AB, np.asarray(A) + 3.0 * np.asarray(B), rtol=1e-12)
    assert np.ptp(I) > 50.0 and np.max(np.abs(I_dot)) > 10.0  # the inertia really varies


@pytest.mark.parametrize("compiled", [True, False])
def test_prepare_computes_the_next_chunk_ahead_and_changes_no_number(compiled: bool,
                                                                     monkeypatch) -> None:
    """Plant.prepare (called by the real-time loop in its idle time) loads the link-motion
    grid the next steps need before they need it: the steps that cross a chunk boundary then
    compute nothing, and every state is the same, bit for bit, as without it."""
    from plant_emulator.plant import CHUNK_STEPS

    def run(prepare: bool) -> tuple[list[tuple[float, ...]], list[str]]:
        p = make()
        if not compiled:
            p._jit = None  # the plain-Python path
        computed: list[str] = []
        real = p._compute_chunk

        def counting(c: int):  # which call computed chunk c: prepare, or a step
            import inspect

            computed.append(f"{inspect.stack()[1].function}:{c}")
            return real(c)

        monkeypatch.setattr(p, "_compute_chunk", counting)
        states = []
        i_a, i_b = currents_for_opening(0.4, p.params)
        for _ in range(round(1.2 * CHUNK_STEPS / 10)):  # 10 steps a period, two boundaries
            p.set_valve_currents(i_a, i_b)
            for _ in range(10):
                p.step()
            states.append((*p._x, p.truth().I))
            if prepare:
                p.prepare(10)
        return states, computed

    plain, computed_plain = run(prepare=False)
    ahead, computed_ahead = run(prepare=True)
    assert ahead == plain  # the same numbers, to the last bit
    assert computed_plain == ["_load_chunk:0", "_load_chunk:1"]
    assert computed_ahead == ["_load_chunk:0", "prepare:1"]  # the boundary step computed none


def test_a_chunk_prepared_before_set_params_is_not_used() -> None:
    """The grid holds the payload and the slope: a change of parameters after prepare()
    discards what was computed ahead."""
    from dataclasses import replace

    from plant_emulator.plant import CHUNK_STEPS

    a, b = make(), make()
    for p in (a, b):
        p.advance_steps(CHUNK_STEPS - 5)
    a.prepare(10)
    for p in (a, b):
        p.set_params(replace(p.params, m_L=p.params.m_L + 1.0))
        p.advance_steps(10)
    assert a._x == b._x and a.truth().I == b.truth().I
