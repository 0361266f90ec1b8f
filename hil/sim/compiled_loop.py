"""The batch closed loop of :mod:`hil.sim.loop` in one compiled call per block of periods.

:func:`hil.sim.loop.closed_loop` is the reference: per period it reads the sensors, steps the
controller, applies the supervisory limits, queues the command behind the loop delay and
integrates the plant, with ~20 us of Python glue around the two compiled kernels (controller
step, plant RK4) that take 6 us. :class:`CompiledLoop` runs the same periods as one numba
function per block (docs/tuning.md §4: the campaign's 3000 runs of 10 s need ~20 us per period with
everything): the same pure functions in the same order, so the rows equal the reference's to
the last bit (``tests/hil/sim/test_compiled_loop.py`` holds every column of both, for ARC,
DRC and PI, ideal, realistic and machine sensors, with and without delay and limits).

What it calls, compiled: :func:`controller.kernels.arc_kernel` / ``pi_kernel`` /
:func:`controller.kernels_arc_n.arc_n_kernel` (the controllers' own compiled step; ARC-N's
filter state stays in the controller's own state array, updated in place),
:func:`controller.limits.limit_values` (what :class:`~controller.limits.CommandLimiter` runs),
:func:`plant_emulator.physics.advance_kernel` (what
:meth:`~plant_emulator.plant.Plant.advance_steps` runs, chunk by chunk on the same link grid).
What it precomputes in Python before the loop, with the reference's own functions:
the link angles and the operator command at every sample time, the pump ripple, the sensor
noise (the same seeded stream, :meth:`~plant_emulator.sensors.SensorModel.normals_ahead`).

Period 0 (the controller's reset, eq. 27) runs through :func:`closed_loop` itself; the
compiled loop takes over from there (:meth:`CompiledLoop.start`). Where the run is one it
does not cover (a delay that varies with ``k``, a sensor sampled slower than the control
period, numba switched off) :meth:`~CompiledLoop.start` says why and the caller keeps
iterating :func:`closed_loop`.

This module is ``hil`` glue: it imports ``controller`` and ``plant_emulator`` (which never
import each other) and meets them only through numbers.
"""

from __future__ import annotations

import collections
import hashlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from controller import kernels as ckernels
from controller import kernels_arc_n as ckn
from controller import limits as climits
from controller import valve as cvalve
from controller.arc import ARCController
from controller.arc_n import ARCNController
from controller.baselines import DRCController, PIController
from controller.limits import CommandLimiter, limit_constants
from controller.types import SwingController
from hil.runs.run import COLUMNS
from hil.sim.loop import Delay, LoopStep, closed_loop
from plant_emulator import jit as pjit
from plant_emulator import physics as pphysics
from plant_emulator.plant import CHUNK_STEPS, Plant
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorModel
from purekit.jit import enabled as jit_enabled
from purekit.jit import install_locator, package_stamp

#: the row of one period, in order (timeseries.csv; units: docs/spec/arc.md / Table 1)
N_COLS = len(COLUMNS)

#: periods per compiled call (rows of one block: bounded memory for any duration)
BLOCK_PERIODS = 4000

KIND_ARC, KIND_PI, KIND_ARCN = 0, 1, 2

# layout of the state arrays carried from block to block
# cst (float): SVF x (3), x' (3), trajectory (3), inertia terms (6), estimates (6), integral
C_X, C_TERMS, C_BETA, C_INT, C_SIZE = 0, 9, 15, 21, 22
# ist (int): plant step, last arrival step, queue head, queue length, counters
I_STEPS, I_LAST_ARR, I_HEAD, I_LEN, I_PLIM, I_CLIM, I_SIZE = 0, 1, 2, 3, 4, 5, 6
# fst (float): spool command of the latest valve command, its expiry, its currents and
# stamp, the limiter's last currents
F_XCMD, F_EXPIRE, F_CUR_A, F_CUR_B, F_T_CMD, F_LAST_A, F_LAST_B, F_SIZE = range(8)
# sen (float): noise sigmas (omega, p, q), quantisation steps (omega, p, q), supply pressure
S_SIG_W, S_SIG_P, S_SIG_Q, S_Q_W, S_Q_P, S_Q_Q, S_PS, S_SIZE = range(8)
# pl (float): plant valve opening (i_max, i_db, i_span), watchdog, g_c, h
P_IMAX, P_IDB, P_ISPAN, P_WATCHDOG, P_GC, P_H, P_SIZE = range(7)

NAN = math.nan


# -- the compiled function (plain Python here; numba compiles it in _compiled) ---------------

def _opening(i: float, i_max: float, i_db: float, i_span: float) -> float:
    """:meth:`Plant._opening` (the plant valve's opening of one solenoid current, finite)."""
    i = 0.0 if i < 0.0 else i
    i = i_max if i_max < i else i
    f = (i - i_db) / i_span
    f = 0.0 if f < 0.0 else f
    return 1.0 if f > 1.0 else f


def _quantise(x: float, step: float) -> float:
    """:func:`plant_emulator.sensors.quantise` (``np.rint`` rounds half to even, as ``round``)."""
    return step * np.rint(x / step) if step > 0.0 else x


def _apply(i_a: float, i_b: float, ist: np.ndarray, fst: np.ndarray, pl: np.ndarray) -> None:
    """:meth:`Plant.set_valve_currents` at the plant's current step."""
    t = ist[I_STEPS] * pl[P_H]
    i_a = i_a if math.isfinite(i_a) else 0.0
    i_b = i_b if math.isfinite(i_b) else 0.0
    fst[F_CUR_A], fst[F_CUR_B], fst[F_T_CMD] = i_a, i_b, t
    fst[F_XCMD] = (_opening(i_a, pl[P_IMAX], pl[P_IDB], pl[P_ISPAN])
                   - _opening(i_b, pl[P_IMAX], pl[P_IDB], pl[P_ISPAN]))
    fst[F_EXPIRE] = t + pl[P_WATCHDOG] + 1e-9  # = ValveDriver.expires_at


def _apply_due(ist: np.ndarray, fst: np.ndarray, pl: np.ndarray, q_step: np.ndarray,
               q_a: np.ndarray, q_b: np.ndarray) -> None:
    """:func:`hil.sim.loop._apply_due`: the newest command that has arrived by now."""
    size = q_step.shape[0]
    found = False
    i_a = i_b = 0.0
    while ist[I_LEN] > 0 and q_step[ist[I_HEAD]] <= ist[I_STEPS]:
        h = ist[I_HEAD]
        i_a, i_b = q_a[h], q_b[h]
        found = True
        ist[I_HEAD] = (h + 1) % size
        ist[I_LEN] -= 1
    if found:
        _apply(i_a, i_b, ist, fst, pl)


def _advance(n_steps: int, pc: np.ndarray, locked: bool, grids: np.ndarray, ch0: int,
             ist: np.ndarray, fst: np.ndarray, pl: np.ndarray, s: np.ndarray) -> None:
    """:meth:`Plant.advance_steps` (one kernel call per chunk of the link grid; ``grids[i]``
    is chunk ``ch0 + i``)."""
    while n_steps > 0:
        n = ist[I_STEPS]
        ch = n // CHUNK_STEPS
        m = min(n_steps, (ch + 1) * CHUNK_STEPS - n)
        pphysics.advance_kernel(pc, locked, grids[ch - ch0], 2 * (n - ch * CHUNK_STEPS), m, n,
                                pl[P_GC], fst[F_XCMD], fst[F_EXPIRE], pl[P_H], s)
        ist[I_STEPS] = n + m
        n_steps -= m


def loop_kernel(
    kind: int, flag: bool, k0: int, m: int, n_per: int, lag: int, dt_s: float,
    cst: np.ndarray, c: np.ndarray, n_sub: int, raw: bool, tables: np.ndarray, n_c: int,
    cn: np.ndarray, ns: np.ndarray, limit: bool, lim: np.ndarray,
    pc: np.ndarray, locked: bool, grids: np.ndarray, ch0: int, pl: np.ndarray,
    s: np.ndarray,
    ist: np.ndarray, fst: np.ndarray, q_step: np.ndarray, q_a: np.ndarray, q_b: np.ndarray,
    exact: bool, noisy: bool, rippled: bool, quantised: bool, sen: np.ndarray,
    q_true: np.ndarray, w_in: np.ndarray, ripple: np.ndarray, noise: np.ndarray,
    out: np.ndarray,
) -> None:
    """Periods ``k0 .. k0 + m - 1`` of :func:`hil.sim.loop.closed_loop` (``k0 >= 1``): each
    integrates the previous period, samples, steps the controller (``kind`` ARC/DRC or ARC-N
    with ``flag`` = adapt, its constants ``cn`` and state ``ns``; or PI with ``flag`` =
    conditional anti-windup), limits, queues the
    command ``lag`` plant steps behind its sample and writes the period's row (:data:`COLUMNS`)
    to ``out[j]``. ``grids[i]`` is the link grid of chunk ``ch0 + i`` (the chunks the block
    crosses). ``q_true``, ``w_in``, ``ripple``, ``noise`` hold row ``j`` for period
    ``k0 + j``. The state arrays (layout above) are updated in place."""
    size = q_step.shape[0]
    for j in range(m):
        k = k0 + j
        # the previous period: integrate, stopping at each arrival to apply it
        end = ist[I_STEPS] + n_per
        while ist[I_LEN] > 0 and q_step[ist[I_HEAD]] <= end:
            ahead = q_step[ist[I_HEAD]] - ist[I_STEPS]
            if ahead > 0:
                _advance(ahead, pc, locked, grids, ch0, ist, fst, pl, s)
            _apply_due(ist, fst, pl, q_step, q_a, q_b)
        if ist[I_STEPS] < end:
            _advance(end - ist[I_STEPS], pc, locked, grids, ch0, ist, fst, pl, s)
        # the sensors (SensorModel.read -> measure)
        w, p1, p2, Ps = s[1], s[2], s[3], sen[S_PS]
        q1, q2, q3 = q_true[j, 0], q_true[j, 1], q_true[j, 2]
        if not exact:
            if rippled:
                p1, p2, Ps = p1 + ripple[j, 0], p2 + ripple[j, 1], Ps + ripple[j, 2]
            if noisy:
                w += sen[S_SIG_W] * noise[j, 0]
                p1 += sen[S_SIG_P] * noise[j, 2]
                p2 += sen[S_SIG_P] * noise[j, 3]
                Ps += sen[S_SIG_P] * noise[j, 4]
                q1, q2, q3 = (q1 + sen[S_SIG_Q] * noise[j, 5], q2 + sen[S_SIG_Q] * noise[j, 6],
                              q3 + sen[S_SIG_Q] * noise[j, 7])
            if quantised:
                w = _quantise(w, sen[S_Q_W])
                p1, p2, Ps = (_quantise(p1, sen[S_Q_P]), _quantise(p2, sen[S_Q_P]),
                              _quantise(Ps, sen[S_Q_P]))
                q1, q2, q3 = (_quantise(q1, sen[S_Q_Q]), _quantise(q2, sen[S_Q_Q]),
                              _quantise(q3, sen[S_Q_Q]))
        # the controller
        x = cst
        terms = (x[C_TERMS], x[C_TERMS + 1], x[C_TERMS + 2], x[C_TERMS + 3], x[C_TERMS + 4],
                 x[C_TERMS + 5])
        b = (x[C_BETA], x[C_BETA + 1], x[C_BETA + 2], x[C_BETA + 3], x[C_BETA + 4],
             x[C_BETA + 5])
        if kind == KIND_ARC:
            (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, new_b, w_d, _wd1, _wd2, _e_w, _P_L,
             P_Ld, _P_Lds, e_p, Q_Ld, _Q_Lda, _Q_Lds, rg, u, i_a, i_b) = ckernels.arc_kernel(
                True, flag, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], terms, b,
                w, p1, p2, Ps, q1, q2, q3, w_in[j], c, n_sub, raw, tables, n_c, 0.0, 0.0, 0.0)
            used = b
            if flag:
                b = new_b
        elif kind == KIND_ARCN:
            (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, new_b, w_d, _wd1, _wd2, _e_w, _P_L,
             P_Ld, _P_Lds, e_p, Q_Ld, _Q_Lda, _Q_Lds, rg, u, i_a, i_b) = ckn.arc_n_kernel(
                True, flag, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], terms, b,
                w, p1, p2, Ps, q1, q2, q3, w_in[j], c, n_sub, raw, tables, n_c, cn, ns)
            used = b
            if flag:
                b = new_b
        else:
            (x1, x2, x3, v1, v2, v3, tw, ta, tj, terms, integral, w_d, _wd1, _wd2, _e_w, _P_L,
             Q_Ld, u, i_a, i_b) = ckernels.pi_kernel(
                True, flag, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], terms,
                x[C_INT], w, p1, p2, Ps, q1, q2, q3, w_in[j], c, n_sub, raw, tables, n_c)
            x[C_INT] = integral
            P_Ld = e_p = rg = NAN
            used = (NAN, NAN, NAN, NAN, NAN, NAN)
        x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8] = x1, x2, x3, v1, v2, v3, tw, ta, tj
        for i in range(6):
            x[C_TERMS + i] = terms[i]
            x[C_BETA + i] = b[i]
        # the supervisory limits (CommandLimiter)
        if limit:
            i_a, i_b, u, p_lim, c_lim = climits.limit_values(
                i_a, i_b, u, w, p1, p2, Ps, fst[F_LAST_A], fst[F_LAST_B], lim[0], lim[1],
                lim[2], lim[3], lim[4], lim[5], lim[6], lim[7], lim[8], lim[9])
            fst[F_LAST_A], fst[F_LAST_B] = i_a, i_b
            ist[I_PLIM] += p_lim
            ist[I_CLIM] += c_lim
        # behind the loop delay, FIFO (closed_loop: arrivals never decrease)
        arrival = max(ist[I_STEPS] + lag, ist[I_LAST_ARR])
        ist[I_LAST_ARR] = arrival
        tail = (ist[I_HEAD] + ist[I_LEN]) % size
        q_step[tail], q_a[tail], q_b[tail] = arrival, i_a, i_b
        ist[I_LEN] += 1
        _apply_due(ist, fst, pl, q_step, q_a, q_b)
        # the row: the controller's view beside the plant's truth (row_of)
        th, wt, pt1, pt2 = s[0], s[1], s[2], s[3]
        r = out[j]
        r[0], r[1], r[2], r[3], r[4], r[5] = k * dt_s, w_in[j], w_d, wt, wt - w_d, w
        r[6], r[7], r[8], r[9], r[10], r[11] = pt1, pt2, pt1 - pt2, P_Ld, e_p, Q_Ld
        r[12], r[13], r[14], r[15] = u, s[4], s[8], s[9]
        r[16], r[17], r[18], r[19] = q_true[j, 0], q_true[j, 1], q_true[j, 2], th
        r[20] = pl[P_GC] * math.cos(th) + s[12] * math.sin(th)
        r[21], r[22], r[23] = i_a, i_b, rg
        for i in range(6):
            r[24 + i] = used[i]


# -- compilation (once per process; numba's disk cache keeps it) -----------------------------

HERE = Path(__file__).resolve()
_compiled: dict[str, Any] = {}


def _stamp() -> bytes:
    """The cache key: this file and every ``*.py`` of the two layers it calls into."""
    from controller.jit import PACKAGE_DIR as CONTROLLER_DIR
    from plant_emulator.jit import PACKAGE_DIR as PLANT_DIR

    h = hashlib.sha256(HERE.read_bytes())
    h.update(package_stamp(CONTROLLER_DIR))
    h.update(package_stamp(PLANT_DIR))
    return h.digest()


def compiled() -> Any | None:
    """The compiled :func:`loop_kernel` (compiled or loaded from numba's cache on the first
    call), or None when numba is switched off (``SWING_HIL_JIT=0``) or missing."""
    if "k" in _compiled:
        return _compiled["k"]
    fn = None
    if jit_enabled():
        fn = _compile()
    _compiled["k"] = fn
    return fn


def _compile() -> Any | None:
    try:
        import numba
        from numba.core import caching
        from numba.extending import register_jitable
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    from controller.jit import kernels

    if kernels() is None or pjit.compiled_kernels() is None:  # registers their functions
        return None  # pragma: no cover - switched off above
    install_locator(caching, HERE.parent, _stamp(), only=HERE)
    # controller.jit registered arc_kernel (arc_n_kernel calls it)
    for f in (ckernels.pi_kernel, ckn.arc_n_kernel, climits.spool_limits_values,
              climits.current_limits, climits.limit_values, cvalve.spool_of_currents,
              pphysics.advance_kernel, _opening, _quantise, _apply, _apply_due, _advance):
        register_jitable(f)
    return numba.njit(cache=True)(loop_kernel)


# -- the Python side --------------------------------------------------------------------------

#: per-process cache of the link angles and operator command on a block's sample grid (the
#: variants of a campaign share them): key -> (q (m, 3), omega_input (m,))
_INPUTS: collections.OrderedDict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = (
    collections.OrderedDict())
INPUTS_CACHE_BLOCKS = 8


def _inputs(scenario: Scenario, plant: Plant, n_per: int, k0: int, m: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Link angles and the operator's command at the sample instants of periods
    ``k0 .. k0 + m - 1``, computed as :func:`closed_loop` does (``plant.links.q`` and
    ``scenario.omega_input`` at the plant time ``k n_per dt``)."""
    try:
        key: tuple[object, ...] | None = (plant.links, scenario.operator, plant.dt, n_per, k0, m)
        hit = _INPUTS.get(key)  # type: ignore[arg-type]
    except TypeError:  # unhashable: no sharing
        key, hit = None, None
    if hit is not None:
        _INPUTS.move_to_end(key)  # type: ignore[arg-type]
        return hit
    h, q_of, w_of = plant.dt, plant.links.q, scenario.omega_input
    ks = range(k0, k0 + m)
    q = np.array([q_of(k * n_per * h) for k in ks], dtype=float).reshape(m, 3)
    w = np.array([w_of(k * n_per * h) for k in ks], dtype=float)
    q.setflags(write=False)
    w.setflags(write=False)
    if key is not None:
        _INPUTS[key] = (q, w)
        while len(_INPUTS) > INPUTS_CACHE_BLOCKS:
            _INPUTS.popitem(last=False)
    return q, w


def row_of(step: LoopStep) -> tuple[float, ...]:
    """One period of :func:`closed_loop` as a row of :data:`COLUMNS` (truth for the plant
    columns): what the compiled loop writes for the periods it runs."""
    m, cmd, truth = step.m, step.cmd, step.truth
    d = cmd.diag
    return (
        step.t, m.omega_input, d.omega_d, truth.omega, truth.omega - d.omega_d, m.omega,
        truth.p1, truth.p2, truth.P_L, d.P_Ld, d.e_p, d.Q_Ld, d.u, truth.x_v, truth.Q1, truth.Q2,
        truth.q[0], truth.q[1], truth.q[2], truth.theta, truth.T_g, cmd.i_a_mA, cmd.i_b_mA,
        d.robust_gain, *d.beta_hat,
    )


#: rows per block when the reference generator runs (progress and stop stay responsive)
FALLBACK_BLOCK = 100


def loop_rows(
    scenario: Scenario, plant: Plant, sensors: SensorModel, controller: SwingController,
    dt_s: float, delay: Delay = 0.0, limiter: CommandLimiter | None = None,
    periods: int | None = None, max_periods: int = BLOCK_PERIODS,
) -> Iterator[np.ndarray]:
    """The rows (:data:`COLUMNS`) of :func:`closed_loop` with these arguments, block by block
    (each an ``(m, len(COLUMNS))`` array; period 0 is the first row of the first block).
    Period 0 runs through :func:`closed_loop` itself; the rest runs compiled when
    :func:`unsupported` finds nothing against it, else through the same generator."""
    gen = closed_loop(scenario, plant, sensors, controller, dt_s, delay=delay, limiter=limiter,
                      periods=periods)
    reason = unsupported(plant, sensors, controller, dt_s, delay, limiter)
    first = next(gen)
    if reason is not None:
        rows = [row_of(first)]
        for step in gen:
            rows.append(row_of(step))
            if len(rows) >= FALLBACK_BLOCK:
                yield np.array(rows, dtype=float)
                rows = []
        if rows:
            yield np.array(rows, dtype=float)
        return
    gen.close()
    loop = _Compiled(scenario, plant, sensors, controller, dt_s, float(delay),  # type: ignore[arg-type]
                     limiter, periods)
    pending: np.ndarray | None = np.array([row_of(first)], dtype=float)
    for block in loop.blocks(max_periods):
        if pending is not None:
            block = np.concatenate((pending, block))
            pending = None
        yield block
    if pending is not None:  # a run of period 0 only
        yield pending


#: what the loop kernel gets for ARC-N's constants and state when the controller is not ARC-N
#: (the constants read-only, as ARC-N's are: one compiled signature for every kind)
_NO_CONSTS = np.zeros(ckn.N_SIZE)
_NO_CONSTS.setflags(write=False)
_NO_STATE = np.zeros(ckn.S_SIZE)


class _Compiled:
    """The state of one run from period 1 on (:func:`loop_rows`)."""

    def __init__(self, scenario: Scenario, plant: Plant, sensors: SensorModel,
                 controller: SwingController, dt_s: float, delay: float,
                 limiter: CommandLimiter | None, periods: int | None) -> None:
        self.plant, self.controller = plant, controller
        self.sensors, self.limiter = sensors, limiter
        h = plant.dt
        n_per = round(dt_s / h)
        n = round(scenario.duration_s / dt_s) if periods is None else periods
        self.n, self.n_per, self.dt_s = n, n_per, dt_s
        self.lag = round(delay / h)
        self.k = 1  # the next period
        self.fn = compiled()
        # controller
        self.cn, self.ns = _NO_CONSTS, _NO_STATE
        if isinstance(controller, ARCNController):
            self.kind, self.flag = KIND_ARCN, bool(controller.adapt)
            self.cn, self.ns = controller._nconst, controller._ns
        elif isinstance(controller, ARCController):
            self.kind, self.flag = KIND_ARC, bool(controller.adapt)
        else:
            self.kind, self.flag = KIND_PI, bool(controller._conditional)  # type: ignore[attr-defined]
        self.c = controller._constants()  # type: ignore[attr-defined]
        consts = controller._consts  # type: ignore[attr-defined]
        self.tables, self.n_c = consts[6], int(consts[7])
        self.n_sub = int(controller.traj._n)  # type: ignore[attr-defined]
        self.raw = bool(controller.inertia._raw)  # type: ignore[attr-defined]
        cst = np.zeros(C_SIZE)
        svf, tr = controller.inertia.svf, controller.traj  # type: ignore[attr-defined]
        cst[0:3], cst[3:6], cst[6:9] = svf.x, svf.v, (tr.w, tr.a, tr.j)
        cst[C_TERMS:C_TERMS + 6] = controller._terms  # type: ignore[attr-defined]
        if self.kind != KIND_PI:
            cst[C_BETA:C_BETA + 6] = controller.beta_hat  # type: ignore[attr-defined]
        else:
            cst[C_INT] = controller.integral  # type: ignore[attr-defined]
        self.cst = cst
        # limits
        self.limit = limiter is not None
        self.lim = np.array(limit_constants(limiter.params) if limiter is not None
                            else (0.0,) * 10)
        self.lim0 = (limiter.active, limiter.current_limited) if limiter is not None else (0, 0)
        fst = np.zeros(F_SIZE)
        if limiter is not None:
            fst[F_LAST_A], fst[F_LAST_B] = limiter._last
        p = plant.params
        self.pl = np.array([plant._i_max, plant._i_db, plant._i_span, p.watchdog_s,
                            plant._g_c, h])
        fst[F_XCMD], fst[F_EXPIRE] = plant._x_cmd_fresh, plant._t_expire
        fst[F_CUR_A], fst[F_CUR_B] = plant._currents
        fst[F_T_CMD] = plant._driver._t_cmd
        self.fst = fst
        plant._s[:6] = plant._x
        self.ist = np.zeros(I_SIZE, dtype=np.int64)
        self.ist[I_STEPS] = plant.steps
        self.ist[I_LAST_ARR] = plant.steps  # period 0's command arrived at once
        in_flight = self.lag // n_per + 3  # commands in flight at most, with room
        self.q_step = np.zeros(in_flight, dtype=np.int64)
        self.q_a = np.zeros(in_flight)
        self.q_b = np.zeros(in_flight)
        # sensors
        cfg = sensors.config
        self.exact, self.noisy = sensors.exact, cfg.noisy
        self.rippled, self.quantised = sensors.ripple is not None, sensors.quantised
        self.sen = np.array([cfg.sigma_omega, cfg.sigma_p, cfg.sigma_q, cfg.quant_omega,
                             cfg.quant_p, cfg.quant_q, p.Ps])
        self.scenario = scenario

    def blocks(self, max_periods: int) -> Iterator[np.ndarray]:
        """The rows of the remaining periods, ``max_periods`` at a time."""
        while self.k <= self.n:
            k0 = self.k
            m = min(max_periods, self.n - k0 + 1)
            q_true, w_in = _inputs(self.scenario, self.plant, self.n_per, k0, m)
            ch0, grids = self._grids(k0, m)
            draw = self.noisy and not self.exact
            noise = self.sensors.normals_ahead(m) if draw else np.zeros((m, 8))
            ripple = np.zeros((m, 3))
            rip = self.sensors.ripple
            if rip is not None and not self.exact:
                h = self.plant.dt
                for j in range(m):
                    ripple[j] = rip.values((k0 + j) * self.n_per * h)
            out = np.empty((m, N_COLS))
            self.fn(self.kind, self.flag, k0, m, self.n_per, self.lag, self.dt_s, self.cst,
                    self.c, self.n_sub, self.raw, self.tables, self.n_c, self.cn, self.ns,
                    self.limit, self.lim,
                    self.plant._pc, self.plant.locked_rotor, grids, ch0, self.pl,
                    self.plant._s, self.ist, self.fst, self.q_step, self.q_a, self.q_b,
                    self.exact, self.noisy, self.rippled, self.quantised, self.sen,
                    q_true, w_in, ripple, noise, out)
            self.k = k0 + m
            self._sync()
            yield out

    def _grids(self, k0: int, m: int) -> tuple[int, np.ndarray]:
        """``(ch0, grids)``: the link grid of every chunk that periods ``k0 - 1 .. k0 + m - 2``
        integrate through (as the plant loads them), ``grids[i]`` for chunk ``ch0 + i``."""
        n_per = self.n_per
        ch0 = (k0 - 1) * n_per // CHUNK_STEPS
        ch1 = ((k0 + m - 1) * n_per - 1) // CHUNK_STEPS
        return ch0, self.plant.link_grids(ch0, ch1)  # (the runs of one truth share them)

    def _sync(self) -> None:
        """The plant, controller and limiter objects as the reference loop leaves them."""
        plant, ist, fst = self.plant, self.ist, self.fst
        vals = plant._s.tolist()
        plant._n = int(ist[I_STEPS])
        plant._x = vals[:6]
        plant._end = (plant._n, vals[8], vals[9], vals[10], vals[11], vals[12])
        plant._chunk = -1
        plant._driver.command(float(fst[F_CUR_A]), float(fst[F_CUR_B]), float(fst[F_T_CMD]))
        plant._currents = (float(fst[F_CUR_A]), float(fst[F_CUR_B]))
        plant._x_cmd_fresh, plant._t_expire = float(fst[F_XCMD]), float(fst[F_EXPIRE])
        ctrl, cst = self.controller, self.cst.tolist()
        svf, tr = ctrl.inertia.svf, ctrl.traj  # type: ignore[attr-defined]
        svf.x[:], svf.v[:] = cst[0:3], cst[3:6]
        tr.w, tr.a, tr.j = cst[6:9]
        ctrl._terms = tuple(cst[C_TERMS:C_TERMS + 6])  # type: ignore[attr-defined]
        if self.kind != KIND_PI:
            if self.flag:
                ctrl.beta_hat[:] = cst[C_BETA:C_BETA + 6]  # type: ignore[attr-defined]
        else:
            ctrl.integral = cst[C_INT]  # type: ignore[attr-defined]
        lim = self.limiter
        if lim is not None:
            lim._last = (float(fst[F_LAST_A]), float(fst[F_LAST_B]))
            lim.active = self.lim0[0] + int(ist[I_PLIM])
            lim.current_limited = self.lim0[1] + int(ist[I_CLIM])


def unsupported(plant: Plant, sensors: SensorModel, controller: SwingController, dt_s: float,
                 delay: Delay, limiter: CommandLimiter | None) -> str | None:
    """Why the compiled loop does not cover this run, or None when it does."""
    if compiled() is None or plant._jit is None:
        return "numba is switched off"
    if type(controller) not in (ARCController, DRCController, PIController,
                                ARCNController):  # not other subclasses
        return f"controller {type(controller).__name__} has no compiled loop"
    if controller._jit is None:  # type: ignore[attr-defined]
        return "the controller runs its plain-Python step"
    if callable(delay):
        return "the loop delay varies with the period"
    if not (isinstance(delay, (int, float)) and delay >= 0.0 and math.isfinite(delay)):
        return "the loop delay is not a finite number >= 0"
    if not sensors.fresh_at_every(dt_s):
        return "the sensors sample slower than the control period"
    if limiter is not None and type(limiter) is not CommandLimiter:
        return "a limiter other than CommandLimiter"
    return None
