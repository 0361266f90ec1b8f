"""The numba set-up every compiled path shares (the controller's kernels, the plant's step,
the batch loop): the on/off switch, numba's on-disk cache keyed on a whole package's sources,
and a compiled function's direct entry point.

The cache (docs/tuning.md, batch speed): numba keeps machine code next to the sources
(``<package>/__pycache__``, or its per-user cache folder when the package folder is not
writable, e.g. an installed wheel) keyed on the file of the compiled function only, which
would keep stale code after an edit of a function it calls in another file.
:func:`install_locator` keys it on :func:`package_stamp` (every ``*.py`` of the package)
instead.

This module never imports numba: callers pass numba's ``numba.core.caching`` module in, from
their compile step (numba loads ``threading`` and ``socket``, which importing a pure package
must not; ``tests/test_layers.py``).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

#: environment switch: "0", "false", "no" or "off" run the plain-Python paths
ENV_VAR = "SWING_HIL_JIT"
_OFF = ("0", "false", "no", "off")


def enabled() -> bool:
    """False when ``SWING_HIL_JIT`` switches compilation off."""
    return os.environ.get(ENV_VAR, "1").strip().lower() not in _OFF


def entry_point(dispatcher: Any) -> Any:
    """The compiled function behind a dispatcher with exactly one signature: calling it skips
    numba's per-call type resolution (2-3 us of a 5 us call; the arguments are still
    converted by the compiled signature), or the dispatcher itself if numba hides it."""
    try:
        (cres,) = dispatcher.overloads.values()
        ep = cres.entry_point
    except (AttributeError, ValueError):  # pragma: no cover - another numba layout
        return dispatcher
    return ep if callable(ep) else dispatcher


def package_stamp(folder: Path) -> bytes:
    """SHA-256 over the names and contents of every ``*.py`` file in ``folder``."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.digest()


def install_locator(numba_caching: Any, folder: Path, stamp: bytes | None = None,
                    only: Path | None = None) -> None:
    """numba cache locators keyed on ``stamp`` (default :func:`package_stamp` of ``folder``;
    in-tree, then per-user) first in numba's list, for functions defined in ``folder`` (or
    only in the file ``only``): the compiled code of ``folder`` is then keyed on the sources
    it calls, not only its own file. Installing the same folder (or file) again does
    nothing."""
    impl = numba_caching.CacheImpl
    mark = only or folder
    if any(getattr(c, "_swing_hil_folder", None) == mark for c in impl._locator_classes):
        return
    key = package_stamp(folder) if stamp is None else stamp

    def make(base: type) -> type:
        class _PackageLocator(base):
            _swing_hil_folder = mark

            def get_source_stamp(self) -> bytes:
                return key

            @classmethod
            def from_function(cls, py_func: Any, py_file: str) -> Any:
                path = Path(py_file).resolve()
                if (path != only) if only is not None else (path.parent != folder):
                    return None
                return super().from_function(py_func, py_file)

        return _PackageLocator

    impl._locator_classes[:0] = [make(numba_caching.InTreeCacheLocator),
                                 make(numba_caching.UserWideCacheLocator)]
