"""swing-hil's glue: everything that touches a bus, a clock, a network, a file or a terminal.

Subpackages (one-way dependencies; tests/test_layers.py checks them):

- ``hil.can``: DBC database, E2E sender/receiver state, frames, bus opening, bus load;
- ``hil.rt``: the 200 Hz controller service and its state machine, clocks, the emulator's
  bus loop, the demo;
- ``hil.telemetry``: Zenoh publisher, record schema, configuration, tools;
- ``hil.sim``: the closed-loop core, batch runs, sweeps, the plant step;
- ``hil.runs``: results on disk, tick logs, plots;
- ``hil.commands`` + ``hil.cli``: the command line (argparse lives only there).
"""

from functools import lru_cache


@lru_cache(maxsize=1)
def version() -> str:
    """swing-hil's installed version (read once, when first asked: reading the package
    metadata costs ~50 ms, which every command would otherwise pay at start-up)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("swing-hil")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0.0.0+unknown"


def __getattr__(name: str) -> str:
    if name == "__version__":  # the usual attribute, computed on first access
        return version()
    raise AttributeError(f"module 'hil' has no attribute {name!r}")
