"""The swing drive's physics: eq. (1) and eq. (3) with the 4-way valve, fixed-step RK4.

State ``(theta, omega, p1, p2, x_v, v_v)``; units of paper Table 1 (bar, L/min, rad/s, kN*m,
1000 kg*m^2, s). With ``I = I_c(q) + I_cb(q) m_L`` (Table 2, :mod:`plant_emulator.machine`)::

    theta'      = omega
    I omega'    = D_mp P_L - I' omega - T_loss(omega) - T_e + T_g(q, theta, alpha, m_L)   (1)
    p1' = (beta_e/V0) [ Q1 - D_m omega - Q_lossi - Q_losse1 - Q_relief1 + Q_anticav1 ]   (3)
    p2' = (beta_e/V0) [-Q2 + D_m omega + Q_lossi - Q_losse2 - Q_relief2 + Q_anticav2 ]   (3)
    x_v'' = w_n^2 (x_cmd - x_v) - 2 zeta w_n x_v'                         (spool, Sec. 4)

with ``P_L = p1 - p2``, ``T_loss = b_c w + F_c tanh(w / omega_smooth)``, ``T_e = 0``,
``Q_lossi = C_im (p1 - p2)``, ``Q_lossej = C_emj (p_j - p_ref)`` and the valve of
:mod:`plant_emulator.valve` (orifices, relief, anti-cavitation, watchdog). ``dp/dt`` [bar/s]
``= (beta_e/V0) Q`` [L/min] exactly as printed (docs/spec/arc.md: no 1/60). ``I' = grad(I).q'``.

Integration: classic RK4 with a fixed step ``dt`` (default 0.5 ms); the spool command is held
over a step (zero-order hold of the latest valve command, after the watchdog). The spool's
mechanical stops are applied after each step (position clipped to [-1, 1], velocity into the
stop zeroed); inside a step the flows use the clipped opening.

Speed: link motion is known in advance, so ``I``, ``I'`` and the gravity moments are evaluated
(:mod:`plant_emulator.machine`) on the grid of RK4 stage times (every ``dt/2``) in chunks of
``CHUNK_STEPS`` steps, and the derivative itself is plain float arithmetic
(:func:`derivative_values`, an inlined copy of the valve and machine functions; a test checks
it against :func:`reference_derivative`). The same functions run compiled by numba
(:func:`compiled_kernels`, loaded when a plant is constructed): :meth:`Plant.advance_steps`
integrates many steps in one call (:func:`advance_kernel`) and the grid comes from compiled
loops, with the same numbers to the last bit (``tests/plant_emulator/test_compiled_plant.py``);
``SWING_HIL_JIT=0`` keeps everything in plain Python.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from plant_emulator.links import LinkMotion
from plant_emulator.machine import (
    MachineTruth,
    along_grid,
    default_machine_truth,
    factor_rows,
    gravity_torque,
    grid_from_rows,
    inertia_along,
    sin_moment_along,
)
from plant_emulator.params import PlantParams, PlantState, load_plant_params, with_overrides
from plant_emulator.valve import (
    ValveDriver,
    anticavitation_flow,
    orifice_flows,
    relief_flow,
    signed_root,
)

if TYPE_CHECKING:  # pragma: no cover
    from plant_emulator.scenario import Scenario

__all__ = ["Plant", "PlantState", "PlantTruth"]

#: RK4 steps per chunk of precomputed link-motion terms
CHUNK_STEPS = 1000
#: chunks of link-motion factor rows kept per process (compiled path; 224 kB each)
ROWS_CACHE_CHUNKS = 64
_ROWS_CACHE: collections.OrderedDict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = (
    collections.OrderedDict())


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """The plant's ground truth at one instant (what no sensor sees completely)."""

    t: float  #: time [s]
    theta: float  #: swing angle [rad]
    omega: float  #: swing velocity [rad/s]
    p1: float  #: chamber 1 pressure [bar]
    p2: float  #: chamber 2 pressure [bar]
    Ps: float  #: supply pressure [bar]
    x_v: float  #: spool opening [-1, 1]
    x_cmd: float  #: spool command after current calibration and watchdog [-1, 1]
    Q1: float  #: valve flow into port 1 [L/min]
    Q2: float  #: valve flow out of port 2 [L/min]
    Q_L: float  #: load flow (Q1 + Q2)/2 [L/min]
    P_L: float  #: load pressure p1 - p2 [bar]
    T_g: float  #: gravity torque [kN*m]
    I: float  # noqa: E741 - paper name; swing inertia [1000 kg*m^2]
    q: tuple[float, float, float]  #: link angles [rad]
    m_L: float  #: true payload [1000 kg]
    beta_e: float  #: true bulk modulus [bar]
    alpha: float  #: ground slope [rad]
    relief_open: bool  #: a line relief valve is open
    spool_saturated: bool  #: the spool is at a stop (|x_v| = 1)
    I_dot: float  #: swing inertia rate [1000 kg*m^2/s]
    i_a_mA: float  #: effective solenoid A current (after the watchdog) [mA]
    i_b_mA: float  #: effective solenoid B current [mA]
    watchdog_expired: bool  #: the valve command is older than the watchdog time


def fast_constructor(cls: type) -> Callable[..., Any]:
    """A positional constructor for the frozen slots dataclass ``cls``, ~4x faster than its
    ``__init__`` (which sets every field through ``object.__setattr__``): the fields are
    stored on a mutable twin with the same slots, which then takes ``cls`` as its class (the
    same memory layout, so the result *is* a ``cls`` instance: equal, hashable, frozen and
    picklable like one made by ``cls(...)``). For the per-period records of the batch loop."""
    names = [f.name for f in dataclasses.fields(cls)]
    if tuple(names) != tuple(getattr(cls, "__slots__", ())):
        raise TypeError(f"{cls.__name__}: fast_constructor needs a slots dataclass")
    twin = type(f"_{cls.__name__}Builder", (), {"__slots__": tuple(names)})
    src = (f"def new({', '.join(names)}):\n    o = _twin()\n"
           + "".join(f"    o.{n} = {n}\n" for n in names)
           + "    o.__class__ = _cls\n    return o\n")
    ns: dict[str, Any] = {"_twin": twin, "_cls": cls}
    exec(src, ns)
    new: Callable[..., Any] = ns["new"]
    new.__doc__ = f"``{cls.__name__}(*fields)``, positional, fast"
    return new


_new_truth = fast_constructor(PlantTruth)


def _along_grid(
    q: np.ndarray, q_dot: np.ndarray, m_L: float, gravity: bool, m: MachineTruth | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``I = I_c + I_cb m_L``, ``I' = grad(I).q'`` and ``A(q) + m_L B(q)`` along (N, 3) arrays
    of link angles [rad] and rates [rad/s] (machine ``m``, default ``machine.toml``)."""
    m = m or default_machine_truth()
    I, I_dot = inertia_along(m, q, q_dot, m_L)  # noqa: E741 - paper name; eq. (8)
    return I, I_dot, (sin_moment_along(m, q, m_L) if gravity else None)


#: the plant's constants as :func:`derivative_values` reads them (one tuple, this order)
CONSTANTS = ("beta_v0", "D_mp", "D_m", "b_c", "F_c", "omega_smooth", "C_im", "C_em1", "C_em2",
             "p_ref", "Ps", "Kq", "dp_linear", "inv_sqrt_linear", "p_relief", "G_relief",
             "G_anticav", "spool_wn2", "spool_2zeta_wn")

F6 = tuple[float, float, float, float, float, float]


def plant_constants(p: PlantParams) -> tuple[float, ...]:
    """The constants of :func:`derivative_values` (names: :data:`CONSTANTS`)."""
    return (p.beta_e / p.V0, p.D_mp, p.D_m, p.b_c, p.F_c, p.omega_smooth, p.C_im, p.C_em1,
            p.C_em2, p.p_ref, p.Ps, p.Kq, p.dp_linear, 1.0 / math.sqrt(p.dp_linear),
            p.p_relief, p.G_relief, p.G_anticav, p.spool_wn**2,
            2.0 * p.spool_zeta * p.spool_wn)


def derivative_values(
    c: tuple[float, ...], locked_rotor: bool, I: float, I_dot: float, g_s: float,  # noqa: E741
    g_c: float, x_cmd: float, theta: float, w: float, p1: float, p2: float, x: float, v: float,
) -> F6:
    """The state derivative in plain floats (see the module docstring): an inlined copy of
    the valve and machine functions, checked against :func:`reference_derivative`. ``c`` is
    :func:`plant_constants`; ``g_s``, ``g_c`` are T_g's sin(theta) and cos(theta)
    coefficients [kN*m]. The compiled plant (:mod:`plant_emulator.jit`) runs this function."""
    (beta_v0, D_mp, D_m, b_c, F_c, w_s, C_im, C_em1, C_em2, p_ref, Ps, Kq, d_lin,
     inv_sqrt_lin, p_rel, G_rel, G_ac, wn2, two_zeta_wn) = c
    xc = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
    if xc >= 0.0:
        d1, d2 = Ps - p1, p2 - p_ref
    else:
        d1, d2 = p1 - p_ref, Ps - p2
    # ssqrt, linearised for |dp| < dp_linear (valve.ssqrt)
    s1 = (math.sqrt(d1) if d1 >= d_lin else (-math.sqrt(-d1) if d1 <= -d_lin
                                             else d1 * inv_sqrt_lin))
    s2 = (math.sqrt(d2) if d2 >= d_lin else (-math.sqrt(-d2) if d2 <= -d_lin
                                             else d2 * inv_sqrt_lin))
    kx = Kq * xc
    Q1 = kx * s1 - C_im * (p1 - p2) - C_em1 * (p1 - p_ref)  # eq. (3) numerator, chamber 1
    Q2 = -kx * s2 + C_im * (p1 - p2) - C_em2 * (p2 - p_ref)  # chamber 2
    if p1 > p_rel:
        Q1 -= G_rel * (p1 - p_rel)
    elif p1 < p_ref:
        Q1 += G_ac * (p_ref - p1)
    if p2 > p_rel:
        Q2 -= G_rel * (p2 - p_rel)
    elif p2 < p_ref:
        Q2 += G_ac * (p_ref - p2)
    if locked_rotor:
        dtheta = dw = 0.0
    else:
        dtheta = w
        T = D_mp * (p1 - p2) - I_dot * w - b_c * w - F_c * math.tanh(w / w_s)  # eq. (1)
        if g_s != 0.0 or g_c != 0.0:
            T += g_s * math.sin(theta) + g_c * math.cos(theta)  # T_g, Table 2
        dw = T / I
        Q1 -= D_m * w
        Q2 += D_m * w
    return (dtheta, dw, beta_v0 * Q1, beta_v0 * Q2, v, wn2 * (x_cmd - x) - two_zeta_wn * v)


def rk4_step(
    c: tuple[float, ...], locked_rotor: bool, I0: float, I1: float, I2: float, Id0: float,
    Id1: float, Id2: float, gs0: float, gs1: float, gs2: float, gc: float, x_cmd: float,
    h: float, th: float, w: float, p1: float, p2: float, x: float, v: float,
) -> tuple[float, float, float, float, float, float, bool]:
    """One classic RK4 step of ``h`` [s] with the inertia, its rate and the gravity moment at
    the step's start, middle and end (``I0, I1, I2`` ...); then the spool's mechanical stops.
    Returns the new state and whether the spool is at a stop."""
    f = derivative_values
    h2 = 0.5 * h
    a = f(c, locked_rotor, I0, Id0, gs0, gc, x_cmd, th, w, p1, p2, x, v)
    b = f(c, locked_rotor, I1, Id1, gs1, gc, x_cmd,
          th + h2 * a[0], w + h2 * a[1], p1 + h2 * a[2], p2 + h2 * a[3],
          x + h2 * a[4], v + h2 * a[5])
    d_ = f(c, locked_rotor, I1, Id1, gs1, gc, x_cmd,
           th + h2 * b[0], w + h2 * b[1], p1 + h2 * b[2], p2 + h2 * b[3],
           x + h2 * b[4], v + h2 * b[5])
    d = f(c, locked_rotor, I2, Id2, gs2, gc, x_cmd,
          th + h * d_[0], w + h * d_[1], p1 + h * d_[2], p2 + h * d_[3],
          x + h * d_[4], v + h * d_[5])
    h6 = h / 6.0
    th += h6 * (a[0] + 2.0 * (b[0] + d_[0]) + d[0])
    w += h6 * (a[1] + 2.0 * (b[1] + d_[1]) + d[1])
    p1 += h6 * (a[2] + 2.0 * (b[2] + d_[2]) + d[2])
    p2 += h6 * (a[3] + 2.0 * (b[3] + d_[3]) + d[3])
    x += h6 * (a[4] + 2.0 * (b[4] + d_[4]) + d[4])
    v += h6 * (a[5] + 2.0 * (b[5] + d_[5]) + d[5])
    at_stop = False
    if x >= 1.0:  # mechanical stops: hold at the stop, no velocity into it
        x = 1.0
        v = v if v < 0.0 else 0.0
        at_stop = True
    elif x <= -1.0:
        x = -1.0
        v = v if v > 0.0 else 0.0
        at_stop = True
    return th, w, p1, p2, x, v, at_stop


def advance_kernel(
    pc: np.ndarray, locked_rotor: bool, grid: np.ndarray, k0: int, n_steps: int, n0: int,
    gc: float, x_cmd_fresh: float, t_expire: float, h: float, s: np.ndarray,
) -> None:
    """``n_steps`` RK4 steps from step index ``n0`` in place on ``s`` = (theta, omega, p1, p2,
    x_v, v_v, relief-open time, spool-at-stop time, then Q1, Q2 at the end): what
    :meth:`Plant.step` does that many
    times. ``grid`` rows: I, I', gravity moment on the chunk's half-step grid (step n0 starts
    at column ``k0``); ``pc`` = :func:`plant_constants` as an array; the valve command
    ``x_cmd_fresh`` holds while ``n h <= t_expire`` (the watchdog), then 0. Compiled by
    :mod:`plant_emulator.jit`."""
    c = (pc[0], pc[1], pc[2], pc[3], pc[4], pc[5], pc[6], pc[7], pc[8], pc[9], pc[10],
         pc[11], pc[12], pc[13], pc[14], pc[15], pc[16], pc[17], pc[18])
    p_relief = pc[14]
    th, w, p1, p2, x, v = s[0], s[1], s[2], s[3], s[4], s[5]
    relief, sat = s[6], s[7]
    for i in range(n_steps):
        k = k0 + 2 * i
        x_cmd = x_cmd_fresh if (n0 + i) * h <= t_expire else 0.0  # watchdog
        th, w, p1, p2, x, v, at_stop = rk4_step(
            c, locked_rotor, grid[0, k], grid[0, k + 1], grid[0, k + 2], grid[1, k],
            grid[1, k + 1], grid[1, k + 2], grid[2, k], grid[2, k + 1], grid[2, k + 2], gc,
            x_cmd, h, th, w, p1, p2, x, v)
        if at_stop:
            sat += h
        if p1 > p_relief or p2 > p_relief:
            relief += h
    s[0], s[1], s[2], s[3], s[4], s[5] = th, w, p1, p2, x, v
    s[6], s[7] = relief, sat
    s[8], s[9] = orifice_values(x, p1, p2, pc[11], pc[10], pc[9], pc[12])  # for truth()
    k = k0 + 2 * n_steps  # the next step's start (the last column at a chunk's end)
    s[10], s[11], s[12] = grid[0, k], grid[1, k], grid[2, k]


def orifice_values(x_v: float, p1: float, p2: float, Kq: float, Ps: float, p_ref: float,
                   dp_linear: float) -> tuple[float, float]:
    """:func:`plant_emulator.valve.orifice_flows` on plain numbers (the same operations,
    through the same :func:`~plant_emulator.valve.signed_root`), for the compiled step."""
    x = min(max(x_v, -1.0), 1.0)
    k = Kq * x
    if x >= 0.0:
        return k * signed_root(Ps - p1, dp_linear), k * signed_root(p2 - p_ref, dp_linear)
    return k * signed_root(p1 - p_ref, dp_linear), k * signed_root(Ps - p2, dp_linear)


class Plant:
    """The emulated swing drive. Create with :meth:`from_scenario` or directly.

    Args:
        params: true plant parameters (initial state included).
        links: link motion q(t).
        dt: RK4 step [s].
        locked_rotor: hold theta and omega fixed (a blocked motor; test rig).
        machine: the emulated machine's Table 2 polynomials (default ``machine.toml``).
    """

    def __init__(
        self, params: PlantParams, links: LinkMotion, dt: float = 0.0005, *,
        locked_rotor: bool = False, machine: MachineTruth | None = None,
    ) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.params = params
        self.links = links
        self.dt = float(dt)
        self.locked_rotor = locked_rotor
        s = params.initial
        self._x = [s.theta, s.omega, s.p1, s.p2, min(max(s.x_v, -1.0), 1.0), s.v_v]
        self._n = 0
        self._driver = ValveDriver(params)
        self._x_cmd_fresh = 0.0  # spool command of the latest valve command
        self._t_expire = -math.inf  # when the watchdog drops it [s]
        self._currents = (0.0, 0.0)  # the latest command's currents [mA]
        self._c = plant_constants(params)
        m = self.machine = machine or default_machine_truth()
        sa = math.sin(params.alpha) * m.g_m_s2
        self._g_c = m.cos_coefficient(params.m_L) * sa
        self._g_sin_alpha = sa
        self._p_relief = params.p_relief
        self._chunk = -1
        #: a chunk's grid computed ahead by prepare(): (chunk, grid, rows for the Python step)
        self._ahead: tuple[int, np.ndarray, list[list[float]] | None] | None = None
        self._I: list[float] = []
        self._Id: list[float] = []
        self._gs: list[float] = []
        self._grid = np.zeros((3, 0))  # the same three rows as one array (compiled path)
        # state, time accumulators (relief open, spool at a stop) and what truth() reads at
        # the end of a compiled advance: one array the compiled step updates in place
        self._s = np.zeros(13)
        self._s[:6] = self._x
        self._jit = compiled_kernels()  # compiled (or loaded from the cache) here
        if self._jit is not None:
            self._pc = np.array(self._c)
            self._pc.setflags(write=False)
        self._q_at: tuple[int, tuple[float, float, float]] = (-1, (0.0, 0.0, 0.0))
        #: (step, Q1, Q2, I, I', sin moment) left by the compiled step for truth() at that step
        self._end: tuple[int, float, float, float, float, float] = (-1, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._i_max, self._i_db = params.i_max, params.i_deadband
        self._i_span = params.i_sat - params.i_deadband

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, params: PlantParams | None = None, dt: float = 0.0005,
        **kwargs: bool,
    ) -> Plant:
        """A plant for ``scenario``: its payload, slope, beta_e (if set) and initial state
        override ``params`` (default: the shipped ``params.toml``); its machine (if set)
        replaces ``machine.toml``."""
        base = params if params is not None else load_plant_params()
        over: dict[str, object] = {"m_L": scenario.m_L, "alpha": scenario.slope_rad}
        if scenario.beta_e is not None:
            over["beta_e"] = scenario.beta_e
        if scenario.initial:
            over["initial"] = dict(scenario.initial)
        return cls(with_overrides(base, over, f"scenario {scenario.name}"), scenario.links,
                   dt, machine=scenario.machine, **kwargs)

    def __getstate__(self) -> dict[str, object]:
        """Picklable and copyable: the compiled kernels are fetched again on unpickling."""
        state = dict(self.__dict__)
        state["_jit"] = None
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._jit = compiled_kernels()
        if self._jit is not None and not hasattr(self, "_pc"):
            self._pc = np.array(self._c)
            self._pc.setflags(write=False)
        self._chunk = -1  # the grid rows are rebuilt for the path now in use
        self._ahead = None

    # --- state -----------------------------------------------------------------------------
    @property
    def relief_open_time_s(self) -> float:
        """Accumulated time a line relief valve was open [s]."""
        return float(self._s[6])

    @relief_open_time_s.setter
    def relief_open_time_s(self, value: float) -> None:
        self._s[6] = value

    @property
    def spool_saturated_time_s(self) -> float:
        """Accumulated time the spool was at a mechanical stop [s]."""
        return float(self._s[7])

    @spool_saturated_time_s.setter
    def spool_saturated_time_s(self, value: float) -> None:
        self._s[7] = value

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self._n * self.dt

    @property
    def steps(self) -> int:
        """RK4 steps taken so far."""
        return self._n

    @property
    def state(self) -> PlantState:
        """Current state."""
        return PlantState(*self._x)

    def set_valve_currents(self, i_a_mA: float, i_b_mA: float) -> None:
        """A fresh valve command: solenoid currents [mA], stamped at :attr:`t` (watchdog)."""
        t = self._n * self.dt
        i_a, i_b = float(i_a_mA), float(i_b_mA)
        d = self._driver
        d.command(i_a, i_b, t)
        # as the driver keeps them (non-finite -> 0): its currents(t) until the watchdog
        i_a = i_a if math.isfinite(i_a) else 0.0
        i_b = i_b if math.isfinite(i_b) else 0.0
        self._currents = (i_a, i_b)
        self._x_cmd_fresh = self._opening(i_a) - self._opening(i_b)  # = d.spool_command(t)
        self._t_expire = d.expires_at

    def set_params(self, params: PlantParams, *, spool_stuck_at: float | None = None) -> None:
        """Change the true parameters from the current time on, keeping the state (the plant
        faults of the fault matrix: a payload step, a slope change, a supply pressure drop,
        more leakage, a relief valve set elsewhere). ``spool_stuck_at``: the spool sticks at
        this opening [-1, 1] (its dynamics frozen, velocity zero) whatever the command, until
        called again without it."""
        self.params = params
        stuck = spool_stuck_at is not None
        eff = dataclasses.replace(params, spool_freq_hz=0.0) if stuck else params
        self._c = plant_constants(eff)  # spool_wn = 0: x_v'' = 0, so x_v holds
        if self._jit is not None:
            self._pc = np.array(self._c)
            self._pc.setflags(write=False)
        m = self.machine
        sa = math.sin(params.alpha) * m.g_m_s2
        self._g_c = m.cos_coefficient(params.m_L) * sa
        self._g_sin_alpha = sa
        self._p_relief = params.p_relief
        if spool_stuck_at is not None:
            x = min(max(float(spool_stuck_at), -1.0), 1.0)
            self._x[4] = self._s[4] = x
            self._x[5] = self._s[5] = 0.0
        self._chunk = -1  # the inertia and gravity grid hold m_L and the slope
        self._ahead = None  # ... and so does a grid computed ahead
        self._end = (-1, 0.0, 0.0, 0.0, 0.0, 0.0)  # truth() recomputes with the new values

    def _opening(self, i_mA: float) -> float:
        """:func:`plant_emulator.valve.opening_of_current` (the same comparisons, without
        the builtin ``min``/``max`` calls; finite currents)."""
        i = 0.0 if i_mA < 0.0 else i_mA
        i = self._i_max if self._i_max < i else i
        f = (i - self._i_db) / self._i_span
        f = 0.0 if f < 0.0 else f
        return 1.0 if f > 1.0 else f

    # --- precomputed link-motion terms ------------------------------------------------------
    def _compute_chunk(self, c: int) -> tuple[np.ndarray, list[list[float]] | None]:
        """I, I' and the gravity sin(theta) coefficient on the half-step grid of chunk c
        (and, for the Python step, the same rows as lists)."""
        K = CHUNK_STEPS
        k = self._jit
        if k is None:
            j = np.arange(2 * c * K, 2 * (c + 1) * K + 1)
            q, qd, _ = self.links.sample(j * (0.5 * self.dt))
            grid = along_grid(self.machine, q, qd, self.params.m_L, self._g_sin_alpha)
            return grid, grid.tolist()  # the Python step reads lists
        fT, fdT = self._factor_rows(c)
        return grid_from_rows(self.machine, fT, fdT, self.params.m_L, self._g_sin_alpha,
                              k.grid), None

    def _load_chunk(self, c: int) -> None:
        """Make chunk c's grid the current one (computed by :meth:`prepare` ahead of time,
        or now)."""
        ahead = self._ahead
        if ahead is not None and ahead[0] == c:
            grid, rows = ahead[1], ahead[2]
            self._ahead = None
        else:
            grid, rows = self._compute_chunk(c)
        if rows is not None:
            self._I, self._Id, self._gs = rows
        self._grid = grid  # rows: eq. (8) I = I_c + I_cb m_L, I', T_g's sin(theta) moment
        self._chunk = c

    def prepare(self, n_steps: int) -> None:
        """Compute now the link-motion grid that the next ``n_steps`` steps, and the state
        after them (what :meth:`truth` reads), will need, when that is a chunk not loaded
        yet. It changes no number: the same chunk is loaded, only earlier.

        A real-time loop calls this in its idle time, after the period's frames are out:
        the step that crosses a chunk boundary (every :data:`CHUNK_STEPS` steps, 0.5 s at
        the default 0.5 ms) would otherwise spend about a millisecond on it, between the
        wake-up and the sensor set (docs/realtime.md, the sensor set late every 0.5 s)."""
        if n_steps <= 0:
            return
        c = (self._n + n_steps) // CHUNK_STEPS  # the chunk that holds the steps' end
        if c == self._chunk or (self._ahead is not None and self._ahead[0] == c):
            return
        self._ahead = (c, *self._compute_chunk(c))

    def _factor_rows(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """The link motion's factor rows on chunk c's grid (compiled path), from a small
        per-process cache: they depend only on the link motion, so the runs of a campaign
        share them (the cos/sin are most of the cost of a chunk)."""
        K = CHUNK_STEPS
        try:
            key: tuple[object, ...] | None = (self.links, self.dt, c)
            rows = _ROWS_CACHE.get(key)  # type: ignore[arg-type]
        except TypeError:  # an unhashable link motion: no sharing
            key, rows = None, None
        if rows is None:
            j = np.arange(2 * c * K, 2 * (c + 1) * K + 1)
            q, qd, _ = self.links.sample(j * (0.5 * self.dt))
            rows = factor_rows(q, qd, self._jit.rows)  # type: ignore[union-attr]
            if key is not None:
                _ROWS_CACHE[key] = rows
                while len(_ROWS_CACHE) > ROWS_CACHE_CHUNKS:
                    _ROWS_CACHE.popitem(last=False)
        elif key is not None:
            _ROWS_CACHE.move_to_end(key)
        return rows

    def _grid_values(self, k: int) -> tuple[float, float, float]:
        """``(I, I', sin moment)`` at local grid index ``k`` of the loaded chunk."""
        if self._jit is None:
            return self._I[k], self._Id[k], self._gs[k]
        I, Id, gs = self._grid[:, k].tolist()  # noqa: E741 - paper name
        return I, Id, gs

    def _grid_index(self, n: int) -> int:
        """Local grid index of step n's start, loading the chunk that holds it."""
        c = n // CHUNK_STEPS
        if c != self._chunk:
            self._load_chunk(c)
        return 2 * (n - c * CHUNK_STEPS)

    # --- integration -------------------------------------------------------------------------
    def derivative(self, state: PlantState | None = None) -> PlantState:
        """The state derivative at the current time (for ``state``, default the current one),
        with the current effective spool command. Returned as a PlantState of rates."""
        k = self._grid_index(self._n)
        s = state
        x = [s.theta, s.omega, s.p1, s.p2, s.x_v, s.v_v] if s is not None else self._x
        x_cmd = self._driver.spool_command(self.t)
        I, Id, gs = self._grid_values(k)  # noqa: E741 - paper name
        return PlantState(*derivative_values(self._c, self.locked_rotor, I, Id, gs, self._g_c,
                                             x_cmd, *x))

    def step(self) -> None:
        """One RK4 step of ``dt``."""
        if self._jit is not None:
            self.advance_steps(1)
            return
        n = self._n
        ch = n // CHUNK_STEPS
        if ch != self._chunk:
            self._load_chunk(ch)
        k = 2 * (n - ch * CHUNK_STEPS)
        I, Id, gs = self._I, self._Id, self._gs  # noqa: E741 - paper name
        h = self.dt
        x_cmd = self._x_cmd_fresh if n * h <= self._t_expire else 0.0  # watchdog
        th, w, p1, p2, x, v, at_stop = rk4_step(
            self._c, self.locked_rotor, I[k], I[k + 1], I[k + 2], Id[k], Id[k + 1], Id[k + 2],
            gs[k], gs[k + 1], gs[k + 2], self._g_c, x_cmd, h, *self._x)
        s = self._s
        if at_stop:
            s[7] = float(s[7]) + h
        self._x = [th, w, p1, p2, x, v]
        self._n = n + 1
        if p1 > self._p_relief or p2 > self._p_relief:
            s[6] = float(s[6]) + h

    def advance_steps(self, n_steps: int) -> None:
        """``n_steps`` RK4 steps (as many :meth:`step` calls; one compiled call per chunk of
        precomputed link terms when the compiled plant is on)."""
        k = self._jit
        if k is None:
            for _ in range(n_steps):
                self.step()
            return
        s = self._s  # s[:6] is the state (self._x mirrors it), s[6:8] the accumulators
        while n_steps > 0:
            n = self._n
            ch = n // CHUNK_STEPS
            if ch != self._chunk:
                self._load_chunk(ch)
            m = min(n_steps, (ch + 1) * CHUNK_STEPS - n)
            k.advance(self._pc, self.locked_rotor, self._grid, 2 * (n - ch * CHUNK_STEPS), m,
                      n, self._g_c, self._x_cmd_fresh, self._t_expire, self.dt, s)
            self._n = n + m
            n_steps -= m
        vals = s.tolist()
        self._x = vals[:6]
        self._end = (self._n, vals[8], vals[9], vals[10], vals[11], vals[12])

    def advance(self, duration_s: float) -> None:
        """``round(duration_s / dt)`` RK4 steps."""
        self.advance_steps(round(duration_s / self.dt))

    def sample(self) -> tuple[float, float, float, float, float, float, tuple[float, float, float]]:
        """``(t, theta, omega, p1, p2, Ps, q)`` now: what the sensors read, in one call."""
        x = self._x
        return self._n * self.dt, x[0], x[1], x[2], x[3], self.params.Ps, self.link_angles()

    def link_angles(self) -> tuple[float, float, float]:
        """``links.q(t)`` at the current time [rad], computed once per step index."""
        n, q = self._q_at
        if n != self._n:
            q = self.links.q(self._n * self.dt)
            self._q_at = (self._n, q)
        return q

    # --- ground truth ------------------------------------------------------------------------
    def truth(self) -> PlantTruth:
        """Ground truth at the current time, computed with the reference functions of
        :mod:`plant_emulator.valve` and :mod:`plant_emulator.machine`."""
        p = self.params
        t = self.t
        th, w, p1, p2, x, _ = self._x
        expired = t > self._t_expire  # = the driver's expired(t)
        i_a, i_b = (0.0, 0.0) if expired else self._currents  # = the driver's currents(t)
        x_cmd = 0.0 if expired else self._x_cmd_fresh  # = the driver's spool_command(t)
        n, Q1, Q2, I, I_dot, gs = self._end  # noqa: E741 - the compiled step left them
        if n != self._n:  # (the same numbers: orifice_values, the grid's next column)
            Q1, Q2 = orifice_flows(x, p1, p2, p)
            I, I_dot, gs = self._grid_values(self._grid_index(self._n))  # noqa: E741
        p_rel = self._p_relief
        return _new_truth(
            t, th, w, p1, p2, p.Ps, x, x_cmd, Q1, Q2, 0.5 * (Q1 + Q2), p1 - p2,
            self._g_c * math.cos(th) + gs * math.sin(th), I, self.link_angles(), p.m_L,
            p.beta_e, p.alpha, p1 > p_rel or p2 > p_rel, abs(x) >= 1.0, I_dot, i_a, i_b,
            expired)


def reference_derivative(
    params: PlantParams, I: float, I_dot: float, q: tuple[float, float, float],  # noqa: E741
    x_cmd: float,
    s: PlantState, locked_rotor: bool = False, machine: MachineTruth | None = None,
) -> PlantState:
    """The state derivative composed from the reference functions (slow; for tests)."""
    p = params
    Q1, Q2 = orifice_flows(s.x_v, s.p1, s.p2, p)
    q_i = p.C_im * (s.p1 - s.p2)  # eq. (3): cross-port leakage
    q_e1, q_e2 = p.C_em1 * (s.p1 - p.p_ref), p.C_em2 * (s.p2 - p.p_ref)  # external leakage
    bv = p.beta_e / p.V0
    w = 0.0 if locked_rotor else s.omega
    dp1 = bv * (Q1 - p.D_m * w - q_i - q_e1 - relief_flow(s.p1, p)
                + anticavitation_flow(s.p1, p))  # eq. (3)
    dp2 = bv * (-Q2 + p.D_m * w + q_i - q_e2 - relief_flow(s.p2, p)
                + anticavitation_flow(s.p2, p))  # eq. (3)
    if locked_rotor:
        dth = dw = 0.0
    else:
        T_loss = p.b_c * s.omega + p.F_c * math.tanh(s.omega / p.omega_smooth)  # eq. (1)
        T = (p.D_mp * (s.p1 - s.p2) - I_dot * s.omega - T_loss
             + gravity_torque(machine or default_machine_truth(), q, s.theta, p.alpha,
                              p.m_L))  # T_e = 0
        dth, dw = s.omega, T / I
    wn = p.spool_wn
    return PlantState(dth, dw, dp1, dp2, s.v_v,
                      wn * wn * (x_cmd - s.x_v) - 2.0 * p.spool_zeta * wn * s.v_v)


# --- the compiled path (numba) ---------------------------------------------------------------
#: environment switch (shared with controller/jit.py): "0", "false", "no", "off" = plain Python
JIT_ENV_VAR = "SWING_HIL_JIT"
PACKAGE_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Kernels:
    """The compiled kernels, called like the Python functions: the compiled functions' own
    entry points (:func:`entry_point`); ``dispatchers`` holds the numba dispatchers
    (``.py_func`` is the plain-Python function, ``.stats`` the cache hits)."""

    advance: Any  #: :func:`advance_kernel`
    rows: Any  #: :func:`plant_emulator.machine.factor_rows_kernel`
    grid: Any  #: :func:`plant_emulator.machine.grid_kernel`
    dispatchers: dict[str, Any]


def entry_point(dispatcher: Any) -> Any:
    """The compiled function behind a dispatcher with exactly one signature: calling it skips
    numba's per-call type resolution (the arguments are still converted by the compiled
    signature), or the dispatcher itself if numba hides it."""
    try:
        (cres,) = dispatcher.overloads.values()
        ep = cres.entry_point
    except (AttributeError, ValueError):  # pragma: no cover - another numba layout
        return dispatcher
    return ep if callable(ep) else dispatcher


_loaded: dict[str, Kernels | None] = {}


def jit_enabled() -> bool:
    """False when ``SWING_HIL_JIT`` switches compilation off."""
    return os.environ.get(JIT_ENV_VAR, "1").strip().lower() not in ("0", "false", "no", "off")


def compiled_kernels() -> Kernels | None:
    """The compiled plant kernels, or None when switched off or numba is missing.

    Called when a :class:`Plant` is constructed (never while it steps): the first call
    imports numba, marks :func:`derivative_values` and :func:`rk4_step` (the functions the
    Python path runs) as compilable and compiles :func:`advance_kernel` and
    :func:`~plant_emulator.machine.grid_kernel` for their one signature (eager, then
    ``disable_compile()``: nothing compiles while a loop runs). numba's on-disk cache
    (``cache=True``) keeps the machine code in ``plant_emulator/__pycache__`` (or numba's
    per-user cache folder when the package folder is read-only), keyed on the content of every
    ``plant_emulator/*.py`` file, so an edit of any of them recompiles. Importing this module
    does not import numba (numba loads ``socket``, which the pure layer must not;
    ``tests/test_layers.py``).
    """
    if "k" not in _loaded:
        _loaded["k"] = _compile() if jit_enabled() else None
    return _loaded["k"]


def package_stamp(folder: Path = PACKAGE_DIR) -> bytes:
    """SHA-256 over the names and contents of every ``*.py`` file in ``folder``."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.digest()


def _install_locator(numba_caching: Any, folder: Path) -> None:
    """numba's cache locators (in-tree, then per-user), keyed on :func:`package_stamp`, first
    in numba's list for functions defined in ``folder`` (numba's own key is only the file of
    the compiled function, which would keep stale code after an edit of a function it
    calls)."""
    impl = numba_caching.CacheImpl
    if any(getattr(c, "_swing_hil_folder", None) == folder for c in impl._locator_classes):
        return
    stamp = package_stamp(folder)

    def make(base: type) -> type:
        class _PackageLocator(base):
            _swing_hil_folder = folder

            def get_source_stamp(self) -> bytes:
                return stamp

            @classmethod
            def from_function(cls, py_func: Any, py_file: str) -> Any:
                if Path(py_file).resolve().parent != folder:
                    return None
                return super().from_function(py_func, py_file)

        return _PackageLocator

    impl._locator_classes[:0] = [make(numba_caching.InTreeCacheLocator),
                                 make(numba_caching.UserWideCacheLocator)]


def _compile() -> Kernels | None:
    try:
        import numba
        from numba import types as nt
        from numba.core import caching
        from numba.extending import register_jitable
    except ImportError:  # pragma: no cover - numba is a dependency; the fallback stays usable
        warnings.warn("numba is not installed: the plant steps in plain Python",
                      RuntimeWarning, stacklevel=3)
        return None
    from plant_emulator import machine

    _install_locator(caching, PACKAGE_DIR)
    for f in (signed_root, orifice_values, derivative_values, rk4_step):
        register_jitable(f)
    f8, i8, b1 = nt.float64, nt.int64, nt.boolean
    a1, a2 = nt.Array(f8, 1, "C"), nt.Array(f8, 2, "C")
    ro1, ro2 = nt.Array(f8, 1, "C", readonly=True), nt.Array(f8, 2, "C", readonly=True)
    advance = numba.njit((ro1, b1, a2, i8, i8, i8, f8, f8, f8, f8, a1),
                         cache=True)(advance_kernel)
    rows = numba.njit((a2, a2, a2, a2), cache=True)(machine.factor_rows_kernel)
    grid = numba.njit((ro2, ro2, ro2, ro2, ro2, ro2, f8, f8, b1, a2),
                      cache=True)(machine.grid_kernel)
    for d in (advance, rows, grid):
        d.disable_compile()
    return Kernels(advance=entry_point(advance), rows=entry_point(rows), grid=entry_point(grid),
                   dispatchers={"advance": advance, "rows": rows, "grid": grid})
