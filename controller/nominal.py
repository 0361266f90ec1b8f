"""The controller's nominal model from a machine file (``--model FILE``).

A machine file (format: ``controller/params/machine_table2.toml``, the file ``hil identify``
writes) gives the inertia and gravity polynomials of Table 2 and, optionally, the friction
and hydraulics in ``[motion]`` and ``[motor]``. It replaces the controller's NOMINAL model
only: the polynomials the inertia terms (eq. 8) are computed from, and the Table 2 values a
parameter set builds its nominal model on (:data:`FIELD_SOURCES`). The emulated machine keeps
its own (a scenario's ``machine``).

A parameter set does not always use a Table 2 value as it is: Table 3 takes the bulk modulus
estimate as ``4 beta_e``, and the paper's ARC sets the friction and leakage estimates to 0.
So each field keeps what the set makes of Table 2: a field equal to its Table 2 value becomes
the model's value, any other becomes ``set value * model / Table 2`` (0 stays 0: a set that
leaves a term out still leaves it out). The default model (no file) is Table 2 itself and
changes nothing; the Table 2 file given as ``--model`` changes nothing either, to the bit.
(docs/parameters.md, "The nominal model".)
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from controller.model import (
    MACHINE_FILE,
    MachineModel,
    ModelDataError,
    default_machine,
    load_hydraulics,
    load_machine,
)
from controller.params import ControllerParams, ControllerParamsError, check_consistency

__all__ = ["FIELD_SOURCES", "NominalModel", "apply_model", "load_nominal_model",
           "table2_model"]

Values = Mapping[str, float]

#: ControllerParams field -> (what it is in words, the machine file's values it is made of
#: (HYDRAULIC_KEYS' field names), its Table 2 quantity from those values)
FIELD_SOURCES: dict[str, tuple[str, tuple[str, ...], Callable[[Values], float]]] = {
    "observer_b_c": ("viscous friction b_c", ("b_c",), lambda v: v["b_c"]),
    "observer_F_c": ("Coulomb friction F_c", ("F_c",), lambda v: v["F_c"]),
    "D_mp": ("torque per load pressure D_mp", ("D_mp",), lambda v: v["D_mp"]),
    "beta_e_hat": ("bulk modulus beta_e", ("beta_e",), lambda v: v["beta_e"]),
    "pressure_observer_beta3": ("2 beta_e / V0", ("beta_e", "V0"),
                                lambda v: 2.0 * v["beta_e"] / v["V0"]),
    "Q_loss_C_im": ("cross-port leakage C_im", ("C_im",), lambda v: v["C_im"]),
    "Q_loss_C_em": ("external leakage (C_em1 + C_em2) / 2", ("C_em1", "C_em2"),
                    lambda v: 0.5 * (v["C_em1"] + v["C_em2"])),
    "D_m": ("motor displacement D_m", ("D_m",), lambda v: v["D_m"]),
    "V0": ("control volume V0", ("V0",), lambda v: v["V0"]),
}


@dataclass(frozen=True, eq=False)
class NominalModel:
    """A machine file loaded as the controller's nominal model."""

    path: Path  #: the machine file
    sha256: str  #: its bytes' sha256, 64 hex digits
    machine: MachineModel  #: the inertia and gravity polynomials
    values: Mapping[str, float]  #: the friction and hydraulics it gives (absent: Table 2's)
    default: bool = False  #: Table 2 because no file was given

    @property
    def label(self) -> str:
        """What the run summaries and the status say: ``machine.toml sha256 0123456789ab``
        (``Table 2`` for the default)."""
        if self.default:
            return f"Table 2 ({self.path.name})"
        return f"{self.path.name} sha256 {self.sha256[:12]}"

    def record(self) -> dict[str, Any]:
        """For metrics.json and the status document."""
        return {"file": str(self.path), "sha256": self.sha256, "default": self.default,
                "label": self.label}


def _sha256(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise ModelDataError(f"{path}: cannot read the machine model: "
                             f"{exc.strerror or exc}") from None


def load_nominal_model(path: Path | str | None = None) -> NominalModel:
    """The machine file ``path`` as the controller's nominal model (None: Table 2, the
    default). Every table and key is checked; a bad one raises :class:`ModelDataError`
    (``user_error``) with one line naming the file and the key."""
    if path is None:
        return table2_model()
    path = Path(path)
    if not path.is_file():
        raise ModelDataError(f"{path}: no such machine file (--model: a machine file of "
                             f"{MACHINE_FILE.name}'s format, e.g. from hil identify LOG --out "
                             "machine.toml)")
    sha = _sha256(path)
    return NominalModel(path, sha, load_machine(path), load_hydraulics(path))


@lru_cache(maxsize=1)
def table2_model() -> NominalModel:
    """The default nominal model: Table 2 (``controller/params/machine_table2.toml``)."""
    return NominalModel(MACHINE_FILE, _sha256(MACHINE_FILE), default_machine(),
                        load_hydraulics(MACHINE_FILE), default=True)


def apply_model(params: ControllerParams, model: NominalModel | None) -> ControllerParams:
    """``params`` with the nominal values :data:`FIELD_SOURCES` lists taken from ``model``
    (the module's rule); ``params`` itself when nothing changes (no model, Table 2, or a
    file that gives Table 2's values). :class:`ControllerParamsError` when the result breaks
    a rule of the set (names the machine file)."""
    if model is None or model.default:
        return params
    table2 = table2_model().values
    given = {**table2, **model.values}
    changes: dict[str, Any] = {}  # field -> float (dataclasses.replace's keywords)
    for name, (_, _, quantity) in FIELD_SOURCES.items():
        ref, new = quantity(table2), quantity(given)
        if new == ref:
            continue
        old = getattr(params, name)
        changes[name] = new if old == ref else old * new / ref
    if not changes:
        return params
    out = dataclasses.replace(params, **changes)
    where = Path(f"{params.source} with the model {model.path}")
    if out.conditioned != params.conditioned:
        raise ControllerParamsError(
            f"{model.path}: the model's values switch the measurement conditioning of the "
            f"set {params.name!r} {'on' if out.conditioned else 'off'} (a leakage of 0?): "
            "give the set's own values or a set that uses them")
    check_consistency(out, where)
    return out
