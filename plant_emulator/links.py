"""Link motion q(t) of boom, stick and bucket [rad], with analytic q' [rad/s] and q'' [rad/s^2].

Three kinds (scenario ``[links] kind = ...``):

* ``cosine`` (paper Section 4): ``q_i(t) = q0_i + a_i (1 - cos(w t))``,
  ``q_i' = a_i w sin(w t)``, ``q_i'' = a_i w^2 cos(w t)``.
* ``constant``: ``q(t) = q0``, derivatives zero.
* ``waypoints``: a table ``(t_k, q1_k, q2_k, q3_k)`` interpolated per joint by a *clamped
  cubic spline* (zero velocity at the first and last waypoint, C2 inside: q and q' smooth, q''
  continuous and piecewise linear); before the first and after the last waypoint q is held
  (q' = q'' = 0). Derivatives are the spline's own, analytic.

Every kind evaluates a scalar time (``q(t)``, ``q_dot(t)``, ``q_ddot(t)`` -> 3-tuples) and a
vector of times at once (``sample(t)`` -> three arrays of shape (N, 3)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]


class LinkMotion:
    """Base class: q(t) with analytic derivatives. Subclasses implement :meth:`sample`."""

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, q', q'')`` at the times ``t`` [s] (shape (N,)), each of shape (N, 3)."""
        raise NotImplementedError

    def _at(self, t: float, which: int) -> Vec3:
        row = self.sample(np.array([float(t)]))[which][0]
        return float(row[0]), float(row[1]), float(row[2])

    def q(self, t: float) -> Vec3:
        """Link angles at ``t`` [rad]."""
        return self._at(t, 0)

    def q_dot(self, t: float) -> Vec3:
        """Link rates at ``t`` [rad/s]."""
        return self._at(t, 1)

    def q_ddot(self, t: float) -> Vec3:
        """Link accelerations at ``t`` [rad/s^2]."""
        return self._at(t, 2)


@dataclass(frozen=True)
class CosineLinks(LinkMotion):
    """``q_i(t) = q0_i + a_i (1 - cos(w t))`` (paper Section 4)."""

    q0: Vec3  #: [rad]
    amplitude: Vec3  #: a_i [rad]
    omega: float  #: w [rad/s]

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)[:, None]
        a = np.asarray(self.amplitude)
        w = self.omega
        c, s = np.cos(w * t), np.sin(w * t)
        return np.asarray(self.q0) + a * (1.0 - c), a * w * s, a * (w * w) * c

    def q(self, t: float) -> Vec3:
        c = 1.0 - math.cos(self.omega * t)
        q0, a = self.q0, self.amplitude
        return q0[0] + a[0] * c, q0[1] + a[1] * c, q0[2] + a[2] * c

    def q_dot(self, t: float) -> Vec3:
        s = self.omega * math.sin(self.omega * t)
        a = self.amplitude
        return a[0] * s, a[1] * s, a[2] * s

    def q_ddot(self, t: float) -> Vec3:
        c = self.omega * self.omega * math.cos(self.omega * t)
        a = self.amplitude
        return a[0] * c, a[1] * c, a[2] * c


@dataclass(frozen=True)
class ConstantLinks(LinkMotion):
    """The links do not move."""

    q0: Vec3  #: [rad]

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = np.asarray(t).shape[0]
        zeros = np.zeros((n, 3))
        return np.tile(np.asarray(self.q0, dtype=float), (n, 1)), zeros, zeros.copy()

    def q(self, t: float) -> Vec3:
        return self.q0

    def q_dot(self, t: float) -> Vec3:
        return (0.0, 0.0, 0.0)

    def q_ddot(self, t: float) -> Vec3:
        return (0.0, 0.0, 0.0)


def _clamped_spline_moments(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives M (n+1, 3) of the clamped (zero end slope) cubic spline through y."""
    n = t.shape[0] - 1
    h = np.diff(t)
    A = np.zeros((n + 1, n + 1))
    rhs = np.zeros((n + 1, y.shape[1]))
    slope = np.diff(y, axis=0) / h[:, None]
    A[0, 0], A[0, 1] = 2.0 * h[0], h[0]
    rhs[0] = 6.0 * slope[0]
    A[n, n - 1], A[n, n] = h[n - 1], 2.0 * h[n - 1]
    rhs[n] = -6.0 * slope[n - 1]
    for i in range(1, n):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 6.0 * (slope[i] - slope[i - 1])
    return np.linalg.solve(A, rhs)


@dataclass(frozen=True, eq=False)
class WaypointLinks(LinkMotion):
    """Clamped cubic spline through waypoints ``(t_k [s], q_k [rad])``; held outside."""

    times: np.ndarray  #: (n+1,) strictly increasing [s]
    values: np.ndarray  #: (n+1, 3) [rad]
    moments: np.ndarray = field(init=False, repr=False)  #: spline second derivatives

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        y = np.asarray(self.values, dtype=float)
        if t.ndim != 1 or t.shape[0] < 2 or y.shape != (t.shape[0], 3):
            raise ValueError("waypoints need >= 2 times and a (n, 3) array of angles")
        if not np.all(np.diff(t) > 0.0):
            raise ValueError("waypoint times must be strictly increasing")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", y)
        object.__setattr__(self, "moments", _clamped_spline_moments(t, y))

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tk, y, M = self.times, self.values, self.moments
        tt = np.clip(np.asarray(t, dtype=float), tk[0], tk[-1])
        i = np.clip(np.searchsorted(tk, tt, side="right") - 1, 0, tk.shape[0] - 2)
        h = (tk[i + 1] - tk[i])[:, None]
        a = (tk[i + 1] - tt)[:, None]  # distance to the right knot
        b = (tt - tk[i])[:, None]  # distance from the left knot
        Mi, Mj, yi, yj = M[i], M[i + 1], y[i], y[i + 1]
        ci = yi / h - Mi * h / 6.0
        cj = yj / h - Mj * h / 6.0
        q = Mi * a**3 / (6.0 * h) + Mj * b**3 / (6.0 * h) + ci * a + cj * b
        qd = -Mi * a**2 / (2.0 * h) + Mj * b**2 / (2.0 * h) - ci + cj
        qdd = Mi * a / h + Mj * b / h
        outside = ((np.asarray(t) < tk[0]) | (np.asarray(t) > tk[-1]))[:, None]
        return q, np.where(outside, 0.0, qd), np.where(outside, 0.0, qdd)
