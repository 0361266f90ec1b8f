"""The excavator's model equations (paper Table 2, eqs. 1-4), needed by plant and controller alike.

Units are the paper's Table 1 units, taken literally (see ``docs/spec/arc.md``):
pressure bar, flow L/min, velocity rad/s, torque kN*m, mass 1000 kg, length m,
inertia 1000 kg*m^2, time s.

The trigonometric polynomials of Table 2 are stored as data (``params/machine_table2.toml``) and
evaluated as a quadratic form ``I = v^T M v`` with ``v = [1, C1, S1, C12, S12, C123, S123]``.
That gives the gradient and Hessian with respect to the link angles ``q = (q1, q2, q3)``
analytically (checked against finite differences in ``tests/test_model.py``):
with ``phi = J q = (q1, q1+q2, q1+q2+q3)``, ``dv/dphi_k = D_k v``, hence
``dI/dphi_k = 2 v^T M D_k v`` and
``d2I/dphi_k dphi_l = 2 (D_k v)^T M (D_l v) + 2 delta_kl v^T M D_k^2 v``;
finally ``grad_q = J^T grad_phi`` and ``Hess_q = J^T Hess_phi J``.

This module is pure math: no I/O other than reading its own data file once at import.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

MACHINE_FILE = Path(__file__).with_name("params") / "machine_table2.toml"

#: order of the basis vector v
_BASIS = ("", "C1", "S1", "C12", "S12", "C123", "S123")
#: (cos index, sin index) in v for each of the three absolute angles phi_k
_PAIRS = ((1, 2), (3, 4), (5, 6))
#: phi = J q
_J = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])


class ModelDataError(ValueError):
    """The machine model data file is malformed (message names the file and key)."""

    user_error = True


def _quadratic_form(terms: Sequence[Sequence[object]], where: str) -> np.ndarray:
    """Turn ``[[coef, "X*Y"], ...]`` into the symmetric 7x7 matrix M with poly = v^T M v."""
    M = np.zeros((7, 7))
    for n, term in enumerate(terms):
        if len(term) != 2 or not isinstance(term[1], str):
            raise ModelDataError(f"{where}[{n}]: expected [coefficient, \"factors\"], got {term!r}")
        coef = term[0]
        if isinstance(coef, bool) or not isinstance(coef, (int, float)) or not (
                math.isfinite(coef) and abs(coef) <= 1e6):
            raise ModelDataError(f"{where}[{n}]: the coefficient must be a finite number with "
                                 f"|c| <= 1e6, got {coef!r}")
        coef = float(coef)
        factors = [f.strip() for f in term[1].split("*") if f.strip()]
        if len(factors) > 2:
            raise ModelDataError(f"{where}[{n}]: at most two factors per term, got {term[1]!r}")
        idx = []
        for f in factors:
            if f not in _BASIS[1:]:
                raise ModelDataError(
                    f"{where}[{n}]: unknown factor {f!r}; allowed: {', '.join(_BASIS[1:])}"
                )
            idx.append(_BASIS.index(f))
        i, j = {0: (0, 0), 1: (0, idx[0] if idx else 0), 2: tuple(idx[:2])}[len(idx)]
        if i == j:
            M[i, i] += coef
        else:
            M[i, j] += coef / 2.0
            M[j, i] += coef / 2.0
    return M


@dataclass(frozen=True, eq=False)
class MachineModel:
    """Table 2's inertia and gravity polynomials as quadratic-form matrices (see module doc)."""

    M_Ic: np.ndarray  # I_c = v^T M_Ic v            [1000 kg*m^2]
    M_Icb: np.ndarray  # I_cb = v^T M_Icb v          [m^2]
    M_A: np.ndarray  # gravity first moment A(q)    [1000 kg*m]
    M_B: np.ndarray  # first moment per payload B(q) [m]
    g_m_s2: float  # gravitational acceleration     [m/s^2]
    cos_theta_const_1000kgm: float  # cos(theta) coefficient without payload [1000 kg*m]
    cos_theta_per_mL_m: float  # cos(theta) coefficient per payload mass [m]


#: gravity constant -> rule (g in m/s^2, the cos(theta) moments in 1000 kg*m and m)
_CONSTANTS = {"g_m_s2": Key("g_m_s2", float, 0.0, 100.0),
              "cos_theta_const_1000kgm": Key("cos_theta_const_1000kgm", float, -1e6, 1e6),
              "cos_theta_per_mL_m": Key("cos_theta_per_mL_m", float, -1e6, 1e6)}


def _constant(table: dict, key: str, path: Path) -> float:
    return float(_CONSTANTS[key].check(table[key], f"{path}: gravity.{key}", ModelDataError))


#: the machine file's optional friction and hydraulics (plant_emulator/params.toml's key
#: names): (table, key) -> rule; each range the one of the controller parameter it sets
HYDRAULIC_KEYS: dict[tuple[str, str], Key] = {
    ("motion", "b_c_kNm_per_rad_s"): Key("b_c", float, 0.0, 1e4),
    ("motion", "F_c_kNm"): Key("F_c", float, 0.0, 1e4),
    ("motion", "D_mp_kNm_per_bar"): Key("D_mp", float, 0.0, 100.0, lo_open=True),
    ("motor", "beta_e_bar"): Key("beta_e", float, 0.0, 1e6, lo_open=True),
    ("motor", "C_im_Lmin_per_bar"): Key("C_im", float, 0.0, 1e3),
    ("motor", "C_em1_Lmin_per_bar"): Key("C_em1", float, 0.0, 1e3),
    ("motor", "C_em2_Lmin_per_bar"): Key("C_em2", float, 0.0, 1e3),
    ("motor", "D_m_Lmin_per_rad_s"): Key("D_m", float, 0.0, 1e5, lo_open=True),
    ("motor", "V0_table1_units"): Key("V0", float, 0.0, 1e5, lo_open=True),
}
#: every table and key a machine file may hold (anything else is refused)
_FILE_KEYS: dict[str, tuple[str, ...]] = {
    "inertia": ("I_c_1000kgm2", "I_cb_m2"),
    "gravity": ("g_m_s2", "A_1000kgm", "B_m", "cos_theta_const_1000kgm", "cos_theta_per_mL_m"),
    "motion": tuple(k for s, k in HYDRAULIC_KEYS if s == "motion"),
    "motor": tuple(k for s, k in HYDRAULIC_KEYS if s == "motor"),
}


def _check_keys(data: dict, path: Path) -> None:
    """Unknown tables and keys are refused with one line naming the file and the key."""
    for table, body in data.items():
        if table in _FILE_KEYS and not isinstance(body, dict):
            raise ModelDataError(f"{path}: {table} must be a table ([{table}]), got {body!r}")
        if table not in _FILE_KEYS:
            raise ModelDataError(f"{path}: unknown table [{table}]"
                                 f"{did_you_mean(table, _FILE_KEYS)}; allowed: "
                                 + ", ".join(f"[{t}]" for t in _FILE_KEYS))
        for key in body:
            if key not in _FILE_KEYS[table]:
                raise ModelDataError(f"{path}: unknown key {table}.{key}"
                                     f"{did_you_mean(key, _FILE_KEYS[table])}; allowed in "
                                     f"[{table}]: {', '.join(_FILE_KEYS[table])}")


def load_hydraulics(path: Path | str = MACHINE_FILE) -> dict[str, float]:
    """The friction and hydraulics a machine file gives (:data:`HYDRAULIC_KEYS`, each
    checked), by the rule's field name (``b_c``, ``beta_e``, ...); keys left out are absent.
    Units as in the key names."""
    path = Path(path)
    data = read_toml(path, ModelDataError, "the machine model")
    _check_keys(data, path)
    out: dict[str, float] = {}
    for (table, key), rule in HYDRAULIC_KEYS.items():
        if key in data.get(table, {}):
            out[rule.field] = float(rule.check(data[table][key], f"{path}: {table}.{key}",
                                               ModelDataError))
    return out


def load_machine(path: Path | str = MACHINE_FILE) -> MachineModel:
    """Load a machine model file (format: ``params/machine_table2.toml``): its inertia and
    gravity polynomials; every table and key is checked (:func:`load_hydraulics` reads the
    optional ``[motion]`` and ``[motor]``)."""
    path = Path(path)
    data = read_toml(path, ModelDataError, "the machine model")
    _check_keys(data, path)
    for (table, key), rule in HYDRAULIC_KEYS.items():
        if key in data.get(table, {}):
            rule.check(data[table][key], f"{path}: {table}.{key}", ModelDataError)
    for table in ("inertia", "gravity"):  # the polynomials are required, every key
        for key in _FILE_KEYS[table]:
            if key not in data.get(table, {}):
                raise ModelDataError(f"{path}: missing key {table}.{key}")
    try:
        inertia, gravity = data["inertia"], data["gravity"]
        return MachineModel(
            M_Ic=_quadratic_form(inertia["I_c_1000kgm2"], f"{path}: inertia.I_c_1000kgm2"),
            M_Icb=_quadratic_form(inertia["I_cb_m2"], f"{path}: inertia.I_cb_m2"),
            M_A=_quadratic_form(gravity["A_1000kgm"], f"{path}: gravity.A_1000kgm"),
            M_B=_quadratic_form(gravity["B_m"], f"{path}: gravity.B_m"),
            g_m_s2=_constant(gravity, "g_m_s2", path),
            cos_theta_const_1000kgm=_constant(gravity, "cos_theta_const_1000kgm", path),
            cos_theta_per_mL_m=_constant(gravity, "cos_theta_per_mL_m", path),
        )
    except KeyError as exc:
        raise ModelDataError(f"{path}: missing key {exc}") from None


@lru_cache(maxsize=1)
def default_machine() -> MachineModel:
    """The paper's machine (Table 2), loaded once."""
    return load_machine()


def _basis(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """v(q) = [1, C1, S1, C12, S12, C123, S123]; q may have shape (3,) or (N, 3)."""
    q = np.asarray(q, dtype=float)
    phi = q @ _J.T
    v = np.empty((*q.shape[:-1], 7))
    v[..., 0] = 1.0
    for k, (ic, is_) in enumerate(_PAIRS):
        v[..., ic] = np.cos(phi[..., k])
        v[..., is_] = np.sin(phi[..., k])
    return v


def _dv(v: np.ndarray, k: int) -> np.ndarray:
    """dv/dphi_k."""
    d = np.zeros_like(v)
    ic, is_ = _PAIRS[k]
    d[..., ic] = -v[..., is_]
    d[..., is_] = v[..., ic]
    return d


def _d2v(v: np.ndarray, k: int) -> np.ndarray:
    """d2v/dphi_k^2 (mixed second derivatives of v vanish)."""
    d = np.zeros_like(v)
    ic, is_ = _PAIRS[k]
    d[..., ic] = -v[..., ic]
    d[..., is_] = -v[..., is_]
    return d


def _poly_value(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...i,ij,...j->...", v, M, v)


def _poly_grad_hess(M: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (…,3) and Hessian (…,3,3) of v^T M v with respect to q."""
    dvs = [_dv(v, k) for k in range(3)]
    Mv = v @ M  # M symmetric
    g_phi = np.stack([2.0 * np.sum(Mv * dvs[k], axis=-1) for k in range(3)], axis=-1)
    MD = [dvs[k] @ M for k in range(3)]
    H_phi = np.empty((*v.shape[:-1], 3, 3))
    for k in range(3):
        for j in range(k, 3):
            h = 2.0 * np.sum(MD[k] * dvs[j], axis=-1)
            if k == j:
                h = h + 2.0 * np.sum(Mv * _d2v(v, k), axis=-1)
            H_phi[..., k, j] = h
            H_phi[..., j, k] = h
    grad_q = g_phi @ _J
    hess_q = np.einsum("ai,...ab,bj->...ij", _J, H_phi, _J)
    return grad_q, hess_q


def swing_inertia(
    q: Sequence[float] | np.ndarray, machine: MachineModel | None = None
) -> tuple[float, float]:
    """``(I_c, I_cb)`` of eq. (8) from Table 2.

    Args:
        q: link angles (boom q1, stick q2, bucket q3) [rad].
    Returns:
        ``I_c`` [1000 kg*m^2] and ``I_cb`` [(1000 kg*m^2)/(1000 kg) = m^2]; the swing inertia
        is ``I = I_c + I_cb * m_L`` with ``m_L`` in 1000 kg.
    """
    m = machine or default_machine()
    v = _basis(q)
    return float(_poly_value(m.M_Ic, v)), float(_poly_value(m.M_Icb, v))


def swing_inertia_gradient(
    q: Sequence[float] | np.ndarray, machine: MachineModel | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic gradients ``(dI_c/dq, dI_cb/dq)``, each shape (3,), per rad."""
    m = machine or default_machine()
    v = _basis(q)
    return _poly_grad_hess(m.M_Ic, v)[0], _poly_grad_hess(m.M_Icb, v)[0]


def swing_inertia_hessian(
    q: Sequence[float] | np.ndarray, machine: MachineModel | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Hessians ``(d2I_c/dq2, d2I_cb/dq2)``, each shape (3, 3), per rad^2."""
    m = machine or default_machine()
    v = _basis(q)
    return _poly_grad_hess(m.M_Ic, v)[1], _poly_grad_hess(m.M_Icb, v)[1]


@dataclass(frozen=True)
class InertiaTerms:
    """``I_c, I_cb`` and their first and second time derivatives (chain rule, docs/spec/arc.md).

    ``I' = grad(I).q'``, ``I'' = q'^T Hess(I) q' + grad(I).q''``.
    Units: I_c in 1000 kg*m^2 (per s, per s^2 for the derivatives); I_cb in m^2 (idem).
    """

    I_c: float
    I_cb: float
    I_c_dot: float
    I_cb_dot: float
    I_c_ddot: float
    I_cb_ddot: float


def inertia_terms(
    q: Sequence[float] | np.ndarray,
    q_dot: Sequence[float] | np.ndarray,
    q_ddot: Sequence[float] | np.ndarray,
    machine: MachineModel | None = None,
) -> InertiaTerms:
    """Inertia terms from link angles [rad], rates [rad/s] and accelerations [rad/s^2]."""
    m = machine or default_machine()
    v = _basis(q)
    qd = np.asarray(q_dot, dtype=float)
    qdd = np.asarray(q_ddot, dtype=float)
    out = []
    for M in (m.M_Ic, m.M_Icb):
        g, H = _poly_grad_hess(M, v)
        out.append((float(_poly_value(M, v)), float(g @ qd), float(qd @ H @ qd + g @ qdd)))
    (ic, icd, icdd), (ib, ibd, ibdd) = out
    return InertiaTerms(ic, ib, icd, ibd, icdd, ibdd)


def inertia_along(
    q: np.ndarray, q_dot: np.ndarray, machine: MachineModel | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised ``(I_c, I_cb, I_c', I_cb')`` along a trajectory q (N, 3), q_dot (N, 3)."""
    m = machine or default_machine()
    v = _basis(q)
    res = []
    for M in (m.M_Ic, m.M_Icb):
        g, _ = _poly_grad_hess(M, v)
        res.append((_poly_value(M, v), np.sum(g * q_dot, axis=-1)))
    return res[0][0], res[1][0], res[0][1], res[1][1]


def gravity_moments(
    q: Sequence[float] | np.ndarray, machine: MachineModel | None = None
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Table 2's first moments ``(A(q) [1000 kg*m], B(q) [m])``; q shape (3,) or (N, 3)."""
    m = machine or default_machine()
    v = _basis(q)
    A, B = _poly_value(m.M_A, v), _poly_value(m.M_B, v)
    if np.ndim(A) == 0:
        return float(A), float(B)
    return A, B


def gravity_torque(
    q: Sequence[float] | np.ndarray,
    theta: float,
    alpha: float,
    m_L: float,
    machine: MachineModel | None = None,
) -> float:
    """Swing torque of gravity on a slope, Table 2's ``T_g`` [kN*m].

    Args:
        q: link angles [rad]; theta: swing angle [rad]; alpha: ground slope [rad];
        m_L: payload mass [1000 kg].
    ``T_g = {[A(q) + m_L B(q)] sin(theta) + (0.2 + 0.03 m_L) cos(theta)} g sin(alpha)``;
    zero on level ground.
    """
    m = machine or default_machine()
    A, B = gravity_moments(q, m)
    return float(
        ((A + m_L * B) * math.sin(theta)
         + (m.cos_theta_const_1000kgm + m.cos_theta_per_mL_m * m_L) * math.cos(theta))
        * m.g_m_s2
        * math.sin(alpha)
    )


def ssqrt(dp: float, linear_band: float) -> float:
    """Sign-preserving square root of a pressure drop [sqrt(bar)] for the orifice equation.

    ``sign(dp) sqrt(|dp|)`` for ``|dp| >= linear_band`` [bar], linearised inside the band
    (``dp / sqrt(linear_band)``, continuous at its edges) so the flow stays smooth through zero
    (docs/spec/arc.md: linearised for |dp| < 0.5 bar). Used by the plant's valve and the
    controller's valve inversion alike.
    """
    if dp >= linear_band:
        return math.sqrt(dp)
    if dp <= -linear_band:
        return -math.sqrt(-dp)
    return dp / math.sqrt(linear_band)


def smooth_sign(x: float, width: float) -> float:
    """``tanh(x / width)``: a sign function smoothed over ``|x| < ~width`` (same unit as x)."""
    return math.tanh(x / width)


def friction_torque(omega: float, b_c: float, F_c: float, omega_smooth: float = 1e-3) -> float:
    """Torque losses of eq. (1): ``T_loss = b_c w + F_c sign(w)`` [kN*m].

    Args:
        omega: swing velocity [rad/s]; b_c: viscous coefficient [kN*m/(rad/s)];
        F_c: Coulomb friction torque [kN*m]; omega_smooth: width of the smoothed sign [rad/s]
        (``tanh(w/omega_smooth)``, docs/spec/arc.md).
    """
    return b_c * omega + F_c * smooth_sign(omega, omega_smooth)


def leakage_flows(
    p1: float, p2: float, C_im: float, C_em1: float, C_em2: float, p_ref: float
) -> tuple[float, float, float]:
    """Motor leakage of eq. (3): ``(Q_lossi, Q_losse1, Q_losse2)`` [L/min].

    ``Q_lossi = C_im (p1 - p2)`` (cross-port), ``Q_lossej = C_emj (p_j - p_ref)`` (external);
    pressures in bar, coefficients in (L/min)/bar.
    """
    return C_im * (p1 - p2), C_em1 * (p1 - p_ref), C_em2 * (p2 - p_ref)


def load_flow_loss(
    p1: float, p2: float, C_im: float, C_em1: float, C_em2: float, p_ref: float
) -> float:
    """Leakage seen by the load flow ``Q_L = (Q1 + Q2)/2`` of the 4-way valve [L/min]
    (docs/spec/arc.md).

    ``Q_loss = C_im P_L + (C_em1 (p1 - p_ref) - C_em2 (p2 - p_ref)) / 2``.
    """
    q_i, q_e1, q_e2 = leakage_flows(p1, p2, C_im, C_em1, C_em2, p_ref)
    return q_i + 0.5 * (q_e1 - q_e2)


def _sparse_terms(M: np.ndarray) -> tuple[tuple[int, int, float], ...]:
    """Upper-triangle non-zeros of a symmetric M as (i, j, weight) with off-diagonals doubled."""
    out = []
    for i in range(7):
        for j in range(i, 7):
            if M[i, j] != 0.0:
                out.append((i, j, float(M[i, j]) * (1.0 if i == j else 2.0)))
    return tuple(out)


#: per machine (by identity, dropped with it): its sparse tables; a dict keyed by id() would
#: hand a new machine that reuses a freed id the old machine's tables
_Tables = tuple[tuple[tuple[int, int, float], ...], ...]
_FAST_TABLES: weakref.WeakKeyDictionary[MachineModel, _Tables] = weakref.WeakKeyDictionary()


def _fast_tables(machine: MachineModel) -> tuple[tuple[tuple[int, int, float], ...], ...]:
    tables = _FAST_TABLES.get(machine)
    if tables is None:
        tables = (_sparse_terms(machine.M_Ic), _sparse_terms(machine.M_Icb))
        _FAST_TABLES[machine] = tables
    return tables


_ARRAY_TABLES: weakref.WeakKeyDictionary[MachineModel, tuple[np.ndarray, int]] = (
    weakref.WeakKeyDictionary())


def inertia_tables(machine: MachineModel | None = None) -> tuple[np.ndarray, int]:
    """The sparse tables of :func:`inertia_terms_fast` stacked into one read-only ``(n, 3)``
    float array, one row ``(i, j, weight)`` per term, I_c's first, and how many rows are
    I_c's (for the compiled path, :func:`inertia_terms_arrays`)."""
    m = machine or default_machine()
    arrays = _ARRAY_TABLES.get(m)
    if arrays is None:
        t_c, t_b = _fast_tables(m)
        a = np.array([(float(i), float(j), c) for i, j, c in (*t_c, *t_b)], dtype=float)
        a = a.reshape(-1, 3)
        a.setflags(write=False)
        arrays = (a, len(t_c))
        _ARRAY_TABLES[m] = arrays
    return arrays


def inertia_terms_arrays(
    q1: float, q2: float, q3: float, qd1: float, qd2: float, qd3: float,
    qdd1: float, qdd2: float, qdd3: float, tables: np.ndarray, n_c: int,
) -> tuple[float, float, float, float, float, float]:
    """:func:`inertia_terms_fast` on the tables of :func:`inertia_tables` stacked into one
    array (the first ``n_c`` rows are I_c's), returning ``(I_c, I_cb, I_c', I_cb', I_c'',
    I_cb'')``: the same operations in the same order (so the same result to the last bit),
    written in the subset of Python that numba compiles (the compiled controller step,
    :mod:`controller.jit`)."""
    a1 = q1
    a2 = a1 + q2
    a3 = a2 + q3
    d1 = qd1
    d2 = d1 + qd2
    d3 = d2 + qd3
    e1 = qdd1
    e2 = e1 + qdd2
    e3 = e2 + qdd3
    v = np.zeros(7)
    vd = np.zeros(7)
    vdd = np.zeros(7)
    v[0] = 1.0
    for ic in (1, 3, 5):
        if ic == 1:
            ang, w, wd = a1, d1, e1
        elif ic == 3:
            ang, w, wd = a2, d2, e2
        else:
            ang, w, wd = a3, d3, e3
        c = math.cos(ang)
        s = math.sin(ang)
        v[ic] = c
        v[ic + 1] = s
        vd[ic] = -s * w
        vd[ic + 1] = c * w
        vdd[ic] = -c * w * w - s * wd
        vdd[ic + 1] = -s * w * w + c * wd
    out = np.zeros(6)  # I_c, I_c', I_c'', I_cb, I_cb', I_cb''
    for r in range(tables.shape[0]):
        o = 0 if r < n_c else 3
        i = int(tables[r, 0])
        j = int(tables[r, 1])
        c = tables[r, 2]
        vi = v[i]
        vj = v[j]
        out[o] += c * vi * vj
        out[o + 1] += c * (vd[i] * vj + vi * vd[j])
        out[o + 2] += c * (vdd[i] * vj + 2.0 * vd[i] * vd[j] + vi * vdd[j])
    return out[0], out[3], out[1], out[4], out[2], out[5]


def inertia_terms_fast(
    q: Sequence[float],
    q_dot: Sequence[float],
    q_ddot: Sequence[float],
    machine: MachineModel | None = None,
) -> InertiaTerms:
    """Same result as :func:`inertia_terms` (to rounding), in plain floats for the 200 Hz path.

    Differentiates the basis v(q(t)) in time instead of forming gradient and Hessian:
    with ``phi = J q``, ``c = cos(phi_k)``, ``s = sin(phi_k)``:
    ``c' = -s phi'``, ``s' = c phi'``, ``c'' = -c phi'^2 - s phi''``, ``s'' = -s phi'^2 + c phi''``;
    then ``I = v^T M v``, ``I' = 2 v^T M v'``, ``I'' = 2 v'^T M v' + 2 v^T M v''`` — identical
    to ``grad.q'`` and ``q'^T H q' + grad.q''`` (tested against them).
    """
    m = machine or default_machine()
    a1 = q[0]
    a2 = a1 + q[1]
    a3 = a2 + q[2]
    d1 = q_dot[0]
    d2 = d1 + q_dot[1]
    d3 = d2 + q_dot[2]
    e1 = q_ddot[0]
    e2 = e1 + q_ddot[1]
    e3 = e2 + q_ddot[2]
    v = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    vd = [0.0] * 7
    vdd = [0.0] * 7
    for ic, ang, w, wd in ((1, a1, d1, e1), (3, a2, d2, e2), (5, a3, d3, e3)):
        c = math.cos(ang)
        s = math.sin(ang)
        v[ic] = c
        v[ic + 1] = s
        vd[ic] = -s * w
        vd[ic + 1] = c * w
        vdd[ic] = -c * w * w - s * wd
        vdd[ic + 1] = -s * w * w + c * wd
    res = []
    for table in _fast_tables(m):
        val = der = der2 = 0.0
        for i, j, c in table:
            vi = v[i]
            vj = v[j]
            val += c * vi * vj
            der += c * (vd[i] * vj + vi * vd[j])
            der2 += c * (vdd[i] * vj + 2.0 * vd[i] * vd[j] + vi * vdd[j])
        res.append((val, der, der2))
    (ic_, icd, icdd), (ib, ibd, ibdd) = res
    return InertiaTerms(ic_, ib, icd, ibd, icdd, ibdd)
