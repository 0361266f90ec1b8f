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
from controller.valve import ValveInverter, currents_of_spool, spool_of_currents


def spool_limits(omega: float, p1: float, p2: float, Ps: float, p: ControllerParams
                 ) -> tuple[float, float]:
    """``(u_min, u_max)`` the pressure limit allows (``(-1, 1)`` away from the relief).

    Units: omega [rad/s], pressures [bar]; u is the normalised spool opening.
    """
    return spool_limits_values(omega, p1, p2, Ps, p.p_relief - p.relief_margin, p.D_m, p.Kq,
                               p.p_ref, p.ssqrt_linear_bar)


def spool_limits_values(omega: float, p1: float, p2: float, Ps: float, threshold: float,
                        D_m: float, Kq: float, p_ref: float, lin: float) -> tuple[float, float]:
    """:func:`spool_limits` on plain numbers: ``threshold`` = p_relief - relief_margin [bar],
    ``D_m`` [L/min per rad/s], ``Kq`` [L/min/sqrt(bar)], ``p_ref`` and ``lin`` [bar] (the
    compiled batch loop, :mod:`hil.sim.compiled_loop`, runs this function)."""
    u_lo, u_hi = -1.0, 1.0
    q = D_m * omega  # motor flow [L/min]
    if p1 >= threshold:
        # Q1 = gain * u on the side of u that can balance q: inflow P->A for q >= 0, outflow
        # A->T for q < 0; without such a gain no u on that side raises p1 (1) or holds it (0)
        gain = Kq * (ssqrt(Ps - p1, lin) if q >= 0.0 else ssqrt(p1 - p_ref, lin))
        u_hi = q / gain if gain > 0.0 else (1.0 if q >= 0.0 else 0.0)
    if p2 >= threshold:
        # Q2 = gain * u: outflow B->T for q >= 0, inflow P->B for q < 0
        gain = Kq * (ssqrt(p2 - p_ref, lin) if q >= 0.0 else ssqrt(Ps - p2, lin))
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


def limit_constants(p: ControllerParams) -> tuple[float, ...]:
    """The parameters :func:`limit_values` reads, in its argument order (units: its doc)."""
    return (p.p_relief - p.relief_margin, p.D_m, p.Kq, p.p_ref, p.ssqrt_linear_bar, p.Ps,
            p.i_deadband_mA, p.i_saturation_mA - p.i_deadband_mA, p.i_max_mA,
            p.di_max_mA_per_tick)


def limit_values(i_a: float, i_b: float, u: float, omega: float, p1: float, p2: float,
                 Ps: float, last_a: float, last_b: float, threshold: float, D_m: float,
                 Kq: float, p_ref: float, lin: float, Ps_nominal: float, i_db: float,
                 i_span: float, i_max: float, di_max: float
                 ) -> tuple[float, float, float, bool, bool]:
    """The limits of the module docstring on one command, in plain numbers: currents
    ``i_a, i_b`` [mA] and the spool opening ``u`` the law asked for, the measured
    ``omega`` [rad/s] and pressures [bar] (a non-finite ``Ps`` -> ``Ps_nominal``), the last
    currents sent ``last_a, last_b`` [mA], the parameters of :func:`limit_constants`.
    Returns ``(i_a, i_b, u, pressure_limited, current_limited)``: what is sent, the opening
    it asks for, and which limits changed it. :class:`CommandLimiter` and the compiled batch
    loop (:mod:`hil.sim.compiled_loop`) both run this function."""
    pressure_limited = False
    if p1 >= threshold or p2 >= threshold:
        Ps = Ps if math.isfinite(Ps) else Ps_nominal
        u_lo, u_hi = spool_limits_values(omega, p1, p2, Ps, threshold, D_m, Kq, p_ref, lin)
        u_v = spool_of_currents(i_a, i_b, i_db, i_span)
        if not u_lo <= u_v <= u_hi:
            u = u_lo if u_v < u_lo else u_hi
            pressure_limited = True
            i_a, i_b = currents_of_spool(u, i_db, i_span)
    a, b = current_limits(i_a, i_b, (last_a, last_b), i_max, di_max)
    current_limited = not (a == i_a and b == i_b)
    if current_limited:
        u = spool_of_currents(a, b, i_db, i_span)
    return a, b, u, pressure_limited, current_limited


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
        self._k = k = limit_constants(params)
        self._quick = (k[0], k[8], k[9])  #: threshold [bar], i_max, di_max [mA] (__call__)

    def neutral(self) -> None:
        """The valve was commanded neutral (both 0): the rate limit starts from there."""
        self._last = (0.0, 0.0)

    def __call__(self, cmd: Command, m: Measurement) -> Command:
        la, lb = self._last
        threshold, i_max, di = self._quick
        i_a, i_b = cmd.i_a_mA, cmd.i_b_mA
        # the common case, decided without the full limits: both chambers below the
        # pressure limit's threshold and a command no current limit changes (at most one
        # solenoid on, each within [0, i_max] and within di_max of the last one sent);
        # limit_values returns this command unchanged exactly then (NaN goes the long way)
        if (m.p1 < threshold and m.p2 < threshold and (i_a == 0.0 or i_b == 0.0)
                and 0.0 <= i_a <= i_max and 0.0 <= i_b <= i_max
                and la - di <= i_a <= la + di and lb - di <= i_b <= lb + di):
            self._last = (i_a, i_b)
            return cmd
        i_a, i_b, u, pressure_limited, current_limited = limit_values(
            cmd.i_a_mA, cmd.i_b_mA, cmd.diag.u, float(m.omega), float(m.p1), float(m.p2),
            float(m.Ps), la, lb, *self._k)
        self._last = (i_a, i_b)
        if not (pressure_limited or current_limited):
            return cmd  # the common case: nothing changed, nothing allocated
        self.active += pressure_limited
        self.current_limited += current_limited
        return Command(i_a, i_b, dataclasses.replace(cmd.diag, u=u))
