"""Online desired-velocity trajectory generator, paper eq. (7), with initialisation eq. (27).

``w_d'' = -2 zeta_t w_t w_d' - w_t^2 (w_d - w_input)`` (eq. 7), subject to ``|w_d'| <= A`` and
``|w_d''| <= J``. The state (w_d [rad/s], w_d' [rad/s^2]) is integrated with a piecewise-constant
jerk on ``n`` sub-steps of ``h = dt/n`` per control period (exact for a triple integrator).
Per sub-step the jerk requested by eq. (7) is limited (ARC.md):

1. to ``[-J, J]``;
2. so that ``|w_d' + j h| <= A``;
3. by the braking curve: after the sub-step, full opposite jerk must still bring ``w_d'`` to 0
   before ``w_d`` crosses ``w_input`` (and ``w_d`` itself must not pass it);
4. to ``[-J, J]`` again.

The braking condition for a target above ``w_d`` is ``G(a1) <= R`` with ``a1 = a + j h``,
``R = w_input - w_d - a h / 2`` and ``G(x) = x h / 2 + max(x, 0)^2 / (2 J)`` (monotone in x), so
the largest admissible ``a1`` has the closed form :func:`_a1_max`; mirrored for a target below.
``j = -J`` (resp. ``+J``) keeps the braking condition invariant, so once it holds, limits 1-4
never conflict: both limits hold exactly and ``w_d`` never overshoots ``w_input``.
"""

from __future__ import annotations

import math

from controller.params import ControllerParams


def _a1_max(R: float, h: float, J: float) -> float:
    """Largest end-of-sub-step acceleration ``x`` with ``x h/2 + max(x,0)^2/(2J) <= R``."""
    if R >= 0.0:
        return J * (-0.5 * h + math.sqrt(0.25 * h * h + 2.0 * R / J))
    return 2.0 * R / h


class TrajectoryGenerator:
    """Eq. (7) with exact acceleration/jerk limits; outputs ``(w_d, w_d', w_d'')``.

    Units: w_d [rad/s], w_d' [rad/s^2], w_d'' [rad/s^3]; time [s].
    """

    __slots__ = ("A", "J", "_c1", "_c2", "_h", "_n", "a", "j", "w")

    def __init__(self, params: ControllerParams) -> None:
        self.A = params.A
        self.J = params.J
        self._c1 = 2.0 * params.zeta_t * params.omega_t  # 2 zeta_t w_t, eq. (7)
        self._c2 = params.omega_t * params.omega_t  # w_t^2, eq. (7)
        self._n = params.trajectory_substeps
        self._h = params.dt_s / params.trajectory_substeps
        self.w = 0.0
        self.a = 0.0
        self.j = 0.0

    def reset(self, omega_d0: float, omega_d_dot0: float) -> None:
        """Set ``w_d(0)`` and ``w_d'(0)`` (eq. 27); ``w_d'(0)`` is clipped to ``[-A, A]``."""
        A = self.A
        self.w = float(omega_d0)
        a0 = float(omega_d_dot0)
        self.a = A if a0 > A else (-A if a0 < -A else (a0 if a0 == a0 else 0.0))
        self.j = 0.0

    @property
    def output(self) -> tuple[float, float, float]:
        """``(w_d, w_d', w_d'')``; w_d'' is the jerk of the last sub-step."""
        return self.w, self.a, self.j

    def step(self, omega_input: float) -> tuple[float, float, float]:
        """Advance one control period with ``w_input`` held; return ``(w_d, w_d', w_d'')``."""
        if not math.isfinite(omega_input):
            omega_input = self.w  # hold: never propagate a non-finite command
        A, J, h, c1, c2 = self.A, self.J, self._h, self._c1, self._c2
        w, a, j = self.w, self.a, self.j
        for _ in range(self._n):
            j = -c1 * a - c2 * (w - omega_input)  # eq. (7)
            # 1. jerk limit
            if j > J:
                j = J
            elif j < -J:
                j = -J
            # 2. acceleration limit over the sub-step
            j_hi = (A - a) / h
            j_lo = (-A - a) / h
            if j > j_hi:
                j = j_hi
            elif j < j_lo:
                j = j_lo
            # 3. braking curve towards w_input (no overshoot)
            if omega_input >= w:
                j_b = (_a1_max(omega_input - w - 0.5 * a * h, h, J) - a) / h
                if j > j_b:
                    j = j_b
            else:
                j_b = (-_a1_max(w - omega_input + 0.5 * a * h, h, J) - a) / h
                if j < j_b:
                    j = j_b
            # 4. jerk limit again
            if j > J:
                j = J
            elif j < -J:
                j = -J
            # exact piecewise-constant-jerk integration
            w += a * h + 0.5 * j * h * h
            a += j * h
            # round-off guard: the limits are exact in exact arithmetic
            if a > A:
                a = A
            elif a < -A:
                a = -A
        self.w, self.a, self.j = w, a, j
        return w, a, j


def initial_acceleration(
    D_mp: float,
    P_L: float,
    Ih: float,
    Ih_dot: float,
    omega: float,
    T_loss_hat: float,
    b2_hat: float,
) -> float:
    """Eq. (27): ``w_d'(0) = (1/Ih) [D_mp P_L - Ih' w - T_loss^ + b2^]`` [rad/s^2] (unclipped).

    ``Ih`` [1000 kg*m^2] is floored at a tiny positive value so this never divides by zero.
    """
    return (D_mp * P_L - Ih_dot * omega - T_loss_hat + b2_hat) / max(Ih, 1e-9)  # eq. (27)
