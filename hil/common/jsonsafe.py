"""The one JSON sanitiser: anything swing-hil writes as JSON (metrics, sweeps, telemetry,
status) goes through :func:`json_safe` first, so ``json.dumps(..., allow_nan=False)`` never
fails and a missing value is ``null``, never ``NaN``."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from typing import Any


def json_safe(value: Any) -> Any:
    """A copy of ``value`` that ``json.dumps(..., allow_nan=False)`` accepts.

    Non-finite floats become None, enums their name, tuples/sets lists, numpy scalars and
    arrays Python numbers/lists (via ``tolist``), other objects their ``str``.
    """
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [json_safe(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return json_safe(tolist())
    return str(value)
