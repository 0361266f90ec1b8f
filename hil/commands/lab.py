"""The ``lab`` extra: which packages it adds to a core install, and the one-line hint when a
command needs one that is not installed.

``pip install swing-hil`` is what a gateway runs (controller, emulator, telemetry, CAN logs,
replay); plots (matplotlib), the dashboard (starlette, uvicorn, websockets) and campaigns
(pyarrow, dask) come with ``pip install 'swing-hil[lab]'`` (pyproject.toml; ``test`` includes
it). A command that needs them calls :func:`require` before it does any work; a missing lab
package imported anywhere later is caught the same way by :func:`hil.cli.main`. Standard
library only: ``hil.cli`` imports this on every start.
"""

from __future__ import annotations

import importlib.util

#: import names of the lab extra's packages (pyproject.toml's ``lab``; a test keeps them equal)
LAB_PACKAGES = frozenset({"matplotlib", "starlette", "uvicorn", "websockets", "pyarrow", "dask",
                          "distributed"})
#: what to run to get them
LAB_INSTALL = "pip install 'swing-hil[lab]'"
#: the packages each kind of lab work needs
PLOTS = ("matplotlib",)
DASHBOARD = ("starlette", "uvicorn", "websockets")
CAMPAIGN = ("pyarrow",)
CLUSTER = ("dask", "distributed")


def installed(package: str) -> bool:
    """True when the top-level ``package`` can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(package) is not None
    except (ImportError, ValueError):  # a finder that refuses it, a half-removed package
        return False


def require(*packages: str) -> None:
    """Raise :class:`ModuleNotFoundError` (``name`` set) for the first of ``packages`` that is
    not installed; :func:`hil.cli.main` turns it into :func:`hint`'s line."""
    for package in packages:
        if not installed(package):
            raise ModuleNotFoundError(f"No module named {package!r}", name=package)


def missing(exc: BaseException) -> bool:
    """True when ``exc`` is the import of a lab package that is not installed."""
    name = getattr(exc, "name", None) or ""
    return isinstance(exc, ModuleNotFoundError) and name.partition(".")[0] in LAB_PACKAGES


def hint(command: str) -> str:
    """The one line for ``command`` (``"hil dashboard"``) on a core install."""
    return f"{command} needs the lab extra: {LAB_INSTALL}"
