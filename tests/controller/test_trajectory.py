"""Trajectory generator, eq. (7), and its initialisation, eq. (27)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arc import ARCController
from controller.model import swing_inertia
from controller.params import load_controller_params
from controller.trajectory import TrajectoryGenerator, initial_acceleration
from controller.types import Measurement

P = load_controller_params("arc-paper")
TOL_A = 1e-12
TOL_J = 1e-9
Q0 = (math.radians(30.0), math.radians(120.0), math.radians(90.0))

segments = st.lists(
    st.tuples(st.floats(-0.6, 0.6, allow_nan=False), st.integers(1, 300)),
    min_size=1,
    max_size=8,
)


def _braking_distance(a: float) -> float:
    """Distance w_d travels while a jerk-limited sampled generator brakes from w_d' = a >= 0."""
    h = P.dt_s / P.trajectory_substeps
    d = 0.0
    while a > 0.0:
        j = max(-P.J, -a / h)
        d += a * h + 0.5 * j * h * h
        a += j * h
    return d


def _run(gen: TrajectoryGenerator, cmds: list[tuple[float, int]]) -> None:
    """Run command segments, checking limits and the no-overshoot bound every period."""
    A, J, dt = P.A, P.J, P.dt_s
    w_prev, a_prev, _ = gen.output
    for target, n in cmds:
        w0, a0, _ = gen.output
        # the only excursion past the target a jerk-limited generator cannot avoid is the one
        # already committed at the segment start (its braking distance); from rest it is zero
        if target >= w0:
            bound_hi = max(target, w0 + _braking_distance(max(a0, 0.0)))
            bound_lo = -math.inf
        else:
            bound_hi = math.inf
            bound_lo = min(target, w0 - _braking_distance(max(-a0, 0.0)))
        for _ in range(n):
            w, a, j = gen.step(target)
            assert abs(a) <= A + TOL_A
            assert abs(j) <= J + TOL_J
            assert abs(a - a_prev) <= J * dt + TOL_J  # mean jerk over the period
            assert bound_lo - 1e-12 <= w <= bound_hi + 1e-12
            w_prev, a_prev = w, a
    assert math.isfinite(w_prev)


@settings(max_examples=60, deadline=None)
@given(segments)
def test_limits_and_no_overshoot_random_commands(cmds: list[tuple[float, int]]) -> None:
    gen = TrajectoryGenerator(P)
    gen.reset(0.0, 0.0)
    _run(gen, cmds)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.3, 0.3), segments)
def test_limits_hold_from_any_initial_state(w0: float, a0: float, cmds) -> None:
    gen = TrajectoryGenerator(P)
    gen.reset(w0, a0)  # a0 beyond A gets clipped
    assert abs(gen.output[1]) <= P.A
    _run(gen, cmds)


def test_reaches_input_and_uses_both_limits() -> None:
    gen = TrajectoryGenerator(P)
    gen.reset(0.0, 0.0)
    ws, accs, jerks = [], [], []
    for _ in range(int(5.0 / P.dt_s)):
        w, a, j = gen.step(0.5)
        ws.append(w)
        accs.append(a)
        jerks.append(j)
    assert abs(ws[-1] - 0.5) < 1e-6
    assert abs(accs[-1]) < 1e-6
    assert max(ws) <= 0.5
    # a 0.5 rad/s step is far beyond what eq. (7) alone would do under the limits:
    assert max(accs) > P.A - 1e-9  # acceleration limit active (and never exceeded)
    assert max(jerks) > P.J - 1e-9  # jerk limit active on the rise
    # and back to zero without undershoot
    jerks = []
    for _ in range(int(5.0 / P.dt_s)):
        w, a, j = gen.step(0.0)
        jerks.append(j)
        assert w >= 0.0
    assert min(jerks) < -P.J + 1e-9
    assert abs(w) < 1e-6


def test_small_step_follows_linear_filter() -> None:
    """Far inside the limits the generator is exactly the critically damped eq. (7)."""
    gen = TrajectoryGenerator(P)
    gen.reset(0.0, 0.0)
    r = 1e-4  # small enough that neither limit binds (w_t^2 r << J)
    wt = P.omega_t
    for k in range(1, 41):
        w, _, _ = gen.step(r)
        t = k * P.dt_s
        exact = r * (1.0 - math.exp(-wt * t) * (1.0 + wt * t))  # zeta_t = 1 step response
        assert abs(w - exact) < 1e-2 * r  # piecewise-constant jerk: O(h) error


def test_nonfinite_command_holds() -> None:
    gen = TrajectoryGenerator(P)
    gen.reset(0.2, 0.0)
    w, a, j = gen.step(math.nan)
    assert all(math.isfinite(x) for x in (w, a, j))


def test_initialisation_eq27() -> None:
    ctrl = ARCController(P)
    p1, p2, omega = 61.0, 30.0, 0.1
    m = Measurement(0.0, omega, p1, p2, 255.0, Q0, 0.5)
    ctrl.reset(m)
    w_d, a_d, j_d = ctrl.traj.output
    I_c, _ = swing_inertia(Q0)
    b1, b2 = P.beta_hat_0[0], P.beta_hat_0[1]
    assert b1 == 0.0
    expected = (P.D_mp * (p1 - p2) + b2) / I_c  # Ih = I_c at b1^ = 0, Ih' = 0 (SVF at rest)
    assert abs(expected) < P.A  # the test state must not be clipped
    assert w_d == omega
    assert math.isclose(a_d, expected, rel_tol=1e-12)
    assert j_d == 0.0
    # large pressure: clipped to the acceleration limit
    ctrl.reset(Measurement(0.0, omega, 200.0, 1.0, 255.0, Q0, 0.5))
    assert ctrl.traj.output[1] == P.A
    ctrl.reset(Measurement(0.0, omega, 1.0, 200.0, 255.0, Q0, 0.5))
    assert ctrl.traj.output[1] == -P.A


def test_initial_acceleration_formula() -> None:
    a = initial_acceleration(D_mp=0.8, P_L=10.0, Ih=200.0, Ih_dot=5.0, omega=0.2,
                             T_loss_hat=1.0, b2_hat=3.0)
    assert math.isclose(a, (0.8 * 10.0 - 5.0 * 0.2 - 1.0 + 3.0) / 200.0)
    assert math.isfinite(initial_acceleration(0.8, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0))
