"""The 4-way proportional swing valve: solenoids, watchdog, spool lag, orifices, relief, make-up.

Conventions (swing-hil's, stated once here and in the DBC comments):

* Solenoid **A** current opens the spool to ``x_v > 0``: supply P -> motor port 1 (A), port 2
  (B) -> tank, which drives ``omega > 0`` (counter-clockwise seen from above). Solenoid **B**
  opens ``x_v < 0`` (P -> port 2, port 1 -> tank).
* Current calibration: ``f(i) = clip((i - i_deadband) / (i_sat - i_deadband), 0, 1)`` with
  ``i`` first clipped to ``[0, i_max]``; spool command ``x_cmd = f(i_a) - f(i_b)`` in [-1, 1].
* Spool: ``x_v'' = w_n^2 (x_cmd - x_v) - 2 zeta w_n x_v'`` (50 Hz, zeta 0.71, paper Sec. 4);
  the opening is clipped to [-1, 1] by mechanical stops (the plant holds the state at a stop
  and zeroes the velocity into it).
* Orifices (docs/spec/arc.md), ``Q1`` into port 1, ``Q2`` out of port 2 (paper eq. 3 signs),
  all L/min::

      x_v >= 0:  Q1 = Kq x_v ssqrt(Ps - p1),     Q2 = Kq x_v ssqrt(p2 - p_ref)
      x_v <  0:  Q1 = Kq x_v ssqrt(p1 - p_ref),  Q2 = Kq x_v ssqrt(Ps - p2)

  ``ssqrt`` (:func:`signed_root`) is the sign-preserving square root, linear for
  ``|dp| < dp_linear``.
* Line relief valve on each chamber to tank: ``Q = G_relief (p - p_relief)`` above cracking.
  Anti-cavitation check from tank: ``Q = G_anticav (p_ref - p)`` into a chamber below p_ref.
* Watchdog: a command older than ``watchdog_s`` is ignored (currents 0, spool springs back).
"""

from __future__ import annotations

import math

from plant_emulator.params import PlantParams


def signed_root(dp: float, linear_band: float) -> float:
    """``sign(dp) sqrt(|dp|)`` [sqrt(bar)] of a pressure drop dp [bar], linear inside
    ``|dp| < linear_band`` [bar] (``dp / sqrt(linear_band)``: continuous at the band's edges,
    so the orifice flow is smooth through zero; docs/spec/arc.md: 0.5 bar)."""
    if abs(dp) < linear_band:
        return dp / math.sqrt(linear_band)
    return math.copysign(math.sqrt(abs(dp)), dp)

def opening_of_current(i_mA: float, p: PlantParams) -> float:
    """One solenoid's opening ``f(i)`` in [0, 1] from its current [mA] (deadband, saturation)."""
    i = min(max(i_mA, 0.0), p.i_max)
    return min(max((i - p.i_deadband) / (p.i_sat - p.i_deadband), 0.0), 1.0)


def spool_command(i_a_mA: float, i_b_mA: float, p: PlantParams) -> float:
    """Spool command ``x_cmd = f(i_a) - f(i_b)`` in [-1, 1]."""
    return opening_of_current(i_a_mA, p) - opening_of_current(i_b_mA, p)


def currents_for_opening(u: float, p: PlantParams) -> tuple[float, float]:
    """Solenoid currents ``(i_a, i_b)`` [mA] that command the opening ``u`` in [-1, 1].

    The inverse of :func:`spool_command` (``u = 0`` gives zero current on both solenoids).
    """
    u = min(max(u, -1.0), 1.0)
    if u == 0.0:
        return 0.0, 0.0
    i = p.i_deadband + abs(u) * (p.i_sat - p.i_deadband)
    return (i, 0.0) if u > 0.0 else (0.0, i)


def orifice_flows(x_v: float, p1: float, p2: float, p: PlantParams) -> tuple[float, float]:
    """Port flows ``(Q1, Q2)`` [L/min] for opening ``x_v`` (clipped to [-1, 1]) and pressures."""
    x = min(max(x_v, -1.0), 1.0)
    k = p.Kq * x
    if x >= 0.0:
        return (k * signed_root(p.Ps - p1, p.dp_linear), k * signed_root(p2 - p.p_ref, p.dp_linear))
    return (k * signed_root(p1 - p.p_ref, p.dp_linear), k * signed_root(p.Ps - p2, p.dp_linear))


def relief_flow(p_bar: float, p: PlantParams) -> float:
    """Flow out of a chamber through its line relief valve [L/min] (0 below cracking)."""
    return p.G_relief * (p_bar - p.p_relief) if p_bar > p.p_relief else 0.0


def anticavitation_flow(p_bar: float, p: PlantParams) -> float:
    """Make-up flow from tank into a chamber below ``p_ref`` [L/min] (0 above)."""
    return p.G_anticav * (p.p_ref - p_bar) if p_bar < p.p_ref else 0.0


def spool_acceleration(x_v: float, v_v: float, x_cmd: float, p: PlantParams) -> float:
    """``x_v''`` of the 2nd-order spool lag [1/s^2]."""
    wn = p.spool_wn
    return wn * wn * (x_cmd - x_v) - 2.0 * p.spool_zeta * wn * v_v


class ValveDriver:
    """The valve driver's electrical side: latest solenoid currents with a watchdog.

    ``command(i_a, i_b, t)`` stores a fresh command stamped at ``t`` [s]; ``currents(t)``
    returns it, or ``(0, 0)`` if it is older than the watchdog time (or none was ever sent).
    """

    def __init__(self, params: PlantParams) -> None:
        self._p = params
        self._i_a = 0.0
        self._i_b = 0.0
        self._t_cmd = -math.inf

    def command(self, i_a_mA: float, i_b_mA: float, t: float) -> None:
        """A fresh command: currents [mA] at time ``t`` [s] (non-finite values count as 0)."""
        self._i_a = i_a_mA if math.isfinite(i_a_mA) else 0.0
        self._i_b = i_b_mA if math.isfinite(i_b_mA) else 0.0
        self._t_cmd = t

    @property
    def expires_at(self) -> float:
        """Time [s] after which the latest command is ignored (-inf before any command)."""
        return self._t_cmd + self._p.watchdog_s + 1e-9

    def expired(self, t: float) -> bool:
        """True if no command is fresher than the watchdog time at ``t``."""
        return t > self.expires_at

    def currents(self, t: float) -> tuple[float, float]:
        """Effective currents ``(i_a, i_b)`` [mA] at time ``t`` [s] (after the watchdog)."""
        if self.expired(t):
            return 0.0, 0.0
        return self._i_a, self._i_b

    def spool_command(self, t: float) -> float:
        """Effective spool command at ``t`` in [-1, 1]."""
        i_a, i_b = self.currents(t)
        return spool_command(i_a, i_b, self._p)
