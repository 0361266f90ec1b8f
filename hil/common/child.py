"""Command lines that start a Python child (``hil ...`` or any module) in a fresh interpreter
that never imports from the current directory.

``python -m hil.cli`` puts the current directory first on ``sys.path``, so a user's ``dbc/``
or ``hil/`` folder there shadows this package in the child (an ImportError, or somebody
else's code running as the plant). ``-P`` (safe path) exists only from Python 3.11, and
``-I`` also ignores PYTHONPATH and every PYTHON* variable the caller set. So the child runs a
tiny ``-c`` program that drops the current-directory entry ``python -c`` puts first on
``sys.path`` before it imports anything, then runs the module as ``-m`` would. The child
keeps the caller's working directory, so relative paths in its arguments keep their meaning.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

# ``sys`` is built in, so nothing is looked up on the path before the entry is gone; the ''
# entry is only there when the interpreter put it (PYTHONSAFEPATH or -P leave it out).
_BOOT = ("import sys\n"
         "if sys.path and sys.path[0] == '':\n"
         "    del sys.path[0]\n"
         "import runpy\n"
         "runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)\n")

# The same guard in front of a caller's own ``-c`` program.
_STRIP = "import sys\nif sys.path and sys.path[0] == '':\n    del sys.path[0]\n"


def module_command(module: str, *args: str) -> list[str]:
    """The argv of ``python -m MODULE ARGS`` run by this interpreter, minus the current
    directory on ``sys.path`` (module docstring)."""
    return [sys.executable, "-c", _BOOT, module, *args]


def hil_command(*args: str) -> list[str]:
    """The argv of ``hil ARGS`` in a child interpreter that ignores the current directory."""
    return module_command("hil.cli", *args)


def code_command(code: str, *args: str) -> list[str]:
    """The argv of ``python -c CODE ARGS``, minus the current directory on ``sys.path``
    before CODE runs (``sys.argv[1:]`` is ARGS, as for ``-c``)."""
    return [sys.executable, "-c", _STRIP + code, *args]


@contextlib.contextmanager
def spawn_children_ignore_cwd() -> Iterator[None]:
    """While active, ``multiprocessing`` "spawn" children started by this process do not put
    the current directory on ``sys.path``.

    Such a child starts as ``python -c 'from multiprocessing.spawn import ...'``, so until it
    takes over its parent's ``sys.path`` a ``multiprocessing/`` (or any standard module's
    name) in the current directory runs instead of the standard library. The command line
    is multiprocessing's own; its environment is inherited, so ``PYTHONSAFEPATH=1`` (Python
    3.11 and later; ignored by 3.10) keeps the directory off the path. The variable is put
    back as it was on exit.
    """
    before = os.environ.get("PYTHONSAFEPATH")
    os.environ["PYTHONSAFEPATH"] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("PYTHONSAFEPATH", None)
        else:
            os.environ["PYTHONSAFEPATH"] = before
