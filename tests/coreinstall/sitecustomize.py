"""A core install, emulated: on ``PYTHONPATH``, this makes the packages named in
``$SWING_HIL_BLOCK`` (comma-separated top-level names) unimportable in the process and in
every Python child that inherits the environment, as if they were not installed.

A finder first on :data:`sys.meta_path` raises :class:`ModuleNotFoundError` (with ``name``
set, as for a missing package) for the names and their submodules, so ``import matplotlib``
and ``importlib.util.find_spec("matplotlib")`` behave as on an install without it. Used by
tests/test_core_install.py.
"""

from __future__ import annotations

import os
import sys

BLOCKED = frozenset(n.strip() for n in os.environ.get("SWING_HIL_BLOCK", "").split(",")
                    if n.strip())


class _NotInstalled:
    """Refuses the blocked top-level packages."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {fullname!r}", name=fullname)
        return None


if BLOCKED:
    sys.meta_path.insert(0, _NotInstalled())
