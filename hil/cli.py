"""The ``hil`` command line: a thin shell that parses arguments and calls one function.

Each module of :mod:`hil.commands` listed in :data:`COMMANDS` defines ``register(subparsers)``
for its subcommand(s); the handler takes the parsed arguments and returns an exit code.
Only the module of the command being run is imported (``hil controller`` on a gateway never
loads plotting or web code; tests/test_layers.py checks it); ``hil --help`` imports them all.
Errors caused by the user's input (a bad file, field or value) are raised as exceptions with a
class attribute ``user_error = True``; they are printed as one clear line, never a traceback.

``pip install swing-hil`` is what a gateway runs (the controller service, the emulator,
telemetry, CAN logs); plots, the dashboard and campaigns need the ``lab`` extra
(pyproject.toml, :mod:`hil.commands.lab`). A command that needs one on a core install says
so in one line (exit 2); no command module imports one at its top, so ``hil --help`` works
on a core install (tests/test_core_install.py).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
from collections.abc import Sequence

from hil import version
from hil.commands import lab
from hil.common.pythoncan import install as _defer_asammdf

# before any command imports python-can or cantools: asammdf (with pandas and pyarrow) loads
# only for an MF4 log (hil/common/pythoncan.py)
_defer_asammdf()

#: subcommand -> module in hil.commands that registers it
COMMANDS: dict[str, str] = {
    "bench": "bench", "campaign": "campaign", "compare": "simulate", "controller": "controller",
    "dashboard": "dashboard",
    "dbc": "dbc", "demo": "demo", "emulator": "emulator", "faults": "faults", "plant": "plant",
    "soak": "soak",
    "simulate": "simulate", "sweep": "sweep", "telemetry": "telemetry", "tune": "tune",
    "config": "config", "log": "log", "replay": "replay", "xcp": "xcp",
    "diag": "diag", "identify": "identify",
}


def _command_words(argv: Sequence[str], args: argparse.Namespace | None) -> str:
    """``hil dashboard``, ``hil telemetry plot``: the command as typed, for messages."""
    if args is None:
        words = [next((a for a in argv if not a.startswith("-")), "")]
    else:
        words = [str(args.command)] + [str(v) for k, v in sorted(vars(args).items())
                                       if k.endswith("_command") and isinstance(v, str)]
    return " ".join(["hil", *filter(None, words)])


#: errors of a disk, not of the command: no space, over quota, read-only, an I/O error
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO})


class _VersionAction(argparse.Action):
    """``--version``: the version is read only when asked (:func:`hil.version`)."""

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(f"swing-hil {version()}")
        parser.exit()


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand, or (``only``) just the module of that one."""
    parser = argparse.ArgumentParser(
        prog="hil",
        description="swing-hil: adaptive robust swing control of a hydraulic excavator over CAN",
    )
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="show the installed version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = [COMMANDS[only]] if only in COMMANDS else sorted(set(COMMANDS.values()))
    for name in modules:
        importlib.import_module(f"hil.commands.{name}").register(sub)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
        if arg in ("-h", "--help", "--version"):
            return None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(_command_of(argv))
    except ModuleNotFoundError as exc:
        if not lab.missing(exc):
            raise
        print(lab.hint(_command_words(argv, None)), file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if lab.missing(exc):
            print(lab.hint(_command_words(argv, args)), file=sys.stderr)
            return 2
        if getattr(exc, "user_error", False):
            print(f"hil {args.command}: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, OSError) and exc.errno in DISK_ERRNOS:
            # a full (or failing) disk anywhere a command writes: one line, not a traceback
            from hil.common.outputs import OutputWriteError, write_failure

            print(f"hil {args.command}: error: {OutputWriteError(write_failure(None, exc))}",
                  file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
