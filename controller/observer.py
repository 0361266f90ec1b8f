"""Measurement conditioning for ARC on a machine's sensors (docs/tuning.md §5).

Pure functions and small state holders, numbers in and numbers out (no I/O, deterministic).
Units are the paper's Table 1 units (bar, rad/s, kN*m, 1000 kg*m^2, s).

* :class:`VelocityObserver`: a discrete observer of the swing velocity ``w`` and a lumped
  acceleration disturbance ``d`` (order 2; order 3 adds the disturbance's rate; pole
  placement or steady-state Kalman gains) from the measured (noisy) ``w`` and the
  measured load pressure, using the paper's swing dynamics, eq. (1):
  ``I w' = D_m P_L - I' w - T_loss + d_T`` (``d_T``: gravity, friction, payload error), i.e.
  ``w' = (D_mp P_L - Ih' w) / Ih + d``. The model does the fast part (the acceleration from
  the pressure), the correction only the slow part, so the observer bandwidth can be far
  below the loop's without its lag.
* :class:`PayloadObserver`: the 3-state observer plus the payload ``m`` of the inertia
  ``I = I_c + I_cb m`` (eq. 8) as a fourth state, an extended Kalman filter (order 4).
* :class:`PressureObserver`: the load pressure from the pressure dynamics
  ``P_L' = beta3 (Q_L - D_m w - Q_loss)`` driven by the controller's own spool command
  through a nominal valve, corrected by the measured load pressure.
* :class:`RippleNotch`: an LMS notch at the pump's ripple frequency.
* :class:`PairAverage`: the mean of the last two samples of a pressure, ``(p_k + p_{k-1})/2``:
  a zero at the Nyquist frequency (100 Hz at 200 Hz), where a 300 Hz pump ripple aliases,
  and half the variance of white noise, for a phase lag of half a period at low frequency.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from controller.model import ssqrt


def observer_gains(omega_o: float, dt: float) -> tuple[float, float]:
    """Correction gains ``(l1 [-], l2 [1/s])`` that put both poles of the discrete observer
    error dynamics at ``z0 = exp(-omega_o dt)`` (critically damped, bandwidth ``omega_o``
    [rad/s]). Error dynamics: ``e+ = (I - K C) A e`` with ``A = [[1, dt], [0, 1]]``,
    ``C = [1, 0]``: trace ``2 - l1 - l2 dt = 2 z0`` and determinant ``1 - l1 = z0^2``."""
    if not (math.isfinite(omega_o) and omega_o > 0.0 and dt > 0.0):
        raise ValueError(f"observer bandwidth must be > 0 rad/s, got {omega_o!r}")
    z0 = math.exp(-omega_o * dt)
    return 1.0 - z0 * z0, (1.0 - z0) * (1.0 - z0) / dt


def observer_gains3(omega_o: float, dt: float) -> tuple[float, float, float]:
    """Gains ``(l1 [-], l2 [1/s], l3 [1/s^2])`` of the 3-state observer (velocity, disturbance
    and its rate; :func:`observer_update3`) with a triple pole at ``z0 = exp(-omega_o dt)``:
    Ackermann's formula for the current estimator, ``e+ = (A - K C A) e``."""
    if not (math.isfinite(omega_o) and omega_o > 0.0 and dt > 0.0):
        raise ValueError(f"observer bandwidth must be > 0 rad/s, got {omega_o!r}")
    z0 = math.exp(-omega_o * dt)
    A = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    eye = np.eye(3)
    phi = (A - z0 * eye) @ (A - z0 * eye) @ (A - z0 * eye)  # desired polynomial of A
    obs = np.vstack([C @ A, C @ A @ A, C @ A @ A @ A])
    K = phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    return float(K[0]), float(K[1]), float(K[2])


def kalman_gains3(omega_o: float, dt: float, iterations: int = 20000) -> tuple[float, float,
                                                                                float]:
    """Steady-state Kalman gains ``(l1, l2, l3)`` of the 3-state observer: the disturbance
    rate driven by white noise whose intensity puts the continuous filter's poles on a
    3rd-order Butterworth circle of radius ``omega_o`` [rad/s] (``q / R = omega_o^6``, with
    ``R = r dt`` the measurement noise intensity of unit per-sample variance ``r = 1``);
    found by iterating the discrete Riccati equation (no SciPy)."""
    if not (math.isfinite(omega_o) and omega_o > 0.0 and dt > 0.0):
        raise ValueError(f"observer bandwidth must be > 0 rad/s, got {omega_o!r}")
    A = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = omega_o ** 6 * dt  # process noise intensity [rad^2/s^5 per unit r]
    # exact discretisation of white jerk-rate noise through the triple integrator
    Q = q * np.array([[dt ** 5 / 20.0, dt ** 4 / 8.0, dt ** 3 / 6.0],
                      [dt ** 4 / 8.0, dt ** 3 / 3.0, dt ** 2 / 2.0],
                      [dt ** 3 / 6.0, dt ** 2 / 2.0, dt]])
    P = np.eye(3)
    K = np.zeros(3)
    for _ in range(iterations):
        Pp = A @ P @ A.T + Q  # predicted covariance
        K_new = Pp[:, 0] / (Pp[0, 0] + 1.0)
        P = Pp - np.outer(K_new, Pp[0, :])
        if np.allclose(K_new, K, rtol=1e-13, atol=0.0):
            K = K_new
            break
        K = K_new
    return float(K[0]), float(K[1]), float(K[2])


def observer_update3(w_hat: float, d_hat: float, r_hat: float, w_meas: float, P_L_mid: float,
                     Ih: float, Ih1: float, D_mp: float, dt: float, l1: float, l2: float,
                     l3: float, b_c: float = 0.0, F_c: float = 0.0, w_s: float = 1e-3
                     ) -> tuple[float, float, float]:
    """:func:`observer_update` with a third state, the disturbance rate ``r`` [rad/s^3]
    (a ramp-like disturbance, e.g. gravity on a slope while swinging, tracked without lag)."""
    if Ih <= 1e-9:
        Ih = 1e-9
    T_f = b_c * w_hat + F_c * math.tanh(w_hat / w_s)  # nominal friction, Table 2
    acc = (D_mp * P_L_mid - Ih1 * w_hat - T_f) / Ih + d_hat  # eq. (1)
    w_pred = w_hat + dt * acc + 0.5 * dt * dt * r_hat
    d_pred = d_hat + dt * r_hat
    res = w_meas - w_pred
    w_new, d_new, r_new = w_pred + l1 * res, d_pred + l2 * res, r_hat + l3 * res
    if not (math.isfinite(w_new) and math.isfinite(d_new) and math.isfinite(r_new)):
        return w_hat, d_hat, r_hat
    return w_new, d_new, r_new


def observer_update(w_hat: float, d_hat: float, w_meas: float, P_L_mid: float, Ih: float,
                    Ih1: float, D_mp: float, dt: float, l1: float, l2: float,
                    b_c: float = 0.0, F_c: float = 0.0, w_s: float = 1e-3
                    ) -> tuple[float, float]:
    """One observer period: predict over ``dt`` with eq. (1) (``P_L_mid`` [bar] the load
    pressure over the period, ``Ih`` [1000 kg*m^2], ``Ih1 = Ih'`` [1000 kg*m^2/s]), then
    correct with the innovation ``w_meas - w_pred``. Returns ``(w_hat, d_hat)`` [rad/s,
    rad/s^2]. A non-finite input leaves the state as it was."""
    if Ih <= 1e-9:
        Ih = 1e-9
    T_f = b_c * w_hat + F_c * math.tanh(w_hat / w_s)  # nominal friction, Table 2
    acc = (D_mp * P_L_mid - Ih1 * w_hat - T_f) / Ih + d_hat  # eq. (1)
    w_pred = w_hat + dt * acc
    r = w_meas - w_pred
    w_new = w_pred + l1 * r
    d_new = d_hat + l2 * r
    if not (math.isfinite(w_new) and math.isfinite(d_new)):
        return w_hat, d_hat
    return w_new, d_new


class VelocityObserver:
    """State ``(w_hat, d_hat)`` of :func:`observer_update`; ``omega_o`` [rad/s], ``dt`` [s]."""

    #: length of the state array ``(w_hat, d_hat, r_hat)``
    STATE_SIZE = 3

    def __init__(self, omega_o: float, dt: float, b_c: float = 0.0, F_c: float = 0.0,
                 w_s: float = 1e-3, order: int = 2, kalman: bool = False,
                 state: np.ndarray | None = None) -> None:
        if order not in (2, 3):
            raise ValueError(f"observer order must be 2 or 3, got {order!r}")
        self.order = order
        if order == 2:
            self.l1, self.l2 = observer_gains(omega_o, dt)
            self.l3 = 0.0
        elif kalman:
            self.l1, self.l2, self.l3 = kalman_gains3(omega_o, dt)
        else:
            self.l1, self.l2, self.l3 = observer_gains3(omega_o, dt)
        #: the state ``(w_hat, d_hat, r_hat)``, in ``state`` when given (a slice of the
        #: compiled ARC-N step's state array, controller.kernels_arc_n), else its own array
        self.s = state if state is not None else np.zeros(self.STATE_SIZE)
        self.s[:self.STATE_SIZE] = 0.0
        self.b_c, self.F_c, self.w_s = b_c, F_c, w_s
        self.dt = dt

    @property
    def w_hat(self) -> float:
        """Velocity estimate [rad/s]."""
        return float(self.s[0])

    @w_hat.setter
    def w_hat(self, v: float) -> None:
        self.s[0] = v

    @property
    def d_hat(self) -> float:
        """Lumped acceleration disturbance estimate [rad/s^2]."""
        return float(self.s[1])

    @d_hat.setter
    def d_hat(self, v: float) -> None:
        self.s[1] = v

    @property
    def r_hat(self) -> float:
        """Disturbance rate estimate (order 3) [rad/s^3]."""
        return float(self.s[2])

    @r_hat.setter
    def r_hat(self, v: float) -> None:
        self.s[2] = v

    def reset(self, w: float) -> None:
        """Start at the measured velocity with no disturbance."""
        self.w_hat = w if math.isfinite(w) else 0.0
        self.d_hat = 0.0
        self.r_hat = 0.0

    def step(self, w_meas: float, P_L_mid: float, Ih: float, Ih1: float, D_mp: float
             ) -> float:
        """Advance one period; return the new velocity estimate [rad/s]."""
        if self.order == 3:
            self.w_hat, self.d_hat, self.r_hat = observer_update3(
                self.w_hat, self.d_hat, self.r_hat, w_meas, P_L_mid, Ih, Ih1, D_mp, self.dt,
                self.l1, self.l2, self.l3, self.b_c, self.F_c, self.w_s)
            return self.w_hat
        self.w_hat, self.d_hat = observer_update(
            self.w_hat, self.d_hat, w_meas, P_L_mid, Ih, Ih1, D_mp, self.dt, self.l1, self.l2,
            self.b_c, self.F_c, self.w_s)
        return self.w_hat


def pair_average_update(last: float, x: float) -> tuple[float, float]:
    """:meth:`PairAverage.step` on numbers: ``(mean, new last)`` for the sample ``x`` after
    ``last`` (a non-finite ``x`` passes through and is not kept; units of x)."""
    if not math.isfinite(x):
        return x, last
    prev = last if math.isfinite(last) else x
    return 0.5 * (x + prev), x


class PairAverage:
    """``(x_k + x_{k-1}) / 2`` of one signal (a non-finite sample passes through as is and
    is not kept)."""

    STATE_SIZE = 1  #: the state array holds the previous sample

    def __init__(self, state: np.ndarray | None = None) -> None:
        self.s = state if state is not None else np.zeros(self.STATE_SIZE)
        self.s[0] = math.nan

    @property
    def last(self) -> float:
        """The previous sample [units of x] (NaN before the first)."""
        return float(self.s[0])

    @last.setter
    def last(self, x: float) -> None:
        self.s[0] = x

    def reset(self, x: float) -> None:
        self.last = x

    def step(self, x: float) -> float:
        """The mean of ``x`` and the previous sample [units of x]."""
        out, self.last = pair_average_update(self.last, x)
        return out


def payload_update(s: Any, Q: Any, w_meas: float, P_L_mid: float, I_c: float, I_cb: float,
                   I_c1: float, I_cb1: float, D_mp: float, dt: float, b_c: float, F_c: float,
                   w_s: float, m_lo: float, m_hi: float) -> bool:
    """One period of :class:`PayloadObserver` in place on ``s``: ``s[0:4]`` the estimate
    ``(w, d, r, m)``, ``s[4:20]`` its covariance row by row; ``Q`` the process noise row by
    row (16 numbers); the inertia terms ``I_c, I_cb, I_c', I_cb'`` of eq. (8). The
    covariance products are written out for the structure of the transition matrix
    ``F = [[1, dt, dt^2/2, dt g], [0, 1, dt, 0], [0, 0, 1, 0], [0, 0, 0, 1]]``
    (``g = d a_m / d m``). Returns False (and leaves ``s`` as it was) for a non-finite
    innovation or estimate. Plain arithmetic on an indexable ``s``: the Python class and the
    compiled ARC-N step (controller.kernels_arc_n) run this one function."""
    w, d, r, m = s[0], s[1], s[2], s[3]
    Ih = I_c + I_cb * m
    if Ih < 1e-9:  # max(Ih, 1e-9): a NaN stays NaN
        Ih = 1e-9
    Ih1 = I_c1 + I_cb1 * m
    T_f = b_c * w + F_c * math.tanh(w / w_s)  # nominal friction, Table 2
    a_m = (D_mp * P_L_mid - Ih1 * w - T_f) / Ih  # eq. (1)
    g = -(I_cb * a_m + I_cb1 * w) / Ih  # d a_m / d m
    h2 = 0.5 * dt * dt
    dg = dt * g
    x0 = w + dt * (a_m + d) + 0.5 * dt * dt * r
    x1 = d + dt * r
    # A = F P (rows 2 and 3 of F are those of the identity)
    A = [0.0] * 16
    for j in range(4):
        A[j] = s[4 + j] + dt * s[8 + j] + h2 * s[12 + j] + dg * s[16 + j]
        A[4 + j] = s[8 + j] + dt * s[12 + j]
        A[8 + j] = s[12 + j]
        A[12 + j] = s[16 + j]
    # P_pred = A F' + Q
    Pp = [0.0] * 16
    for i in range(4):
        k = 4 * i
        Pp[k] = A[k] + dt * A[k + 1] + h2 * A[k + 2] + dg * A[k + 3] + Q[k]
        Pp[k + 1] = A[k + 1] + dt * A[k + 2] + Q[k + 1]
        Pp[k + 2] = A[k + 2] + Q[k + 2]
        Pp[k + 3] = A[k + 3] + Q[k + 3]
    res = w_meas - x0
    den = Pp[0] + 1.0
    K0, K1, K2, K3 = Pp[0] / den, Pp[4] / den, Pp[8] / den, Pp[12] / den
    n0, n1, n2, n3 = x0 + K0 * res, x1 + K1 * res, r + K2 * res, m + K3 * res
    if not (math.isfinite(res) and math.isfinite(n0) and math.isfinite(n1)
            and math.isfinite(n2) and math.isfinite(n3)):
        return False
    if n3 < m_lo:
        n3 = m_lo
    elif n3 > m_hi:
        n3 = m_hi
    s[0], s[1], s[2], s[3] = n0, n1, n2, n3
    K = (K0, K1, K2, K3)
    for i in range(4):
        for j in range(i, 4):
            v = 0.5 * ((Pp[4 * i + j] - K[i] * Pp[j]) + (Pp[4 * j + i] - K[j] * Pp[i]))
            s[4 + 4 * i + j] = v
            s[4 + 4 * j + i] = v
    return True


class PayloadObserver:
    """The 3-state observer (:func:`observer_update3`) extended by the payload ``m`` of the
    inertia ``I = I_c + I_cb m`` (eq. 8) as a fourth, slowly varying state: an extended
    Kalman filter, linearised each period about the estimate (``d w_pred / d m``), with the
    process noise of the first three states as in :func:`kalman_gains3` (per unit measurement
    variance) and ``q_m`` [(1000 kg)^2/s] on the payload. ``m`` stays in ``[m_lo, m_hi]``
    (Table 3's bounds of ``b1``). Units as :func:`observer_update3`. The state (estimate
    and covariance, :func:`payload_update`) is one array ``s``, a slice of the compiled
    ARC-N step's state when ``state`` is given."""

    STATE_SIZE = 20  #: (w, d, r, m) and the 4 x 4 covariance

    def __init__(self, omega_o: float, dt: float, q_m: float, m0: float, m_lo: float,
                 m_hi: float, b_c: float = 0.0, F_c: float = 0.0, w_s: float = 1e-3,
                 p_m0: float = 1e7, state: np.ndarray | None = None) -> None:
        self.p_m0 = p_m0
        if not (math.isfinite(omega_o) and omega_o > 0.0 and dt > 0.0):
            raise ValueError(f"observer bandwidth must be > 0 rad/s, got {omega_o!r}")
        self.dt = dt
        q = omega_o ** 6 * dt
        Q = np.zeros((4, 4))
        Q[:3, :3] = q * np.array([[dt ** 5 / 20.0, dt ** 4 / 8.0, dt ** 3 / 6.0],
                                  [dt ** 4 / 8.0, dt ** 3 / 3.0, dt ** 2 / 2.0],
                                  [dt ** 3 / 6.0, dt ** 2 / 2.0, dt]])
        Q[3, 3] = q_m * dt
        self.Q = Q
        self._Q_flat = Q.ravel().tolist()
        self.m0, self.m_lo, self.m_hi = m0, m_lo, m_hi
        self.b_c, self.F_c, self.w_s = b_c, F_c, w_s
        # the covariance a reset starts from: computed once here, since it depends only on Q
        # and dt (iterating it takes ~30 ms; a reset runs inside a 5 ms tick of the service)
        P = np.zeros((4, 4))
        P[:3, :3] = _steady_covariance_of(self.Q[:3, :3].tobytes(), self.dt)
        P[3, 3] = self.p_m0  # payload variance per unit measurement variance
        P.setflags(write=False)
        self._P_reset = P
        self.s = state if state is not None else np.zeros(self.STATE_SIZE)
        self.reset(0.0)

    @property
    def x(self) -> np.ndarray:
        """The estimate ``(w [rad/s], d [rad/s^2], r [rad/s^3], m [1000 kg])`` (a view)."""
        return self.s[0:4]

    @x.setter
    def x(self, v: np.ndarray) -> None:
        self.s[0:4] = v

    @property
    def P(self) -> np.ndarray:
        """Its covariance per unit measurement variance, 4 x 4 (a view)."""
        return self.s[4:20].reshape(4, 4)

    @P.setter
    def P(self, v: np.ndarray) -> None:
        self.s[4:20] = np.asarray(v).ravel()

    def reset(self, w: float) -> None:
        self.s[0:4] = (w if math.isfinite(w) else 0.0, 0.0, 0.0, self.m0)
        self.s[4:20] = self._P_reset.ravel()

    @property
    def w_hat(self) -> float:
        return float(self.s[0])

    @property
    def m_hat(self) -> float:
        return float(self.s[3])

    def step(self, w_meas: float, P_L_mid: float, terms: tuple[float, ...], D_mp: float
             ) -> float:
        """Advance one period with the inertia terms ``(I_c, I_cb, I_c', I_cb', ...)``;
        return the velocity estimate [rad/s]. Non-finite inputs leave the state as it was."""
        s = self.s.tolist()
        if payload_update(s, self._Q_flat, w_meas, P_L_mid, terms[0], terms[1], terms[2],
                          terms[3], D_mp, self.dt, self.b_c, self.F_c, self.w_s, self.m_lo,
                          self.m_hi):
            self.s[:] = s
        return float(self.s[0])


@functools.lru_cache(maxsize=16)
def _steady_covariance_of(Q3_bytes: bytes, dt: float) -> np.ndarray:
    """:func:`_steady_covariance` of the 3 x 3 ``Q3`` given as its bytes, once per process
    for each ``(Q3, dt)``: every run of a campaign builds its observer, and iterating the
    Riccati equation takes ~30 ms (read-only result)."""
    P = _steady_covariance(np.frombuffer(Q3_bytes).reshape(3, 3), dt)
    P.setflags(write=False)
    return P


def _steady_covariance(Q3: np.ndarray, dt: float, iterations: int = 20000) -> np.ndarray:
    """The steady-state a-posteriori covariance of the 3-state Kalman filter (unit R)."""
    A = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    P = np.eye(3)
    for _ in range(iterations):
        Pp = A @ P @ A.T + Q3
        K = Pp[:, 0] / (Pp[0, 0] + 1.0)
        P_new = Pp - np.outer(K, Pp[0, :])
        if np.allclose(P_new, P, rtol=1e-12, atol=0.0):
            return P_new
        P = P_new
    return P


class RippleNotch:
    """An adaptive notch at a known ripple frequency ``f_r`` [Hz] (the pump's piston
    frequency; the controller knows it from the pump speed): the LMS estimate of the ripple,
    ``a cos(2 pi f_r k dt) + b sin(2 pi f_r k dt)`` (``k`` the sample count since the
    reset: the controller's own period, not a time stamp), subtracted from the sample.
    Sampling aliases the reference exactly as it aliases the ripple (300 Hz at 200 Hz gives
    the alternation ``(-1)^k``), so no aliased frequency is needed; the ripple's phase is
    learnt in ``(a, b)``. ``bandwidth_Hz`` sets the adaptation
    step ``mu = 4 pi B dt``: a notch about ``B`` wide, so a signal away from the alias
    frequency passes with almost no phase lag (the phase budget of the loop is untouched)."""

    STATE_SIZE = 3  #: the state array holds ``(a, b, k)`` (``k`` as a float)

    def __init__(self, f_r: float, bandwidth_Hz: float, dt: float,
                 state: np.ndarray | None = None) -> None:
        if not (f_r > 0.0 and bandwidth_Hz > 0.0 and dt > 0.0):
            raise ValueError(f"ripple notch needs f_r, bandwidth > 0, got {f_r!r}, "
                             f"{bandwidth_Hz!r}")
        self.w_dt = 2.0 * math.pi * f_r * dt  #: reference phase per sample [rad]
        self.mu = 4.0 * math.pi * bandwidth_Hz * dt
        self.s = state if state is not None else np.zeros(self.STATE_SIZE)
        self.reset()

    @property
    def a(self) -> float:
        """Cosine weight of the ripple estimate [units of x]."""
        return float(self.s[0])

    @property
    def b(self) -> float:
        """Sine weight of the ripple estimate [units of x]."""
        return float(self.s[1])

    @property
    def k(self) -> int:
        """Samples since the reset."""
        return int(self.s[2])

    def reset(self) -> None:
        self.s[0:3] = 0.0

    def step(self, x: float) -> float:
        """The next sample ``x`` without the ripple estimate."""
        s = self.s
        e, s[0], s[1], s[2] = notch_update(float(s[0]), float(s[1]), float(s[2]), x,
                                           self.w_dt, self.mu)
        return e


def notch_update(a: float, b: float, k: float, x: float, w_dt: float, mu: float
                 ) -> tuple[float, float, float, float]:
    """:meth:`RippleNotch.step` on numbers: ``(x without the ripple, a, b, k)`` after the
    sample ``x`` (``k`` the sample count since the reset, as a float; a non-finite result
    passes ``x`` through and keeps ``a, b``)."""
    k = k + 1.0
    ph = float(np.fmod(w_dt * k, 2.0 * math.pi))  # math.fmod's exact result (numba has np's)
    c, s = math.cos(ph), math.sin(ph)
    e = x - (a * c + b * s)
    if not math.isfinite(e):
        return x, a, b, k
    return e, a + mu * e * c, b + mu * e * s, k


class PressureObserver:
    """A load-pressure observer from the pressure dynamics of docs/spec/arc.md,
    ``P_L' = beta3 (Q_L - D_m w - Q_loss)``, with ``Q_L`` from the controller's own spool
    command through a nominal spool (2nd-order lag ``f_v`` [Hz], damping ``zeta_v``, opening
    clipped to +-1) and the orifice equation of the valve inversion (``Kq``, ssqrt with
    linear band ``lin`` [bar]); corrected by the measured ``P_L`` with the per-sample gain
    ``l = 1 - exp(-2 pi f_p dt)``. The model carries the fast part of the pressure, the
    measurement the slow part (units: bar, L/min, rad/s, s; ``beta3`` [bar/s per L/min])."""

    STATE_SIZE = 4  #: the state array holds ``(P_hat, x, v, u)``

    def __init__(self, f_p: float, dt: float, beta3: float, D_m: float, Kq: float,
                 p_ref: float, lin: float, f_v: float = 50.0, zeta_v: float = 0.71,
                 C_loss: float = 0.0, substeps: int = 10, state: np.ndarray | None = None
                 ) -> None:
        if not (f_p > 0.0 and dt > 0.0 and beta3 > 0.0 and f_v > 0.0):
            raise ValueError(f"pressure observer needs f_p, beta3, f_v > 0, got {f_p!r}, "
                             f"{beta3!r}, {f_v!r}")
        self.l = 1.0 - math.exp(-2.0 * math.pi * f_p * dt)
        self.h = dt / substeps
        self.n = substeps
        self.beta3, self.D_m, self.Kq, self.p_ref, self.lin = beta3, D_m, Kq, p_ref, lin
        self.wn = 2.0 * math.pi * f_v
        self.zeta = zeta_v
        self.C_loss = C_loss  #: Q_loss = C_loss P_L [(L/min)/bar]
        #: ``(P_hat, x, v, u)``: the load pressure estimate [bar], the nominal spool opening
        #: [-] and its rate [1/s], the spool command of the last period [-]
        self.s = state if state is not None else np.zeros(self.STATE_SIZE)
        self.s[0:4] = 0.0

    @property
    def P_hat(self) -> float:
        """Load pressure estimate [bar]."""
        return float(self.s[0])

    @P_hat.setter
    def P_hat(self, val: float) -> None:
        self.s[0] = val

    @property
    def x(self) -> float:
        """Nominal spool opening [-]."""
        return float(self.s[1])

    @x.setter
    def x(self, val: float) -> None:
        self.s[1] = val

    @property
    def v(self) -> float:
        """Its rate [1/s]."""
        return float(self.s[2])

    @v.setter
    def v(self, val: float) -> None:
        self.s[2] = val

    @property
    def u(self) -> float:
        """The spool command of the last period [-]."""
        return float(self.s[3])

    def reset(self, P_L: float) -> None:
        """Estimate at the measured load pressure, spool at rest and closed."""
        self.s[0:4] = (P_L if math.isfinite(P_L) else 0.0, 0.0, 0.0, 0.0)

    def command(self, u: float) -> None:
        """The spool command sent this period (held until the next)."""
        self.s[3] = u if math.isfinite(u) else 0.0

    def step(self, P_meas: float, p_mean: float, Ps: float, w: float) -> float:
        """Advance one period (``p_mean = (p1 + p2)/2``, ``Ps``, ``w`` of this sample) and
        return the corrected load-pressure estimate [bar]."""
        s = self.s
        ok, P, x, v = pressure_update(
            float(s[0]), float(s[1]), float(s[2]), float(s[3]), P_meas, p_mean, Ps, w,
            self.l, self.h, self.n, self.beta3, self.D_m, self.Kq, self.p_ref, self.lin,
            self.wn, self.zeta, self.C_loss)
        if not ok:
            self.reset(P_meas)
            return P_meas
        s[0], s[1], s[2] = P, x, v
        return P


def pressure_update(P: float, x: float, v: float, u: float, P_meas: float, p_mean: float,
                    Ps: float, w: float, gain: float, h: float, n: int, beta3: float, D_m: float,
                    Kq: float, p_ref: float, lin: float, wn: float, zeta: float,
                    C_loss: float) -> tuple[bool, float, float, float]:
    """:meth:`PressureObserver.step` on numbers: ``(ok, P_hat, x, v)`` after ``n`` spool
    sub-steps of ``h`` [s] and the correction ``gain`` (the class's ``l``); ``ok`` False
    when the result is not finite (the caller then resets at ``P_meas``). Units as
    :class:`PressureObserver`."""
    wn2, c = wn * wn, 2.0 * zeta * wn
    for _ in range(n):
        a = wn2 * (u - x) - c * v
        x += h * v
        v += h * a
        xc = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        p1, p2 = p_mean + 0.5 * P, p_mean - 0.5 * P
        if xc >= 0.0:
            s = ssqrt(Ps - p1, lin) + ssqrt(p2 - p_ref, lin)
        else:
            s = ssqrt(p1 - p_ref, lin) + ssqrt(Ps - p2, lin)
        Q_L = 0.5 * Kq * xc * s
        P += h * beta3 * (Q_L - D_m * w - C_loss * P)
    P_new = P + gain * (P_meas - P)
    ok = math.isfinite(P_new) and math.isfinite(x) and math.isfinite(v)
    return ok, P_new, x, v
