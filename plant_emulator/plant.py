"""The emulated swing drive: :class:`Plant` integrates the physics of
:mod:`plant_emulator.physics` (eqs. 1 and 3, the valve, fixed-step RK4) along the link motion
and reports its ground truth (:class:`PlantTruth`).

Integration: classic RK4 with a fixed step ``dt`` (default 0.5 ms); the spool command is held
over a step (zero-order hold of the latest valve command, after the watchdog). The spool's
mechanical stops are applied after each step (position clipped to [-1, 1], velocity into the
stop zeroed); inside a step the flows use the clipped opening.

Speed: link motion is known in advance, so ``I``, ``I'`` and the gravity moments are evaluated
(:mod:`plant_emulator.machine`) on the grid of RK4 stage times (every ``dt/2``) in chunks of
``CHUNK_STEPS`` steps, and the derivative itself is plain float arithmetic
(:func:`~plant_emulator.physics.derivative_values`). The same functions run compiled by numba
(:func:`plant_emulator.jit.compiled_kernels`, loaded when a plant is constructed):
:meth:`Plant.advance_steps` integrates many steps in one call
(:func:`~plant_emulator.physics.advance_kernel`) and the grid comes from compiled loops, with
the same numbers to the last bit (``tests/plant_emulator/test_compiled_plant.py``);
``SWING_HIL_JIT=0`` keeps everything in plain Python.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from plant_emulator.jit import compiled_kernels
from plant_emulator.links import LinkMotion
from plant_emulator.machine import (
    MachineTruth,
    along_grid,
    default_machine_truth,
    factor_rows,
    grid_from_rows,
)
from plant_emulator.params import PlantParams, PlantState, load_plant_params, with_overrides
from plant_emulator.physics import derivative_values, plant_constants, rk4_step
from plant_emulator.valve import ValveDriver, orifice_flows
from purekit.records import fast_constructor

if TYPE_CHECKING:  # pragma: no cover
    from plant_emulator.scenario import Scenario

__all__ = ["Plant", "PlantState", "PlantTruth"]

_V = TypeVar("_V")

#: RK4 steps per chunk of precomputed link-motion terms
CHUNK_STEPS = 1000
#: chunks of link-motion factor rows kept per process (compiled path; 224 kB each)
ROWS_CACHE_CHUNKS = 64
_ROWS_CACHE: collections.OrderedDict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = (
    collections.OrderedDict())
#: chunks of link-motion grids kept per process (compiled path; 48 kB each): the plants of
#: one truth (the runs of a campaign variant, one per controller) share them
GRID_CACHE_CHUNKS = 64
_GRID_CACHE: collections.OrderedDict[tuple[object, ...], np.ndarray] = collections.OrderedDict()
#: stacks of consecutive chunks' grids kept per process (what the compiled batch loop reads
#: for a block of periods: 1 MB for 10 s of run)
GRID_STACKS_CACHED = 2
_STACK_CACHE: collections.OrderedDict[tuple[object, ...], np.ndarray] = collections.OrderedDict()


def _memo(cache: collections.OrderedDict[tuple[object, ...], _V], key: tuple[object, ...],
          limit: int, make: Callable[[], _V], keep: bool = True) -> _V:
    """``cache[key]``, or ``make()`` kept there (when ``keep``) with the least recently used
    entries beyond ``limit`` dropped. An unhashable key (a link motion or machine that is
    not a frozen value) shares nothing: ``make()`` each time."""
    try:
        hit = cache.get(key)
    except TypeError:
        return make()
    if hit is not None:
        cache.move_to_end(key)
        return hit
    value = make()
    if keep:
        cache[key] = value
        while len(cache) > limit:
            cache.popitem(last=False)
    return value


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


_new_truth = fast_constructor(PlantTruth)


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
        return cls(cls.scenario_params(scenario, params), scenario.links, dt,
                   machine=scenario.machine, **kwargs)

    @staticmethod
    def scenario_params(scenario: Scenario, params: PlantParams | None = None) -> PlantParams:
        """The true parameters of :meth:`from_scenario`'s plant (built once, they serve
        every plant of that scenario: ``Plant(them, scenario.links, dt,
        machine=scenario.machine)``)."""
        base = params if params is not None else load_plant_params()
        over: dict[str, object] = {"m_L": scenario.m_L, "alpha": scenario.slope_rad}
        if scenario.beta_e is not None:
            over["beta_e"] = scenario.beta_e
        if scenario.friction_scale != 1.0:
            over.update(b_c=base.b_c * scenario.friction_scale,
                        F_c=base.F_c * scenario.friction_scale)
        if scenario.leakage_scale != 1.0:
            over.update(C_im=base.C_im * scenario.leakage_scale,
                        C_em1=base.C_em1 * scenario.leakage_scale,
                        C_em2=base.C_em2 * scenario.leakage_scale)
        if scenario.initial:
            over["initial"] = dict(scenario.initial)
        return with_overrides(base, over, f"scenario {scenario.name}")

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
        return self._shared_grid(c, k.grid), None

    def _shared_grid(self, c: int, kernel: Callable[..., None]) -> np.ndarray:
        """Chunk c's grid (compiled path) from a small per-process cache keyed on what it is
        computed from: the link motion, the step, the machine's polynomials, the payload and
        the slope (equal inputs give the same bits; no kernel writes a grid). The runs of a
        campaign variant (one per controller, same plant truth) compute it once."""
        def make() -> np.ndarray:
            fT, fdT = self._factor_rows(c)
            return grid_from_rows(self.machine, fT, fdT, self.params.m_L, self._g_sin_alpha,
                                  kernel)

        key = (self.links, self.dt, c, self.machine, self.params.m_L, self._g_sin_alpha)
        return _memo(_GRID_CACHE, key, GRID_CACHE_CHUNKS, make)

    def link_grids(self, ch0: int, ch1: int) -> np.ndarray:
        """The grids of chunks ``ch0 .. ch1`` stacked, ``(ch1 - ch0 + 1, 3, 2 CHUNK_STEPS +
        1)``, each as :meth:`_load_chunk` loads it (it loads them in turn; compiled path: the
        compiled batch loop's link terms). Shared like the chunks' own grids, keyed on the
        same inputs (never to be written): the runs of one truth stack them once."""
        def make() -> np.ndarray:
            grids = np.empty((ch1 - ch0 + 1, 3, 2 * CHUNK_STEPS + 1))
            for ch in range(ch0, ch1 + 1):
                self._load_chunk(ch)
                grids[ch - ch0] = self._grid
            return grids

        key = (self.links, self.dt, ch0, ch1, self.machine, self.params.m_L, self._g_sin_alpha)
        return _memo(_STACK_CACHE, key, GRID_STACKS_CACHED, make, keep=self._jit is not None)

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

        def make() -> tuple[np.ndarray, np.ndarray]:
            j = np.arange(2 * c * K, 2 * (c + 1) * K + 1)
            q, qd, _ = self.links.sample(j * (0.5 * self.dt))
            return factor_rows(q, qd, self._jit.rows)  # type: ignore[union-attr]

        return _memo(_ROWS_CACHE, (self.links, self.dt, c), ROWS_CACHE_CHUNKS, make)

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
