"""The ARC law in the paper's pieces, each a pure function of numbers (docs/spec/arc.md):
Step 1, :func:`step1` (eqs. 14, 16, 20: the desired load pressure), Step 2, :func:`step2`
(eqs. 22, 24, 28: the desired load flow), the adaptation, :func:`adaptation_function` and
:func:`adapt` (eq. 23), the loss feedforward :func:`loss_hat_values` and the gains of one step
(:class:`Gains`). The ``*_values`` twins return plain tuples: what the compiled controller
step (:mod:`controller.kernels`, compiled by :mod:`controller.jit`) calls, so the Python
classes (:mod:`controller.arc`) and the kernels share one source of every equation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.params import ControllerParams

#: Table 3: b_c^ = F_c^ = 0 -> T_loss^ = 0 [kN*m]; C_im^ = C_em^ = 0 -> Q_loss^ = 0 [L/min]
T_LOSS_HAT = 0.0
Q_LOSS_HAT = 0.0

NAN = math.nan

Vec6 = tuple[float, float, float, float, float, float]
Terms6 = tuple[float, float, float, float, float, float]  #: I_c, I_cb and their 1st/2nd rates


@dataclass(frozen=True, slots=True)
class Step1:
    """Step 1 of the design: the desired load pressure and what Step 2 needs of it."""

    e_w: float  #: velocity error w - w_d [rad/s]
    P_Ld: float  #: desired load pressure P_Lda + P_Lds, eqs. (14) + (20) [bar]
    P_Lds: float  #: its robust part, eq. (20) [bar]
    phi_w1: float  #: regressor of b1 in the velocity error dynamics, eq. (16)
    dP_dw: float  #: dP_Ld/dw [bar/(rad/s)]
    dP_dt: float  #: the computable part of dP_Ld/dt [bar/s]
    dP_db1: float  #: dP_Ld/db1
    dP_db2: float  #: dP_Ld/db2


@dataclass(frozen=True, slots=True)
class Step2:
    """Step 2 of the design: the desired load flow."""

    e_p: float  #: pressure error P_L - P_Ld [bar]
    phi_p: Vec6  #: regressor of the pressure error dynamics, eq. (22)
    Q_Lda: float  #: model-based flow, eq. (24) [L/min]
    Q_Lds: float  #: robust flow, eq. (28) [L/min]
    robust_gain: float  #: the braces of eq. (28) [(L/min)/bar]

    @property
    def Q_Ld(self) -> float:
        """Desired load flow Q_Lda + Q_Lds [L/min]."""
        return self.Q_Lda + self.Q_Lds


def step1(w: float, w_d: float, wd1: float, wd2: float, terms: Terms6, b1: float, b2: float,
          D_mp: float, k_w: float, C_s1: float, T_hat: float = T_LOSS_HAT,
          T_hat_dot: float = 0.0) -> Step1:
    """Desired load pressure from the velocity error, eqs. (14), (16), (20), and the partial
    derivatives of ``P_Ld`` that eq. (22) uses. ``T_hat`` is ``T_loss^`` of eq. (14) and
    ``T_hat_dot`` its rate (Table 3: 0; ARC-N's loss feedforward: :func:`loss_hat_values`).
    Units: rad/s, 1000 kg*m^2, kN*m, kN*m/s, bar."""
    return Step1(*step1_values(w, w_d, wd1, wd2, terms, b1, b2, D_mp, k_w, C_s1, T_hat,
                               T_hat_dot))


def step1_values(w: float, w_d: float, wd1: float, wd2: float, terms: Terms6, b1: float,
                 b2: float, D_mp: float, k_w: float, C_s1: float, T_hat: float,
                 T_hat_dot: float
                 ) -> tuple[float, float, float, float, float, float, float, float]:
    """:func:`step1` as a plain tuple in :class:`Step1`'s field order (what the compiled
    controller step calls; :mod:`controller.jit`)."""
    I_c, I_cb, I_c1, I_cb1, I_c2, I_cb2 = terms
    Ih = I_c + I_cb * b1
    Ih1 = I_c1 + I_cb1 * b1
    Ih2 = I_c2 + I_cb2 * b1
    e_w = w - w_d
    e_w2 = e_w * e_w
    P_Lda = (Ih1 * w_d + Ih * wd1 + T_hat - b2 - k_w * I_c * e_w) / D_mp  # eq. (14)
    P_Lds = -C_s1 * e_w2 * e_w / D_mp  # eq. (20)
    phi_w1 = -(I_cb1 * w_d + I_cb * wd1)  # eq. (16)
    dP_dw = -(k_w * I_c + 3.0 * C_s1 * e_w2) / D_mp
    dP_dt = (
        Ih2 * w_d + 2.0 * Ih1 * wd1 + Ih * wd2 - k_w * I_c1 * e_w + k_w * I_c * wd1
        + 3.0 * C_s1 * e_w2 * wd1 + T_hat_dot
    ) / D_mp
    dP_db1 = (I_cb1 * w_d + I_cb * wd1) / D_mp  # = -phi_w1 / D_mp
    dP_db2 = -1.0 / D_mp
    return e_w, P_Lda + P_Lds, P_Lds, phi_w1, dP_dw, dP_dt, dP_db1, dP_db2


def step2(s1: Step1, w: float, P_L: float, terms: Terms6, beta_hat: Vec6, g: Gains,
          T_hat: float = T_LOSS_HAT) -> Step2:
    """Desired load flow from the pressure error, eqs. (22), (24), (28); ``T_hat`` as in
    :func:`step1`."""
    return Step2(*step2_values(
        s1.e_w, s1.P_Ld, s1.phi_w1, s1.dP_dw, s1.dP_dt, s1.dP_db1, s1.dP_db2, w, P_L, terms,
        beta_hat, g.D_mp, g.D_m, g.k_p, g.w_p, g.den_floor, g.Gamma[0], g.Gamma[1], g.beta_M,
        g.C_s2, g.C_s3, g.C_s4, g.C_s5, T_hat))


def step2_values(e_w: float, P_Ld: float, phi_w1: float, dP_dw: float, dP_dt: float,
                 dP_db1: float, dP_db2: float, w: float, P_L: float, terms: Terms6,
                 beta_hat: Vec6, D_mp: float, D_m: float, k_p: float, w_p: float,
                 den_floor: float, g1: float, g2: float, bM: Vec6, C_s2: float, C_s3: float,
                 C_s4: float, C_s5: float, T_hat: float
                 ) -> tuple[float, Vec6, float, float, float]:
    """:func:`step2` on plain numbers (Step 1's values, the gains of :class:`Gains`; ``g1``,
    ``g2`` the first two adaptation rates), returning :class:`Step2`'s fields as a tuple
    (what the compiled controller step calls; :mod:`controller.jit`)."""
    I_c, I_cb, I_c1, I_cb1, _, _ = terms
    b1, b2, b3, b4, b5, b6 = beta_hat
    Ih = I_c + I_cb * b1
    Ih1 = I_c1 + I_cb1 * b1
    e_p = P_L - P_Ld
    IPLd = dP_dw * (D_mp * P_L - Ih1 * w - T_hat + b2) + Ih * dP_dt  # eq. (22)
    a2c = -(1.0 / w_p) * D_mp * e_w - I_c * b4 - I_cb * b6 + IPLd  # eq. (22)
    den = I_c * b3 + I_cb * b5
    if not den >= den_floor:
        den = den_floor
    a2cq = (a2c - k_p * I_c * e_p) / den  # eq. (22)
    phi_p = (
        dP_dw * I_cb1 * w - I_cb * dP_dt,
        -dP_dw,
        I_c * a2cq,
        I_c,
        I_cb * a2cq,
        I_cb,
    )  # eq. (22)
    Q_Lda = D_m * w + Q_LOSS_HAT + a2cq  # eq. (24)
    # DRC: Gamma = 0 (g1 = g2 = 0) drops the adaptation terms
    s_w = g1 * abs(dP_db1) * abs(phi_w1) + g2 * abs(dP_db2)
    s_p = g1 * abs(dP_db1) * abs(phi_p[0]) + g2 * abs(dP_db2) * abs(phi_p[1])
    s_M = (
        abs(phi_p[0]) * bM[0] + abs(phi_p[1]) * bM[1] + abs(phi_p[2]) * bM[2]
        + abs(phi_p[3]) * bM[3] + abs(phi_p[4]) * bM[4] + abs(phi_p[5]) * bM[5]
    )
    robust_gain = (
        C_s2 * s_w * s_w + C_s3 * s_p - C_s4 * I_c + C_s5 * s_M * s_M
    )  # braces of eq. (28)
    Q_Lds = -robust_gain * e_p  # eq. (28)
    return e_p, phi_p, Q_Lda, Q_Lds, robust_gain


def adaptation_function(s1: Step1, s2: Step2, w_p: float) -> Vec6:
    """``tau`` of eq. (23): ``tau = phi_w e_w + w_p phi_p e_p`` with ``phi_w = (phi_w1, 1, 0,
    0, 0, 0)`` (eqs. 16 and 22)."""
    return tau_values(s1.e_w, s1.phi_w1, s2.e_p, s2.phi_p, w_p)


def tau_values(e_w: float, phi_w1: float, e_p: float, phi_p: Vec6, w_p: float) -> Vec6:
    """:func:`adaptation_function` on plain numbers (compiled in the controller step)."""
    wpe = w_p * e_p
    return (
        e_w * phi_w1 + wpe * phi_p[0],
        e_w + wpe * phi_p[1],
        wpe * phi_p[2],
        wpe * phi_p[3],
        wpe * phi_p[4],
        wpe * phi_p[5],
    )


def adapt(beta_hat: list[float], tau: Vec6, Gamma: Vec6, dt: float, lo: Vec6, hi: Vec6
          ) -> None:
    """Eq. (23) in place: ``b^ <- Proj(b^ + dt Gamma tau)``, explicit Euler followed by the
    discontinuous projection onto ``[beta_min, beta_max]``. A non-finite ``tau`` skips the
    update (the estimates stay finite and in bounds)."""
    if not all(math.isfinite(t) for t in tau):
        return
    for i in range(6):
        b = beta_hat[i] + dt * Gamma[i] * tau[i]  # eq. (23)
        beta_hat[i] = lo[i] if b < lo[i] else (hi[i] if b > hi[i] else b)


def _project(b: float, lo: float, hi: float) -> float:
    return lo if b < lo else (hi if b > hi else b)


def adapt_values(b: Vec6, tau: Vec6, Gamma: Vec6, dt: float, lo: Vec6, hi: Vec6) -> Vec6:
    """:func:`adapt` returning the new estimates instead of updating a list (the same
    arithmetic; what the compiled controller step calls)."""
    for t in tau:
        if not math.isfinite(t):
            return b
    return (
        _project(b[0] + dt * Gamma[0] * tau[0], lo[0], hi[0]),  # eq. (23)
        _project(b[1] + dt * Gamma[1] * tau[1], lo[1], hi[1]),
        _project(b[2] + dt * Gamma[2] * tau[2], lo[2], hi[2]),
        _project(b[3] + dt * Gamma[3] * tau[3], lo[3], hi[3]),
        _project(b[4] + dt * Gamma[4] * tau[4], lo[4], hi[4]),
        _project(b[5] + dt * Gamma[5] * tau[5], lo[5], hi[5]),
    )


def loss_hat_values(w_d: float, wd1: float, terms: Terms6, b_c: float, F_c: float,
                    w_s: float, d_hat: float, r_hat: float, m_hat: float
                    ) -> tuple[float, float]:
    """``T_loss^`` of eq. (14) and its rate, ``(T_hat, T_hat')`` [kN*m, kN*m/s], for ARC-N's
    loss feedforward (docs/tuning.md §5): Table 2's friction on the desired trajectory,
    ``b_c w_d + F_c tanh(w_d / w_s)``, minus the disturbance torque a velocity observer
    estimates, ``(I_c + I_cb m^) d^`` (``d^`` [rad/s^2], its rate ``r^`` [rad/s^3], the
    observer's payload ``m^`` [1000 kg]). All zero gives Table 3's ``T_loss^ = 0`` exactly."""
    I_c, I_cb, I_c1, I_cb1, _, _ = terms
    th = math.tanh(w_d / w_s)
    T_f = b_c * w_d + F_c * th  # Table 2's friction at w_d
    T_f_dot = (b_c + F_c * (1.0 - th * th) / w_s) * wd1
    Io = I_c + I_cb * m_hat  # the observer's inertia (eq. 8)
    Io1 = I_c1 + I_cb1 * m_hat
    T_hat = T_LOSS_HAT + T_f - Io * d_hat
    T_hat_dot = T_f_dot - (Io1 * d_hat + Io * r_hat)
    return T_hat, T_hat_dot


@dataclass(frozen=True, slots=True)
class Gains:
    """The gains and bounds one ARC step uses (from ControllerParams, eq. 28's formulas)."""

    D_mp: float
    D_m: float
    k_w: float
    k_p: float
    w_p: float
    C_s1: float
    C_s2: float
    C_s3: float
    C_s4: float
    C_s5: float
    Gamma: Vec6
    beta_M: Vec6
    den_floor: float  #: smallest admissible I_c b3^ + I_cb b5^
    #: friction of T_loss^ on w_d (ARC-N's friction feedforward; 0 = Table 3's T_loss^ = 0)
    T_b_c: float = 0.0  #: viscous [kN*m/(rad/s)]
    T_F_c: float = 0.0  #: Coulomb [kN*m]
    T_w_s: float = 1e-3  #: width of its smooth sign [rad/s]

    @classmethod
    def of(cls, p: ControllerParams, adapt: bool = True) -> Gains:
        ff = p.friction_feedforward
        return cls(
            D_mp=p.D_mp, D_m=p.D_m, k_w=p.k_w, k_p=p.k_p, w_p=p.w_p, C_s1=p.C_s1,
            C_s2=p.C_s2, C_s3=p.C_s3, C_s4=p.C_s4 if p.include_Cs4 else 0.0, C_s5=p.C_s5,
            Gamma=tuple(p.Gamma) if adapt else (0.0,) * 6,  # type: ignore[arg-type]
            beta_M=p.beta_M, den_floor=p.I_min * p.beta_min[2],
            T_b_c=p.observer_b_c if ff else 0.0, T_F_c=p.observer_F_c if ff else 0.0,
            T_w_s=p.observer_w_s,
        )
