"""Supervisory limits on the valve command, applied after the control law (pure numbers).

Pressure limit (``[limits]`` of the parameter set): the trajectory generator's acceleration
limit is the primary means of keeping the chambers below the relief setting (paper Section
III.1). As a second line, once a chamber's measured pressure is within ``relief_margin_bar``
of ``p_relief_bar``, the spool command is limited so that the valve never pushes that chamber
further up: with the motor flow ``D_m w`` and the nominal orifice model of
:mod:`controller.valve`,

    chamber 1 (port A):  dp1/dt ~ Q1(u) - D_m w <= 0   ->   u <= u1_max
    chamber 2 (port B):  dp2/dt ~ D_m w - Q2(u) <= 0   ->   u >= u2_min

``Q1(u) = Kq u ssqrt(Ps - p1)`` for ``u >= 0`` and ``Kq u ssqrt(p1 - p_ref)`` for ``u < 0``;
``Q2(u) = Kq u ssqrt(p2 - p_ref)`` for ``u >= 0`` and ``Kq u ssqrt(Ps - p2)`` for ``u < 0``
(both increase with u). Leakage is left out (it only lowers the pressures). Away from the
relief the limit does nothing, so the closed loop is the paper's; near it the command is
the flow balance that holds the pressure, which slows the motion instead of opening the
relief valve (as on a slow bus, where the loop would otherwise chatter into the relief).
"""

from __future__ import annotations

import dataclasses
import math

from controller.model import ssqrt
from controller.params import ControllerParams
from controller.types import Command, Measurement
from controller.valve import ValveInverter


def spool_limits(omega: float, p1: float, p2: float, Ps: float, p: ControllerParams
                 ) -> tuple[float, float]:
    """``(u_min, u_max)`` the pressure limit allows (``(-1, 1)`` away from the relief).

    Units: omega [rad/s], pressures [bar]; u is the normalised spool opening.
    """
    threshold = p.p_relief - p.relief_margin
    u_lo, u_hi = -1.0, 1.0
    q = p.D_m * omega  # motor flow [L/min]
    lin = p.ssqrt_linear_bar
    if p1 >= threshold:
        # Q1 = gain * u on the side of u that can balance q: inflow P->A for q >= 0, outflow
        # A->T for q < 0; without such a gain no u on that side raises p1 (1) or holds it (0)
        gain = p.Kq * (ssqrt(Ps - p1, lin) if q >= 0.0 else ssqrt(p1 - p.p_ref, lin))
        u_hi = q / gain if gain > 0.0 else (1.0 if q >= 0.0 else 0.0)
    if p2 >= threshold:
        # Q2 = gain * u: outflow B->T for q >= 0, inflow P->B for q < 0
        gain = p.Kq * (ssqrt(p2 - p.p_ref, lin) if q >= 0.0 else ssqrt(Ps - p2, lin))
        u_lo = q / gain if gain > 0.0 else (0.0 if q >= 0.0 else -1.0)
    u_lo, u_hi = max(-1.0, min(u_lo, 1.0)), max(-1.0, min(u_hi, 1.0))
    if u_lo > u_hi:  # both chambers at the relief: no command holds both; split the difference
        u_lo = u_hi = 0.5 * (u_lo + u_hi)
    return u_lo, u_hi


class CommandLimiter:
    """Applies :func:`spool_limits` to a controller's command (``limiter(cmd, m)``).

    :attr:`active` counts the commands it changed. The limited command carries the limited
    spool opening in its diagnostics (``diag.u``), so records show what was sent.
    """

    def __init__(self, params: ControllerParams) -> None:
        self.params = params
        self.valve = ValveInverter(params)
        self.active = 0

    def __call__(self, cmd: Command, m: Measurement) -> Command:
        p = self.params
        threshold = p.p_relief - p.relief_margin
        p1, p2 = float(m.p1), float(m.p2)
        if not (p1 >= threshold or p2 >= threshold):
            return cmd  # the common case: nothing to do, nothing allocated
        Ps = float(m.Ps) if math.isfinite(m.Ps) else p.Ps
        u_lo, u_hi = spool_limits(float(m.omega), p1, p2, Ps, p)
        u = self.valve.currents_to_spool(cmd.i_a_mA, cmd.i_b_mA)
        if u_lo <= u <= u_hi:
            return cmd
        u = u_lo if u < u_lo else u_hi
        self.active += 1
        i_a, i_b = self.valve.spool_to_currents(u)
        return Command(i_a, i_b, dataclasses.replace(cmd.diag, u=u))
