"""Reading a TOML data file: one place that turns an unreadable or invalid file into one
message naming it (never a traceback for a user)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_toml(path: Path, error: type[Exception], what: str = "") -> dict[str, Any]:
    """The parsed file at ``path``; an unreadable file, one that is not text or not valid
    TOML raises ``error`` with one line naming the file and what is wrong (``what``, e.g.
    ``"controller parameters"``, says what the file should have held)."""
    what = f" {what}" if what else ""
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise error(f"{path}: cannot read{what}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (expected TOML{what})") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:  # the parser recurses once per nested array or inline table
        raise error(f"{path}: cannot read{what}: arrays or inline tables nested too "
                    "deeply; flatten them") from None
