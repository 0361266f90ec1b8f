"""Baseline controllers: DRC (the ARC law with Gamma = 0) and a PI velocity controller.

PI baseline (flow output, same trajectory generator and valve inversion as ARC)::

    e    = w_d - w                                   [rad/s]
    Q_Ld = ff D_m w_d + Kp e + Ki z,  z = int e dt    [L/min]

``ff`` is 1 with ``pi.feedforward = true``. Anti-windup ``"conditional"``: the integrator ``z``
[rad] is frozen in a step whose unclipped spool command is saturated (``|u_raw| >= 1``) and
whose error would drive it further into saturation (``e`` has the sign of ``u_raw``).
Gains are plain parameters (``[pi]`` in the parameter file, where the choice is explained).
"""

from __future__ import annotations

import math

import numpy as np

from controller import kernels
from controller.arc import ARCController, ControllerFrontEnd
from controller.model import MachineModel, inertia_tables
from controller.params import ControllerParams
from controller.retune import PI_LIVE_FIELDS, check_live
from controller.types import Command, Diagnostics, Measurement, new_command, new_diagnostics

NAN = math.nan
_NAN6 = (NAN,) * 6  # Diagnostics.beta_hat of a controller without estimates


class DRCController(ARCController):
    """Deterministic robust control: the ARC law with Gamma = 0 (estimates stay constant)."""

    def __init__(self, params: ControllerParams, machine: MachineModel | None = None) -> None:
        super().__init__(params, machine, adapt=False)


class PIController(ControllerFrontEnd):
    """PI velocity controller with flow output and anti-windup (module doc)."""

    def __init__(self, params: ControllerParams, machine: MachineModel | None = None) -> None:
        super().__init__(params, machine)
        self.integral = 0.0  #: z = int (w_d - w) dt [rad]
        self._ff = params.D_m if params.pi_feedforward else 0.0
        self._conditional = params.pi_anti_windup == "conditional"
        b0 = params.beta_hat_0
        self._b1, self._b2 = b0[0], b0[1]  # nominal payload/torque for eq. (27) only
        self._Kp, self._Ki = params.pi_Kp, params.pi_Ki
        self.feedback_scale = 1.0

    def set_feedback_scale(self, scale: float) -> None:
        """Scale Kp and Ki by ``scale`` (the long-delay gains; see ARCController)."""
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"feedback scale must be > 0, got {scale!r}")
        self._Kp = self.params.pi_Kp * scale
        self._Ki = self.params.pi_Ki * scale
        self.feedback_scale = scale

    #: the fields :meth:`set_params` takes while running (controller.retune)
    live_fields = PI_LIVE_FIELDS

    def set_params(self, params: ControllerParams) -> None:
        """Take new ``Kp``, ``Ki`` between two steps (the integrator and the long-delay scale
        kept); :class:`~controller.retune.RetuneError` (nothing changed) for any other
        field."""
        check_live(self.params, params, self.live_fields)
        self.params = params
        self._Kp = params.pi_Kp * self.feedback_scale
        self._Ki = params.pi_Ki * self.feedback_scale

    def reset(self, m: Measurement) -> None:
        """Integrator to 0; SVF at rest; trajectory by eq. (27) with the nominal estimates."""
        self.integral = 0.0
        self.reset_front(m, self._b1, self._b2)

    def step(self, m: Measurement) -> Command:
        """One control period."""
        if self._jit is not None:
            return self._step_compiled(m)
        return self._step_python(m)

    def _constants(self) -> np.ndarray:
        """The kernel's constants, rebuilt when params, gains or a front-end part changed."""
        c = self._consts
        if (c and c[0] is self.params and c[1] == (self._Kp, self._Ki, self._ff)
                and c[2] is self.traj and c[3] is self.inertia and c[4] is self.valve):
            return c[5]  # type: ignore[return-value]

        arr = kernels.pi_constants(self.params, self.traj, self.inertia, self.valve, self._Kp,
                                   self._Ki, self._ff)
        tables, n_c = inertia_tables(self.inertia._est._machine)
        self._consts = (self.params, (self._Kp, self._Ki, self._ff), self.traj, self.inertia,
                        self.valve, arr, tables, n_c)
        return arr

    def _step_compiled(self, m: Measurement) -> Command:
        """:meth:`_step_python` in one compiled call (controller.kernels.pi_kernel)."""
        advance = self._front_advances(m)
        c = self._constants()
        svf, tr, q = self.inertia.svf, self.traj, m.q
        x, v = svf.x, svf.v
        (x1, x2, x3, v1, v2, v3, tr.w, tr.a, tr.j, self._terms, self.integral, w_d, wd1, wd2,
         e_w, P_L, Q_Ld, u, i_a, i_b) = self._jit.pi(  # type: ignore[union-attr]
            advance, self._conditional, x[0], x[1], x[2], v[0], v[1], v[2], tr.w, tr.a, tr.j,
            self._terms, self.integral, m.omega, m.p1, m.p2, m.Ps, q[0], q[1], q[2],
            m.omega_input, c, tr._n, self.inertia._raw, self._consts[6], self._consts[7])
        x[0], x[1], x[2] = x1, x2, x3
        v[0], v[1], v[2] = v1, v2, v3
        return new_command(i_a, i_b, new_diagnostics(
            w_d, wd1, wd2, e_w, P_L, NAN, NAN, NAN, Q_Ld, NAN, NAN, NAN, u, _NAN6))

    def _step_python(self, m: Measurement) -> Command:
        """The step in plain Python (the reference the kernel follows)."""
        p = self.params
        _, (w_d, wd1, wd2) = self.advance_front(m)
        w = float(m.omega)
        e = w_d - w
        Q_Ld = self._ff * w_d + self._Kp * e + self._Ki * self.integral
        u, u_raw = self.valve.flow_to_spool(Q_Ld, float(m.p1), float(m.p2), float(m.Ps))
        i_a, i_b = self.valve.spool_to_currents(u)
        saturated_further = abs(u_raw) >= 1.0 and e * u_raw > 0.0
        if math.isfinite(e) and not (self._conditional and saturated_further):
            self.integral += e * p.dt_s
        diag = Diagnostics(
            omega_d=w_d,
            omega_d_dot=wd1,
            omega_d_ddot=wd2,
            e_w=w - w_d,
            P_L=float(m.p1) - float(m.p2),
            P_Ld=NAN,
            P_Lds=NAN,
            e_p=NAN,
            Q_Ld=Q_Ld,
            Q_Lda=NAN,
            Q_Lds=NAN,
            robust_gain=NAN,
            u=u,
        )
        return Command(i_a_mA=i_a, i_b_mA=i_b, diag=diag)
