"""A minimal TOML writer for tests that mutate shipped files (tables, scalars, lists; NaN and
inf written as TOML's ``nan`` / ``inf``). Not a general TOML library."""

from __future__ import annotations

from typing import Any

from hil.testing.tomlwrite import toml_value as _value


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps(data: dict[str, Any]) -> str:
    """TOML text of ``data`` (top-level scalars first, then one level of tables and arrays
    of tables, ``[[name]]``)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not _is_table_array(v)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {_value(vv)}" for kk, vv in v.items())
        elif _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines.extend(f"{kk} = {_value(vv)}" for kk, vv in item.items())
    return "\n".join(lines) + "\n"


def numeric_keys(data: dict[str, Any], prefix: str = "") -> list[tuple[str, ...]]:
    """Paths (section, key[, index]) of every number in ``data`` (list elements included,
    nested lists by their first element)."""
    out: list[tuple[str, ...]] = []
    for k, v in data.items():
        path = (*([prefix] if prefix else []), k)
        if isinstance(v, dict):
            out.extend(numeric_keys(v, k))
        elif isinstance(v, bool):
            continue
        elif isinstance(v, (int, float)):
            out.append(path)
        elif isinstance(v, list) and v:
            for i, x in enumerate(v):
                if isinstance(x, (int, float)) and not isinstance(x, bool):
                    out.append((*path, str(i)))
                elif isinstance(x, list) and x and isinstance(x[0], (int, float)):
                    out.append((*path, str(i), "0"))
    return out


def with_value(data: dict[str, Any], path: tuple[str, ...], value: float) -> dict[str, Any]:
    """A deep copy of ``data`` with the number at ``path`` replaced."""
    import copy

    out = copy.deepcopy(data)
    node: Any = out
    for p in path[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last = path[-1]
    old = node[int(last)] if isinstance(node, list) else node[last]
    if isinstance(old, int) and float(value).is_integer():
        value = int(value)  # an integer key gets an integer (-1), the others a float
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out
