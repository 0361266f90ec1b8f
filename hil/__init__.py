"""swing-hil's glue: everything that touches a bus, a clock, a network, a file or a terminal.

Subpackages, each importing only those after its ``<`` (and ``hil.common``; ``from hil import
version`` is allowed everywhere). ``tests/test_layers.py`` enforces this table (its data is the
same table, also in docs/spec/architecture.md, "Packages") and that no module imports back one
that imports it; no module other than this one and ``cli`` lives directly in ``hil/``.

- ``hil.common``: child processes, the JSON sanitiser, logging, the progress bar, output paths
  and the atomic write, host:port, the safety limits < nothing in hil;
- ``hil.rt``: real-time primitives: clocks, real-time set-up, phase lock, histograms;
- ``hil.can``: DBC database, E2E sender/receiver state, frames, bus opening and the lockstep
  wait, bus load, CAN logs;
- ``hil.faults``: the fault plan, the bus wrapper that injects frame faults < can;
- ``hil.runs``: what a run leaves: row columns, the tick/truth join, results, streamed rows,
  plots < can, faults;
- ``hil.service``: the 200 Hz controller service, its state machine, inputs, settings, delay
  monitor, tick log < rt, can, runs;
- ``hil.telemetry``: Zenoh publisher, record schema, configuration, tools < service, can, runs;
- ``hil.emulator``: the plant emulator as a CAN node < rt, can, faults, runs;
- ``hil.sim``: the closed-loop core, batch runs, campaigns, sweeps, tuning, the plant step
  < runs;
- ``hil.deploy``: the gateway configuration, sd_notify < service, telemetry, can, runs;
- ``hil.app``: the composition root < service, telemetry, deploy, emulator, can, faults,
  runs, rt;
- ``hil.harness``: demo, co-simulation, replay, fault matrix, soak < app, service, emulator,
  telemetry, sim, runs, faults, can, rt;
- ``hil.bench``: ``hil bench`` < harness, app, service, telemetry, runs, can, rt;
- ``hil.dashboard``: the live web dashboard < telemetry, can;
- ``hil.commands``: one module per subcommand (argparse lives only there) < any of them;
  ``hil.cli``, the entry point < commands.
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
