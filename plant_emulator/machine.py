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

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from plant_emulator.tomlfile import read_toml

MACHINE_FILE = Path(__file__).with_name("machine.toml")
#: largest |coefficient| of a Table 2 term (the paper's largest is ~200)
MAX_COEFFICIENT = 1e6
#: constant -> allowed range (g in m/s^2, the cos(theta) moments in 1000 kg*m and m)
CONSTANT_RANGES = {"g_m_s2": (0.0, 100.0), "cos_const_1000kgm": (-1e6, 1e6),
                   "cos_per_mL_m": (-1e6, 1e6)}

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
        v = value(section, key)
        lo, hi = CONSTANT_RANGES[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and lo <= v <= hi):
            raise MachineFileError(f"{path}: {section}.{key} must be a finite number in "
                                   f"[{lo:g}, {hi:g}], got {v!r}")
        fields[name] = float(v)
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
