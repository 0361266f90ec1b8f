"""The swing drive's physics on plain numbers: eq. (1) and eq. (3) with the 4-way valve, and
one fixed RK4 step (what :class:`plant_emulator.plant.Plant` runs, in plain Python or
compiled by :mod:`plant_emulator.jit`).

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

:func:`derivative_values` is an inlined copy of the valve and machine functions (plain float
arithmetic; ``tests/plant_emulator/reference.py`` composes the same derivative from the
reference functions and a test checks the two agree).
"""

from __future__ import annotations

import math

import numpy as np

from plant_emulator.params import PlantParams
from plant_emulator.valve import signed_root

#: the plant's constants as :func:`derivative_values` reads them (one tuple, this order)
CONSTANTS = ("beta_v0", "D_mp", "D_m", "b_c", "F_c", "omega_smooth", "C_im", "C_em1", "C_em2",
             "p_ref", "Ps", "Kq", "dp_linear", "inv_sqrt_linear", "p_relief", "G_relief",
             "G_anticav", "spool_wn2", "spool_2zeta_wn")

F6 = tuple[float, float, float, float, float, float]


def plant_constants(p: PlantParams) -> tuple[float, ...]:
    """The constants of :func:`derivative_values` (names: :data:`CONSTANTS`)."""
    return (p.beta_e / p.V0, p.D_mp, p.D_m, p.b_c, p.F_c, p.omega_smooth, p.C_im, p.C_em1,
            p.C_em2, p.p_ref, p.Ps, p.Kq, p.dp_linear, 1.0 / math.sqrt(p.dp_linear),
            p.p_relief, p.G_relief, p.G_anticav, p.spool_wn**2,
            2.0 * p.spool_zeta * p.spool_wn)


def derivative_values(
    c: tuple[float, ...], locked_rotor: bool, I: float, I_dot: float, g_s: float,  # noqa: E741
    g_c: float, x_cmd: float, theta: float, w: float, p1: float, p2: float, x: float, v: float,
) -> F6:
    """The state derivative in plain floats (see the module docstring): an inlined copy of
    the valve and machine functions, checked against the reference derivative (tests). ``c`` is
    :func:`plant_constants`; ``g_s``, ``g_c`` are T_g's sin(theta) and cos(theta)
    coefficients [kN*m]. The compiled plant (:mod:`plant_emulator.jit`) runs this function."""
    (beta_v0, D_mp, D_m, b_c, F_c, w_s, C_im, C_em1, C_em2, p_ref, Ps, Kq, d_lin,
     inv_sqrt_lin, p_rel, G_rel, G_ac, wn2, two_zeta_wn) = c
    xc = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
    if xc >= 0.0:
        d1, d2 = Ps - p1, p2 - p_ref
    else:
        d1, d2 = p1 - p_ref, Ps - p2
    # ssqrt, linearised for |dp| < dp_linear (valve.ssqrt)
    s1 = (math.sqrt(d1) if d1 >= d_lin else (-math.sqrt(-d1) if d1 <= -d_lin
                                             else d1 * inv_sqrt_lin))
    s2 = (math.sqrt(d2) if d2 >= d_lin else (-math.sqrt(-d2) if d2 <= -d_lin
                                             else d2 * inv_sqrt_lin))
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
        T = D_mp * (p1 - p2) - I_dot * w - b_c * w - F_c * math.tanh(w / w_s)  # eq. (1)
        if g_s != 0.0 or g_c != 0.0:
            T += g_s * math.sin(theta) + g_c * math.cos(theta)  # T_g, Table 2
        dw = T / I
        Q1 -= D_m * w
        Q2 += D_m * w
    return (dtheta, dw, beta_v0 * Q1, beta_v0 * Q2, v, wn2 * (x_cmd - x) - two_zeta_wn * v)


def rk4_step(
    c: tuple[float, ...], locked_rotor: bool, I0: float, I1: float, I2: float, Id0: float,
    Id1: float, Id2: float, gs0: float, gs1: float, gs2: float, gc: float, x_cmd: float,
    h: float, th: float, w: float, p1: float, p2: float, x: float, v: float,
) -> tuple[float, float, float, float, float, float, bool]:
    """One classic RK4 step of ``h`` [s] with the inertia, its rate and the gravity moment at
    the step's start, middle and end (``I0, I1, I2`` ...); then the spool's mechanical stops.
    Returns the new state and whether the spool is at a stop."""
    f = derivative_values
    h2 = 0.5 * h
    a = f(c, locked_rotor, I0, Id0, gs0, gc, x_cmd, th, w, p1, p2, x, v)
    b = f(c, locked_rotor, I1, Id1, gs1, gc, x_cmd,
          th + h2 * a[0], w + h2 * a[1], p1 + h2 * a[2], p2 + h2 * a[3],
          x + h2 * a[4], v + h2 * a[5])
    d_ = f(c, locked_rotor, I1, Id1, gs1, gc, x_cmd,
           th + h2 * b[0], w + h2 * b[1], p1 + h2 * b[2], p2 + h2 * b[3],
           x + h2 * b[4], v + h2 * b[5])
    d = f(c, locked_rotor, I2, Id2, gs2, gc, x_cmd,
          th + h * d_[0], w + h * d_[1], p1 + h * d_[2], p2 + h * d_[3],
          x + h * d_[4], v + h * d_[5])
    h6 = h / 6.0
    th += h6 * (a[0] + 2.0 * (b[0] + d_[0]) + d[0])
    w += h6 * (a[1] + 2.0 * (b[1] + d_[1]) + d[1])
    p1 += h6 * (a[2] + 2.0 * (b[2] + d_[2]) + d[2])
    p2 += h6 * (a[3] + 2.0 * (b[3] + d_[3]) + d[3])
    x += h6 * (a[4] + 2.0 * (b[4] + d_[4]) + d[4])
    v += h6 * (a[5] + 2.0 * (b[5] + d_[5]) + d[5])
    at_stop = False
    if x >= 1.0:  # mechanical stops: hold at the stop, no velocity into it
        x = 1.0
        v = v if v < 0.0 else 0.0
        at_stop = True
    elif x <= -1.0:
        x = -1.0
        v = v if v > 0.0 else 0.0
        at_stop = True
    return th, w, p1, p2, x, v, at_stop


def advance_kernel(
    pc: np.ndarray, locked_rotor: bool, grid: np.ndarray, k0: int, n_steps: int, n0: int,
    gc: float, x_cmd_fresh: float, t_expire: float, h: float, s: np.ndarray,
) -> None:
    """``n_steps`` RK4 steps from step index ``n0`` in place on ``s`` = (theta, omega, p1, p2,
    x_v, v_v, relief-open time, spool-at-stop time, then Q1, Q2 at the end): what
    :meth:`Plant.step` does that many
    times. ``grid`` rows: I, I', gravity moment on the chunk's half-step grid (step n0 starts
    at column ``k0``); ``pc`` = :func:`plant_constants` as an array; the valve command
    ``x_cmd_fresh`` holds while ``n h <= t_expire`` (the watchdog), then 0. Compiled by
    :mod:`plant_emulator.jit`."""
    c = (pc[0], pc[1], pc[2], pc[3], pc[4], pc[5], pc[6], pc[7], pc[8], pc[9], pc[10],
         pc[11], pc[12], pc[13], pc[14], pc[15], pc[16], pc[17], pc[18])
    p_relief = pc[14]
    th, w, p1, p2, x, v = s[0], s[1], s[2], s[3], s[4], s[5]
    relief, sat = s[6], s[7]
    for i in range(n_steps):
        k = k0 + 2 * i
        x_cmd = x_cmd_fresh if (n0 + i) * h <= t_expire else 0.0  # watchdog
        th, w, p1, p2, x, v, at_stop = rk4_step(
            c, locked_rotor, grid[0, k], grid[0, k + 1], grid[0, k + 2], grid[1, k],
            grid[1, k + 1], grid[1, k + 2], grid[2, k], grid[2, k + 1], grid[2, k + 2], gc,
            x_cmd, h, th, w, p1, p2, x, v)
        if at_stop:
            sat += h
        if p1 > p_relief or p2 > p_relief:
            relief += h
    s[0], s[1], s[2], s[3], s[4], s[5] = th, w, p1, p2, x, v
    s[6], s[7] = relief, sat
    s[8], s[9] = orifice_values(x, p1, p2, pc[11], pc[10], pc[9], pc[12])  # for truth()
    k = k0 + 2 * n_steps  # the next step's start (the last column at a chunk's end)
    s[10], s[11], s[12] = grid[0, k], grid[1, k], grid[2, k]


def orifice_values(x_v: float, p1: float, p2: float, Kq: float, Ps: float, p_ref: float,
                   dp_linear: float) -> tuple[float, float]:
    """:func:`plant_emulator.valve.orifice_flows` on plain numbers (the same operations,
    through the same :func:`~plant_emulator.valve.signed_root`), for the compiled step."""
    x = min(max(x_v, -1.0), 1.0)
    k = Kq * x
    if x >= 0.0:
        return k * signed_root(Ps - p1, dp_linear), k * signed_root(p2 - p_ref, dp_linear)
    return k * signed_root(p1 - p_ref, dp_linear), k * signed_root(Ps - p2, dp_linear)
