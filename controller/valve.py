"""Valve inversion: desired load flow Q_Ld [L/min] -> normalised spool u -> solenoid currents [mA].

Conventions (docs/spec/arc.md, 4-way valve metering both ports, ``Q_L = (Q1 + Q2)/2``):
for ``x_v >= 0``: ``Q1 = Kq x_v ssqrt(Ps - p1)``, ``Q2 = Kq x_v ssqrt(p2 - p_ref)``; mirrored for
``x_v < 0``: ``Q1 = Kq x_v ssqrt(p1 - p_ref)``, ``Q2 = Kq x_v ssqrt(Ps - p2)``. Hence

    Q_Ld >= 0:  u = 2 Q_Ld / (Kq (ssqrt(Ps - p1) + ssqrt(p2 - p_ref)))
    Q_Ld <  0:  u = 2 Q_Ld / (Kq (ssqrt(p1 - p_ref) + ssqrt(Ps - p2)))

with the ssqrt sum floored at ``denominator_floor`` [sqrt(bar)] (1 by default), then ``u``
clipped to [-1, 1]. ``ssqrt`` is the sign-preserving square root, linearised for
``|dp| < d`` (``ssqrt(dp) = dp / sqrt(d)`` there, continuous at ``|dp| = d``).

Currents: solenoid A opens the spool to ``u > 0`` (P->A, B->T), B to ``u < 0``; the valve's
opening per solenoid is ``f(i) = clip((i - i_db)/(i_sat - i_db), 0, 1)`` and
``x_v,cmd = f(i_a) - f(i_b)``. Inverse: ``u > 0 -> i_a = i_db + u (i_sat - i_db), i_b = 0``;
mirrored for ``u < 0``; ``u == 0 -> both 0``.
"""

from __future__ import annotations

import math

from controller.model import ssqrt
from controller.params import ControllerParams


class ValveInverter:
    """Nominal inverse valve model of the controller (parameters from ``[valve]``)."""

    __slots__ = ("Kq", "Ps", "_floor", "_i_db", "_i_span", "_lin", "p_ref")

    def __init__(self, params: ControllerParams) -> None:
        self.Kq = params.Kq
        self.Ps = params.Ps
        self.p_ref = params.p_ref
        self._lin = params.ssqrt_linear_bar
        self._floor = params.denominator_floor
        self._i_db = params.i_deadband_mA
        self._i_span = params.i_saturation_mA - params.i_deadband_mA

    def flow_to_spool(self, Q_Ld: float, p1: float, p2: float, Ps: float) -> tuple[float, float]:
        """Return ``(u, u_raw)``: clipped and unclipped spool command for ``Q_Ld`` [L/min].

        Pressures in bar; a non-finite ``Ps`` falls back to the nominal supply pressure.
        A non-finite ``Q_Ld`` gives NaN (the caller's fault policy decides).
        """
        return invert_flow(Q_Ld, p1, p2, Ps, self.Kq, self.Ps, self.p_ref, self._lin,
                           self._floor)

    def spool_to_currents(self, u: float) -> tuple[float, float]:
        """``u`` in [-1, 1] -> solenoid currents ``(i_a, i_b)`` [mA] (module doc)."""
        return currents_of_spool(u, self._i_db, self._i_span)

    def currents_to_spool(self, i_a: float, i_b: float) -> float:
        """The valve's calibration ``f(i_a) - f(i_b)`` (what a nominal valve would open to)."""
        return spool_of_currents(i_a, i_b, self._i_db, self._i_span)


def invert_flow(Q_Ld: float, p1: float, p2: float, Ps: float, Kq: float, Ps_nominal: float,
                p_ref: float, lin: float, floor: float) -> tuple[float, float]:
    """The inversion of the module doc: ``(u, u_raw)`` for the desired load flow ``Q_Ld``
    [L/min] at the measured pressures [bar] (a non-finite ``Ps`` -> ``Ps_nominal``), orifice
    coefficient ``Kq``, ssqrt band ``lin`` [bar] and the floor of the ssqrt sum. Plain
    floats: the compiled controller step runs the same function (:mod:`controller.jit`)."""
    if not math.isfinite(Ps):
        Ps = Ps_nominal
    if Q_Ld >= 0.0:
        s = ssqrt(Ps - p1, lin) + ssqrt(p2 - p_ref, lin)
    else:
        s = ssqrt(p1 - p_ref, lin) + ssqrt(Ps - p2, lin)
    if not s >= floor:  # also catches NaN pressures
        s = floor
    u_raw = 2.0 * Q_Ld / (Kq * s)
    if u_raw > 1.0:
        u = 1.0
    elif u_raw < -1.0:
        u = -1.0
    elif u_raw == u_raw:
        u = u_raw
    else:
        u = math.nan
    return u, u_raw


def currents_of_spool(u: float, i_db: float, i_span: float) -> tuple[float, float]:
    """``u`` in [-1, 1] -> ``(i_a, i_b)`` [mA] with deadband ``i_db`` and span
    ``i_sat - i_db`` [mA] (module doc); NaN for a NaN ``u``."""
    if u > 0.0:
        return i_db + min(u, 1.0) * i_span, 0.0
    if u < 0.0:
        return 0.0, i_db + min(-u, 1.0) * i_span
    if u == 0.0:
        return 0.0, 0.0
    return math.nan, math.nan


def spool_of_currents(i_a: float, i_b: float, i_db: float, i_span: float) -> float:
    """Solenoid currents ``(i_a, i_b)`` [mA] -> the opening a nominal valve gives,
    ``f(i_a) - f(i_b)`` with ``f(i) = clip((i - i_db) / i_span, 0, 1)`` (module doc)."""
    f_a = min(max((i_a - i_db) / i_span, 0.0), 1.0)
    f_b = min(max((i_b - i_db) / i_span, 0.0), 1.0)
    return f_a - f_b
