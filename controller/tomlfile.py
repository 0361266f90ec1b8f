"""Reading the controller's TOML data files (parameter sets, the nominal machine): one place
that turns an unreadable or invalid file into one message naming it."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_toml(path: Path, error: type[Exception], what: str = "") -> dict[str, Any]:
    """The parsed file; failures raise ``error`` with the file name and what is wrong."""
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
