"""Inertia terms from sampled link angles: state-variable filter + analytic chain rule.

* :class:`StateVariableFilter`: per link angle the 2nd-order filter
  ``q_f'' = w_n^2 (q - q_f) - 2 zeta w_n q_f'`` (docs/spec/arc.md: about 20 Hz, zeta 0.9),
  discretised
  exactly for a zero-order-held input (matrix exponential computed once at construction).
  Convention: the newest sample ``q_k`` is taken as held over the interval that ends at ``t_k``
  (``x_k = Ad x_{k-1} + Bd q_k``), so a step arriving at ``t_k`` is treated as if applied at
  ``t_{k-1}``; this saves one period of lag against the classic ZOH, and ``x_k`` equals the
  continuous response at ``t_k`` to that held input exactly. ``q_f''`` is the filter's own
  second derivative at ``t_k``.
* :class:`InertiaEstimator`: ``I_c, I_cb`` (Table 2, eq. 8) and their first and second time
  derivatives ``I' = grad(I).q'``, ``I'' = q'^T Hess(I) q' + grad(I).q''``
  (docs/spec/arc.md). Uses the
  quadratic-form matrices of :mod:`controller.model` (``I = v^T M v``,
  ``v = [1, C1, S1, C12, S12, C123, S123]``) with a scalar fast path in the absolute angles
  ``phi = (q1, q1+q2, q1+q2+q3)``: with ``dv/dphi_k = D_k v`` and ``u = sum_k phi'_k D_k v``,
  ``I' = 2 v^T M u`` and ``phi'^T Hess_phi phi' = 2 u^T M u - 2 sum_k phi'_k^2 v^T M P_k v``
  (``P_k`` selects the k-th cos/sin pair). Checked against ``controller.model`` in tests.

Units: q [rad], q' [rad/s], q'' [rad/s^2]; I_c [1000 kg*m^2], I_cb [m^2]; derivatives per s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controller.model import MachineModel, default_machine, inertia_terms_fast
from controller.params import ControllerParams


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix (scaling and squaring with Taylor series).

    Accurate to round-off for the few-by-few matrices used here (the scaled matrix has norm
    <= 0.5 and the Taylor series is summed until its terms stop changing the result).
    """
    M = np.asarray(M, dtype=float)
    norm = float(np.max(np.sum(np.abs(M), axis=1))) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    X = M / (2.0**s)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 40):
        term = term @ X / k
        E_new = E + term
        if np.array_equal(E_new, E):
            break
        E = E_new
    for _ in range(s):
        E = E @ E
    return E


def svf_discretisation(
    omega_n: float, zeta: float, dt: float
) -> tuple[tuple[float, float, float, float], tuple[float, float]]:
    """Exact ZOH discretisation of the SVF (per link angle, input q held over dt).

    ``[x, v]' = [[0, 1], [-w_n^2, -2 zeta w_n]] [x, v] + [0, w_n^2] q``.

    Returns ``(Ad as (a11, a12, a21, a22), Bd as (b1, b2))`` from the exponential of the
    augmented matrix ``[[A, B], [0, 0]] dt``.
    """
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -omega_n * omega_n
    aug[1, 1] = -2.0 * zeta * omega_n
    aug[1, 2] = omega_n * omega_n
    E = expm(aug * dt)
    return (
        (float(E[0, 0]), float(E[0, 1]), float(E[1, 0]), float(E[1, 1])),
        (float(E[0, 2]), float(E[1, 2])),
    )


class StateVariableFilter:
    """Three parallel 2nd-order state-variable filters on sampled link angles (module doc)."""

    __slots__ = ("_Ad", "_Bd", "_c0", "_c1", "v", "x")

    def __init__(self, omega_n: float, zeta: float, dt: float) -> None:
        self._Ad, self._Bd = svf_discretisation(omega_n, zeta, dt)
        self._c0 = omega_n * omega_n
        self._c1 = 2.0 * zeta * omega_n
        self.x = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]

    def reset(self, q: Sequence[float]) -> None:
        """Start at rest at ``q`` (filtered q = q, zero rates)."""
        self.x = [float(q[0]), float(q[1]), float(q[2])]
        self.v = [0.0, 0.0, 0.0]

    def step(
        self, q: Sequence[float]
    ) -> tuple[list[float], list[float], list[float]]:
        """Feed sample ``q_k``; return filtered ``(q_f, q_f', q_f'')`` at ``t_k``."""
        a11, a12, a21, a22 = self._Ad
        b1, b2 = self._Bd
        c0, c1 = self._c0, self._c1
        x, v = self.x, self.v
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            x[i], v[i], acc[i] = svf_update(x[i], v[i], q[i], a11, a12, a21, a22, b1, b2, c0,
                                            c1)
        return list(x), list(v), acc


def svf_update(x: float, v: float, q: float, a11: float, a12: float, a21: float, a22: float,
               b1: float, b2: float, c0: float, c1: float) -> tuple[float, float, float]:
    """One link angle's filter update ``(x, v) <- Ad (x, v) + Bd q``; returns the new
    ``(q_f, q_f', q_f'')`` (``q_f'' = c0 (q - q_f) - c1 q_f'``, ``c0 = w_n^2``,
    ``c1 = 2 zeta w_n``). Plain floats: the compiled controller step runs the same function."""
    xn = a11 * x + a12 * v + b1 * q
    vn = a21 * x + a22 * v + b2 * q
    return xn, vn, c0 * (q - xn) - c1 * vn


class InertiaEstimator:
    """``(I_c, I_cb, I_c', I_cb', I_c'', I_cb'')`` from ``q, q', q''`` (module doc).

    The chain rule ``I' = grad(I).q'``, ``I'' = q'^T Hess(I) q' + grad(I).q''`` evaluated by
    :func:`controller.model.inertia_terms_fast` (plain floats, tested against the analytic
    gradient and Hessian of :mod:`controller.model`).
    """

    __slots__ = ("_machine",)

    def __init__(self, machine: MachineModel | None = None) -> None:
        self._machine = machine or default_machine()

    def terms(
        self, q: Sequence[float], q_dot: Sequence[float], q_ddot: Sequence[float]
    ) -> tuple[float, float, float, float, float, float]:
        """Return ``(I_c, I_cb, I_c', I_cb', I_c'', I_cb'')``."""
        t = inertia_terms_fast(q, q_dot, q_ddot, self._machine)
        return t.I_c, t.I_cb, t.I_c_dot, t.I_cb_dot, t.I_c_ddot, t.I_cb_ddot


class InertiaTermsFilter:
    """SVF on sampled q followed by :class:`InertiaEstimator` (what the controllers use)."""

    __slots__ = ("_est", "_raw", "svf")

    def __init__(self, params: ControllerParams, machine: MachineModel | None = None) -> None:
        self.svf = StateVariableFilter(params.svf_omega_n, params.svf_zeta, params.dt_s)
        self._est = InertiaEstimator(machine)
        self._raw = params.use_raw_q_for_inertia

    def reset(self, q: Sequence[float]) -> tuple[float, float, float, float, float, float]:
        """Start the SVF at rest at ``q``; return the inertia terms there (zero rates)."""
        self.svf.reset(q)
        z = (0.0, 0.0, 0.0)
        return self._est.terms(q if self._raw else self.svf.x, z, z)

    def step(self, q: Sequence[float]) -> tuple[float, float, float, float, float, float]:
        """Feed one sample of q [rad]; return ``(I_c, I_cb, I_c', I_cb', I_c'', I_cb'')``."""
        qf, qd, qdd = self.svf.step(q)
        return self._est.terms(q if self._raw else qf, qd, qdd)
