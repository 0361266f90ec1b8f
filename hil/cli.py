"""The ``hil`` command line: a thin shell that parses arguments and calls one function.

Every module in :mod:`hil.commands` that defines ``register(subparsers)`` contributes one
subcommand (group); its handler takes the parsed arguments and returns an exit code.
Errors caused by the user's input (a bad file, field or value) are raised as exceptions with a
class attribute ``user_error = True``; they are printed as one clear line, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import hil.commands
from hil import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="swing-hil: adaptive robust swing control of a hydraulic excavator over CAN",
    )
    parser.add_argument("--version", action="version", version=f"swing-hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(hil.commands.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"hil.commands.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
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
        if getattr(exc, "user_error", False):
            print(f"hil {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
