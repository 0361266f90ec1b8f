"""The adaptive robust swing controller (ARC), paper eqs. (14)-(28), as settled in docs/spec/arc.md.

One step (``ARCController.step``), all in the paper's Table 1 units:

1. inertia terms ``I_c, I_cb`` and derivatives from the SVF on sampled q (controller.inertia);
2. desired trajectory ``(w_d, w_d', w_d'')`` from eq. (7) (controller.trajectory);
3. Step 1, :func:`~controller.arc_law.step1`: ``P_Ld`` (eqs. 14, 16, 20); Step 2,
   :func:`~controller.arc_law.step2`: ``Q_Ld`` (eqs. 22, 24, 28);
4. valve inversion ``Q_Ld -> u -> (i_a, i_b)`` (controller.valve);
5. adaptation, :func:`~controller.arc_law.adaptation_function` and
   :func:`~controller.arc_law.adapt` (eq. 23):
   ``b^ <- clip(b^ + dt Gamma tau, beta_min, beta_max)`` (explicit Euler, then the
   discontinuous projection onto Table 3's bounds), used from the next step on.

Each piece is a pure function of numbers in :mod:`controller.arc_law` (tested against its
equation); the controller only holds the state (trajectory, SVF, estimates) and calls them in order.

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

import numpy as np

from controller import jit, kernels
from controller.arc_law import (
    T_LOSS_HAT,
    Gains,
    adapt,
    adaptation_function,
    loss_hat_values,
    step1,
    step2,
)
from controller.inertia import InertiaTermsFilter
from controller.model import MachineModel, inertia_tables
from controller.params import ControllerParams
from controller.retune import ARC_LIVE_FIELDS, check_live
from controller.trajectory import TrajectoryGenerator, initial_acceleration
from controller.types import Command, Diagnostics, Measurement, new_command, new_diagnostics
from controller.valve import ValveInverter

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
        self._jit = jit.kernels()  # compiled (or loaded from numba's cache) here, not in step
        self._consts: tuple[object, ...] = ()  # (the objects the constants came from, array)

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
        if not self._front_advances(m):
            return self._terms, self.traj.output
        self._terms = self.inertia.step(m.q)
        return self._terms, self.traj.step(m.omega_input)

    def __getstate__(self) -> dict[str, object]:
        """Picklable and copyable as before: the compiled kernels are not part of the state
        (they are fetched again, from this process's cache, on unpickling)."""
        state = dict(self.__dict__)
        state["_jit"] = None
        state["_consts"] = ()
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._jit = jit.kernels()

    def _front_advances(self, m: Measurement) -> bool:
        """False (once) for the reset sample itself: it is evaluated without advancing."""
        t_reset = self._t_reset
        self._t_reset = None
        return t_reset is None or not abs(m.t - t_reset) < 0.5 * self.params.dt_s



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
        #: (d^ [rad/s^2], r^ [rad/s^3], m^ [1000 kg]) of an observer's disturbance for
        #: T_loss^ (:func:`loss_hat_values`); zeros but in ARC-N with the disturbance feedforward
        self.disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)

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

    #: the fields :meth:`set_params` takes while running (controller.retune)
    live_fields = ARC_LIVE_FIELDS

    def set_params(self, params: ControllerParams) -> None:
        """Take a new parameter set between two steps, without a reset: the gains of
        eq. (14), (22), (28) and the adaptation rates of eq. (23) change from the next step on
        (the long-delay scale of :meth:`set_feedback_scale` kept); the trajectory, the SVF and
        the estimates go on as they are. :class:`~controller.retune.RetuneError` (nothing
        changed) when the set changes any field outside :attr:`live_fields`."""
        check_live(self.nominal, params, self.live_fields)
        scale = self.feedback_scale
        self.nominal = params
        self.params = (params if scale == 1.0 else dataclasses.replace(
            params, k_w=params.k_w * scale, k_p=params.k_p * scale))
        self.gains = Gains.of(self.params, self.adapt)

    def reset(self, m: Measurement) -> None:
        """Estimates to their initial values (docs/spec/arc.md), SVF at rest, trajectory by
        eq. (27)."""
        self.beta_hat = list(self.params.beta_hat_0)
        self.reset_front(m, self.beta_hat[0], self.beta_hat[1])

    def step(self, m: Measurement) -> Command:
        """One control period: measurement in, solenoid currents and diagnostics out."""
        if self._jit is not None:
            return self._step_compiled(m)
        return self._step_python(m)

    def _constants(self) -> np.ndarray:
        """The kernel's constants, rebuilt when params, gains or a front-end part changed."""
        c = self._consts
        if (c and c[0] is self.params and c[1] is self.gains and c[2] is self.traj
                and c[3] is self.inertia and c[4] is self.valve):
            return c[5]  # type: ignore[return-value]
        arr = kernels.arc_constants(self.params, self.gains, self.traj, self.inertia,
                                    self.valve)
        tables, n_c = inertia_tables(self.inertia._est._machine)
        self._consts = (self.params, self.gains, self.traj, self.inertia, self.valve, arr,
                        tables, n_c)
        return arr

    def _step_compiled(self, m: Measurement) -> Command:
        """:meth:`_step_python` in one compiled call (controller.kernels.arc_kernel)."""
        t_reset = self._t_reset  # _front_advances(m), inline
        if t_reset is None:
            advance = True
        else:
            self._t_reset = None
            advance = not abs(m.t - t_reset) < 0.5 * self.params.dt_s
        k = self._consts  # _constants(), inline for the common case
        if (k and k[0] is self.params and k[1] is self.gains and k[2] is self.traj
                and k[3] is self.inertia and k[4] is self.valve):
            c = k[5]
        else:
            c = self._constants()
        bh = self.beta_hat
        b = (bh[0], bh[1], bh[2], bh[3], bh[4], bh[5])
        svf, tr, q = self.inertia.svf, self.traj, m.q
        x, v = svf.x, svf.v
        (x1, x2, x3, v1, v2, v3, tr.w, tr.a, tr.j, self._terms, new_b, w_d, wd1, wd2, e_w, P_L,
         P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, i_a, i_b) = self._jit.arc(  # type: ignore[union-attr]
            advance, self.adapt, x[0], x[1], x[2], v[0], v[1], v[2], tr.w, tr.a, tr.j,
            self._terms, b, m.omega, m.p1, m.p2, m.Ps, q[0], q[1], q[2], m.omega_input, c,
            tr._n, self.inertia._raw, self._consts[6], self._consts[7], *self.disturbance)
        x[0], x[1], x[2] = x1, x2, x3
        v[0], v[1], v[2] = v1, v2, v3
        if self.adapt:
            bh[:] = new_b
        return new_command(i_a, i_b, new_diagnostics(
            w_d, wd1, wd2, e_w, P_L, P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, b))

    def _step_python(self, m: Measurement) -> Command:
        """The step in plain Python, piece by piece (the reference the kernel follows)."""
        p = self.params
        g = self.gains
        terms, (w_d, wd1, wd2) = self.advance_front(m)
        bh = self.beta_hat
        b = (bh[0], bh[1], bh[2], bh[3], bh[4], bh[5])
        w = float(m.omega)
        p1, p2 = float(m.p1), float(m.p2)
        P_L = p1 - p2
        T_hat, T_hat_dot = loss_hat_values(w_d, wd1, terms, g.T_b_c, g.T_F_c, g.T_w_s,
                                           *self.disturbance)  # T_loss^ of eq. (14)
        s1 = step1(w, w_d, wd1, wd2, terms, b[0], b[1], g.D_mp, g.k_w, g.C_s1, T_hat, T_hat_dot)
        s2 = step2(s1, w, P_L, terms, b, g, T_hat)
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
