"""The emulated machine's inertia and gravity (paper Table 2), from ``machine.toml``.

The plant's own evaluation of Table 2, independent of the controller's nominal model (the
two packages never import each other; ``tests/test_machine.py`` checks that the two agree to
1e-12 while their data files hold the same polynomials). Each polynomial is a sum of
``coefficient * f_i(q) * f_j(q)`` terms over the factors

    f = (1, C1, S1, C12, S12, C123, S123),  C12 = cos(q1 + q2), S123 = sin(q1 + q2 + q3), ...

evaluated term by term along arrays of link angles (the plant knows the link motion in
advance and evaluates a whole chunk of RK4 stage times at once).

Units: I_c [1000 kg*m^2], I_cb [m^2] (per 1000 kg of payload), A [1000 kg*m], B [m],
torque [kN*m], angles [rad].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from purekit.schema import Key
from purekit.tomlfile import read_toml

MACHINE_FILE = Path(__file__).with_name("machine.toml")
#: largest |coefficient| of a Table 2 term (the paper's largest is ~200)
MAX_COEFFICIENT = 1e6
#: constant -> rule (g in m/s^2, the cos(theta) moments in 1000 kg*m and m)
CONSTANT_RANGES = {"g_m_s2": Key("g_m_s2", float, 0.0, 100.0),
                   "cos_const_1000kgm": Key("cos_const_1000kgm", float, -1e6, 1e6),
                   "cos_per_mL_m": Key("cos_per_mL_m", float, -1e6, 1e6)}

#: factor name -> index into f = (1, C1, S1, C12, S12, C123, S123)
FACTORS = {"C1": 1, "S1": 2, "C12": 3, "S12": 4, "C123": 5, "S123": 6}

#: a polynomial: (coefficient, i, j) with the term coefficient * f_i * f_j
Terms = tuple[tuple[float, int, int], ...]


class MachineFileError(ValueError):
    """A bad machine file (the message names the file and the key)."""

    user_error = True


@dataclass(frozen=True)
class MachineTruth:
    """Table 2's polynomials of the emulated machine (see ``machine.toml``)."""

    I_c: Terms  # swing inertia without payload [1000 kg*m^2]
    I_cb: Terms  # swing inertia per payload mass [m^2]
    A: Terms  # first moment without payload [1000 kg*m]
    B: Terms  # first moment per payload mass [m]
    g_m_s2: float  # gravitational acceleration [m/s^2]
    cos_const_1000kgm: float  # cos(theta) coefficient of T_g without payload [1000 kg*m]
    cos_per_mL_m: float  # cos(theta) coefficient per payload mass [m]

    def cos_coefficient(self, m_L: float) -> float:
        """``c0 + c_mL m_L`` [1000 kg*m]: T_g's cos(theta) moment at payload m_L [1000 kg]."""
        return self.cos_const_1000kgm + self.cos_per_mL_m * m_L


def scaled_inertia(m: MachineTruth, scale: float) -> MachineTruth:
    """``m`` with every inertia coefficient (the I_c and I_cb terms) times ``scale`` (the
    gravity moments A, B are kept): a scenario's ``inertia_scale`` and the campaign
    dimension of the same name."""
    return dataclasses.replace(m, I_c=tuple((c * scale, i, j) for c, i, j in m.I_c),
                               I_cb=tuple((c * scale, i, j) for c, i, j in m.I_cb))


def _parse_terms(raw: object, where: str) -> Terms:
    if not isinstance(raw, list):
        raise MachineFileError(f"{where}: expected a list of [coefficient, \"factors\"] terms")
    out = []
    for term in raw:
        if (not isinstance(term, list) or len(term) != 2 or isinstance(term[0], bool)
                or not isinstance(term[0], (int, float)) or not isinstance(term[1], str)):
            raise MachineFileError(f"{where}: bad term {term!r}; expected [number, \"C1*S12\"]")
        if not (math.isfinite(term[0]) and abs(term[0]) <= MAX_COEFFICIENT):
            raise MachineFileError(f"{where}: term {term!r}: the coefficient must be finite "
                                   f"with |c| <= {MAX_COEFFICIENT:g}")
        names = [n.strip() for n in term[1].split("*")] if term[1].strip() else []
        unknown = [n for n in names if n not in FACTORS]
        if unknown or len(names) > 2:
            raise MachineFileError(
                f"{where}: term {term!r}: factors must be at most two of {', '.join(FACTORS)}")
        idx = [FACTORS[n] for n in names] + [0, 0]
        out.append((float(term[0]), idx[0], idx[1]))
    return tuple(out)


#: MachineTruth field -> (section, key) of machine.toml: the polynomials, then the constants
_POLYNOMIALS = {"I_c": ("inertia", "I_c_1000kgm2"), "I_cb": ("inertia", "I_cb_m2"),
                "A": ("gravity", "A_1000kgm"), "B": ("gravity", "B_m")}
_CONSTANTS = {"g_m_s2": ("gravity", "g_m_s2"),
              "cos_const_1000kgm": ("gravity", "cos_theta_const_1000kgm"),
              "cos_per_mL_m": ("gravity", "cos_theta_per_mL_m")}


def load_machine_truth(path: Path | str = MACHINE_FILE) -> MachineTruth:
    """Load a machine file (format: ``plant_emulator/machine.toml``)."""
    path = Path(path)
    data = read_toml(path, MachineFileError)

    def value(section: str, key: str) -> object:
        body = data.get(section)
        if not isinstance(body, dict) or key not in body:
            raise MachineFileError(f"{path}: missing key {section}.{key}")
        return body[key]

    fields: dict[str, object] = {
        name: _parse_terms(value(*where), f"{path}: {where[0]}.{where[1]}")
        for name, where in _POLYNOMIALS.items()
    }
    for name, (section, key) in _CONSTANTS.items():
        fields[name] = CONSTANT_RANGES[name].check(value(section, key), f"{path}: {section}.{key}",
                                                   MachineFileError)
    return MachineTruth(**fields)  # type: ignore[arg-type]


@lru_cache(maxsize=1)
def default_machine_truth() -> MachineTruth:
    """The shipped emulated machine (``machine.toml``), loaded once."""
    return load_machine_truth()


def factors(q: np.ndarray, q_dot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The factor columns f (N, 7) along link angles q (N, 3) [rad] and their time
    derivatives f' (zeros without ``q_dot`` [rad/s])."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    phi = np.cumsum(q, axis=1)  # absolute angles q1, q1 + q2, q1 + q2 + q3
    f = np.ones((q.shape[0], 7))
    fd = np.zeros((q.shape[0], 7))
    f[:, 1::2], f[:, 2::2] = np.cos(phi), np.sin(phi)
    if q_dot is not None:
        phi_dot = np.cumsum(np.atleast_2d(np.asarray(q_dot, dtype=float)), axis=1)
        fd[:, 1::2], fd[:, 2::2] = -f[:, 2::2] * phi_dot, f[:, 1::2] * phi_dot
    return f, fd


def evaluate(terms: Terms, f: np.ndarray, fd: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray | None]:
    """A polynomial and (with ``fd``) its time derivative along the factor columns."""
    value = np.zeros(f.shape[0])
    rate = np.zeros(f.shape[0]) if fd is not None else None
    for c, i, j in terms:
        value += c * f[:, i] * f[:, j]
        if rate is not None and fd is not None:
            rate += c * (fd[:, i] * f[:, j] + f[:, i] * fd[:, j])
    return value, rate


@lru_cache(maxsize=256)
def terms_table(terms: Terms) -> np.ndarray:
    """A polynomial's terms as a read-only ``(n, 3)`` float array of rows ``(i, j, c)``."""
    a = np.array([(float(i), float(j), c) for c, i, j in terms], dtype=float).reshape(-1, 3)
    a.setflags(write=False)
    return a


def factor_rows_kernel(q: np.ndarray, q_dot: np.ndarray, fT: np.ndarray, fdT: np.ndarray
                       ) -> None:
    """:func:`factors` transposed: fill ``fT``, ``fdT`` (7, N) from link angles ``q`` (N, 3)
    [rad] and rates ``q_dot`` [rad/s], with the same operations (libm's cos/sin, which numpy's
    equal on x86-64; the tests compare the two paths). Loops: slow in plain Python;
    :func:`plant_emulator.jit.compiled_kernels` compiles it."""
    for k in range(q.shape[0]):
        a1 = q[k, 0]
        a2 = a1 + q[k, 1]
        a3 = a2 + q[k, 2]
        d1 = q_dot[k, 0]
        d2 = d1 + q_dot[k, 1]
        d3 = d2 + q_dot[k, 2]
        fT[0, k] = 1.0
        fT[1, k], fT[3, k], fT[5, k] = math.cos(a1), math.cos(a2), math.cos(a3)
        fT[2, k], fT[4, k], fT[6, k] = math.sin(a1), math.sin(a2), math.sin(a3)
        fdT[0, k] = 0.0
        fdT[1, k], fdT[3, k], fdT[5, k] = -fT[2, k] * d1, -fT[4, k] * d2, -fT[6, k] * d3
        fdT[2, k], fdT[4, k], fdT[6, k] = fT[1, k] * d1, fT[3, k] * d2, fT[5, k] * d3


def grid_kernel(t_Ic: np.ndarray, t_Icb: np.ndarray, t_A: np.ndarray, t_B: np.ndarray,
                fT: np.ndarray, fdT: np.ndarray, m_L: float, g_sin_alpha: float,
                gravity: bool, out: np.ndarray) -> None:
    """The plant's precomputed rows ``out = (I, I', (A + m_L B) g sin(alpha))`` from the
    factor rows of :func:`factor_rows_kernel`: :func:`evaluate` term by term, with the same
    operations per point in the same order as the numpy path (so the same numbers to the
    last bit). Loops: compiled by :func:`plant_emulator.jit.compiled_kernels`."""
    n = fT.shape[1]
    acc = np.zeros((6, n))  # I_c, I_c', I_cb, I_cb', A, B
    for p in range(4):
        if p >= 2 and not gravity:
            break
        tab = t_Ic if p == 0 else (t_Icb if p == 1 else (t_A if p == 2 else t_B))
        row = 2 * p if p < 2 else p + 2
        val = acc[row]
        rate = acc[row + 1] if p < 2 else acc[row]
        for r in range(tab.shape[0]):
            c = tab[r, 2]
            fi = fT[int(tab[r, 0])]
            fj = fT[int(tab[r, 1])]
            for k in range(n):
                val[k] += c * fi[k] * fj[k]
            if p < 2:
                di = fdT[int(tab[r, 0])]
                dj = fdT[int(tab[r, 1])]
                for k in range(n):
                    rate[k] += c * (di[k] * fj[k] + fi[k] * dj[k])
    for k in range(n):
        out[0, k] = acc[0, k] + m_L * acc[2, k]
        out[1, k] = acc[1, k] + m_L * acc[3, k]
        out[2, k] = (acc[4, k] + m_L * acc[5, k]) * g_sin_alpha if gravity else 0.0


def factor_rows(q: np.ndarray, q_dot: np.ndarray, kernel: Callable[..., None]
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(fT, fdT)``: the factor rows (7, N) along q (N, 3), by the compiled
    :func:`factor_rows_kernel` (read-only arrays: they may be shared through a cache)."""
    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
    q_dot = np.ascontiguousarray(np.atleast_2d(np.asarray(q_dot, dtype=float)))
    fT = np.empty((7, q.shape[0]))
    fdT = np.empty((7, q.shape[0]))
    kernel(q, q_dot, fT, fdT)
    fT.setflags(write=False)
    fdT.setflags(write=False)
    return fT, fdT


def grid_from_rows(machine: MachineTruth, fT: np.ndarray, fdT: np.ndarray, m_L: float,
                   g_sin_alpha: float, kernel: Callable[..., None]) -> np.ndarray:
    """:func:`along_grid`'s rows from factor rows, by the compiled :func:`grid_kernel`."""
    out = np.empty((3, fT.shape[1]))
    kernel(terms_table(machine.I_c), terms_table(machine.I_cb), terms_table(machine.A),
           terms_table(machine.B), fT, fdT, m_L, g_sin_alpha, g_sin_alpha != 0.0, out)
    return out


def along_grid(machine: MachineTruth, q: np.ndarray, q_dot: np.ndarray, m_L: float,
               g_sin_alpha: float) -> np.ndarray:
    """``(I, I', (A + m_L B) g sin(alpha))`` as rows of a (3, N) array along link angles q
    (N, 3) [rad] moving at q_dot [rad/s]: :func:`inertia_along` and :func:`sin_moment_along`
    (times ``g_sin_alpha`` [m/s^2]; zeros when it is 0), with numpy. The compiled plant gets
    the same numbers from :func:`factor_rows` and :func:`grid_from_rows`."""
    I, I_dot = inertia_along(machine, q, q_dot, m_L)  # noqa: E741 - paper name
    gs = (sin_moment_along(machine, q, m_L) * g_sin_alpha if g_sin_alpha != 0.0
          else np.zeros(I.shape[0]))
    return np.stack([I, I_dot, gs])


def inertia_along(machine: MachineTruth, q: np.ndarray, q_dot: np.ndarray, m_L: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``I = I_c + I_cb m_L`` [1000 kg*m^2] and ``I' = dI/dt`` [1000 kg*m^2/s] (eq. 8) along
    link angles q (N, 3) [rad] moving at q_dot (N, 3) [rad/s]; payload m_L [1000 kg]."""
    f, fd = factors(q, q_dot)
    I_c, I_c_dot = evaluate(machine.I_c, f, fd)
    I_cb, I_cb_dot = evaluate(machine.I_cb, f, fd)
    assert I_c_dot is not None and I_cb_dot is not None
    return I_c + m_L * I_cb, I_c_dot + m_L * I_cb_dot


def sin_moment_along(machine: MachineTruth, q: np.ndarray, m_L: float) -> np.ndarray:
    """``A(q) + m_L B(q)`` [1000 kg*m]: T_g's sin(theta) moment along q (N, 3) [rad]."""
    f, _ = factors(q)
    return evaluate(machine.A, f)[0] + m_L * evaluate(machine.B, f)[0]


def gravity_torque(machine: MachineTruth, q: tuple[float, float, float], theta: float,
                   alpha: float, m_L: float) -> float:
    """Table 2's ``T_g = {[A + m_L B] sin(theta) + (c0 + c_mL m_L) cos(theta)} g sin(alpha)``
    [kN*m] at link angles q [rad], swing angle theta [rad], slope alpha [rad], payload m_L
    [1000 kg]; zero on level ground."""
    if alpha == 0.0:
        return 0.0
    sin_moment = float(sin_moment_along(machine, np.asarray([q]), m_L)[0])
    return ((sin_moment * math.sin(theta) + machine.cos_coefficient(m_L) * math.cos(theta))
            * machine.g_m_s2 * math.sin(alpha))
