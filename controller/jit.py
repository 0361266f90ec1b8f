"""The compiled controller step: :mod:`controller.kernels` compiled by numba, once per process.

:func:`kernels` is called when a controller is constructed (never inside a step): the first
call imports numba, marks the pure functions the kernels call as compilable
(``numba.extending.register_jitable``: the very functions the Python classes use, so there is
one source of every equation), and compiles the kernels for their one signature (eager, with
``disable_compile()`` afterwards: a call with other argument types raises instead of
compiling inside the 200 Hz loop). Later calls return the same compiled functions.

Start-up cost (docs/tuning.md §4): the first compilation in a fresh checkout takes seconds;
numba's on-disk cache (``cache=True``) keeps the machine code next to the sources
(``controller/__pycache__``, or numba's per-user cache folder when the package folder is not
writable, e.g. an installed wheel), so later processes only load it. The cache entry is keyed
on the content of *every* ``controller/*.py`` file (:func:`purekit.jit.install_locator`;
numba's own key is only the file of the compiled function, which would keep stale code after
an edit of a function it calls).

``SWING_HIL_JIT=0`` in the environment (:func:`purekit.jit.enabled`; or numba missing) gives
``None``: the controllers then
run their plain-Python path, with the same numbers.

numba itself loads ``threading`` and ``socket``; importing this module does not import numba
(only :func:`kernels` does), so ``import controller.<anything>`` stays as lean as
``tests/test_layers.py`` asks.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from purekit.jit import enabled, entry_point, install_locator

PACKAGE_DIR = Path(__file__).resolve().parent

_loaded: dict[str, Kernels | None] = {}


@dataclass(frozen=True)
class Kernels:
    """The compiled kernels, called like the Python functions. ``arc``/``pi`` are the compiled
    functions' own entry points (:func:`entry_point`); ``dispatchers`` holds the numba
    dispatchers (``.py_func`` is the plain-Python function, ``.stats`` the cache hits)."""

    arc: Any  #: :func:`controller.kernels.arc_kernel`
    pi: Any  #: :func:`controller.kernels.pi_kernel`
    arc_n: Any  #: :func:`controller.kernels_arc_n.arc_n_kernel`
    dispatchers: dict[str, Any]


def kernels() -> Kernels | None:
    """The compiled kernels (compiled or loaded from the cache on the first call), or None
    when switched off or numba is not installed."""
    if "k" not in _loaded:
        _loaded["k"] = _compile() if enabled() else None
    return _loaded["k"]


def _compile() -> Kernels | None:
    try:
        import numba
        from numba import types as nt
        from numba.core import caching
        from numba.extending import register_jitable
    except ImportError:  # pragma: no cover - numba is a dependency; the fallback stays usable
        warnings.warn("numba is not installed: the controllers run their plain-Python path",
                      RuntimeWarning, stacklevel=3)
        return None
    from controller import (
        arc_law,
        inertia,
        kernels,
        kernels_arc_n,
        model,
        observer,
        trajectory,
        valve,
    )

    install_locator(caching, PACKAGE_DIR)  # keyed on every controller/*.py
    for f in (model.ssqrt, model.inertia_terms_arrays, trajectory._a1_max,
              trajectory.advance_trajectory, inertia.svf_update, valve.invert_flow,
              valve.currents_of_spool, arc_law.loss_hat_values, arc_law.step1_values,
              arc_law.step2_values, arc_law.tau_values,
              arc_law._project, arc_law.adapt_values, kernels._six, kernels.front_kernel,
              kernels.arc_kernel, observer.notch_update, observer.pair_average_update,
              observer.observer_update, observer.observer_update3, observer.payload_update,
              observer.pressure_update, kernels_arc_n.condition_kernel):
        register_jitable(f)
    f8, b1, i8 = nt.float64, nt.boolean, nt.int64
    t6 = nt.UniTuple(f8, 6)
    consts = nt.Array(f8, 1, "C", readonly=True)
    table = nt.Array(f8, 2, "C", readonly=True)
    state = (f8,) * 9  # svf x (3), svf x' (3), trajectory (3)
    meas = (f8,) * 8  # omega, p1, p2, Ps, q1, q2, q3, omega_input
    tail = (consts, i8, b1, table, i8)
    mutable = nt.Array(f8, 1, "C")
    out = {}
    for module, name, sig in (
        (kernels, "arc", (b1, b1, *state, t6, t6, *meas, *tail, f8, f8, f8)),
        (kernels, "pi", (b1, b1, *state, t6, f8, *meas, *tail)),
        (kernels_arc_n, "arc_n", (b1, b1, *state, t6, t6, *meas, *tail, consts, mutable)),
    ):
        func = getattr(module, f"{name}_kernel")
        d = numba.njit(sig, cache=True)(func)
        d.disable_compile()
        out[name] = d
    return Kernels(arc=entry_point(out["arc"]), pi=entry_point(out["pi"]),
                   arc_n=entry_point(out["arc_n"]), dispatchers=out)
