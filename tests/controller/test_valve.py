"""Valve inversion Q_Ld -> u -> solenoid currents (controller.valve)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.params import load_controller_params
from controller.valve import ValveInverter, ssqrt

P = load_controller_params("arc-paper")
INV = ValveInverter(P)


def _orifice_load_flow(x_v: float, p1: float, p2: float, Ps: float) -> float:
    """Independent docs/spec/arc.md orifice model: Q_L = (Q1 + Q2)/2 [L/min], written out here."""

    def sq(dp: float) -> float:
        d = P.ssqrt_linear_bar
        return math.copysign(math.sqrt(abs(dp)), dp) if abs(dp) >= d else dp / math.sqrt(d)

    if x_v >= 0:
        q1, q2 = P.Kq * x_v * sq(Ps - p1), P.Kq * x_v * sq(p2 - P.p_ref)
    else:
        q1, q2 = P.Kq * x_v * sq(p1 - P.p_ref), P.Kq * x_v * sq(Ps - p2)
    return 0.5 * (q1 + q2)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1500.0, 1500.0), st.floats(1.0, 250.0), st.floats(1.0, 250.0))
def test_round_trip_against_orifice(Q_Ld: float, p1: float, p2: float) -> None:
    u, u_raw = INV.flow_to_spool(Q_Ld, p1, p2, 255.0)
    assert -1.0 <= u <= 1.0
    s = (ssqrt(255.0 - p1, 0.5) + ssqrt(p2 - 1.0, 0.5)) if Q_Ld >= 0 else (
        ssqrt(p1 - 1.0, 0.5) + ssqrt(255.0 - p2, 0.5))
    if abs(u_raw) < 1.0 and s >= P.denominator_floor:
        assert math.isclose(_orifice_load_flow(u, p1, p2, 255.0), Q_Ld, rel_tol=1e-9,
                            abs_tol=1e-9)
    if abs(u_raw) >= 1.0:
        assert u == math.copysign(1.0, u_raw)
    assert u == 0.0 or math.copysign(1.0, u) == math.copysign(1.0, Q_Ld)


def test_floor_and_bad_pressures() -> None:
    # no pressure drop on the metering edges: denominator floored at 1 sqrt(bar)
    u, u_raw = INV.flow_to_spool(10.0, 255.0, 1.0, 255.0)
    assert math.isclose(u_raw, 2 * 10.0 / (P.Kq * P.denominator_floor))
    # pressures beyond supply never flip the sign
    u, _ = INV.flow_to_spool(10.0, 300.0, 0.0, 255.0)
    assert u > 0
    # non-finite Ps falls back to nominal
    assert INV.flow_to_spool(50.0, 100.0, 30.0, math.nan) == INV.flow_to_spool(
        50.0, 100.0, 30.0, P.Ps)


def test_ssqrt_continuous_and_odd() -> None:
    d = 0.5
    for x in (0.0, 0.1, 0.49999, 0.5, 0.50001, 3.0, 100.0):
        assert ssqrt(-x, d) == -ssqrt(x, d)
    assert math.isclose(ssqrt(0.5 - 1e-12, d), ssqrt(0.5, d), abs_tol=1e-9)
    assert math.isclose(ssqrt(4.0, d), 2.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0))
def test_currents_deadband_saturation_mirror(u: float) -> None:
    i_a, i_b = INV.spool_to_currents(u)
    j_a, j_b = INV.spool_to_currents(-u)
    assert (i_a, i_b) == (j_b, j_a)  # mirror symmetry
    assert min(i_a, i_b) == 0.0  # never both solenoids
    assert 0.0 <= i_a <= P.i_saturation_mA and 0.0 <= i_b <= P.i_saturation_mA
    if u > 0:
        assert i_a >= P.i_deadband_mA and i_b == 0.0
    elif u < 0:
        assert i_b >= P.i_deadband_mA and i_a == 0.0
    else:
        assert (i_a, i_b) == (0.0, 0.0)
    assert math.isclose(INV.currents_to_spool(i_a, i_b), u, abs_tol=1e-12)


def test_current_endpoints() -> None:
    assert INV.spool_to_currents(1.0) == (P.i_saturation_mA, 0.0)
    assert INV.spool_to_currents(-1.0) == (0.0, P.i_saturation_mA)
    i_a, _ = INV.spool_to_currents(1e-9)
    assert math.isclose(i_a, P.i_deadband_mA, rel_tol=1e-6)
    assert INV.spool_to_currents(2.0) == (P.i_saturation_mA, 0.0)  # clipped
