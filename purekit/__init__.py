"""Small helpers shared by the two pure layers (``controller/`` and ``plant_emulator/``) and
by ``hil/``: reading a TOML data file (:mod:`purekit.tomlfile`), the range-checked value
schema of every settings and parameter file (:mod:`purekit.schema`), "did you mean"
suggestions for unknown names (:mod:`purekit.suggest`), the numba set-up the compiled paths
share (:mod:`purekit.jit`) and the fast positional constructor of per-step records
(:mod:`purekit.records`).

It imports only the standard library (numba only inside :mod:`purekit.jit`'s callers'
compile step, never at import), never ``controller``, ``plant_emulator`` or ``hil``
(``tests/test_layers.py``).
"""
