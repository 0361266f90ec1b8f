"""One controller step as a single function of plain numbers: what :mod:`controller.jit`
compiles with numba, so a step costs one call instead of dozens.

The kernels hold no equations of their own: they call the same pure functions the Python
classes use, in the same order (front end: :func:`controller.inertia.svf_update`,
:func:`controller.model.inertia_terms_arrays`, :func:`controller.trajectory.advance_trajectory`;
ARC: :func:`controller.arc_law.step1_values`, :func:`~controller.arc_law.step2_values`,
:func:`~controller.arc_law.tau_values`, :func:`~controller.arc_law.adapt_values`; valve:
:func:`controller.valve.invert_flow`, :func:`~controller.valve.currents_of_spool`).
Compiled, they give the plain-Python path's numbers (``tests/controller/test_compiled.py``
checks both to 1e-12 on random states; in practice they agree to the last bit).

State goes in and comes out as numbers (the classes keep it in their usual attributes, so
``ctrl.traj``, ``ctrl.beta_hat``, ``ctrl.integral`` ... behave as before); the constants of a
controller are one read-only float array (:func:`arc_constants`, :func:`pi_constants`, index
names below).

This module imports no numba: it is plain Python and runs as such when numba is absent
or switched off (``SWING_HIL_JIT=0``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.arc_law import (
    adapt_values,
    loss_hat_values,
    step1_values,
    step2_values,
    tau_values,
)
from controller.inertia import svf_update
from controller.model import inertia_terms_arrays
from controller.trajectory import advance_trajectory
from controller.valve import currents_of_spool, invert_flow

if TYPE_CHECKING:  # pragma: no cover
    from controller.arc_law import Gains
    from controller.inertia import InertiaTermsFilter
    from controller.params import ControllerParams
    from controller.trajectory import TrajectoryGenerator
    from controller.valve import ValveInverter

F6 = tuple[float, float, float, float, float, float]
F3 = tuple[float, float, float]

# -- index names of the constants array ------------------------------------------------------
# front end (shared by ARC and PI)
TRAJ_A, TRAJ_J, TRAJ_H, TRAJ_C1, TRAJ_C2 = 0, 1, 2, 3, 4
SVF_A11, SVF_A12, SVF_A21, SVF_A22, SVF_B1, SVF_B2, SVF_C0, SVF_C1 = 5, 6, 7, 8, 9, 10, 11, 12
V_KQ, V_PS, V_PREF, V_LIN, V_FLOOR, V_IDB, V_ISPAN = 13, 14, 15, 16, 17, 18, 19
DT = 20
FRONT = 21
# ARC (after the front end)
D_MP, D_M, K_W, K_P, W_P, C_S1, C_S2, C_S3, C_S4, C_S5, DEN_FLOOR = range(FRONT, FRONT + 11)
GAMMA = FRONT + 11  #: 6 adaptation rates
BETA_M = GAMMA + 6  #: 6 bound widths
LO = BETA_M + 6  #: 6 lower bounds
HI = LO + 6  #: 6 upper bounds
T_BC, T_FC, T_WS = HI + 6, HI + 7, HI + 8  #: friction of T_loss^ on w_d (Gains.T_b_c ...)
ARC_SIZE = HI + 9
# PI (after the front end)
PI_KP, PI_KI, PI_FF = FRONT, FRONT + 1, FRONT + 2
PI_SIZE = FRONT + 3


def _front_constants(traj: TrajectoryGenerator, inertia: InertiaTermsFilter,
                     valve: ValveInverter, dt: float, size: int) -> np.ndarray:
    c = np.zeros(size)
    c[TRAJ_A:TRAJ_C2 + 1] = (traj.A, traj.J, traj._h, traj._c1, traj._c2)
    svf = inertia.svf
    c[SVF_A11:SVF_A22 + 1] = svf._Ad
    c[SVF_B1:SVF_B2 + 1] = svf._Bd
    c[SVF_C0], c[SVF_C1] = svf._c0, svf._c1
    c[V_KQ:V_ISPAN + 1] = (valve.Kq, valve.Ps, valve.p_ref, valve._lin, valve._floor,
                           valve._i_db, valve._i_span)
    c[DT] = dt
    return c


def arc_constants(p: ControllerParams, g: Gains, traj: TrajectoryGenerator,
                  inertia: InertiaTermsFilter, valve: ValveInverter) -> np.ndarray:
    """The constants one ARC/DRC step reads (read-only array, index names above)."""
    c = _front_constants(traj, inertia, valve, p.dt_s, ARC_SIZE)
    c[D_MP:DEN_FLOOR + 1] = (g.D_mp, g.D_m, g.k_w, g.k_p, g.w_p, g.C_s1, g.C_s2, g.C_s3,
                             g.C_s4, g.C_s5, g.den_floor)
    c[GAMMA:GAMMA + 6] = g.Gamma
    c[BETA_M:BETA_M + 6] = g.beta_M
    c[LO:LO + 6] = p.beta_min
    c[HI:HI + 6] = p.beta_max
    c[T_BC], c[T_FC], c[T_WS] = g.T_b_c, g.T_F_c, g.T_w_s
    c.setflags(write=False)
    return c


def pi_constants(p: ControllerParams, traj: TrajectoryGenerator, inertia: InertiaTermsFilter,
                 valve: ValveInverter, Kp: float, Ki: float, ff: float) -> np.ndarray:
    """The constants one PI step reads (read-only array, index names above)."""
    c = _front_constants(traj, inertia, valve, p.dt_s, PI_SIZE)
    c[PI_KP], c[PI_KI], c[PI_FF] = Kp, Ki, ff
    c.setflags(write=False)
    return c


def _six(c: np.ndarray, i: int) -> F6:
    return (c[i], c[i + 1], c[i + 2], c[i + 3], c[i + 4], c[i + 5])


def front_kernel(
    x1: float, x2: float, x3: float, v1: float, v2: float, v3: float, tw: float, ta: float,
    tj: float, q1: float, q2: float, q3: float, omega_input: float, c: np.ndarray, n_sub: int,
    raw: bool, tables: np.ndarray, n_c: int,
) -> tuple[F3, F3, F6, F3]:
    """What ``ControllerFrontEnd.advance_front`` does on a sample that is not the reset one:
    the SVF on ``q``, the inertia terms (on ``q`` itself with ``raw``), one trajectory period.
    Returns ``(svf x, svf x', terms, (w_d, w_d', w_d''))``."""
    a11, a12, a21, a22 = c[SVF_A11], c[SVF_A12], c[SVF_A21], c[SVF_A22]
    b1, b2, c0, c1 = c[SVF_B1], c[SVF_B2], c[SVF_C0], c[SVF_C1]
    x1, v1, acc1 = svf_update(x1, v1, q1, a11, a12, a21, a22, b1, b2, c0, c1)
    x2, v2, acc2 = svf_update(x2, v2, q2, a11, a12, a21, a22, b1, b2, c0, c1)
    x3, v3, acc3 = svf_update(x3, v3, q3, a11, a12, a21, a22, b1, b2, c0, c1)
    if raw:
        terms = inertia_terms_arrays(q1, q2, q3, v1, v2, v3, acc1, acc2, acc3, tables, n_c)
    else:
        terms = inertia_terms_arrays(x1, x2, x3, v1, v2, v3, acc1, acc2, acc3, tables, n_c)
    traj = advance_trajectory(tw, ta, tj, omega_input, c[TRAJ_A], c[TRAJ_J], c[TRAJ_H],
                              c[TRAJ_C1], c[TRAJ_C2], n_sub)
    return (x1, x2, x3), (v1, v2, v3), terms, traj


def arc_kernel(
    advance: bool, adapt: bool,
    x1: float, x2: float, x3: float, v1: float, v2: float, v3: float,
    tw: float, ta: float, tj: float, terms: F6, beta: F6,
    omega: float, p1: float, p2: float, Ps: float, q1: float, q2: float, q3: float,
    omega_input: float, c: np.ndarray, n_sub: int, raw: bool, tables: np.ndarray, n_c: int,
    d_hat: float, r_hat: float, m_hat: float,
) -> tuple[Any, ...]:
    """One ARC (``adapt``) or DRC step, as ``ARCController.step`` computes it.

    In: SVF state ``x, v``, trajectory state ``(w_d, w_d', w_d'')``, the inertia terms of
    the previous step, the estimates ``beta`` this step uses, the measurement, the constants.
    ``advance`` False evaluates the reset sample itself (no SVF/trajectory advance).
    Out, flat: the new SVF ``x`` (3) and ``x'`` (3), trajectory (3), ``terms`` (a 6-tuple),
    the new estimates (a 6-tuple), then the diagnostics ``w_d, w_d', w_d'', e_w, P_L, P_Ld,
    P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, robust_gain, u, i_a, i_b``.
    """
    if advance:
        (x1, x2, x3), (v1, v2, v3), terms, (tw, ta, tj) = front_kernel(
            x1, x2, x3, v1, v2, v3, tw, ta, tj, q1, q2, q3, omega_input, c, n_sub, raw,
            tables, n_c)
    w_d, wd1, wd2 = tw, ta, tj
    P_L = p1 - p2
    T_hat, T_hat_dot = loss_hat_values(w_d, wd1, terms, c[T_BC], c[T_FC], c[T_WS], d_hat,
                                       r_hat, m_hat)
    e_w, P_Ld, P_Lds, phi_w1, dP_dw, dP_dt, dP_db1, dP_db2 = step1_values(
        omega, w_d, wd1, wd2, terms, beta[0], beta[1], c[D_MP], c[K_W], c[C_S1], T_hat,
        T_hat_dot)
    e_p, phi_p, Q_Lda, Q_Lds, robust_gain = step2_values(
        e_w, P_Ld, phi_w1, dP_dw, dP_dt, dP_db1, dP_db2, omega, P_L, terms, beta, c[D_MP],
        c[D_M], c[K_P], c[W_P], c[DEN_FLOOR], c[GAMMA], c[GAMMA + 1], _six(c, BETA_M),
        c[C_S2], c[C_S3], c[C_S4], c[C_S5], T_hat)
    Q_Ld = Q_Lda + Q_Lds
    u, _u_raw = invert_flow(Q_Ld, p1, p2, Ps, c[V_KQ], c[V_PS], c[V_PREF], c[V_LIN],
                            c[V_FLOOR])
    i_a, i_b = currents_of_spool(u, c[V_IDB], c[V_ISPAN])
    new_beta = beta
    if adapt:
        tau = tau_values(e_w, phi_w1, e_p, phi_p, c[W_P])
        new_beta = adapt_values(beta, tau, _six(c, GAMMA), c[DT], _six(c, LO), _six(c, HI))
    return (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, new_beta, w_d, wd1, wd2, e_w, P_L,
            P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, robust_gain, u, i_a, i_b)


def pi_kernel(
    advance: bool, conditional: bool,
    x1: float, x2: float, x3: float, v1: float, v2: float, v3: float,
    tw: float, ta: float, tj: float, terms: F6, integral: float,
    omega: float, p1: float, p2: float, Ps: float, q1: float, q2: float, q3: float,
    omega_input: float, c: np.ndarray, n_sub: int, raw: bool, tables: np.ndarray, n_c: int,
) -> tuple[Any, ...]:
    """One PI step, as ``PIController.step`` computes it (see :func:`arc_kernel`).

    Out, flat: SVF ``x``, ``x'``, trajectory (3 each), ``terms``, the new integral, then the
    diagnostics ``w_d, w_d', w_d'', e_w, P_L, Q_Ld, u, i_a, i_b``.
    """
    if advance:
        (x1, x2, x3), (v1, v2, v3), terms, (tw, ta, tj) = front_kernel(
            x1, x2, x3, v1, v2, v3, tw, ta, tj, q1, q2, q3, omega_input, c, n_sub, raw,
            tables, n_c)
    w_d, wd1, wd2 = tw, ta, tj
    e = w_d - omega
    Q_Ld = c[PI_FF] * w_d + c[PI_KP] * e + c[PI_KI] * integral
    u, u_raw = invert_flow(Q_Ld, p1, p2, Ps, c[V_KQ], c[V_PS], c[V_PREF], c[V_LIN],
                           c[V_FLOOR])
    i_a, i_b = currents_of_spool(u, c[V_IDB], c[V_ISPAN])
    saturated_further = abs(u_raw) >= 1.0 and e * u_raw > 0.0
    if math.isfinite(e) and not (conditional and saturated_further):
        integral += e * c[DT]
    return (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, integral, w_d, wd1, wd2, omega - w_d,
            p1 - p2, Q_Ld, u, i_a, i_b)
