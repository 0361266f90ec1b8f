"""Online desired-velocity trajectory generator, paper eq. (7), with initialisation eq. (27).

``w_d'' = -2 zeta_t w_t w_d' - w_t^2 (w_d - w_input)`` (eq. 7), subject to ``|w_d'| <= A`` and
``|w_d''| <= J``. The state (w_d [rad/s], w_d' [rad/s^2]) is integrated with a piecewise-constant
jerk on ``n`` sub-steps of ``h = dt/n`` per control period (exact for a triple integrator).
Per sub-step the jerk requested by eq. (7) is limited (docs/spec/arc.md):

1. to ``[-J, J]``;
2. so that ``|w_d' + j h| <= A``;
3. by the braking curve: after the sub-step, full opposite jerk must still bring ``w_d'`` to 0
   before ``w_d`` crosses ``w_input`` (and ``w_d`` itself must not pass it);
4. to ``[-J, J]`` again.

The braking curve is the discrete one the generator itself can fly: from acceleration
``x >= 0`` it brakes with ``-J`` while ``x >= J h`` and then with ``-x_rest/h`` for one sub-step,
covering ``D(x) = h [n (x + rho)/2 + rho/2]`` (``n = floor(x/(J h))``, ``rho = x - n J h``) and
ending at rest exactly. For a target above ``w_d`` the condition after the sub-step is
``e1 + D(a1) <= 0`` (``e = w_d - w_input``; for ``a1 < 0`` simply ``e1 <= 0``). With
``a1 = a + j h`` and ``w1 = w + h (a + a1)/2`` this is ``h x/2 + D(x) <= R``,
``R = w_input - w_d - a h / 2``, monotone in ``x``, solved in closed form by :func:`_a1_max`;
mirrored for a target below. Once it holds, the braking sequence itself keeps it holding, so
limits 1-4 never conflict: both limits hold exactly and ``w_d`` never overshoots ``w_input``.

A command change can leave a state whose braking distance already passes the new ``w_input``,
or a state at/past ``w_input`` moving away from it (no jerk-limited generator avoids that
excursion). Then the request is the braking jerk ``clip(-a/h, -J, J)`` until ``w_d'`` is zero,
so the excursion is the unavoidable braking distance and nothing more.
"""

from __future__ import annotations

import math

from controller.params import ControllerParams


def _a1_max(R: float, h: float, J: float) -> float:
    """Largest end-of-sub-step acceleration ``x`` with ``h x/2 + D(x) <= R`` (module doc)."""
    if R <= 0.0:
        return 2.0 * R / h  # x <= 0: only w1 <= w_input is required
    c = J * h  # acceleration change of one full-jerk sub-step
    # f(n c) = (h c / 2) n (n + 1): the largest n with f(n c) <= R
    n = math.floor(0.5 * (-1.0 + math.sqrt(1.0 + 8.0 * R / (h * c))))
    if n < 0:
        n = 0
    # on [n c, (n+1) c): f(x) = (h/2) (n + 1) (2 rho + n c)
    rho = 0.5 * (2.0 * R / (h * (n + 1)) - n * c)
    if rho < 0.0:
        rho = 0.0
    elif rho > c:
        rho = c
    return n * c + rho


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
        w, a, j = advance_trajectory(self.w, self.a, self.j, omega_input, self.A, self.J,
                                     self._h, self._c1, self._c2, self._n)
        self.w, self.a, self.j = w, a, j
        return w, a, j


def advance_trajectory(
    w: float, a: float, j: float, omega_input: float, A: float, J: float, h: float,
    c1: float, c2: float, n: int,
) -> tuple[float, float, float]:
    """One control period of eq. (7) from ``(w_d, w_d', w_d'') = (w, a, j)``: ``n`` sub-steps
    of ``h`` [s] with the limits of the module doc (``A``, ``J``; ``c1 = 2 zeta_t w_t``,
    ``c2 = w_t^2``); returns the new ``(w_d, w_d', w_d'')``. A non-finite ``w_input`` is held
    at ``w_d`` (never propagated). Plain floats only: the same function runs compiled in the
    controller step (:mod:`controller.jit`)."""
    if not math.isfinite(omega_input):
        omega_input = w  # hold: never propagate a non-finite command
    for _ in range(n):
        e = w - omega_input
        if (e >= 0.0 and a > 0.0) or (e <= 0.0 and a < 0.0):
            # at/past w_input and moving away (module doc): brake to w_d' = 0
            j = -a / h
            if j > J:
                j = J
            elif j < -J:
                j = -J
        else:
            j = -c1 * a - c2 * e  # eq. (7)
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
            if e <= 0.0:
                j_b = (_a1_max(-e - 0.5 * a * h, h, J) - a) / h
                if j > j_b:
                    j = j_b
            else:
                j_b = (-_a1_max(e + 0.5 * a * h, h, J) - a) / h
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
