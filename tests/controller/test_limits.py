"""controller.limits: the pressure limit never lets the command push a chamber towards the
relief once it is within the margin (checked on the flow balance of the nominal model), and
does nothing away from it."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.limits import CommandLimiter, spool_limits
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
    assert lim(cmd, m) is cmd and lim.active == 0
    near = Measurement(0.0, 0.3, 245.0, 40.0, 255.0, (0.5, 2.0, 1.5), 0.3)
    out = lim(cmd, near)
    assert out is not cmd and lim.active == 1 and out.i_b_mA == 0.0
    u = lim.valve.currents_to_spool(out.i_a_mA, out.i_b_mA)
    assert math.isclose(q1(u, 245.0, 255.0), P.D_m * 0.3, rel_tol=1e-9)  # the flow balance
    assert out.diag.u == u
