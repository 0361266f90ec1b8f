"""ARC-N: the ARC law of :mod:`controller.arc` on conditioned measurements (docs/tuning.md §5).

The law itself (eqs. 14-28 and the adaptation 23) is unchanged and runs in the same compiled
kernel; what changes is what it is fed and one rule after it (docs/tuning.md §5 states each
against Theorem 1):

1. velocity: the output of an observer of eq. (1) driven by the measured load pressure and
   corrected by the measured velocity at bandwidth ``observer_f_Hz``
   (:class:`controller.observer.VelocityObserver`, orders 2 and 3, or with the payload as a
   fourth state :class:`controller.observer.PayloadObserver`, order 4) replaces the
   measured ``w`` everywhere in the law;
2. pressures, in this order: ``p1``, ``p2`` and ``Ps`` each pass an adaptive notch at the
   pump ripple frequency ``ripple_notch_f_Hz`` (:class:`controller.observer.RippleNotch`)
   when that is > 0, and are each the mean of their last two samples
   (:class:`controller.observer.PairAverage`, a zero at 100 Hz where the 300 Hz pump
   ripple aliases) when ``pressure_pair_average`` is on; then the load pressure
   ``p1 - p2`` the law sees is the estimate of :class:`controller.observer.PressureObserver`
   (the pressure dynamics driven by the controller's own spool command through a nominal
   valve, corrected by the measurement at ``pressure_observer_f_Hz``) when that is > 0,
   while the mean ``(p1 + p2)/2`` and ``Ps`` stay as measured;
3. robust gain: the braces of eq. (28) are bounded by ``robust_gain_max`` when that is > 0
   (``Q_Lds = -min(gain, gain_max) e_p``);
4. leakage: ``Q_loss^`` of eq. (24), which Table 3 sets to 0, is the nominal leakage of
   Table 2, ``Q_loss^ = C_im P_L + C_em (p1 - p2) / 2`` (the spec's ``Q_loss`` with
   ``C_em1 = C_em2``), when ``Q_loss_C_im`` or ``Q_loss_C_em`` is > 0; the adaptation's
   ``b4``, ``b6`` then only learn the rest;

   (3 and 4 change ``Q_Ld``; the flow is then inverted again with the same valve functions)
5. valve reversals: a spool command that would reverse the valve's direction with
   ``|u| < u_reversal_band`` is held at ``u = 0`` (both solenoids off) instead: a
   hysteresis against noise-driven chatter of the two solenoids around zero flow; before the
   valve has a direction (after ``reset``) a command needs ``|u| >= u_reversal_band`` to give
   it one (a first command from the noise would otherwise count as the direction);
6. rest park: at rest (operator neutral, ``|omega_d| < rest_omega_d_rad_s``) with nothing to
   hold (``|P_Ld| < rest_load_max_bar``: unloaded ground; on a slope the law holds the
   house against gravity and is left alone), a command with ``|u| < u_rest_band`` parks the
   valve (``u = 0``) and the adaptation stops (the estimates keep their values: a dead zone
   against adapting on sensor noise); the park ends when the operator commands, when a load
   appears or when the law asks for ``|u| >= 2 u_rest_band``; and at ``reset`` a measured
   ``|w| < rest_omega_d_rad_s`` is taken as standstill (``w_d(0) = 0``, eq. 27 on the
   standstill it reads: otherwise one gyro sample's noise is the trajectory's start);
7. loss feedforward: ``T_loss^`` of eqs. (14) and (22), which Table 3 sets to 0, is Table 2's
   friction on the desired velocity, ``b_c w_d + F_c tanh(w_d / w_s)`` (the observer's
   ``observer_b_c``, ``observer_F_c``, ``observer_w_s``), when ``friction_feedforward`` is
   on, minus the disturbance torque the velocity observer estimates, ``(I_c + I_cb m^) d^``
   (its rate from the observer's ``r^``), when ``disturbance_feedforward`` is on
   (:func:`controller.arc.loss_hat_values`, inside the same kernel; ``b2`` then only learns
   the rest). Without it the law starts every swing with ``b2^ = 0`` against the full
   Coulomb friction, and on a slope ``b2^`` chases the gravity torque as the house turns.
8. delay prediction: told the loop's sample-to-valve delay ``tau`` (:meth:`set_loop_delay`,
   at most ``delay_prediction_max_ms``; the batch loop tells it its delay), the pressure
   observer's nominal spool gets each command ``tau`` after its sample, as the valve does,
   and the law is evaluated at the instant its command reaches the valve: the velocity and
   load pressure predicted ``tau`` ahead by the observers' own models (eq. 1 and the
   pressure dynamics with the command in flight), the desired trajectory and the inertia
   terms ``tau`` ahead (Taylor, ``w_d''`` and ``I''`` held). The trajectory itself, the
   filters and the runs' ``omega_d`` stay at the sample.

Everything else (trajectory, SVF on ``q``, inversion, estimates) is ARC's. With all of them off
ARC-N computes exactly ARC's numbers. The options are the ``[noise]`` table of a parameter
set (``controller/params/arc-n.toml``, the default); :func:`controller.factory.make_controller`
builds this class for ``"arc"`` (and for ``"drc"`` with ``Gamma = 0``) when the set turns any
of them on.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from controller import kernels_arc_n as kn
from controller.arc import ARCController
from controller.model import MachineModel
from controller.observer import (
    PairAverage,
    PayloadObserver,
    PressureObserver,
    RippleNotch,
    VelocityObserver,
    pressure_update,
)
from controller.params import ControllerParams
from controller.types import (
    Command,
    Measurement,
    new_command,
    new_diagnostics,
    new_measurement,
)

#: the pressure observer's sub-steps per control period (0.5 ms at 200 Hz); the delay
#: prediction's horizon is a whole number of them (:meth:`ARCNController.set_loop_delay`)
PRESSURE_SUBSTEPS = 10
_S_TAU = kn.S_TAU  #: (the slot set_loop_delay writes every tick, as a module constant)


class ARCNController(ARCController):
    """ARC (``adapt=True``) or DRC on observer and filter outputs (module doc)."""

    def __init__(self, params: ControllerParams, machine: MachineModel | None = None,
                 adapt: bool = True) -> None:
        #: every piece of ARC-N's own state, one array (layout: controller.kernels_arc_n);
        #: the filters below keep theirs in slices of it, the compiled step updates it
        self._ns = np.zeros(kn.S_SIZE)
        self._ns[kn.S_PL_LAST] = math.nan
        ns = self._ns
        super().__init__(params, machine, adapt)
        f = params.observer_f_Hz
        self.observer: VelocityObserver | PayloadObserver | None = None
        if f > 0.0 and params.observer_order == 4:
            # the payload starts at its upper bound (Table 3's b1max): the observer's inertia
            # is then never below the true one, so the velocity loop closed through the
            # observer model has at most its nominal gain while the payload is learnt
            self.observer = PayloadObserver(
                2.0 * math.pi * f, params.dt_s, 0.0, params.beta_max[0], params.beta_min[0],
                params.beta_max[0], params.observer_b_c, params.observer_F_c,
                params.observer_w_s,
                (params.observer_payload_sigma0 / params.observer_sigma_omega) ** 2,
                state=ns[kn.S_OBS:kn.S_OBS + PayloadObserver.STATE_SIZE])
        elif f > 0.0:
            self.observer = VelocityObserver(
                2.0 * math.pi * f, params.dt_s, params.observer_b_c, params.observer_F_c,
                params.observer_w_s, params.observer_order, params.observer_kalman,
                state=ns[kn.S_OBS:kn.S_OBS + VelocityObserver.STATE_SIZE])
        fp = params.pressure_observer_f_Hz
        self.p_observer = PressureObserver(
            fp, params.dt_s, params.pressure_observer_beta3, params.D_m, params.Kq,
            params.p_ref, params.ssqrt_linear_bar, params.valve_f_n_Hz, params.valve_zeta,
            params.Q_loss_C_im + 0.5 * params.Q_loss_C_em, PRESSURE_SUBSTEPS,
            state=ns[kn.S_POBS:kn.S_POBS + PressureObserver.STATE_SIZE],
        ) if fp > 0.0 else None
        self.gain_max = params.robust_gain_max
        self.C_im, self.C_em = params.Q_loss_C_im, params.Q_loss_C_em
        fr, bw = params.ripple_notch_f_Hz, params.ripple_notch_bandwidth_Hz
        self._notch = tuple(
            RippleNotch(fr, bw, params.dt_s, state=ns[kn.S_NOTCH + 3 * i:kn.S_NOTCH + 3 * i + 3])
            for i in range(3)) if fr > 0.0 else None
        self._avg = tuple(PairAverage(state=ns[kn.S_AVG + i:kn.S_AVG + i + 1])
                          for i in range(3)) if params.pressure_pair_average else None
        self.u_band = params.u_reversal_band
        self.u_rest_band = params.u_rest_band
        self.rest_load_max = params.rest_load_max_bar
        self.rest_omega_d = params.rest_omega_d_rad_s
        #: the longest loop delay the law predicts over (module doc, item 8) [s]; 0 = off
        self.delay_prediction_max_s = params.delay_prediction_max_ms * 1e-3
        self._nconst = kn.arc_n_constants(self)  #: the compiled step's constants

    # the controller's own state, in its slots of the state array
    @property
    def parked(self) -> bool:
        """At rest with the valve parked (u = 0, adaptation frozen)."""
        return bool(self._ns[kn.S_PARKED])

    @parked.setter
    def parked(self, v: bool) -> None:
        self._ns[kn.S_PARKED] = 1.0 if v else 0.0

    @property
    def rest_held(self) -> int:
        """Commands held at 0 while parked."""
        return int(self._ns[kn.S_REST_HELD])

    @rest_held.setter
    def rest_held(self, v: int) -> None:
        self._ns[kn.S_REST_HELD] = v

    @property
    def reversals_held(self) -> int:
        """Commands held at 0 by the reversal band."""
        return int(self._ns[kn.S_REV_HELD])

    @reversals_held.setter
    def reversals_held(self, v: int) -> None:
        self._ns[kn.S_REV_HELD] = v

    @property
    def _P_L_last(self) -> float:
        """Load pressure of the previous sample [bar]."""
        return float(self._ns[kn.S_PL_LAST])

    @_P_L_last.setter
    def _P_L_last(self, v: float) -> None:
        self._ns[kn.S_PL_LAST] = v

    @property
    def _sign(self) -> float:
        """Sign of the last non-zero spool command (0 before the first)."""
        return float(self._ns[kn.S_SIGN])

    @_sign.setter
    def _sign(self, v: float) -> None:
        self._ns[kn.S_SIGN] = v

    @property
    def disturbance(self) -> tuple[float, float, float]:
        """``(d^, r^, m^)`` the loss feedforward uses (:meth:`_disturbance`)."""
        d = self._ns
        return float(d[kn.S_DIST]), float(d[kn.S_DIST + 1]), float(d[kn.S_DIST + 2])

    @disturbance.setter
    def disturbance(self, v: tuple[float, float, float]) -> None:
        self._ns[kn.S_DIST:kn.S_DIST + 3] = v

    @property
    def delay_prediction_s(self) -> float:
        """The horizon the law predicts over [s] (:meth:`set_loop_delay`; 0: none)."""
        return float(self._ns[kn.S_TAU])

    def set_loop_delay(self, delay_s: float) -> None:
        """The loop's delay from a sample to its command at the valve [s]: the law predicts
        its states that far ahead (module doc, item 8), rounded to whole sub-steps of the
        pressure observer (0.5 ms at 200 Hz: an estimate's jitter and rounding below that
        do not move the horizon) and at most ``delay_prediction_max_ms`` (0 there: never); a
        non-finite or negative delay predicts nothing."""
        h = self.params.dt_s / PRESSURE_SUBSTEPS
        tau = round(delay_s / h) * h if 0.0 < delay_s < math.inf else 0.0  # (every tick)
        if tau > self.delay_prediction_max_s:
            tau = self.delay_prediction_max_s
        self._ns[_S_TAU] = tau

    def __setstate__(self, state: dict[str, object]) -> None:
        """Unpickled (or copied): the filters' state slices point into this copy's state
        array again (a pickle holds each slice as an array of its own)."""
        super().__setstate__(state)
        self._nconst = kn.arc_n_constants(self)  # read-only again (a copy is writable)
        ns = self._ns
        if self.observer is not None:
            self.observer.s = ns[kn.S_OBS:kn.S_OBS + self.observer.s.shape[0]]
        for i, n in enumerate(self._notch or ()):
            n.s = ns[kn.S_NOTCH + 3 * i:kn.S_NOTCH + 3 * i + 3]
        for i, a in enumerate(self._avg or ()):
            a.s = ns[kn.S_AVG + i:kn.S_AVG + i + 1]
        if self.p_observer is not None:
            self.p_observer.s = ns[kn.S_POBS:kn.S_POBS + PressureObserver.STATE_SIZE]

    def reset(self, m: Measurement) -> None:
        """Observer at the measured velocity (0 inside the rest band, with the park on),
        filters at the first sample, then ARC's reset on them (eq. 27)."""
        if self.u_rest_band > 0.0 and abs(m.omega) < self.rest_omega_d:
            # inside the rest band the reading is gyro noise on a machine at standstill:
            # start the trajectory and the observer there (eq. 27 with w(0) = 0, item 6)
            m = new_measurement(m.t, 0.0, m.p1, m.p2, m.Ps, m.q, m.omega_input)
        if self.observer is not None:
            self.observer.reset(m.omega)
        if self._notch is not None:
            for n in self._notch:
                n.reset()
        if self._avg is not None:
            for f, x in zip(self._avg, (m.p1, m.p2, m.Ps), strict=True):
                f.reset(x)
        self._P_L_last = m.p1 - m.p2
        if self.p_observer is not None:
            self.p_observer.reset(m.p1 - m.p2)
        self._sign = 0.0
        self._ns[kn.S_U_PREV] = 0.0
        self.reversals_held = 0
        self.parked = False
        self.rest_held = 0
        super().reset(m)

    def conditioned(self, m: Measurement) -> Measurement:
        """The measurement the law sees this period (module doc, points 1 and 2)."""
        reset_sample = self._t_reset is not None and abs(m.t - self._t_reset) < (
            0.5 * self.params.dt_s)
        p1, p2, Ps = m.p1, m.p2, m.Ps
        if self._notch is not None and not reset_sample:
            n1, n2, ns = self._notch
            p1, p2, Ps = n1.step(p1), n2.step(p2), ns.step(Ps)
        if self._avg is not None and not reset_sample:
            p1, p2, Ps = self._avg[0].step(p1), self._avg[1].step(p2), self._avg[2].step(Ps)
        w = m.omega
        obs = self.observer
        if obs is not None:
            if reset_sample:
                w = obs.w_hat
            else:
                # eq. (1) over the last period with the inertia terms and payload estimate
                # the law used in it; the load pressure at mid-period is the pair mean
                terms = self._terms
                P_L, last = p1 - p2, self._P_L_last
                P_mid = 0.5 * (P_L + last) if math.isfinite(last) else P_L
                if isinstance(obs, PayloadObserver):
                    w = obs.step(m.omega, P_mid, terms, self.params.D_mp)
                else:
                    b1 = self.beta_hat[0]
                    w = obs.step(m.omega, P_mid, terms[0] + terms[1] * b1,
                                 terms[2] + terms[3] * b1, self.params.D_mp)
        self._P_L_last = p1 - p2
        po = self.p_observer
        if po is not None and not reset_sample:
            # the law sees the observed load pressure; the mean (p1 + p2)/2 stays measured
            P_meas = p1 - p2
            tau = float(self._ns[kn.S_TAU])
            if tau > 0.0:
                P_hat = self._pressure_step_delayed(P_meas, 0.5 * (p1 + p2), Ps, w, tau)
            else:
                P_hat = po.step(P_meas, 0.5 * (p1 + p2), Ps, w)
            d = 0.5 * (P_meas - P_hat)
            p1, p2 = p1 - d, p2 + d
        return new_measurement(m.t, w, p1, p2, Ps, m.q, m.omega_input)

    def _pressure_step_delayed(self, P_meas: float, p_mean: float, Ps: float, w: float,
                               tau: float) -> float:
        """:meth:`PressureObserver.step` with the valve ``tau`` [s] behind the commands (item
        8): the command before the last one for the first ``tau`` of the period, then the
        last one; the corrected estimate [bar]."""
        po = self.p_observer
        assert po is not None
        s = po.s
        n_a = math.ceil(tau / po.h)
        ok, P, x, v = pressure_update(
            float(s[0]), float(s[1]), float(s[2]), float(self._ns[kn.S_U_PREV]), P_meas,
            p_mean, Ps, w, 0.0, tau / n_a, n_a, po.beta3, po.D_m, po.Kq, po.p_ref, po.lin,
            po.wn, po.zeta, po.C_loss)
        if ok:
            rest = self.params.dt_s - tau
            n_b = math.ceil(rest / po.h)
            ok, P, x, v = pressure_update(
                P, x, v, float(s[3]), P_meas, p_mean, Ps, w, po.l, rest / n_b, n_b, po.beta3,
                po.D_m, po.Kq, po.p_ref, po.lin, po.wn, po.zeta, po.C_loss)
        if not ok:
            po.reset(P_meas)
            return P_meas
        s[0], s[1], s[2] = P, x, v
        return P

    def step(self, m: Measurement) -> Command:
        """One period: condition the measurement, ARC's step on it, the reversal band; the
        pressure observer is told the command sent. One compiled call
        (:func:`controller.kernels_arc_n.arc_n_kernel`) unless numba is off."""
        if self._jit is not None:
            return self._step_compiled_n(m)
        cmd = self._step(m)
        if self.p_observer is not None:
            self._ns[kn.S_U_PREV] = self.p_observer.u
            self.p_observer.command(cmd.diag.u)
        return cmd

    def _step_compiled_n(self, m: Measurement) -> Command:
        """:meth:`step` in one compiled call, as ARC's ``_step_compiled`` calls ARC's kernel."""
        t_reset = self._t_reset
        if t_reset is None:
            advance = True
        else:
            self._t_reset = None
            advance = not abs(m.t - t_reset) < 0.5 * self.params.dt_s
        k = self._consts
        if (k and k[0] is self.params and k[1] is self.gains and k[2] is self.traj
                and k[3] is self.inertia and k[4] is self.valve):
            c = k[5]
        else:
            c = self._constants()
            k = self._consts
        bh = self.beta_hat
        b = tuple(bh)  # the estimates this step uses (six floats; one C call)
        svf, tr, q = self.inertia.svf, self.traj, m.q
        x, v = svf.x, svf.v
        # (positional arguments and one flat result: grouping the result into tuples or
        # passing x, v, q with * gave fewer bytecodes but a slower step, the tuples being
        # built and unpacked in C; docs/realtime.md, "Bytecodes per tick")
        (x1, x2, x3, v1, v2, v3, tr.w, tr.a, tr.j, self._terms, new_b, w_d, wd1, wd2, e_w, P_L,
         P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, i_a, i_b) = self._jit.arc_n(  # type: ignore[union-attr]
            advance, self.adapt, x[0], x[1], x[2], v[0], v[1], v[2], tr.w, tr.a, tr.j,
            self._terms, b, m.omega, m.p1, m.p2, m.Ps, q[0], q[1], q[2], m.omega_input, c,
            tr._n, self.inertia._raw, k[6], k[7], self._nconst, self._ns)
        x[0], x[1], x[2] = x1, x2, x3
        v[0], v[1], v[2] = v1, v2, v3
        if self.adapt:
            bh[:] = new_b
        return new_command(i_a, i_b, new_diagnostics(
            w_d, wd1, wd2, e_w, P_L, P_Ld, P_Lds, e_p, Q_Ld, Q_Lda, Q_Lds, rg, u, b))

    def _disturbance(self) -> tuple[float, float, float]:
        """``(d^, r^, m^)`` of the velocity observer for ``T_loss^`` (item 7): its lumped
        acceleration disturbance [rad/s^2], that one's rate [rad/s^3] and the payload
        [1000 kg] of the inertia it is relative to (the observer's own, or the law's b1^)."""
        obs = self.observer
        if isinstance(obs, PayloadObserver):
            _w, d, r, m = obs.x
            return float(d), float(r), float(m)
        if obs is None:
            return 0.0, 0.0, 0.0
        return obs.d_hat, obs.r_hat, self.beta_hat[0]

    def _law_ahead(self, mc: Measurement) -> tuple[Command, Measurement]:
        """ARC's step on the states ``tau`` ahead (item 8), as the compiled step evaluates
        it; returns the command (``omega_d`` and its rates those of this sample) and the
        measurement the law saw."""
        tau = float(self._ns[kn.S_TAU])
        terms, (tw, ta, tj) = self.advance_front(mc)  # this sample's front end
        w, p1, p2, Ps = mc.omega, mc.p1, mc.p2, mc.Ps
        # the load pressure by the pressure observer's model with the command in flight (the
        # last one), from its state now
        dP = 0.0
        po = self.p_observer
        if po is not None:
            n_p = math.ceil(tau / po.h)
            ps = po.s
            ok, P, _x, _v = pressure_update(
                float(ps[0]), float(ps[1]), float(ps[2]), float(ps[3]), 0.0, 0.5 * (p1 + p2),
                Ps, w, 0.0, tau / n_p, n_p, po.beta3, po.D_m, po.Kq, po.p_ref, po.lin, po.wn,
                po.zeta, po.C_loss)
            if ok:
                dP = P - float(ps[0])
        # the velocity by the velocity observer's model of eq. (1) on the mean load pressure
        # of now and then, plus its disturbance (and that one's rate)
        obs = self.observer
        m_o, d_o, r_o = self.beta_hat[0], 0.0, 0.0
        if isinstance(obs, PayloadObserver):
            _w, d_o, r_o, m_o = (float(v) for v in obs.x)
        elif obs is not None:
            d_o = obs.d_hat
            if obs.order == 3:
                r_o = obs.r_hat
        Ih = terms[0] + terms[1] * m_o
        if Ih < 1e-9:  # max(Ih, 1e-9): a NaN stays NaN
            Ih = 1e-9
        Ih1 = terms[2] + terms[3] * m_o
        T_f = 0.0
        if obs is not None:
            T_f = obs.b_c * w + obs.F_c * math.tanh(w / obs.w_s)  # Table 2's friction
        a_o = (self.params.D_mp * (p1 - p2 + 0.5 * dP) - Ih1 * w - T_f) / Ih + d_o  # eq. (1)
        w = w + tau * a_o + 0.5 * tau * tau * r_o
        mp = new_measurement(mc.t, w, p1 + 0.5 * dP, p2 - 0.5 * dP, Ps, mc.q, mc.omega_input)
        # the desired trajectory and the inertia terms tau ahead (w_d'' and I'' held)
        h2 = 0.5 * tau * tau
        twp, tap = tw + tau * ta + h2 * tj, ta + tau * tj
        tp = (terms[0] + tau * terms[2] + h2 * terms[4], terms[1] + tau * terms[3] + h2 * terms[5],
              terms[2] + tau * terms[4], terms[3] + tau * terms[5], terms[4], terms[5])
        tr = self.traj
        tr.w, tr.a, self._terms = twp, tap, tp
        self._t_reset = mc.t  # ARC's step then evaluates the front end as set, no advance
        try:
            cmd = ARCController.step(self, mp)
        finally:
            tr.w, tr.a, self._terms = tw, ta, terms
            self._t_reset = None
        d = dataclasses.replace(cmd.diag, omega_d=tw, omega_d_dot=ta, omega_d_ddot=tj)
        return new_command(cmd.i_a_mA, cmd.i_b_mA, d), mp

    def _step(self, m: Measurement) -> Command:
        t_reset = self._t_reset
        ahead = self._ns[kn.S_TAU] > 0.0 and (
            t_reset is None or not abs(m.t - t_reset) < 0.5 * self.params.dt_s)
        mc = self.conditioned(m)
        if self.params.disturbance_feedforward:
            self.disturbance = self._disturbance()
        at_rest = (self.u_rest_band > 0.0 and mc.omega_input == 0.0
                   and abs(self.traj.w) < self.rest_omega_d)
        if not at_rest:
            self.parked = False
        adapt = self.adapt
        if self.parked:
            self.adapt = False  # parked: no adaptation on the noise
        try:
            cmd, mc = self._law_ahead(mc) if ahead else (super().step(mc), mc)
        finally:
            self.adapt = adapt
        d = cmd.diag
        # the park decides on the law's own u (before the leakage term below): deciding on the
        # final u was measured worse (flat RMS +6 % on seed 8, +4 % on seed 14; docs/tuning.md)
        if at_rest:
            u = d.u
            limit = 2.0 * self.u_rest_band if self.parked else self.u_rest_band
            unloaded = abs(d.P_Ld) < self.rest_load_max  # nothing to hold (flat)
            self.parked = math.isfinite(u) and unloaded and abs(u) < limit
            if self.parked:
                self.rest_held += 1
                return new_command(0.0, 0.0, dataclasses.replace(d, u=0.0))
        bound = self.gain_max > 0.0 and d.robust_gain > self.gain_max
        if bound or self.C_im > 0.0 or self.C_em > 0.0:
            gain = self.gain_max if bound else d.robust_gain
            Q_Lds = -gain * d.e_p if bound else d.Q_Lds  # eq. (28), braces bounded
            Q_loss = self.C_im * (mc.p1 - mc.p2) + 0.5 * self.C_em * (mc.p1 - mc.p2)
            Q_Lda = d.Q_Lda + Q_loss  # eq. (24) with Q_loss^ from Table 2
            Q_Ld = Q_Lda + Q_Lds
            u, _ = self.valve.flow_to_spool(Q_Ld, mc.p1, mc.p2, mc.Ps)
            i_a, i_b = self.valve.spool_to_currents(u)
            d = dataclasses.replace(d, Q_Ld=Q_Ld, Q_Lda=Q_Lda, Q_Lds=Q_Lds, robust_gain=gain,
                                    u=u)
            cmd = new_command(i_a, i_b, d)
        u = d.u
        if not math.isfinite(u) or abs(u) <= 1e-9:
            return cmd
        s = 1.0 if u > 0.0 else -1.0
        if s != self._sign and abs(u) < self.u_band:  # a reversal, or no direction yet
            self.reversals_held += 1
            return new_command(0.0, 0.0, dataclasses.replace(d, u=0.0))
        self._sign = s
        return cmd
