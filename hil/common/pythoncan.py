"""python-can without asammdf (and with it pandas and pyarrow) until an MF4 log asks for it.

``import can`` imports ``can.io.mf4``, which tries ``import asammdf`` at once; when asammdf is
installed (the ``mf4`` and ``test`` extras) that loads pandas and, where it is installed,
pyarrow: measured about +1 s of start-up and +100 MB of memory in every process that imports
python-can or cantools, the controller and the emulator included, which never write MF4.

:func:`install` puts a finder on :data:`sys.meta_path` that refuses ``asammdf`` only to
python-can's own attempt while ``can.io.mf4`` is first being imported (the module has no
``MF4Writer`` yet), so python-can takes asammdf for missing there and goes on; every other
``import asammdf`` works as usual. :func:`enable_mf4` (called by :mod:`hil.can.logtap` for a
``.mf4`` path) imports asammdf and re-runs ``can.io.mf4``'s import so python-can's MF4 writer
and reader find it: they look it up in their module's globals when they are made.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

#: the package python-can's MF4 module tries to import, and that module
ASAMMDF = "asammdf"
MF4_MODULE = "can.io.mf4"


class _DeferAsammdf:
    """The meta path finder of the module docstring."""

    def __init__(self) -> None:
        self.enabled = False  #: True once MF4 was asked for: asammdf is never refused again

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if fullname != ASAMMDF or self.enabled:
            return None
        mf4 = sys.modules.get(MF4_MODULE)
        if mf4 is not None and not hasattr(mf4, "MF4Writer"):  # python-can's import-time try
            raise ModuleNotFoundError(f"{ASAMMDF} is loaded when an MF4 log is opened "
                                      "(hil.common.pythoncan)", name=ASAMMDF)
        return None


_FINDER = _DeferAsammdf()


def install() -> None:
    """Defer python-can's asammdf import in this process (idempotent). Has no effect when
    python-can is already imported."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)


def enable_mf4() -> bool:
    """Make python-can's MF4 writer and reader usable; False when asammdf is not installed."""
    _FINDER.enabled = True
    if importlib.util.find_spec(ASAMMDF) is None:
        return False
    importlib.import_module(ASAMMDF)
    mf4 = sys.modules.get(MF4_MODULE)
    if mf4 is not None and getattr(mf4, ASAMMDF, None) is None:
        importlib.reload(mf4)  # its try-import again, now with asammdf there
    return True
