"""swing-hil's I/O layer: buses, clocks, the controller service, telemetry, files, the CLI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("swing-hil")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"
