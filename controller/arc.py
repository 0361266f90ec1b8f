"""The adaptive robust swing controller (ARC), paper eqs. (14)-(28), as settled in docs/spec/arc.md.

One step (``ARCController.step``), all in the paper's Table 1 units:

1. inertia terms ``I_c, I_cb`` and derivatives from the SVF on sampled q (controller.inertia);
2. desired trajectory ``(w_d, w_d', w_d'')`` from eq. (7) (controller.trajectory);
3. Step 1, :func:`step1`: ``P_Ld`` (eqs. 14, 16, 20); Step 2, :func:`step2`: ``Q_Ld``
   (eqs. 22, 24, 28);
4. valve inversion ``Q_Ld -> u -> (i_a, i_b)`` (controller.valve);
5. adaptation, :func:`adaptation_function` and :func:`adapt` (eq. 23):
   ``b^ <- clip(b^ + dt Gamma tau, beta_min, beta_max)`` (explicit Euler, then the
   discontinuous projection onto Table 3's bounds), used from the next step on.

Each piece is a pure function of numbers (tested against its equation); the controller only
holds the state (trajectory, SVF, estimates) and calls them in order.

Time: :meth:`reset` initialises from the first measurement (eq. 27). The first :meth:`step`
whose ``m.t`` equals the reset time evaluates that same instant (no trajectory/SVF advance), so
Theorem 1c's ``e_w(0) = e_p(0) = 0`` is visible in the first command; every other call
advances everything by one control period ``dt_s``.

The step never raises for finite inputs: divisions are guarded (``I_c b3^ + I_cb b5^`` is kept
positive, ``I^`` floored), no ``**`` (overflow gives inf, not an exception), and a non-finite
adaptation function skips that step's update so the estimates stay finite and in bounds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from controller.inertia import InertiaTermsFilter
from controller.model import MachineModel
from controller.params import ControllerParams
from controller.trajectory import TrajectoryGenerator, initial_acceleration
from controller.types import Command, Diagnostics, Measurement
from controller.valve import ValveInverter

#: Table 3: b_c^ = F_c^ = 0 -> T_loss^ = 0 [kN*m]; C_im^ = C_em^ = 0 -> Q_loss^ = 0 [L/min]
T_LOSS_HAT = 0.0
Q_LOSS_HAT = 0.0

NAN = math.nan

Vec6 = tuple[float, float, float, float, float, float]
Terms6 = tuple[float, float, float, float, float, float]  #: I_c, I_cb and their 1st/2nd rates


class ControllerFrontEnd:
    """What every swing controller shares: trajectory generator, SVF + inertia terms, valve."""

    def __init__(self, params: ControllerParams, machine: MachineModel | None = None) -> None:
        self.params = params
        self.traj = TrajectoryGenerator(params)
        self.inertia = InertiaTermsFilter(params, machine)
        self.valve = ValveInverter(params)
        self._t_reset: float | None = None
        self._terms: tuple[float, float, float, float, float, float] = (NAN,) * 6

    def reset_front(self, m: Measurement, b1_hat: float, b2_hat: float) -> None:
        """SVF at rest at ``m.q``; trajectory initialised by eq. (27) with the given estimates."""
        terms = self.inertia.reset(m.q)
        self._terms = terms
        I_c, I_cb, I_c_dot, I_cb_dot = terms[0], terms[1], terms[2], terms[3]
        Ih = I_c + I_cb * b1_hat
        Ih_dot = I_c_dot + I_cb_dot * b1_hat
        a0 = initial_acceleration(
            self.params.D_mp, m.p1 - m.p2, Ih, Ih_dot, m.omega, T_LOSS_HAT, b2_hat
        )  # eq. (27)
        self.traj.reset(m.omega, a0)  # eq. (27): w_d(0) = w(0); w_d'(0) clipped to +-A
        self._t_reset = m.t

    def advance_front(
        self, m: Measurement
    ) -> tuple[tuple[float, float, float, float, float, float], tuple[float, float, float]]:
        """Advance SVF and trajectory to ``m`` (not on the reset sample); return both outputs."""
        if self._t_reset is not None and abs(m.t - self._t_reset) < 0.5 * self.params.dt_s:
            self._t_reset = None  # the reset sample itself: evaluate without advancing
            return self._terms, self.traj.output
        self._t_reset = None
        self._terms = self.inertia.step(m.q)
        return self._terms, self.traj.step(m.omega_input)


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
          D_mp: float, k_w: float, C_s1: float) -> Step1:
    """Desired load pressure from the velocity error, eqs. (14), (16), (20), and the partial
    derivatives of ``P_Ld`` that eq. (22) uses. Units: rad/s, 1000 kg*m^2, kN*m, bar."""
    I_c, I_cb, I_c1, I_cb1, I_c2, I_cb2 = terms
    Ih = I_c + I_cb * b1
    Ih1 = I_c1 + I_cb1 * b1
    Ih2 = I_c2 + I_cb2 * b1
    e_w = w - w_d
    e_w2 = e_w * e_w
    P_Lda = (Ih1 * w_d + Ih * wd1 + T_LOSS_HAT - b2 - k_w * I_c * e_w) / D_mp  # eq. (14)
    P_Lds = -C_s1 * e_w2 * e_w / D_mp  # eq. (20)
    phi_w1 = -(I_cb1 * w_d + I_cb * wd1)  # eq. (16)
    dP_dw = -(k_w * I_c + 3.0 * C_s1 * e_w2) / D_mp
    dP_dt = (
        Ih2 * w_d + 2.0 * Ih1 * wd1 + Ih * wd2 - k_w * I_c1 * e_w + k_w * I_c * wd1
        + 3.0 * C_s1 * e_w2 * wd1
    ) / D_mp
    dP_db1 = (I_cb1 * w_d + I_cb * wd1) / D_mp  # = -phi_w1 / D_mp
    dP_db2 = -1.0 / D_mp
    return Step1(e_w, P_Lda + P_Lds, P_Lds, phi_w1, dP_dw, dP_dt, dP_db1, dP_db2)


def step2(s1: Step1, w: float, P_L: float, terms: Terms6, beta_hat: Vec6, g: Gains) -> Step2:
    """Desired load flow from the pressure error, eqs. (22), (24), (28)."""
    I_c, I_cb, I_c1, I_cb1, _, _ = terms
    b1, b2, b3, b4, b5, b6 = beta_hat
    D_mp = g.D_mp
    Ih = I_c + I_cb * b1
    Ih1 = I_c1 + I_cb1 * b1
    e_w, dP_dw, dP_dt = s1.e_w, s1.dP_dw, s1.dP_dt
    e_p = P_L - s1.P_Ld
    IPLd = dP_dw * (D_mp * P_L - Ih1 * w - T_LOSS_HAT + b2) + Ih * dP_dt  # eq. (22)
    a2c = -(1.0 / g.w_p) * D_mp * e_w - I_c * b4 - I_cb * b6 + IPLd  # eq. (22)
    den = I_c * b3 + I_cb * b5
    if not den >= g.den_floor:
        den = g.den_floor
    a2cq = (a2c - g.k_p * I_c * e_p) / den  # eq. (22)
    phi_p = (
        dP_dw * I_cb1 * w - I_cb * dP_dt,
        -dP_dw,
        I_c * a2cq,
        I_c,
        I_cb * a2cq,
        I_cb,
    )  # eq. (22)
    Q_Lda = g.D_m * w + Q_LOSS_HAT + a2cq  # eq. (24)
    g1, g2 = g.Gamma[0], g.Gamma[1]  # DRC: Gamma = 0 drops the adaptation terms
    bM = g.beta_M
    s_w = g1 * abs(s1.dP_db1) * abs(s1.phi_w1) + g2 * abs(s1.dP_db2)
    s_p = g1 * abs(s1.dP_db1) * abs(phi_p[0]) + g2 * abs(s1.dP_db2) * abs(phi_p[1])
    s_M = (
        abs(phi_p[0]) * bM[0] + abs(phi_p[1]) * bM[1] + abs(phi_p[2]) * bM[2]
        + abs(phi_p[3]) * bM[3] + abs(phi_p[4]) * bM[4] + abs(phi_p[5]) * bM[5]
    )
    robust_gain = (
        g.C_s2 * s_w * s_w + g.C_s3 * s_p - g.C_s4 * I_c + g.C_s5 * s_M * s_M
    )  # braces of eq. (28)
    Q_Lds = -robust_gain * e_p  # eq. (28)
    return Step2(e_p, phi_p, Q_Lda, Q_Lds, robust_gain)


def adaptation_function(s1: Step1, s2: Step2, w_p: float) -> Vec6:
    """``tau`` of eq. (23): ``tau = phi_w e_w + w_p phi_p e_p`` with ``phi_w = (phi_w1, 1, 0,
    0, 0, 0)`` (eqs. 16 and 22)."""
    e_w, phi_w1, phi_p = s1.e_w, s1.phi_w1, s2.phi_p
    wpe = w_p * s2.e_p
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

    @classmethod
    def of(cls, p: ControllerParams, adapt: bool = True) -> Gains:
        return cls(
            D_mp=p.D_mp, D_m=p.D_m, k_w=p.k_w, k_p=p.k_p, w_p=p.w_p, C_s1=p.C_s1,
            C_s2=p.C_s2, C_s3=p.C_s3, C_s4=p.C_s4 if p.include_Cs4 else 0.0, C_s5=p.C_s5,
            Gamma=tuple(p.Gamma) if adapt else (0.0,) * 6,  # type: ignore[arg-type]
            beta_M=p.beta_M, den_floor=p.I_min * p.beta_min[2],
        )


class ARCController(ControllerFrontEnd):
    """ARC (``adapt=True``) or, with ``adapt=False`` (Gamma = 0), the DRC of the paper."""

    def __init__(
        self,
        params: ControllerParams,
        machine: MachineModel | None = None,
        adapt: bool = True,
    ) -> None:
        super().__init__(params, machine)
        self.adapt = adapt
        self.nominal = params
        self.gains = Gains.of(params, adapt)
        self.feedback_scale = 1.0
        self.beta_hat: list[float] = list(params.beta_hat_0)

    def set_feedback_scale(self, scale: float) -> None:
        """Scale the feedback gains ``k_w`` (eq. 14) and ``k_p`` (eq. 22) by ``scale``; the
        robust gains follow from eq. (28)'s formulas. Theorem 1 holds for any k_w, k_p > 0,
        so any positive scale keeps the proof; lower gains trade tracking for delay margin
        (docs/tuning.md: 0.5 holds to ~10 ms of loop delay instead of ~5 ms)."""
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"feedback scale must be > 0, got {scale!r}")
        p = self.nominal
        self.params = dataclasses.replace(p, k_w=p.k_w * scale, k_p=p.k_p * scale)
        self.gains = Gains.of(self.params, self.adapt)
        self.feedback_scale = scale

    def reset(self, m: Measurement) -> None:
        """Estimates to their initial values (docs/spec/arc.md), SVF at rest, trajectory by
        eq. (27)."""
        self.beta_hat = list(self.params.beta_hat_0)
        self.reset_front(m, self.beta_hat[0], self.beta_hat[1])

    def step(self, m: Measurement) -> Command:
        """One control period: measurement in, solenoid currents and diagnostics out."""
        p = self.params
        g = self.gains
        terms, (w_d, wd1, wd2) = self.advance_front(m)
        bh = self.beta_hat
        b = (bh[0], bh[1], bh[2], bh[3], bh[4], bh[5])
        w = float(m.omega)
        p1, p2 = float(m.p1), float(m.p2)
        P_L = p1 - p2
        s1 = step1(w, w_d, wd1, wd2, terms, b[0], b[1], g.D_mp, g.k_w, g.C_s1)
        s2 = step2(s1, w, P_L, terms, b, g)
        Q_Ld = s2.Q_Ld
        u, _ = self.valve.flow_to_spool(Q_Ld, p1, p2, float(m.Ps))
        i_a, i_b = self.valve.spool_to_currents(u)
        if self.adapt:
            adapt(bh, adaptation_function(s1, s2, g.w_p), g.Gamma, p.dt_s, p.beta_min,
                  p.beta_max)
        diag = Diagnostics(
            omega_d=w_d,
            omega_d_dot=wd1,
            omega_d_ddot=wd2,
            e_w=s1.e_w,
            P_L=P_L,
            P_Ld=s1.P_Ld,
            P_Lds=s1.P_Lds,
            e_p=s2.e_p,
            Q_Ld=Q_Ld,
            Q_Lda=s2.Q_Lda,
            Q_Lds=s2.Q_Lds,
            robust_gain=s2.robust_gain,
            u=u,
            beta_hat=b,  # the estimates this step used
        )
        return Command(i_a_mA=i_a, i_b_mA=i_b, diag=diag)
