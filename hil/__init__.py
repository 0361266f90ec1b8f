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

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("swing-hil")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"
