"""The compiled plant: :mod:`plant_emulator.physics` and the link-motion grid of
:mod:`plant_emulator.machine` compiled by numba, once per process.

:func:`compiled_kernels` is called when a :class:`~plant_emulator.plant.Plant` is constructed
(never while it steps); ``SWING_HIL_JIT=0`` (:func:`purekit.jit.enabled`) or numba missing
gives None and the plant steps in plain Python, with the same numbers to the last bit
(``tests/plant_emulator/test_compiled_plant.py``). Importing this module does not import
numba (numba loads ``socket``, which the pure layer must not; ``tests/test_layers.py``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plant_emulator.machine import factor_rows_kernel, grid_kernel
from plant_emulator.physics import advance_kernel, derivative_values, orifice_values, rk4_step
from plant_emulator.valve import signed_root
from purekit.jit import enabled, entry_point, install_locator

PACKAGE_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Kernels:
    """The compiled kernels, called like the Python functions: the compiled functions' own
    entry points (:func:`purekit.jit.entry_point`); ``dispatchers`` holds the numba dispatchers
    (``.py_func`` is the plain-Python function, ``.stats`` the cache hits)."""

    advance: Any  #: :func:`plant_emulator.physics.advance_kernel`
    rows: Any  #: :func:`plant_emulator.machine.factor_rows_kernel`
    grid: Any  #: :func:`plant_emulator.machine.grid_kernel`
    dispatchers: dict[str, Any]


_loaded: dict[str, Kernels | None] = {}


def compiled_kernels() -> Kernels | None:
    """The compiled plant kernels, or None when switched off or numba is missing.

    Called when a :class:`~plant_emulator.plant.Plant` is constructed (never while it steps):
    the first call imports numba, marks :func:`derivative_values` and :func:`rk4_step` (the
    functions the Python path runs) as compilable and compiles :func:`advance_kernel` and
    :func:`~plant_emulator.machine.grid_kernel` for their one signature (eager, then
    ``disable_compile()``: nothing compiles while a loop runs). numba's on-disk cache
    (``cache=True``) keeps the machine code in ``plant_emulator/__pycache__`` (or numba's
    per-user cache folder when the package folder is read-only), keyed on the content of every
    ``plant_emulator/*.py`` file, so an edit of any of them recompiles. Importing this module
    does not import numba (numba loads ``socket``, which the pure layer must not;
    ``tests/test_layers.py``).
    """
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
        warnings.warn("numba is not installed: the plant steps in plain Python",
                      RuntimeWarning, stacklevel=3)
        return None
    install_locator(caching, PACKAGE_DIR)  # keyed on every plant_emulator/*.py
    for f in (signed_root, orifice_values, derivative_values, rk4_step):
        register_jitable(f)
    f8, i8, b1 = nt.float64, nt.int64, nt.boolean
    a1, a2 = nt.Array(f8, 1, "C"), nt.Array(f8, 2, "C")
    ro1, ro2 = nt.Array(f8, 1, "C", readonly=True), nt.Array(f8, 2, "C", readonly=True)
    advance = numba.njit((ro1, b1, a2, i8, i8, i8, f8, f8, f8, f8, a1),
                         cache=True)(advance_kernel)
    rows = numba.njit((a2, a2, a2, a2), cache=True)(factor_rows_kernel)
    grid = numba.njit((ro2, ro2, ro2, ro2, ro2, ro2, f8, f8, b1, a2),
                      cache=True)(grid_kernel)
    for d in (advance, rows, grid):
        d.disable_compile()
    return Kernels(advance=entry_point(advance), rows=entry_point(rows), grid=entry_point(grid),
                   dispatchers={"advance": advance, "rows": rows, "grid": grid})
