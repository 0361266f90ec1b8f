"""A scenario as TOML text again (the real-time rig's plant process reads its scenario from
a file): top-level scalars and lists, tables of them, arrays of tables (``[[faults]]``)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def toml_value(v: Any) -> str:
    """One TOML value: a boolean, number (``nan``/``inf`` too), list or basic string."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return json.dumps(str(v))  # a TOML basic string: JSON's escapes are TOML's


def toml_text(doc: Mapping[str, Any]) -> str:
    """``doc`` (the mapping :func:`purekit.tomlfile.read_toml` returned) as TOML text."""
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    arrays: list[tuple[str, list[Mapping[str, Any]]]] = []
    for k, v in doc.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{k} = {toml_value(v)}")
    for k, body in tables:
        lines += ["", f"[{k}]", *(f"{kk} = {toml_value(vv)}" for kk, vv in body.items())]
    for k, rows in arrays:
        for row in rows:
            lines += ["", f"[[{k}]]", *(f"{kk} = {toml_value(vv)}" for kk, vv in row.items())]
    return "\n".join(lines) + "\n"
