"""controller.limits: the pressure limit never lets the command push a chamber towards the
relief once it is within the margin (checked on the flow balance of the nominal model), and
does nothing away from it."""

from __future__ import annotations

import dataclasses
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.limits import CommandLimiter, limit_constants, limit_values, spool_limits
from controller.model import ssqrt
from controller.params import load_controller_params
from controller.types import Command, Diagnostics, Measurement

P = load_controller_params()
DIAG = Diagnostics(*([0.0] * 13))


def q1(u: float, p1: float, Ps: float) -> float:
    s = ssqrt(Ps - p1, P.ssqrt_linear_bar) if u >= 0 else ssqrt(p1 - P.p_ref, P.ssqrt_linear_bar)
    return P.Kq * u * s


def q2(u: float, p2: float, Ps: float) -> float:
    s = ssqrt(p2 - P.p_ref, P.ssqrt_linear_bar) if u >= 0 else ssqrt(Ps - p2, P.ssqrt_linear_bar)
    return P.Kq * u * s


@settings(max_examples=400, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.5, 1.5), st.floats(1.0, 254.0),
       st.floats(1.0, 254.0), st.floats(200.0, 260.0))
def test_within_the_margin_no_command_raises_a_chamber(u: float, w: float, p1: float,
                                                       p2: float, Ps: float) -> None:
    lo, hi = spool_limits(w, p1, p2, Ps, P)
    assert -1.0 <= lo <= hi <= 1.0
    u_lim = min(max(u, lo), hi)
    threshold = P.p_relief - P.relief_margin
    q_motor = P.D_m * w
    if p1 >= threshold and not p2 >= threshold:
        assert q1(u_lim, p1, Ps) - q_motor <= 1e-9 * (1 + abs(q_motor)) or hi == 1.0
    if p2 >= threshold and not p1 >= threshold:
        assert q_motor - q2(u_lim, p2, Ps) <= 1e-9 * (1 + abs(q_motor)) or lo == -1.0
    if p1 < threshold and p2 < threshold:
        assert (lo, hi) == (-1.0, 1.0)


def test_the_limiter_leaves_normal_commands_alone_and_limits_near_relief() -> None:
    lim = CommandLimiter(P)
    cmd = Command(500.0, 0.0, DIAG)
    m = Measurement(0.0, 0.3, 150.0, 40.0, 255.0, (0.5, 2.0, 1.5), 0.3)
    assert [lim(cmd, m).i_a_mA for _ in range(2)] == [200.0, 400.0]  # ramps from neutral
    assert lim(cmd, m) is cmd and lim.active == 0
    near = Measurement(0.0, 0.3, 245.0, 40.0, 255.0, (0.5, 2.0, 1.5), 0.3)
    out = lim(cmd, near)
    assert out is not cmd and lim.active == 1 and out.i_b_mA == 0.0
    u = lim.valve.currents_to_spool(out.i_a_mA, out.i_b_mA)
    assert math.isclose(q1(u, 245.0, 255.0), P.D_m * 0.3, rel_tol=1e-9)  # the flow balance
    assert out.diag.u == u


currents = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(-100.0, 2000.0))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(currents, currents), min_size=1, max_size=40),
       st.lists(st.booleans(), min_size=40, max_size=40))
def test_command_limits_hold_for_any_controller_output(outputs: list, neutral: list) -> None:
    """Whatever the law asks (NaN, inf, negative, huge, both solenoids), what is sent: never
    both solenoids, each within [0, i_max], each step within di_max of the last command
    sent (0 after a neutral one)."""
    lim = CommandLimiter(P)
    m = Measurement(0.0, 0.2, 100.0, 50.0, 255.0, (0.5, 2.0, 1.5), 0.2)
    last = (0.0, 0.0)
    for (i_a, i_b), was_neutral in zip(outputs, neutral, strict=False):
        if was_neutral:
            lim.neutral()
            last = (0.0, 0.0)
            continue
        out = lim(Command(i_a, i_b, DIAG), m)
        a, b = out.i_a_mA, out.i_b_mA
        assert not (a > 0.0 and b > 0.0)
        assert 0.0 <= a <= P.i_max_mA and 0.0 <= b <= P.i_max_mA
        assert abs(a - last[0]) <= P.di_max_mA_per_tick + 1e-9
        assert abs(b - last[1]) <= P.di_max_mA_per_tick + 1e-9
        last = (a, b)


def test_a_reversal_ramps_the_old_solenoid_down_first() -> None:
    lim = CommandLimiter(P)
    m = Measurement(0.0, 0.0, 50.0, 50.0, 255.0, (0.5, 2.0, 1.5), 0.0)
    for _ in range(3):
        lim(Command(500.0, 0.0, DIAG), m)
    seq = [lim(Command(0.0, 500.0, DIAG), m) for _ in range(6)]
    assert [(c.i_a_mA, c.i_b_mA) for c in seq[:5]] == [
        (300.0, 0.0), (100.0, 0.0), (0.0, 200.0), (0.0, 400.0), (0.0, 500.0)]


DI = P.di_max_mA_per_tick
#: a current as an offset from the last one sent (the rate limit's edges) or as a value
edge_currents = st.one_of(
    st.tuples(st.just("last"), st.sampled_from([0.0, DI, -DI, DI + 0.5, -DI - 0.5, DI + 1e-9])),
    st.tuples(st.just("abs"), st.one_of(st.sampled_from([0.0, -0.0, P.i_max_mA,
                                                         P.i_max_mA + 0.5, 1e-9, math.nan]),
                                        st.floats(-10.0, P.i_max_mA + 10.0))))
pressures = st.one_of(st.sampled_from([P.p_relief - P.relief_margin, math.nan]),
                      st.floats(0.0, 300.0))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(edge_currents, edge_currents, pressures, pressures), min_size=1,
                max_size=20))
def test_the_limiter_sends_what_limit_values_computes(steps: list) -> None:
    """The limiter's quick decision for a command no limit changes against the full
    limits (:func:`limit_values`) on every command of a sequence, the limits' boundaries
    included (at i_max, exactly di_max from the last one, at the pressure threshold, NaN):
    the same currents, opening and counts, the command itself when nothing changed."""
    lim = CommandLimiter(P)
    k = limit_constants(P)
    last = (0.0, 0.0)
    active = current_limited = 0
    for (how_a, x_a), (how_b, x_b), p1, p2 in steps:
        i_a = last[0] + x_a if how_a == "last" else x_a
        i_b = last[1] + x_b if how_b == "last" else x_b
        m = Measurement(0.0, 0.2, p1, p2, 255.0, (0.5, 2.0, 1.5), 0.2)
        cmd = Command(i_a, i_b, dataclasses.replace(DIAG, u=0.25))
        a, b, u, p_lim, c_lim = limit_values(i_a, i_b, 0.25, 0.2, p1, p2, 255.0, *last, *k)
        active += p_lim
        current_limited += c_lim
        out = lim(cmd, m)
        assert (out.i_a_mA, out.i_b_mA, out.diag.u) == (a, b, u)
        assert (out is cmd) == (not (p_lim or c_lim))
        assert (lim.active, lim.current_limited) == (active, current_limited)
        last = (a, b)
