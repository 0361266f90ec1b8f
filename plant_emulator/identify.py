"""Fit the swing drive's model to measured signals: the math of ``hil identify`` (pure numpy,
no I/O; docs/identification.md is the method's description).

The model is docs/spec/arc.md's eq. (1) and eq. (3) with the 4-way valve. Both are fitted in
their **integral form** over consecutive windows ``[t_a, t_b]`` of the samples (composite
Simpson rule), so no measured signal is ever differentiated (the window is a filter applied
to both sides of each equation: no phase between them; each endpoint ``[x]_a^b`` is the mean
of :data:`END_SAMPLES` samples, :func:`window_weights`, against the errors-in-variables bias
of a noisy endpoint). Several logs (each with its payload ``Signals.m_L``) are fitted as
one::

    eq. (1):  [I(q) w]_a^b + b_c S(w) + F_c S(tanh(w/w_s)) + T_0 (t_b - t_a) = D_mp S(P_L)
    eq. (3):  [P_L]_a^b   = (2 beta_e/V0) (S(Q_L - D_m w) - C_t S(P_L))
              [p1 + p2]_a^b = (beta_e/V0) (S(Q1 - Q2) - C_em S(p1 + p2 - 2 p_ref))

with ``S(x)`` the integral of ``x`` over the window, ``I(q) w`` using ``I' w + I w' = d(I w)/dt``
(so no ``I'`` and no ``w'`` either), ``C_t = C_im + C_em/2`` (equal external leakages) and
``T_0`` the constant load torque (``T_e - T_g`` on level ground).

* **Inertia**: ``I(q) = sum_g k_g I_c,g(q) + k_b m_L I_cb(q)``: the nominal I_c's terms in
  :data:`INERTIA_GROUPS` (by the outermost link angle they depend on) and I_cb, each group
  times an unknown scale ``k``. With one payload the shapes alone separate them; what a log
  excites is decided by the singular values (below).
* **Linear part** (eq. 1): least squares on the column-scaled regressor by its SVD. Directions
  whose singular value is below :data:`RCOND` of the largest are **not excited**: the
  solution is the nominal plus the correction in the excited subspace only (so parameters the
  data do not see stay at nominal), and a parameter with more than :data:`NULL_SHARE` of its
  unit vector outside the excited subspace is reported as not identifiable.
* **Nonlinear part** (eq. 3): ``beta_e`` and ``C_t`` by a bounded 1-D grid over ``C_t`` with
  ``beta_e`` solved at each point (variable projection), then Gauss--Newton on both, kept in
  the bounds; then ``C_em`` from the chambers' sum equation (linear once ``beta_e`` is known).
* **Uncertainty**: standard errors from the residual covariance ``s^2 (J^T J)^-1`` (``s^2``
  the residual variance); **fit quality** per equation: residual RMS and R^2, on the windows
  fitted and on every :data:`HOLDOUT_EVERY`-th window, left out of the fit.

Units: paper Table 1 (bar, L/min, rad/s, kN*m, 1000 kg*m^2, s). ``D_mp``, ``D_m`` and ``V0``
are the machine's data sheet values (the equations are homogeneous in them: they scale every
other estimate and cannot be fitted from the same signals); beta_e is identified as
``beta_e/V0`` times the nominal V0.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from plant_emulator.machine import MachineTruth, Terms, evaluate, factors
from plant_emulator.params import PlantParams

#: relative singular value below which a direction of the column-scaled regressor counts as
#: not excited (the column scaling makes it a relative sensitivity): 5 %, as a direction seen
#: 20 times less than the best one fits the noise of the machine-grade sensors, not the machine
#: (on the identify-excitation log the inertia groups' weakest directions sit at 4 % and 0.06 %)
RCOND = 0.05
#: the threshold for noise-free (synthetic) data: every direction excited at all
RCOND_NOISE_FREE = 1e-4
#: a parameter whose unit vector has more than this share (norm) outside the excited subspace
#: is reported as not identifiable
NULL_SHARE = 0.1
#: every n-th window is left out of the fit and used to validate it
HOLDOUT_EVERY = 5
#: samples per integration window (60 = 0.3 s at 200 Hz)
WINDOW_SAMPLES = 60
#: samples each endpoint of a window is averaged over (:func:`window_weights`; 13 = 65 ms at
#: 200 Hz; window - end + 1 even). The endpoints' noise is an error in the regressor [I w]
#: that biases the inertia low (and, with the pump ripple in [p1 + p2], C_em): with the
#: plain 0.1 s window on the machine sensors I(q) came out 1-2 % and C_em 4 % low, the
#: payload term I_cb 8-11 %; averaged over 13 samples in 0.3 s windows all within 0.7 %
END_SAMPLES = 13
#: uniform sampling: the largest relative deviation of a sample interval from the mean
UNIFORM_TOL = 1e-6
#: the pressure equation's bounds: bulk modulus [bar] and total leakage C_t [(L/min)/bar]
BETA_BOUNDS_BAR = (100.0, 50_000.0)
C_T_BOUNDS = (0.0, 5.0)
#: grid points of the bounded 1-D search over C_t, and Gauss-Newton iterations after it
GRID_POINTS = 401
GN_ITERATIONS = 30

#: I_c's term groups: a term belongs to the outermost absolute angle among its factors
#: (factor index 0 constant; 1, 2: q1; 3, 4: q1+q2; 5, 6: q1+q2+q3)
INERTIA_GROUPS = ("k_Ic_const", "k_Ic_q1", "k_Ic_q12", "k_Ic_q123")
#: the linear parameters of eq. (1), in the regressor's column order
LINEAR_NAMES = (*INERTIA_GROUPS, "k_Icb", "b_c", "F_c", "T_0")


class IdentifyError(ValueError):
    """Data that cannot be fitted (the message says what is wrong)."""

    user_error = True


@dataclass(frozen=True)
class Signals:
    """Measured signals on a uniform time grid (N samples).

    ``Q1``, ``Q2`` are the valve's port flows [L/min] (:func:`valve_flows` from the solenoid
    currents, or known flows in a test)."""

    t: np.ndarray  #: [s]
    omega: np.ndarray  #: swing velocity [rad/s]
    p1: np.ndarray  #: chamber 1 pressure [bar]
    p2: np.ndarray  #: chamber 2 pressure [bar]
    q: np.ndarray  #: link angles (N, 3) [rad]
    Q1: np.ndarray  #: flow into chamber 1 [L/min]
    Q2: np.ndarray  #: flow out of chamber 2 [L/min]
    m_L: float | None = None  #: payload during this log [1000 kg]; None: the nominal's


@dataclass(frozen=True)
class Nominal:
    """The model the fit starts from (and keeps where the data say nothing)."""

    machine: MachineTruth  #: I_c, I_cb (and the gravity moments, copied unchanged)
    m_L: float  #: payload during the run [1000 kg]
    D_mp: float  #: torque per load pressure [kN*m/bar]
    D_m: float  #: motor displacement [(L/min)/(rad/s)]
    V0: float  #: control volume (Table 1 units)
    beta_e: float  #: bulk modulus [bar]
    b_c: float  #: viscous friction [kN*m/(rad/s)]
    F_c: float  #: Coulomb friction [kN*m]
    C_im: float  #: cross-port leakage [(L/min)/bar]
    C_em: float  #: external leakage of each chamber [(L/min)/bar]
    omega_smooth: float  #: smooth-sign width of F_c [rad/s]
    p_ref: float  #: tank pressure [bar]

    @classmethod
    def from_plant(cls, machine: MachineTruth, p: PlantParams) -> Nominal:
        """The nominal of a plant parameter set (``params.toml``: Table 2) and machine file."""
        return cls(machine, p.m_L, p.D_mp, p.D_m, p.V0, p.beta_e, p.b_c, p.F_c, p.C_im,
                   0.5 * (p.C_em1 + p.C_em2), p.omega_smooth, p.p_ref)


@dataclass(frozen=True)
class Estimate:
    """One parameter: estimate, standard error, nominal, and whether the data excite it."""

    name: str
    value: float
    std_error: float
    nominal: float
    identifiable: bool
    unit: str = ""


@dataclass(frozen=True)
class Quality:
    """An equation's fit: residual RMS and R^2 on the fitted and the held-out windows."""

    equation: str
    rms: float
    r2: float
    rms_holdout: float
    r2_holdout: float
    windows: int
    rank: int = 0  #: excited directions (linear part), or parameters fitted
    singular_values: tuple[float, ...] = ()  #: relative, of the column-scaled regressor


@dataclass(frozen=True)
class FitResult:
    """The estimates, the fit quality and the residuals per window (for the report)."""

    estimates: dict[str, Estimate]
    quality: dict[str, Quality]
    residuals: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    #: (window mid times [s], residuals) per equation, held-out windows included

    def value(self, name: str) -> float:
        """The estimate of ``name`` (nominal where not identifiable)."""
        return self.estimates[name].value


def _group_of(i: int, j: int) -> int:
    return max((0 if k == 0 else (k + 1) // 2) for k in (i, j))


def split_inertia(terms: Terms) -> list[Terms]:
    """I_c's terms in :data:`INERTIA_GROUPS`'s order."""
    groups: list[list[tuple[float, int, int]]] = [[] for _ in INERTIA_GROUPS]
    for c, i, j in terms:
        groups[_group_of(i, j)].append((c, i, j))
    return [tuple(g) for g in groups]


def scaled_machine(m: MachineTruth, k: dict[str, float]) -> MachineTruth:
    """``m`` with each I_c term times its group's scale and every I_cb term times ``k_Icb``."""
    ic = tuple((c * k[INERTIA_GROUPS[_group_of(i, j)]], i, j) for c, i, j in m.I_c)
    icb = tuple((c * k["k_Icb"], i, j) for c, i, j in m.I_cb)
    return MachineTruth(ic, icb, m.A, m.B, m.g_m_s2, m.cos_const_1000kgm, m.cos_per_mL_m)


def inertia_columns(machine: MachineTruth, q: np.ndarray, m_L: float) -> np.ndarray:
    """The inertia's columns (N, 5): each I_c group [1000 kg*m^2] and m_L I_cb along q."""
    f, _ = factors(q)
    cols = [evaluate(g, f)[0] if g else np.zeros(f.shape[0]) for g in split_inertia(machine.I_c)]
    cols.append(m_L * evaluate(machine.I_cb, f)[0])
    return np.stack(cols, axis=1)


def _windows(n: int, w: int) -> np.ndarray:
    starts = np.arange(0, n - w, w)
    return starts


def _simpson_weights(w: int, dt: float) -> np.ndarray:
    """Composite Simpson weights over ``w`` intervals (``w + 1`` samples), ``w`` even."""
    c = np.ones(w + 1)
    c[1:-1:2], c[2:-1:2] = 4.0, 2.0
    return c * dt / 3.0


def _integrals(x: np.ndarray, starts: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """``x`` (N,) or (N, k) weighted by ``wts`` over each window from ``starts``."""
    idx = starts[:, None] + np.arange(wts.size)[None, :]
    return np.tensordot(x[idx], wts, axes=([1], [0]))


def window_weights(window: int, end: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The weights over a window's ``window + 1`` samples of (the integral, the endpoint
    difference) of every equation: the equation over each sub-window ``[a + i, a + i + L]``,
    ``i = 0 .. end - 1``, ``L = window - end + 1`` (even: Simpson's rule), averaged. Each
    sub-window's equation holds exactly, so their mean does: the endpoints ``[x]_a^b`` become
    the means of the window's first and last ``end`` samples (their noise, an error in the
    regressor ``[I w]``, divided by ``sqrt(end)``) and the integrals get the matching
    trapezoid-shaped weights. The same filter on both sides of an equation: no phase."""
    span = window - end + 1
    if end < 1 or span < 2 or span % 2:
        raise IdentifyError(f"window of {window} samples with endpoints over {end}: "
                            "window - end + 1 must be even and >= 2 (Simpson)")
    sub = _simpson_weights(span, dt)
    w_int, w_end = np.zeros(window + 1), np.zeros(window + 1)
    for i in range(end):
        w_int[i:i + span + 1] += sub / end
        w_end[i] -= 1.0 / end
        w_end[i + span] += 1.0 / end
    return w_int, w_end


def _quality(name: str, y: np.ndarray, r: np.ndarray, fit: np.ndarray, rank: int = 0,
             sv: tuple[float, ...] = ()) -> Quality:
    def stats(mask: np.ndarray) -> tuple[float, float]:
        if not mask.any():
            return math.nan, math.nan
        rr, yy = r[mask], y[mask]
        ss = float(np.sum((yy - yy.mean()) ** 2))
        return float(np.sqrt(np.mean(rr ** 2))), (1.0 - float(rr @ rr) / ss if ss > 0 else
                                                   math.nan)
    rms, r2 = stats(fit)
    rms_h, r2_h = stats(~fit)
    return Quality(name, rms, r2, rms_h, r2_h, int(fit.sum()), rank, sv)


def _check(s: Signals, window: int) -> float:
    t = np.asarray(s.t, dtype=float)
    n = t.size
    if window < 2 or window % 2:
        raise IdentifyError(f"window of {window} samples: it must be even and >= 2 (Simpson)")
    if n < 2 * HOLDOUT_EVERY * window + 1:
        raise IdentifyError(f"{n} samples: too short to fit (at least "
                            f"{2 * HOLDOUT_EVERY * window + 1} needed)")
    for name in ("omega", "p1", "p2", "Q1", "Q2"):
        a = np.asarray(getattr(s, name))
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise IdentifyError(f"signal {name}: expected {n} finite samples")
    if np.asarray(s.q).shape != (n, 3) or not np.all(np.isfinite(s.q)):
        raise IdentifyError(f"signal q: expected ({n}, 3) finite samples")
    d = np.diff(t)
    dt = float(d.mean())
    if dt <= 0 or np.max(np.abs(d - dt)) > UNIFORM_TOL * dt:
        raise IdentifyError("the samples are not on a uniform time grid")
    return dt


@dataclass(frozen=True)
class _Windows:
    """One log's window quantities (the rows of every equation), see :func:`fit`."""

    X: np.ndarray  #: eq. (1)'s regressor rows
    y: np.ndarray  #: eq. (1)'s left side, D_mp S(P_L)
    u: np.ndarray  #: eq. (3): S(Q_L) - D_m S(w)
    v: np.ndarray  #: eq. (3): S(P_L)
    yp: np.ndarray  #: eq. (3): [P_L]_a^b
    zs: np.ndarray  #: the sum equation: [p1 + p2]_a^b
    us: np.ndarray  #: the sum equation: S(Q1 - Q2)
    vs: np.ndarray  #: the sum equation: S(p1 + p2 - 2 p_ref)
    fitmask: np.ndarray  #: windows used in the fit (the rest are held out)
    mid: np.ndarray  #: window mid times [s]


def _log_windows(s: Signals, nm: Nominal, window: int, holdout_tail_s: float, end: int
                 ) -> _Windows:
    """The windows of one log (module doc's equations), with its own payload."""
    dt = _check(s, window)
    w = np.asarray(s.omega, dtype=float)
    p1, p2 = np.asarray(s.p1, dtype=float), np.asarray(s.p2, dtype=float)
    PL = p1 - p2
    starts = _windows(w.size, window)
    wts, dif = window_weights(window, end, dt)
    ends = starts + window
    mid = s.t[starts] + 0.5 * window * dt
    fitmask = (np.arange(starts.size) % HOLDOUT_EVERY) != HOLDOUT_EVERY - 1
    if holdout_tail_s > 0:  # the log's last seconds: held out whole (predicted in the report)
        fitmask &= s.t[ends] <= s.t[-1] - holdout_tail_s
        if not fitmask.any():
            raise IdentifyError(f"a log of {s.t[-1] - s.t[0]:.1f} s has no window left to fit "
                                f"with its last {holdout_tail_s:g} s held out")
    m_L = nm.m_L if s.m_L is None else s.m_L
    Iw = inertia_columns(nm.machine, s.q, m_L) * w[:, None]
    X = np.column_stack([
        _integrals(Iw, starts, dif),
        _integrals(w, starts, wts),
        _integrals(np.tanh(w / nm.omega_smooth), starts, wts),
        np.full(starts.size, float(wts.sum())),
    ])
    Q1, Q2 = np.asarray(s.Q1), np.asarray(s.Q2)
    return _Windows(
        X=X, y=nm.D_mp * _integrals(PL, starts, wts),
        u=_integrals(Q1 + Q2, starts, wts) * 0.5 - nm.D_m * _integrals(w, starts, wts),
        v=_integrals(PL, starts, wts), yp=_integrals(PL, starts, dif),
        zs=_integrals(p1 + p2, starts, dif), us=_integrals(Q1 - Q2, starts, wts),
        vs=_integrals(p1 + p2 - 2.0 * nm.p_ref, starts, wts), fitmask=fitmask, mid=mid)


def _stacked(logs: Sequence[Signals], nm: Nominal, window: int, holdout_tail_s: float,
             end: int) -> _Windows:
    """Every log's windows one after the other (mid times: each log after the previous)."""
    parts = [_log_windows(s, nm, window, holdout_tail_s, end) for s in logs]
    offsets = np.cumsum([0.0] + [float(s.t[-1] - s.t[0]) for s in logs[:-1]])
    cat = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
           for f in dataclasses.fields(_Windows) if f.name != "mid"}
    mid = np.concatenate([p.mid + o for p, o in zip(parts, offsets, strict=True)])
    return _Windows(**cat, mid=mid)


def fit(s: Signals | Sequence[Signals], nominal: Nominal, window: int = WINDOW_SAMPLES,
        rcond: float = RCOND, holdout_tail_s: float = 0.0, end: int = END_SAMPLES
        ) -> FitResult:
    """Fit eq. (1) and eq. (3) to ``s`` (module doc): one log or several (each with its own
    payload ``Signals.m_L``: two payloads separate I_c from I_cb); returns every estimate,
    its standard error and whether the data excite it, and each equation's fit quality.
    ``rcond``: the relative singular value below which a direction counts as not excited
    (:data:`RCOND` for measured data; noise-free data may go as low as their rounding
    allows). ``holdout_tail_s`` [s]: each log's last seconds are left out of the fit (the
    report predicts them: :func:`predict`). ``end``: the samples each window's endpoints
    are averaged over (:func:`window_weights`; 1: the plain window)."""
    logs = [s] if isinstance(s, Signals) else list(s)
    if not logs:
        raise IdentifyError("no log to fit")
    nm = nominal
    wd = _stacked(logs, nm, window, holdout_tail_s, end)
    fitmask, mid = wd.fitmask, wd.mid
    est: dict[str, Estimate] = {}
    quality: dict[str, Quality] = {}
    residuals: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # ---- eq. (1), linear in (k_groups, k_Icb, b_c, F_c, T_0)
    X, y = wd.X, wd.y
    theta0 = np.array([1.0] * (len(INERTIA_GROUPS) + 1) + [nm.b_c, nm.F_c, 0.0])
    theta, se, ident, rank, sv = _linear_fit(X[fitmask], y[fitmask], theta0, rcond)
    r1 = y - X @ theta
    units = ("", "", "", "", "", "kN*m/(rad/s)", "kN*m", "kN*m")
    for k, name in enumerate(LINEAR_NAMES):
        est[name] = Estimate(name, float(theta[k]), float(se[k]), float(theta0[k]),
                             bool(ident[k]), units[k])
    quality["eq1"] = _quality("eq. (1) torque balance [kN*m*s]", y, r1, fitmask, rank, sv)
    residuals["eq1"] = (mid, r1)

    # ---- eq. (3), load pressure: beta_e and C_t (bounded, nonlinear)
    u, v, yp = wd.u, wd.v, wd.yp
    a, ct, cov = _pressure_fit(u[fitmask], v[fitmask], yp[fitmask], nm)
    rp = yp - a * (u - ct * v)
    beta = 0.5 * a * nm.V0
    se_a, se_ct = (math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])) if cov is not None else (
        math.inf, math.inf)
    quality["eq3"] = _quality("eq. (3) load pressure [bar]", yp, rp, fitmask, 2)
    residuals["eq3"] = (mid, rp)

    # ---- eq. (3), the chambers' sum: C_em (linear once beta_e/V0 is known)
    zs, us, vs = wd.zs, wd.us, wd.vs
    half = 0.5 * a
    lhs = zs[fitmask] - half * us[fitmask]
    reg = -half * vs[fitmask]
    den = float(reg @ reg)
    c_em = float(reg @ lhs / den) if den > 0 else nm.C_em
    rs = zs - half * (us - c_em * vs)
    dof = max(int(fitmask.sum()) - 1, 1)
    se_cem = math.sqrt(float(rs[fitmask] @ rs[fitmask]) / dof / den) if den > 0 else math.inf
    quality["sum"] = _quality("eq. (3) chambers' sum [bar]", zs, rs, fitmask, 1)
    residuals["sum"] = (mid, rs)
    c_im = ct - 0.5 * c_em
    se_cim = math.hypot(se_ct, 0.5 * se_cem)

    def ok(value: float, se_: float, bounds: tuple[float, float] | None = None) -> bool:
        inside = bounds is None or bounds[0] < value < bounds[1]
        return bool(inside and math.isfinite(se_) and se_ < abs(value))

    est["beta_e"] = Estimate("beta_e", beta, 0.5 * se_a * nm.V0, nm.beta_e,
                             ok(beta, 0.5 * se_a * nm.V0, BETA_BOUNDS_BAR), "bar")
    est["C_t"] = Estimate("C_t", ct, se_ct, nm.C_im + 0.5 * nm.C_em,
                          ok(ct, se_ct, C_T_BOUNDS), "(L/min)/bar")
    est["C_em"] = Estimate("C_em", c_em, se_cem, nm.C_em, ok(c_em, se_cem), "(L/min)/bar")
    est["C_im"] = Estimate("C_im", c_im, se_cim, nm.C_im, ok(c_im, se_cim), "(L/min)/bar")
    for name, nominal_value in (("beta_e", nm.beta_e), ("C_em", nm.C_em), ("C_im", nm.C_im)):
        e = est[name]
        if not e.identifiable:  # kept at nominal, said so
            est[name] = Estimate(name, nominal_value, e.std_error, nominal_value, False, e.unit)
    return FitResult(est, quality, residuals)


@dataclass(frozen=True)
class Prediction:
    """Each equation simulated on a log's held-out tail (:func:`predict`)."""

    t: np.ndarray  #: [s]
    omega: np.ndarray  #: measured [rad/s]
    omega_pred: np.ndarray  #: eq. (1) integrated from the tail's first sample [rad/s]
    P_L: np.ndarray  #: measured load pressure [bar]
    P_L_pred: np.ndarray  #: eq. (3) integrated from the tail's first sample [bar]

    @property
    def rms_omega(self) -> float:
        """RMS of the predicted minus the measured omega [rad/s]."""
        return float(np.sqrt(np.mean((self.omega_pred - self.omega) ** 2)))

    @property
    def rms_P_L(self) -> float:
        """RMS of the predicted minus the measured P_L [bar]."""
        return float(np.sqrt(np.mean((self.P_L_pred - self.P_L) ** 2)))


def predict(result: FitResult, nominal: Nominal, s: Signals, tail_s: float) -> Prediction:
    """The identified model's omega and P_L over the last ``tail_s`` [s] of ``s`` (the part
    :func:`fit` held out with ``holdout_tail_s``), each equation integrated (Heun, at the
    samples) from the measured value at the tail's start, driven by the measured signals of
    its right-hand side: eq. (1) ``d(I w)/dt = D_mp P_L - b_c w - F_c tanh(w/w_s) - T_0``
    with the measured P_L and q; eq. (3) ``P_L' = (2 beta_e/V0)(Q_L - D_m w - C_t P_L)``
    with the measured w and the valve's flows. Open loop, so errors accumulate: a model
    error shows as drift, noise does not."""
    k0 = int(np.searchsorted(s.t, s.t[-1] - tail_s))
    if s.t.size - k0 < 2:
        raise IdentifyError(f"no held-out tail of {tail_s:g} s to predict")
    t = s.t[k0:]
    dt = float(t[1] - t[0])
    m_L = nominal.m_L if s.m_L is None else s.m_L
    k = {n: result.value(n) for n in (*INERTIA_GROUPS, "k_Icb")}
    inertia = inertia_columns(scaled_machine(nominal.machine, k), s.q[k0:], m_L).sum(axis=1)
    w_m = np.asarray(s.omega, dtype=float)[k0:]
    PL_m = (np.asarray(s.p1, dtype=float) - np.asarray(s.p2, dtype=float))[k0:]
    QL = 0.5 * (np.asarray(s.Q1) + np.asarray(s.Q2))[k0:]
    b_c, F_c, T_0 = result.value("b_c"), result.value("F_c"), result.value("T_0")
    a = 2.0 * result.value("beta_e") / nominal.V0
    c_t = result.value("C_im") + 0.5 * result.value("C_em")

    def torque(j: int, w: float) -> float:
        return (nominal.D_mp * PL_m[j] - b_c * w - F_c * math.tanh(w / nominal.omega_smooth)
                - T_0)

    def dp(j: int, pl: float) -> float:
        return a * (QL[j] - nominal.D_m * w_m[j] - c_t * pl)

    w_p, pl_p = np.empty(t.size), np.empty(t.size)
    w_p[0], pl_p[0] = w_m[0], PL_m[0]
    L = inertia[0] * w_m[0]
    for j in range(t.size - 1):
        f0 = torque(j, w_p[j])
        w_e = (L + dt * f0) / inertia[j + 1]
        L = L + 0.5 * dt * (f0 + torque(j + 1, w_e))
        w_p[j + 1] = L / inertia[j + 1]
        g0 = dp(j, pl_p[j])
        pl_p[j + 1] = pl_p[j] + 0.5 * dt * (g0 + dp(j + 1, pl_p[j] + dt * g0))
    return Prediction(t, w_m, w_p, PL_m, pl_p)


def _linear_fit(X: np.ndarray, y: np.ndarray, theta0: np.ndarray, rcond: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[float, ...]]:
    """Least squares around ``theta0`` in the excited subspace (module doc): the estimate,
    standard errors (inf where not identifiable), identifiable flags, rank, relative
    singular values."""
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    U, S, Vt = np.linalg.svd(Xs, full_matrices=False)
    rel = S / S[0] if S[0] > 0 else np.zeros_like(S)
    r = int(np.sum(rel > rcond))
    Ur, Sr, Vr = U[:, :r], S[:r], Vt[:r].T
    resid0 = y - X @ theta0
    dz = Vr @ ((Ur.T @ resid0) / Sr)
    theta = theta0 + dz / scale
    res = y - X @ theta
    dof = max(X.shape[0] - r, 1)
    s2 = float(res @ res) / dof
    cov_s = (Vr / Sr**2) @ Vr.T * s2
    se = np.sqrt(np.diag(cov_s)) / scale
    null_share = np.sqrt(np.clip(1.0 - np.sum(Vr**2, axis=1), 0.0, 1.0))
    ident = null_share <= NULL_SHARE
    se = np.where(ident, se, np.inf)
    return theta, se, ident, r, tuple(float(x) for x in rel)


def _pressure_fit(u: np.ndarray, v: np.ndarray, y: np.ndarray, nm: Nominal
                  ) -> tuple[float, float, np.ndarray | None]:
    """``y = a (u - C_t v)``: a bounded grid over C_t (a solved at each point), then
    Gauss-Newton on (a, C_t) within the bounds; returns a, C_t and their covariance."""
    a_lo, a_hi = (2.0 * b / nm.V0 for b in BETA_BOUNDS_BAR)

    def a_of(ct: float) -> float:
        g = u - ct * v
        den = float(g @ g)
        return min(max(float(g @ y) / den, a_lo), a_hi) if den > 0 else a_lo

    grid = np.linspace(*C_T_BOUNDS, GRID_POINTS)
    sse = [float(np.sum((y - a_of(c) * (u - c * v)) ** 2)) for c in grid]
    ct = float(grid[int(np.argmin(sse))])
    a = a_of(ct)
    for _ in range(GN_ITERATIONS):
        r = y - a * (u - ct * v)
        J = np.column_stack([u - ct * v, -a * v])
        try:
            step = np.linalg.lstsq(J, r, rcond=None)[0]
        except np.linalg.LinAlgError:
            break
        a = min(max(a + float(step[0]), a_lo), a_hi)
        ct = min(max(ct + float(step[1]), C_T_BOUNDS[0]), C_T_BOUNDS[1])
        if abs(step[0]) <= 1e-12 * abs(a) and abs(step[1]) <= 1e-12 * max(abs(ct), 1e-9):
            break
    r = y - a * (u - ct * v)
    J = np.column_stack([u - ct * v, -a * v])
    dof = max(y.size - 2, 1)
    JtJ = J.T @ J
    try:
        cov = np.linalg.inv(JtJ) * float(r @ r) / dof
    except np.linalg.LinAlgError:
        cov = None
    return a, ct, cov


def _spool_transition(h: float, p: PlantParams) -> tuple[float, ...]:
    """The spool lag's exact step over ``h`` [s] with the command held (zero-order hold):
    ``(x, v)' = Phi (x, v) + Gamma x_cmd``, from the 2x2 matrix exponential."""
    wn, z = p.spool_wn, p.spool_zeta
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]])
    lam, V = np.linalg.eig(A * h)
    Phi = np.real(V @ np.diag(np.exp(lam)) @ np.linalg.inv(V))
    Gamma = np.linalg.solve(A, (Phi - np.eye(2)) @ np.array([0.0, wn * wn]))
    return (float(Phi[0, 0]), float(Phi[0, 1]), float(Phi[1, 0]), float(Phi[1, 1]),
            float(Gamma[0]), float(Gamma[1]))


def spool_positions(t: np.ndarray, t_cmd: np.ndarray, x_cmd: np.ndarray, p: PlantParams,
                    delay_s: float = 0.0, substeps: int = 4) -> np.ndarray:
    """The spool x_v at the uniform samples ``t`` [s], from rest, for the commands ``x_cmd``
    sent at ``t_cmd`` [s], each reaching the valve ``delay_s`` later and held until the next
    (the valve's 2nd-order lag stepped exactly on ``substeps`` per sample interval; the
    mechanical stops as the plant's)."""
    t = np.asarray(t, dtype=float)
    h = (t[1] - t[0]) / substeps
    fine = t[0] + np.arange((t.size - 1) * substeps) * h
    k = np.searchsorted(np.asarray(t_cmd, dtype=float) + delay_s, fine, side="right") - 1
    u = np.where(k >= 0, np.asarray(x_cmd, dtype=float)[np.clip(k, 0, None)], 0.0)
    f00, f01, f10, f11, g0, g1 = _spool_transition(h, p)
    out = np.empty(t.size)
    x = v = 0.0
    out[0] = 0.0
    for j, c in enumerate(u.tolist()):
        x, v = f00 * x + f01 * v + g0 * c, f10 * x + f11 * v + g1 * c
        if x >= 1.0 or x <= -1.0:
            x, v = max(min(x, 1.0), -1.0), 0.0
        if (j + 1) % substeps == 0:
            out[(j + 1) // substeps] = x
    return out


def fit_with_delay(signals_for: Callable[[float], Signals | Sequence[Signals]],
                   nominal: Nominal, delays_s: np.ndarray, window: int = WINDOW_SAMPLES,
                   holdout_tail_s: float = 0.0, end: int = END_SAMPLES
                   ) -> tuple[FitResult, float]:
    """:func:`fit` with the valve command's delay [s] (from its logged time to the valve:
    bus, tick phase, driver) found by a bounded search: the grid ``delays_s`` (ascending),
    then a parabola through the best point and its neighbours, minimising eq. (3)'s
    residual mean square on the fitted windows (one delay for every log: the same bus and
    controller). Returns the fit at that delay and the delay."""
    delays_s = np.asarray(delays_s, dtype=float)
    # the mean square (not the RMS): near its minimum a parabola in the delay
    rms = np.array([fit(signals_for(float(d)), nominal, window, holdout_tail_s=holdout_tail_s,
                        end=end).quality["eq3"].rms ** 2 for d in delays_s])
    k = int(np.argmin(rms))
    best = float(delays_s[k])
    if 0 < k < delays_s.size - 1:
        d0, d1, d2 = delays_s[k - 1:k + 2]
        r0, r1, r2 = rms[k - 1:k + 2]
        den = (d0 - d1) * (d0 - d2) * (d1 - d2)
        a = (d2 * (r1 - r0) + d1 * (r0 - r2) + d0 * (r2 - r1)) / den
        b = (d2 * d2 * (r0 - r1) + d1 * d1 * (r2 - r0) + d0 * d0 * (r1 - r2)) / den
        if a > 0:
            best = float(min(max(-b / (2 * a), d0), d2))
    return fit(signals_for(best), nominal, window, holdout_tail_s=holdout_tail_s,
               end=end), best


def valve_flows(x_v: np.ndarray, p1: np.ndarray, p2: np.ndarray, p: PlantParams
                ) -> tuple[np.ndarray, np.ndarray]:
    """The port flows (Q1 into chamber 1, Q2 out of chamber 2) [L/min] of the valve model
    (docs/spec/arc.md, "Orifice") at spool ``x_v`` and pressures [bar]."""
    from plant_emulator.valve import orifice_flows

    q = np.array([orifice_flows(float(x), float(a), float(b), p)
                  for x, a, b in zip(x_v, p1, p2, strict=True)]).reshape(-1, 2)
    return q[:, 0], q[:, 1]
