"""One ARC-N step as a single function of plain numbers (what :mod:`controller.jit` compiles):
the measurement conditioning of :mod:`controller.arc_n`, ARC's own kernel
(:func:`controller.kernels.arc_kernel`) on the conditioned measurement (with the delay
prediction: on the states predicted to the instant the command reaches the valve, by the
observers' own models; :mod:`controller.arc_n` item 8), then ARC-N's rules after the law
(bounded robust gain, leakage, rest park, reversal band).

Like :mod:`controller.kernels` it holds no equations of its own: the filters are the pure
functions the classes of :mod:`controller.observer` step through
(:func:`~controller.observer.notch_update`, :func:`~controller.observer.pair_average_update`,
:func:`~controller.observer.observer_update`, :func:`~controller.observer.observer_update3`,
:func:`~controller.observer.payload_update`, :func:`~controller.observer.pressure_update`),
in the order :meth:`controller.arc_n.ARCNController._step` calls them, so the compiled step
gives the plain-Python step's numbers (``tests/controller/test_compiled_arc_n.py``).

State: one float array (layout ``S_*`` below), owned by the controller; the filter objects
keep their state in slices of it (their ``state`` argument), so the compiled and the Python
step share one state and nothing is copied per step. Constants: one read-only float array
(:func:`arc_n_constants`, layout ``N_*``).

This module imports no numba (plain Python when numba is absent or switched off).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.kernels import (
    F6,
    V_FLOOR,
    V_IDB,
    V_ISPAN,
    V_KQ,
    V_LIN,
    V_PREF,
    V_PS,
    arc_kernel,
    front_kernel,
)
from controller.observer import (
    PayloadObserver,
    VelocityObserver,
    notch_update,
    observer_update,
    observer_update3,
    pair_average_update,
    payload_update,
    pressure_update,
)
from controller.valve import currents_of_spool, invert_flow

# -- the state array --------------------------------------------------------------------------
S_OBS = 0  #: velocity observer (w, d, r) or payload observer (w, d, r, m, 4 x 4 covariance)
S_OBS_SIZE = PayloadObserver.STATE_SIZE  #: the larger of the two observers' states
S_NOTCH = S_OBS + S_OBS_SIZE  #: three ripple notches (a, b, k) for p1, p2, Ps
S_AVG = S_NOTCH + 9  #: three pair averages (the previous sample) for p1, p2, Ps
S_POBS = S_AVG + 3  #: pressure observer (P_hat, x, v, u)
S_PL_LAST = S_POBS + 4  #: load pressure of the previous sample [bar]
S_SIGN = S_PL_LAST + 1  #: sign of the last non-zero spool command (0: none yet)
S_PARKED = S_SIGN + 1  #: 1 while parked at rest
S_REST_HELD = S_PARKED + 1  #: commands held at 0 while parked
S_REV_HELD = S_REST_HELD + 1  #: commands held at 0 by the reversal band
S_DIST = S_REV_HELD + 1  #: (d^, r^, m^) of the loss feedforward
S_TAU = S_DIST + 3  #: delay prediction horizon [s] (ARCNController.set_loop_delay; 0: off)
S_U_PREV = S_TAU + 1  #: the spool command before the last one [-] (the valve's for tau)
S_SIZE = S_U_PREV + 1

# -- the constants array ----------------------------------------------------------------------
OBS_NONE, OBS_PAYLOAD = 0, 4  #: N_OBS_KIND; 2 and 3 are the velocity observer's order
N_OBS_KIND, N_L1, N_L2, N_L3, N_BC, N_FC, N_WS, N_MLO, N_MHI = range(9)
N_Q = 9  #: payload observer's process noise, 16 numbers row by row
N_NOTCH = N_Q + 16  #: 1 when the notches are on
N_NOTCH_WDT, N_NOTCH_MU, N_AVG = N_NOTCH + 1, N_NOTCH + 2, N_NOTCH + 3
N_POBS = N_AVG + 1  #: 1 when the pressure observer is on
(N_PO_L, N_PO_H, N_PO_N, N_PO_BETA3, N_PO_DM, N_PO_KQ, N_PO_PREF, N_PO_LIN, N_PO_WN,
 N_PO_ZETA, N_PO_CLOSS) = range(N_POBS + 1, N_POBS + 12)
(N_GAIN_MAX, N_C_IM, N_C_EM, N_U_BAND, N_U_REST, N_REST_LOAD, N_REST_OMEGA, N_DIST_FF, N_DT,
 N_D_MP) = range(N_PO_CLOSS + 1, N_PO_CLOSS + 11)
N_SIZE = N_D_MP + 1


def arc_n_constants(ctrl: Any) -> np.ndarray:
    """The constants one ARC-N step reads, from the controller's filters and options
    (read-only array, layout ``N_*``). ``ctrl`` is a :class:`controller.arc_n.ARCNController`
    (not imported: it imports this module)."""
    p = ctrl.params
    c = np.zeros(N_SIZE)
    obs = ctrl.observer
    if isinstance(obs, PayloadObserver):
        c[N_OBS_KIND] = OBS_PAYLOAD
        c[N_BC], c[N_FC], c[N_WS] = obs.b_c, obs.F_c, obs.w_s
        c[N_MLO], c[N_MHI] = obs.m_lo, obs.m_hi
        c[N_Q:N_Q + 16] = obs.Q.ravel()
    elif isinstance(obs, VelocityObserver):
        c[N_OBS_KIND] = obs.order
        c[N_L1], c[N_L2], c[N_L3] = obs.l1, obs.l2, obs.l3
        c[N_BC], c[N_FC], c[N_WS] = obs.b_c, obs.F_c, obs.w_s
    else:
        c[N_WS] = 1.0  # unused; keeps every constant finite
    if ctrl._notch is not None:
        n = ctrl._notch[0]
        c[N_NOTCH], c[N_NOTCH_WDT], c[N_NOTCH_MU] = 1.0, n.w_dt, n.mu
    c[N_AVG] = 1.0 if ctrl._avg is not None else 0.0
    po = ctrl.p_observer
    if po is not None:
        c[N_POBS] = 1.0
        c[N_PO_L:N_PO_CLOSS + 1] = (po.l, po.h, po.n, po.beta3, po.D_m, po.Kq, po.p_ref,
                                    po.lin, po.wn, po.zeta, po.C_loss)
    c[N_GAIN_MAX], c[N_C_IM], c[N_C_EM] = ctrl.gain_max, ctrl.C_im, ctrl.C_em
    c[N_U_BAND], c[N_U_REST] = ctrl.u_band, ctrl.u_rest_band
    c[N_REST_LOAD], c[N_REST_OMEGA] = ctrl.rest_load_max, ctrl.rest_omega_d
    c[N_DIST_FF] = 1.0 if p.disturbance_feedforward else 0.0
    c[N_DT], c[N_D_MP] = p.dt_s, p.D_mp
    c.setflags(write=False)
    return c


def condition_kernel(reset_sample: bool, omega: float, p1: float, p2: float, Ps: float,
                     terms: F6, b1: float, cn: np.ndarray, s: np.ndarray
                     ) -> tuple[float, float, float, float]:
    """:meth:`controller.arc_n.ARCNController.conditioned` on numbers: the ``(w, p1, p2, Ps)``
    the law sees this period (``terms`` and ``b1`` those of the previous step), the filter
    states in ``s`` updated in place."""
    if cn[N_NOTCH] != 0.0 and not reset_sample:
        wdt, mu = cn[N_NOTCH_WDT], cn[N_NOTCH_MU]
        i = S_NOTCH
        p1, s[i], s[i + 1], s[i + 2] = notch_update(s[i], s[i + 1], s[i + 2], p1, wdt, mu)
        i = S_NOTCH + 3
        p2, s[i], s[i + 1], s[i + 2] = notch_update(s[i], s[i + 1], s[i + 2], p2, wdt, mu)
        i = S_NOTCH + 6
        Ps, s[i], s[i + 1], s[i + 2] = notch_update(s[i], s[i + 1], s[i + 2], Ps, wdt, mu)
    if cn[N_AVG] != 0.0 and not reset_sample:
        p1, s[S_AVG] = pair_average_update(s[S_AVG], p1)
        p2, s[S_AVG + 1] = pair_average_update(s[S_AVG + 1], p2)
        Ps, s[S_AVG + 2] = pair_average_update(s[S_AVG + 2], Ps)
    w = omega
    kind = int(cn[N_OBS_KIND])
    if kind != OBS_NONE:
        if not reset_sample:
            # eq. (1) over the last period with the inertia terms and payload estimate the
            # law used in it; the load pressure at mid-period is the pair mean
            P_L, last = p1 - p2, s[S_PL_LAST]
            P_mid = 0.5 * (P_L + last) if math.isfinite(last) else P_L
            D_mp, dt = cn[N_D_MP], cn[N_DT]
            if kind == OBS_PAYLOAD:
                payload_update(s[S_OBS:S_OBS + S_OBS_SIZE],
                               cn[N_Q:N_Q + 16], omega, P_mid, terms[0], terms[1], terms[2],
                               terms[3], D_mp, dt, cn[N_BC], cn[N_FC], cn[N_WS], cn[N_MLO],
                               cn[N_MHI])
            else:
                Ih, Ih1 = terms[0] + terms[1] * b1, terms[2] + terms[3] * b1
                if kind == 3:
                    s[S_OBS], s[S_OBS + 1], s[S_OBS + 2] = observer_update3(
                        s[S_OBS], s[S_OBS + 1], s[S_OBS + 2], omega, P_mid, Ih, Ih1, D_mp, dt,
                        cn[N_L1], cn[N_L2], cn[N_L3], cn[N_BC], cn[N_FC], cn[N_WS])
                else:
                    s[S_OBS], s[S_OBS + 1] = observer_update(
                        s[S_OBS], s[S_OBS + 1], omega, P_mid, Ih, Ih1, D_mp, dt, cn[N_L1],
                        cn[N_L2], cn[N_BC], cn[N_FC], cn[N_WS])
        w = s[S_OBS]
    s[S_PL_LAST] = p1 - p2
    if cn[N_POBS] != 0.0 and not reset_sample:
        # the law sees the observed load pressure; the mean (p1 + p2)/2 stays measured
        P_meas = p1 - p2
        i = S_POBS
        tau = s[S_TAU]
        if tau > 0.0:
            # the valve got the last command tau after its sample: the one before it for the
            # first tau of the period, then the last one (docs/tuning.md, "The delay
            # prediction")
            h = cn[N_PO_H]
            n_a = math.ceil(tau / h)
            ok, P, x, v = pressure_update(
                s[i], s[i + 1], s[i + 2], s[S_U_PREV], P_meas, 0.5 * (p1 + p2), Ps, w, 0.0,
                tau / n_a, n_a, cn[N_PO_BETA3], cn[N_PO_DM], cn[N_PO_KQ], cn[N_PO_PREF],
                cn[N_PO_LIN], cn[N_PO_WN], cn[N_PO_ZETA], cn[N_PO_CLOSS])
            if ok:
                rest = cn[N_DT] - tau
                n_b = math.ceil(rest / h)
                ok, P, x, v = pressure_update(
                    P, x, v, s[i + 3], P_meas, 0.5 * (p1 + p2), Ps, w, cn[N_PO_L], rest / n_b,
                    n_b, cn[N_PO_BETA3], cn[N_PO_DM], cn[N_PO_KQ], cn[N_PO_PREF],
                    cn[N_PO_LIN], cn[N_PO_WN], cn[N_PO_ZETA], cn[N_PO_CLOSS])
        else:
            ok, P, x, v = pressure_update(
                s[i], s[i + 1], s[i + 2], s[i + 3], P_meas, 0.5 * (p1 + p2), Ps, w, cn[N_PO_L],
                cn[N_PO_H], int(cn[N_PO_N]), cn[N_PO_BETA3], cn[N_PO_DM], cn[N_PO_KQ],
                cn[N_PO_PREF], cn[N_PO_LIN], cn[N_PO_WN], cn[N_PO_ZETA], cn[N_PO_CLOSS])
        if ok:
            s[i], s[i + 1], s[i + 2] = P, x, v
        else:  # PressureObserver.reset(P_meas)
            P = P_meas
            s[i] = P_meas if math.isfinite(P_meas) else 0.0
            s[i + 1] = s[i + 2] = s[i + 3] = 0.0
        d = 0.5 * (P_meas - P)
        p1, p2 = p1 - d, p2 + d
    return w, p1, p2, Ps


def arc_n_kernel(
    advance: bool, adapt: bool,
    x1: float, x2: float, x3: float, v1: float, v2: float, v3: float,
    tw: float, ta: float, tj: float, terms: F6, beta: F6,
    omega: float, p1: float, p2: float, Ps: float, q1: float, q2: float, q3: float,
    omega_input: float, c: np.ndarray, n_sub: int, raw: bool, tables: np.ndarray, n_c: int,
    cn: np.ndarray, s: np.ndarray,
) -> tuple[Any, ...]:
    """One ARC-N step (``adapt``: ARC, else DRC), as ``ARCNController.step`` computes it.

    In: as :func:`controller.kernels.arc_kernel` (the raw measurement), without the
    disturbance (it comes from the observer in ``s``), plus the ARC-N constants ``cn`` and
    state ``s`` (updated in place). Out: :func:`~controller.kernels.arc_kernel`'s tuple, the
    diagnostics those of the command ARC-N sends (``P_L`` the conditioned load pressure; with
    the delay prediction ``e_w``, ``P_L``, ``P_Ld``, ``e_p`` those the law saw ``tau`` ahead,
    ``w_d`` and its rates the trajectory's at the sample)."""
    w, p1, p2, Ps = condition_kernel(not advance, omega, p1, p2, Ps, terms, beta[0], cn, s)
    if cn[N_DIST_FF] != 0.0:
        kind = int(cn[N_OBS_KIND])
        if kind == OBS_PAYLOAD:
            s[S_DIST], s[S_DIST + 1], s[S_DIST + 2] = s[S_OBS + 1], s[S_OBS + 2], s[S_OBS + 3]
        elif kind == OBS_NONE:
            s[S_DIST], s[S_DIST + 1], s[S_DIST + 2] = 0.0, 0.0, 0.0
        else:
            s[S_DIST], s[S_DIST + 1], s[S_DIST + 2] = s[S_OBS + 1], s[S_OBS + 2], beta[0]
    u_rest = cn[N_U_REST]
    at_rest = u_rest > 0.0 and omega_input == 0.0 and abs(tw) < cn[N_REST_OMEGA]
    parked = at_rest and s[S_PARKED] != 0.0
    tau = s[S_TAU]
    if tau > 0.0 and advance:
        # the law on the states tau ahead, when this command reaches the valve (delay
        # prediction): the front end advances here, the law evaluates the shifted instant
        (x1, x2, x3), (v1, v2, v3), terms, (tw, ta, tj) = front_kernel(
            x1, x2, x3, v1, v2, v3, tw, ta, tj, q1, q2, q3, omega_input, c, n_sub, raw,
            tables, n_c)
        # the load pressure by the pressure observer's model with the command in flight (the
        # last one), from its state now
        dP = 0.0
        if cn[N_POBS] != 0.0:
            i = S_POBS
            n_p = math.ceil(tau / cn[N_PO_H])
            ok, P, _x, _v = pressure_update(
                s[i], s[i + 1], s[i + 2], s[i + 3], 0.0, 0.5 * (p1 + p2), Ps, w, 0.0,
                tau / n_p, n_p, cn[N_PO_BETA3], cn[N_PO_DM], cn[N_PO_KQ], cn[N_PO_PREF],
                cn[N_PO_LIN], cn[N_PO_WN], cn[N_PO_ZETA], cn[N_PO_CLOSS])
            if ok:
                dP = P - s[i]
        # the velocity by the velocity observer's model of eq. (1) on the mean load pressure
        # of now and then, plus its disturbance (and that one's rate)
        kind = int(cn[N_OBS_KIND])
        m_o, d_o, r_o = beta[0], 0.0, 0.0
        if kind == OBS_PAYLOAD:
            m_o, d_o, r_o = s[S_OBS + 3], s[S_OBS + 1], s[S_OBS + 2]
        elif kind != OBS_NONE:
            d_o = s[S_OBS + 1]
            if kind == 3:
                r_o = s[S_OBS + 2]
        Ih = terms[0] + terms[1] * m_o
        if Ih < 1e-9:  # max(Ih, 1e-9): a NaN stays NaN
            Ih = 1e-9
        Ih1 = terms[2] + terms[3] * m_o
        T_f = 0.0
        if kind != OBS_NONE:
            T_f = cn[N_BC] * w + cn[N_FC] * math.tanh(w / cn[N_WS])  # Table 2's friction
        a_o = (cn[N_D_MP] * (p1 - p2 + 0.5 * dP) - Ih1 * w - T_f) / Ih + d_o  # eq. (1)
        w = w + tau * a_o + 0.5 * tau * tau * r_o
        p1, p2 = p1 + 0.5 * dP, p2 - 0.5 * dP
        # the desired trajectory and the inertia terms tau ahead (w_d'' and I'' held)
        h2 = 0.5 * tau * tau
        twp, tap = tw + tau * ta + h2 * tj, ta + tau * tj
        tp = (terms[0] + tau * terms[2] + h2 * terms[4], terms[1] + tau * terms[3] + h2 * terms[5],
              terms[2] + tau * terms[4], terms[3] + tau * terms[5], terms[4], terms[5])
        (x1, x2, x3, v1, v2, v3, _tw, _ta, _tj, _tp, new_beta, w_d, wd1, wd2, e_w, P_L, P_Ld,
         P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, i_a, i_b) = arc_kernel(
            False, adapt and not parked, x1, x2, x3, v1, v2, v3, twp, tap, tj, tp, beta, w, p1,
            p2, Ps, q1, q2, q3, omega_input, c, n_sub, raw, tables, n_c, s[S_DIST],
            s[S_DIST + 1], s[S_DIST + 2])
        w_d, wd1, wd2 = tw, ta, tj  # the trajectory of this sample (the runs' e_w)
    else:
        (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, new_beta, w_d, wd1, wd2, e_w, P_L, P_Ld,
         P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, i_a, i_b) = arc_kernel(
            advance, adapt and not parked, x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, beta, w,
            p1, p2, Ps, q1, q2, q3, omega_input, c, n_sub, raw, tables, n_c, s[S_DIST],
            s[S_DIST + 1], s[S_DIST + 2])
    held = False
    if at_rest:
        # the park decides on the law's own u, before the leakage term
        limit = 2.0 * u_rest if parked else u_rest
        parked = math.isfinite(u) and abs(P_Ld) < cn[N_REST_LOAD] and abs(u) < limit
        if parked:
            s[S_REST_HELD] += 1.0
            held = True
    s[S_PARKED] = 1.0 if parked else 0.0
    if not held:
        gain_max, C_im, C_em = cn[N_GAIN_MAX], cn[N_C_IM], cn[N_C_EM]
        bound = gain_max > 0.0 and rg > gain_max
        if bound or C_im > 0.0 or C_em > 0.0:
            if bound:
                rg = gain_max
                Q_Lds = -rg * e_p  # eq. (28), braces bounded
            PLc = p1 - p2
            Q_Lda = Q_Lda + (C_im * PLc + 0.5 * C_em * PLc)  # eq. (24), Q_loss^ of Table 2
            Q_Ld = Q_Lda + Q_Lds
            u, _u_raw = invert_flow(Q_Ld, p1, p2, Ps, c[V_KQ], c[V_PS], c[V_PREF], c[V_LIN],
                                    c[V_FLOOR])
            i_a, i_b = currents_of_spool(u, c[V_IDB], c[V_ISPAN])
        if math.isfinite(u) and abs(u) > 1e-9:
            sign = 1.0 if u > 0.0 else -1.0
            if sign != s[S_SIGN] and abs(u) < cn[N_U_BAND]:  # a reversal, or no direction yet
                s[S_REV_HELD] += 1.0
                held = True
            else:
                s[S_SIGN] = sign
    if held:
        u, i_a, i_b = 0.0, 0.0, 0.0
    if cn[N_POBS] != 0.0:  # the pressure observer is told the command sent
        s[S_U_PREV] = s[S_POBS + 3]
        s[S_POBS + 3] = u if math.isfinite(u) else 0.0
    return (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, new_beta, w_d, wd1, wd2, e_w, P_L,
            P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, i_a, i_b)
