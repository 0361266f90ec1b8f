"""The adaptive robust swing controller (ARC), paper eqs. (14)-(28), as settled in ARC.md.

One step (``ARCController.step``), all in the paper's Table 1 units:

1. inertia terms ``I_c, I_cb`` and derivatives from the SVF on sampled q (controller.inertia);
2. desired trajectory ``(w_d, w_d', w_d'')`` from eq. (7) (controller.trajectory);
3. Step 1: ``P_Ld`` (eqs. 14, 16, 20); Step 2: ``Q_Ld`` (eqs. 22, 24, 28);
4. valve inversion ``Q_Ld -> u -> (i_a, i_b)`` (controller.valve);
5. adaptation (23): ``b^ <- clip(b^ + dt Gamma tau, beta_min, beta_max)`` (explicit Euler, then
   the discontinuous projection onto Table 3's bounds), used from the next step on.

Time: :meth:`reset` initialises from the first measurement (eq. 27). The first :meth:`step`
whose ``m.t`` equals the reset time evaluates that same instant (no trajectory/SVF advance), so
Theorem 1c's ``e_w(0) = e_p(0) = 0`` is visible in the first command; every other call
advances everything by one control period ``dt_s``.

The step never raises for finite inputs: divisions are guarded (``I_c b3^ + I_cb b5^`` is kept
positive, ``I^`` floored), no ``**`` (overflow gives inf, not an exception), and a non-finite
adaptation function skips that step's update so the estimates stay finite and in bounds.
"""

from __future__ import annotations

import math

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


class ARCController(ControllerFrontEnd):
    """ARC (``adapt=True``) or, with ``adapt=False`` (Gamma = 0), the DRC of the paper."""

    def __init__(
        self,
        params: ControllerParams,
        machine: MachineModel | None = None,
        adapt: bool = True,
    ) -> None:
        super().__init__(params, machine)
        p = params
        self.adapt = adapt
        self.Gamma = tuple(p.Gamma) if adapt else (0.0,) * 6
        self._lo = tuple(p.beta_min)
        self._hi = tuple(p.beta_max)
        self._bM = p.beta_M
        self._Cs2, self._Cs3, self._Cs5 = p.C_s2, p.C_s3, p.C_s5
        self._Cs4 = p.C_s4 if p.include_Cs4 else 0.0
        # smallest admissible I_c b3^ + I_cb b5^ (both terms >= 0 inside the bounds)
        self._den_floor = p.I_min * p.beta_min[2]
        self.beta_hat: list[float] = list(p.beta_hat_0)
        self.last_phi_p: tuple[float, ...] = (NAN,) * 6  #: phi_p of the last step, eq. (22)

    def reset(self, m: Measurement) -> None:
        """Estimates to their initial values (ARC.md), SVF at rest, trajectory by eq. (27)."""
        self.beta_hat = list(self.params.beta_hat_0)
        self.reset_front(m, self.beta_hat[0], self.beta_hat[1])

    def step(self, m: Measurement) -> Command:
        """One control period: measurement in, solenoid currents and diagnostics out."""
        p = self.params
        terms, (w_d, wd1, wd2) = self.advance_front(m)
        I_c, I_cb, I_c1, I_cb1, I_c2, I_cb2 = terms
        b1, b2, b3, b4, b5, b6 = self.beta_hat
        D_mp, k_w, k_p, w_p, C_s1 = p.D_mp, p.k_w, p.k_p, p.w_p, p.C_s1
        w = float(m.omega)
        p1, p2 = float(m.p1), float(m.p2)
        P_L = p1 - p2

        Ih = I_c + I_cb * b1
        Ih1 = I_c1 + I_cb1 * b1
        Ih2 = I_c2 + I_cb2 * b1

        # ---- Step 1: desired load pressure ----
        e_w = w - w_d
        e_w2 = e_w * e_w
        P_Lda = (Ih1 * w_d + Ih * wd1 + T_LOSS_HAT - b2 - k_w * I_c * e_w) / D_mp  # eq. (14)
        P_Lds = -C_s1 * e_w2 * e_w / D_mp  # eq. (20)
        P_Ld = P_Lda + P_Lds
        phi_w1 = -(I_cb1 * w_d + I_cb * wd1)  # eq. (16)
        dP_dw = -(k_w * I_c + 3.0 * C_s1 * e_w2) / D_mp
        dP_dt = (
            Ih2 * w_d + 2.0 * Ih1 * wd1 + Ih * wd2 - k_w * I_c1 * e_w + k_w * I_c * wd1
            + 3.0 * C_s1 * e_w2 * wd1
        ) / D_mp
        dP_db1 = (I_cb1 * w_d + I_cb * wd1) / D_mp  # = -phi_w1 / D_mp
        dP_db2 = -1.0 / D_mp

        # ---- Step 2: desired flow ----
        e_p = P_L - P_Ld
        IPLd = dP_dw * (D_mp * P_L - Ih1 * w - T_LOSS_HAT + b2) + Ih * dP_dt  # eq. (22)
        a2c = -(1.0 / w_p) * D_mp * e_w - I_c * b4 - I_cb * b6 + IPLd  # eq. (22)
        den = I_c * b3 + I_cb * b5
        if not den >= self._den_floor:
            den = self._den_floor
        a2cq = (a2c - k_p * I_c * e_p) / den  # eq. (22)
        phi_p = (
            dP_dw * I_cb1 * w - I_cb * dP_dt,
            -dP_dw,
            I_c * a2cq,
            I_c,
            I_cb * a2cq,
            I_cb,
        )  # eq. (22)
        self.last_phi_p = phi_p  # for tests and analysis (not part of the command)
        Q_Lda = p.D_m * w + Q_LOSS_HAT + a2cq  # eq. (24)
        g1, g2 = self.Gamma[0], self.Gamma[1]  # DRC: Gamma = 0 drops the adaptation terms
        bM = self._bM
        s_w = g1 * abs(dP_db1) * abs(phi_w1) + g2 * abs(dP_db2)
        s_p = g1 * abs(dP_db1) * abs(phi_p[0]) + g2 * abs(dP_db2) * abs(phi_p[1])
        s_M = (
            abs(phi_p[0]) * bM[0] + abs(phi_p[1]) * bM[1] + abs(phi_p[2]) * bM[2]
            + abs(phi_p[3]) * bM[3] + abs(phi_p[4]) * bM[4] + abs(phi_p[5]) * bM[5]
        )
        robust_gain = (
            self._Cs2 * s_w * s_w + self._Cs3 * s_p - self._Cs4 * I_c + self._Cs5 * s_M * s_M
        )  # braces of eq. (28)
        Q_Lds = -robust_gain * e_p  # eq. (28)
        Q_Ld = Q_Lda + Q_Lds

        # ---- valve ----
        u, _ = self.valve.flow_to_spool(Q_Ld, p1, p2, float(m.Ps))
        i_a, i_b = self.valve.spool_to_currents(u)

        # ---- adaptation, eq. (23): Euler then projection (clip) ----
        if self.adapt:
            wpe = w_p * e_p
            tau = (
                e_w * phi_w1 + wpe * phi_p[0],
                e_w + wpe * phi_p[1],
                wpe * phi_p[2],
                wpe * phi_p[3],
                wpe * phi_p[4],
                wpe * phi_p[5],
            )  # eq. (22)
            if all(math.isfinite(t) for t in tau):
                dt = p.dt_s
                lo, hi, G, bh = self._lo, self._hi, self.Gamma, self.beta_hat
                for i in range(6):
                    b = bh[i] + dt * G[i] * tau[i]  # eq. (23)
                    bh[i] = lo[i] if b < lo[i] else (hi[i] if b > hi[i] else b)

        diag = Diagnostics(
            omega_d=w_d,
            omega_d_dot=wd1,
            omega_d_ddot=wd2,
            e_w=e_w,
            P_L=P_L,
            P_Ld=P_Ld,
            P_Lds=P_Lds,
            e_p=e_p,
            Q_Ld=Q_Ld,
            Q_Lda=Q_Lda,
            Q_Lds=Q_Lds,
            robust_gain=robust_gain,
            u=u,
            beta_hat=(b1, b2, b3, b4, b5, b6),  # the estimates this step used
        )
        return Command(i_a_mA=i_a, i_b_mA=i_b, diag=diag)
