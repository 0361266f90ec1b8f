"""The swing drive's physics: eq. (1) and eq. (3) with the 4-way valve, fixed-step RK4.

State ``(theta, omega, p1, p2, x_v, v_v)``; units of paper Table 1 (bar, L/min, rad/s, kN*m,
1000 kg*m^2, s). With ``I = I_c(q) + I_cb(q) m_L`` (Table 2, :mod:`plant_emulator.machine`)::

    theta'      = omega
    I omega'    = D_mp P_L - I' omega - T_loss(omega) - T_e + T_g(q, theta, alpha, m_L)   (1)
    p1' = (beta_e/V0) [ Q1 - D_m omega - Q_lossi - Q_losse1 - Q_relief1 + Q_anticav1 ]   (3)
    p2' = (beta_e/V0) [-Q2 + D_m omega + Q_lossi - Q_losse2 - Q_relief2 + Q_anticav2 ]   (3)
    x_v'' = w_n^2 (x_cmd - x_v) - 2 zeta w_n x_v'                         (spool, Sec. 4)

with ``P_L = p1 - p2``, ``T_loss = b_c w + F_c tanh(w / omega_smooth)``, ``T_e = 0``,
``Q_lossi = C_im (p1 - p2)``, ``Q_lossej = C_emj (p_j - p_ref)`` and the valve of
:mod:`plant_emulator.valve` (orifices, relief, anti-cavitation, watchdog). ``dp/dt`` [bar/s]
``= (beta_e/V0) Q`` [L/min] exactly as printed (docs/spec/arc.md: no 1/60). ``I' = grad(I).q'``.

Integration: classic RK4 with a fixed step ``dt`` (default 0.5 ms); the spool command is held
over a step (zero-order hold of the latest valve command, after the watchdog). The spool's
mechanical stops are applied after each step (position clipped to [-1, 1], velocity into the
stop zeroed); inside a step the flows use the clipped opening.

Speed: link motion is known in advance, so ``I``, ``I'`` and the gravity moments are evaluated
with numpy (:mod:`plant_emulator.machine`) on the grid of RK4 stage times (every ``dt/2``) in
chunks of ``CHUNK_STEPS`` steps, and the derivative itself is plain Python float arithmetic (an
inlined copy of the valve and machine functions; a test checks it against
:func:`reference_derivative`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from plant_emulator.links import LinkMotion
from plant_emulator.machine import (
    MachineTruth,
    default_machine_truth,
    gravity_torque,
    inertia_along,
    sin_moment_along,
)
from plant_emulator.params import PlantParams, PlantState, load_plant_params, with_overrides
from plant_emulator.valve import (
    ValveDriver,
    anticavitation_flow,
    orifice_flows,
    relief_flow,
)

if TYPE_CHECKING:  # pragma: no cover
    from plant_emulator.scenario import Scenario

__all__ = ["Plant", "PlantState", "PlantTruth"]

#: RK4 steps per chunk of precomputed link-motion terms
CHUNK_STEPS = 1000


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """The plant's ground truth at one instant (what no sensor sees completely)."""

    t: float  #: time [s]
    theta: float  #: swing angle [rad]
    omega: float  #: swing velocity [rad/s]
    p1: float  #: chamber 1 pressure [bar]
    p2: float  #: chamber 2 pressure [bar]
    Ps: float  #: supply pressure [bar]
    x_v: float  #: spool opening [-1, 1]
    x_cmd: float  #: spool command after current calibration and watchdog [-1, 1]
    Q1: float  #: valve flow into port 1 [L/min]
    Q2: float  #: valve flow out of port 2 [L/min]
    Q_L: float  #: load flow (Q1 + Q2)/2 [L/min]
    P_L: float  #: load pressure p1 - p2 [bar]
    T_g: float  #: gravity torque [kN*m]
    I: float  # noqa: E741 - paper name; swing inertia [1000 kg*m^2]
    q: tuple[float, float, float]  #: link angles [rad]
    m_L: float  #: true payload [1000 kg]
    beta_e: float  #: true bulk modulus [bar]
    alpha: float  #: ground slope [rad]
    relief_open: bool  #: a line relief valve is open
    spool_saturated: bool  #: the spool is at a stop (|x_v| = 1)
    I_dot: float  #: swing inertia rate [1000 kg*m^2/s]
    i_a_mA: float  #: effective solenoid A current (after the watchdog) [mA]
    i_b_mA: float  #: effective solenoid B current [mA]
    watchdog_expired: bool  #: the valve command is older than the watchdog time


def _along_grid(
    q: np.ndarray, q_dot: np.ndarray, m_L: float, gravity: bool, m: MachineTruth | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``I = I_c + I_cb m_L``, ``I' = grad(I).q'`` and ``A(q) + m_L B(q)`` along (N, 3) arrays
    of link angles [rad] and rates [rad/s] (machine ``m``, default ``machine.toml``)."""
    m = m or default_machine_truth()
    I, I_dot = inertia_along(m, q, q_dot, m_L)  # noqa: E741 - paper name; eq. (8)
    return I, I_dot, (sin_moment_along(m, q, m_L) if gravity else None)


Deriv = Callable[..., tuple[float, float, float, float, float, float]]


def _make_derivative(p: PlantParams, locked_rotor: bool) -> Deriv:
    """The state derivative as a closure over plain floats (see the module docstring)."""
    beta_v0 = p.beta_e / p.V0  # (bar/s)/(L/min), eq. (3)
    D_mp, D_m, b_c, F_c, w_s = p.D_mp, p.D_m, p.b_c, p.F_c, p.omega_smooth
    C_im, C_em1, C_em2, p_ref, Ps = p.C_im, p.C_em1, p.C_em2, p.p_ref, p.Ps
    Kq, d_lin = p.Kq, p.dp_linear
    inv_sqrt_lin = 1.0 / math.sqrt(d_lin)
    p_rel, G_rel, G_ac = p.p_relief, p.G_relief, p.G_anticav
    wn2, two_zeta_wn = p.spool_wn**2, 2.0 * p.spool_zeta * p.spool_wn
    sqrt, tanh, sin, cos = math.sqrt, math.tanh, math.sin, math.cos

    def deriv(
        I: float, I_dot: float, g_s: float, g_c: float, x_cmd: float,  # noqa: E741
        theta: float, w: float, p1: float, p2: float, x: float, v: float,
    ) -> tuple[float, float, float, float, float, float]:
        xc = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        if xc >= 0.0:
            d1, d2 = Ps - p1, p2 - p_ref
        else:
            d1, d2 = p1 - p_ref, Ps - p2
        # ssqrt, linearised for |dp| < dp_linear (valve.ssqrt)
        s1 = sqrt(d1) if d1 >= d_lin else (-sqrt(-d1) if d1 <= -d_lin else d1 * inv_sqrt_lin)
        s2 = sqrt(d2) if d2 >= d_lin else (-sqrt(-d2) if d2 <= -d_lin else d2 * inv_sqrt_lin)
        kx = Kq * xc
        Q1 = kx * s1 - C_im * (p1 - p2) - C_em1 * (p1 - p_ref)  # eq. (3) numerator, chamber 1
        Q2 = -kx * s2 + C_im * (p1 - p2) - C_em2 * (p2 - p_ref)  # chamber 2
        if p1 > p_rel:
            Q1 -= G_rel * (p1 - p_rel)
        elif p1 < p_ref:
            Q1 += G_ac * (p_ref - p1)
        if p2 > p_rel:
            Q2 -= G_rel * (p2 - p_rel)
        elif p2 < p_ref:
            Q2 += G_ac * (p_ref - p2)
        if locked_rotor:
            dtheta = dw = 0.0
        else:
            dtheta = w
            T = D_mp * (p1 - p2) - I_dot * w - b_c * w - F_c * tanh(w / w_s)  # eq. (1)
            if g_s != 0.0 or g_c != 0.0:
                T += g_s * sin(theta) + g_c * cos(theta)  # T_g, Table 2
            dw = T / I
            Q1 -= D_m * w
            Q2 += D_m * w
        return (dtheta, dw, beta_v0 * Q1, beta_v0 * Q2, v,
                wn2 * (x_cmd - x) - two_zeta_wn * v)

    return deriv


class Plant:
    """The emulated swing drive. Create with :meth:`from_scenario` or directly.

    Args:
        params: true plant parameters (initial state included).
        links: link motion q(t).
        dt: RK4 step [s].
        locked_rotor: hold theta and omega fixed (a blocked motor; test rig).
        machine: the emulated machine's Table 2 polynomials (default ``machine.toml``).
    """

    def __init__(
        self, params: PlantParams, links: LinkMotion, dt: float = 0.0005, *,
        locked_rotor: bool = False, machine: MachineTruth | None = None,
    ) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.params = params
        self.links = links
        self.dt = float(dt)
        self.locked_rotor = locked_rotor
        s = params.initial
        self._x = [s.theta, s.omega, s.p1, s.p2, min(max(s.x_v, -1.0), 1.0), s.v_v]
        self._n = 0
        self._driver = ValveDriver(params)
        self._x_cmd_fresh = 0.0  # spool command of the latest valve command
        self._t_expire = -math.inf  # when the watchdog drops it [s]
        self._deriv = _make_derivative(params, locked_rotor)
        m = self.machine = machine or default_machine_truth()
        sa = math.sin(params.alpha) * m.g_m_s2
        self._g_c = m.cos_coefficient(params.m_L) * sa
        self._g_sin_alpha = sa
        self._p_relief = params.p_relief
        self._chunk = -1
        self._I: list[float] = []
        self._Id: list[float] = []
        self._gs: list[float] = []
        self.relief_open_time_s = 0.0  #: accumulated time a relief valve was open [s]
        self.spool_saturated_time_s = 0.0  #: accumulated time the spool was at a stop [s]

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, params: PlantParams | None = None, dt: float = 0.0005,
        **kwargs: bool,
    ) -> Plant:
        """A plant for ``scenario``: its payload, slope, beta_e (if set) and initial state
        override ``params`` (default: the shipped ``params.toml``); its machine (if set)
        replaces ``machine.toml``."""
        base = params if params is not None else load_plant_params()
        over: dict[str, object] = {"m_L": scenario.m_L, "alpha": scenario.slope_rad}
        if scenario.beta_e is not None:
            over["beta_e"] = scenario.beta_e
        if scenario.initial:
            over["initial"] = dict(scenario.initial)
        return cls(with_overrides(base, over, f"scenario {scenario.name}"), scenario.links,
                   dt, machine=scenario.machine, **kwargs)

    # --- state -----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Current time [s]."""
        return self._n * self.dt

    @property
    def steps(self) -> int:
        """RK4 steps taken so far."""
        return self._n

    @property
    def state(self) -> PlantState:
        """Current state."""
        return PlantState(*self._x)

    def set_valve_currents(self, i_a_mA: float, i_b_mA: float) -> None:
        """A fresh valve command: solenoid currents [mA], stamped at :attr:`t` (watchdog)."""
        t = self.t
        self._driver.command(float(i_a_mA), float(i_b_mA), t)
        self._x_cmd_fresh = self._driver.spool_command(t)
        self._t_expire = self._driver.expires_at

    def set_params(self, params: PlantParams, *, spool_stuck_at: float | None = None) -> None:
        """Change the true parameters from the current time on, keeping the state (the plant
        faults of the fault matrix: a payload step, a slope change, a supply pressure drop,
        more leakage, a relief valve set elsewhere). ``spool_stuck_at``: the spool sticks at
        this opening [-1, 1] (its dynamics frozen, velocity zero) whatever the command, until
        called again without it."""
        self.params = params
        stuck = spool_stuck_at is not None
        eff = dataclasses.replace(params, spool_freq_hz=0.0) if stuck else params
        self._deriv = _make_derivative(eff, self.locked_rotor)  # spool_wn = 0: x_v holds
        m = self.machine
        sa = math.sin(params.alpha) * m.g_m_s2
        self._g_c = m.cos_coefficient(params.m_L) * sa
        self._g_sin_alpha = sa
        self._p_relief = params.p_relief
        if spool_stuck_at is not None:
            self._x[4] = min(max(float(spool_stuck_at), -1.0), 1.0)
            self._x[5] = 0.0
        self._chunk = -1  # the inertia and gravity grid hold m_L and the slope

    # --- precomputed link-motion terms ------------------------------------------------------
    def _load_chunk(self, c: int) -> None:
        """I, I' and the gravity sin(theta) coefficient on the half-step grid of chunk c."""
        K = CHUNK_STEPS
        j = np.arange(2 * c * K, 2 * (c + 1) * K + 1)
        q, qd, _ = self.links.sample(j * (0.5 * self.dt))
        I, I_dot, AB = _along_grid(q, qd, self.params.m_L, self._g_sin_alpha != 0.0,  # noqa: E741
                                   self.machine)
        self._I = I.tolist()  # eq. (8): I = I_c + I_cb m_L
        self._Id = I_dot.tolist()
        self._gs = (AB * self._g_sin_alpha).tolist() if AB is not None else [0.0] * j.shape[0]
        self._chunk = c

    def _grid_index(self, n: int) -> int:
        """Local grid index of step n's start, loading the chunk that holds it."""
        c = n // CHUNK_STEPS
        if c != self._chunk:
            self._load_chunk(c)
        return 2 * (n - c * CHUNK_STEPS)

    # --- integration -------------------------------------------------------------------------
    def derivative(self, state: PlantState | None = None) -> PlantState:
        """The state derivative at the current time (for ``state``, default the current one),
        with the current effective spool command. Returned as a PlantState of rates."""
        k = self._grid_index(self._n)
        s = state
        x = [s.theta, s.omega, s.p1, s.p2, s.x_v, s.v_v] if s is not None else self._x
        x_cmd = self._driver.spool_command(self.t)
        return PlantState(*self._deriv(self._I[k], self._Id[k], self._gs[k], self._g_c, x_cmd,
                                       *x))

    def step(self) -> None:
        """One RK4 step of ``dt``."""
        n = self._n
        ch = n // CHUNK_STEPS
        if ch != self._chunk:
            self._load_chunk(ch)
        k = 2 * (n - ch * CHUNK_STEPS)
        I, Id, gs, gc = self._I, self._Id, self._gs, self._g_c  # noqa: E741 - paper name
        h = self.dt
        x_cmd = self._x_cmd_fresh if n * h <= self._t_expire else 0.0  # watchdog
        f = self._deriv
        h2 = 0.5 * h
        th, w, p1, p2, x, v = self._x
        a = f(I[k], Id[k], gs[k], gc, x_cmd, th, w, p1, p2, x, v)
        b = f(I[k + 1], Id[k + 1], gs[k + 1], gc, x_cmd,
              th + h2 * a[0], w + h2 * a[1], p1 + h2 * a[2], p2 + h2 * a[3],
              x + h2 * a[4], v + h2 * a[5])
        c = f(I[k + 1], Id[k + 1], gs[k + 1], gc, x_cmd,
              th + h2 * b[0], w + h2 * b[1], p1 + h2 * b[2], p2 + h2 * b[3],
              x + h2 * b[4], v + h2 * b[5])
        d = f(I[k + 2], Id[k + 2], gs[k + 2], gc, x_cmd,
              th + h * c[0], w + h * c[1], p1 + h * c[2], p2 + h * c[3],
              x + h * c[4], v + h * c[5])
        h6 = h / 6.0
        th += h6 * (a[0] + 2.0 * (b[0] + c[0]) + d[0])
        w += h6 * (a[1] + 2.0 * (b[1] + c[1]) + d[1])
        p1 += h6 * (a[2] + 2.0 * (b[2] + c[2]) + d[2])
        p2 += h6 * (a[3] + 2.0 * (b[3] + c[3]) + d[3])
        x += h6 * (a[4] + 2.0 * (b[4] + c[4]) + d[4])
        v += h6 * (a[5] + 2.0 * (b[5] + c[5]) + d[5])
        if x >= 1.0:  # mechanical stops: hold at the stop, no velocity into it
            x = 1.0
            v = v if v < 0.0 else 0.0
            self.spool_saturated_time_s += h
        elif x <= -1.0:
            x = -1.0
            v = v if v > 0.0 else 0.0
            self.spool_saturated_time_s += h
        self._x = [th, w, p1, p2, x, v]
        self._n = n + 1
        if p1 > self._p_relief or p2 > self._p_relief:
            self.relief_open_time_s += h

    def advance(self, duration_s: float) -> None:
        """``round(duration_s / dt)`` RK4 steps."""
        for _ in range(round(duration_s / self.dt)):
            self.step()

    # --- ground truth ------------------------------------------------------------------------
    def truth(self) -> PlantTruth:
        """Ground truth at the current time, computed with the reference functions of
        :mod:`plant_emulator.valve` and :mod:`plant_emulator.machine`."""
        p = self.params
        t = self.t
        th, w, p1, p2, x, _ = self._x
        k = self._grid_index(self._n)
        q = self.links.q(t)
        i_a, i_b = self._driver.currents(t)
        x_cmd = self._driver.spool_command(t)
        Q1, Q2 = orifice_flows(x, p1, p2, p)
        return PlantTruth(
            t=t, theta=th, omega=w, p1=p1, p2=p2, Ps=p.Ps, x_v=x, x_cmd=x_cmd,
            Q1=Q1, Q2=Q2, Q_L=0.5 * (Q1 + Q2), P_L=p1 - p2,
            T_g=self._g_c * math.cos(th) + self._gs[k] * math.sin(th), I=self._I[k], q=q,
            m_L=p.m_L, beta_e=p.beta_e, alpha=p.alpha,
            relief_open=p1 > p.p_relief or p2 > p.p_relief,
            spool_saturated=abs(x) >= 1.0, I_dot=self._Id[k], i_a_mA=i_a, i_b_mA=i_b,
            watchdog_expired=self._driver.expired(t),
        )


def reference_derivative(
    params: PlantParams, I: float, I_dot: float, q: tuple[float, float, float],  # noqa: E741
    x_cmd: float,
    s: PlantState, locked_rotor: bool = False, machine: MachineTruth | None = None,
) -> PlantState:
    """The state derivative composed from the reference functions (slow; for tests)."""
    p = params
    Q1, Q2 = orifice_flows(s.x_v, s.p1, s.p2, p)
    q_i = p.C_im * (s.p1 - s.p2)  # eq. (3): cross-port leakage
    q_e1, q_e2 = p.C_em1 * (s.p1 - p.p_ref), p.C_em2 * (s.p2 - p.p_ref)  # external leakage
    bv = p.beta_e / p.V0
    w = 0.0 if locked_rotor else s.omega
    dp1 = bv * (Q1 - p.D_m * w - q_i - q_e1 - relief_flow(s.p1, p)
                + anticavitation_flow(s.p1, p))  # eq. (3)
    dp2 = bv * (-Q2 + p.D_m * w + q_i - q_e2 - relief_flow(s.p2, p)
                + anticavitation_flow(s.p2, p))  # eq. (3)
    if locked_rotor:
        dth = dw = 0.0
    else:
        T_loss = p.b_c * s.omega + p.F_c * math.tanh(s.omega / p.omega_smooth)  # eq. (1)
        T = (p.D_mp * (s.p1 - s.p2) - I_dot * s.omega - T_loss
             + gravity_torque(machine or default_machine_truth(), q, s.theta, p.alpha,
                              p.m_L))  # T_e = 0
        dth, dw = s.omega, T / I
    wn = p.spool_wn
    return PlantState(dth, dw, dp1, dp2, s.v_v,
                      wn * wn * (x_cmd - s.x_v) - 2.0 * p.spool_zeta * wn * s.v_v)
