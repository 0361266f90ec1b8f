"""Reading the plant emulator's TOML data files (parameters, scenarios, the machine)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(path: Path, error: type[Exception]) -> dict[str, Any]:
    """The parsed file; an unreadable or invalid file raises ``error`` with one message that
    names the file and what is wrong (never a traceback for a user)."""
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:  # the parser recurses once per nested array or inline table
        raise error(f"{path}: cannot read: arrays or inline tables nested too "
                    "deeply; flatten them") from None
