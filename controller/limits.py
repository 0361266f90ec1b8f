"""Supervisory limits on the valve command, applied after the control law (pure numbers),
in this order (the last word is theirs, whatever the law computed):

1. the pressure limit near the relief setting (below);
2. never both solenoids energised: if a law asks for both, the smaller is switched off;
3. each current at most ``i_max_mA``;
4. each current changes by at most ``di_max_mA_per_tick`` per control period (from the last
   command sent; neutral resets it to 0, so a restart ramps up).

With the shipped limits (600 mA, 200 mA per tick) the paper's scenarios never touch 2-4 (the
largest step is the ~118 mA jump across the valve's 100 mA deadband).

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


def current_limits(i_a: float, i_b: float, last: tuple[float, float], i_max: float,
                   di_max: float) -> tuple[float, float]:
    """Limits 2-4 of the module docstring on solenoid currents [mA] (NaN -> 0)."""
    i_a = i_a if i_a > 0.0 else 0.0  # also NaN -> 0
    i_b = i_b if i_b > 0.0 else 0.0
    if i_a > 0.0 and i_b > 0.0:  # never both: keep the larger
        if i_a >= i_b:
            i_b = 0.0
        else:
            i_a = 0.0
    i_a = min(i_a, i_max)
    i_b = min(i_b, i_max)
    la, lb = last
    i_a = min(max(i_a, la - di_max), la + di_max)
    i_b = min(max(i_b, lb - di_max), lb + di_max)
    if i_a > 0.0 and i_b > 0.0:  # a reversal ramping through: the old side goes first
        if la > 0.0:
            i_b = 0.0
        else:
            i_a = 0.0
    return i_a, i_b


class CommandLimiter:
    """Applies the limits of the module docstring to a controller's command
    (``limiter(cmd, m)``); call :meth:`neutral` whenever a neutral command is sent instead.

    :attr:`active` counts the commands the pressure limit changed, :attr:`current_limited`
    those the current limits changed. A limited command carries the spool opening it really
    asks for in its diagnostics (``diag.u``), so records show what was sent.
    """

    def __init__(self, params: ControllerParams) -> None:
        self.params = params
        self.valve = ValveInverter(params)
        self.active = 0
        self.current_limited = 0
        self._last = (0.0, 0.0)

    def neutral(self) -> None:
        """The valve was commanded neutral (both 0): the rate limit starts from there."""
        self._last = (0.0, 0.0)

    def __call__(self, cmd: Command, m: Measurement) -> Command:
        p = self.params
        threshold = p.p_relief - p.relief_margin
        p1, p2 = float(m.p1), float(m.p2)
        if p1 >= threshold or p2 >= threshold:
            Ps = float(m.Ps) if math.isfinite(m.Ps) else p.Ps
            u_lo, u_hi = spool_limits(float(m.omega), p1, p2, Ps, p)
            u = self.valve.currents_to_spool(cmd.i_a_mA, cmd.i_b_mA)
            if not u_lo <= u <= u_hi:
                u = u_lo if u < u_lo else u_hi
                self.active += 1
                i_a, i_b = self.valve.spool_to_currents(u)
                cmd = Command(i_a, i_b, dataclasses.replace(cmd.diag, u=u))
        i_a, i_b = current_limits(cmd.i_a_mA, cmd.i_b_mA, self._last, p.i_max_mA,
                                  p.di_max_mA_per_tick)
        self._last = (i_a, i_b)
        if i_a == cmd.i_a_mA and i_b == cmd.i_b_mA:
            return cmd  # the common case: nothing changed, nothing allocated
        self.current_limited += 1
        u = self.valve.currents_to_spool(i_a, i_b)
        return Command(i_a, i_b, dataclasses.replace(cmd.diag, u=u))
