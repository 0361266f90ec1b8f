"""The range-checked value schema of every settings and parameter file: one :class:`Key` per
key (the field it sets, its type, its allowed range, its default), checked with one error
format that names the file and the key (``"<file>: <section>.<key> must be a finite number
> 0 and <= 1, got nan"``).

A number must be finite and inside the range (NaN, inf and 1e308 are refused: a NaN limit
would switch a safety check off, since ``x > nan`` is never true); a bool is never taken for a
number; an int key takes only integers. Units are in the key names (``hold_time_s``).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final


class _Required:
    """The default of a key that must be given."""

    def __repr__(self) -> str:
        return "REQUIRED"


#: :attr:`Key.default` of a key without a default
REQUIRED: Final = _Required()
#: the largest finite float
_FLOAT_MAX = sys.float_info.max


@dataclass(frozen=True)
class Key:
    """One key: the field it sets, its type (float, int, bool or str), its range ``lo`` ..
    ``hi`` (in the field's unit; ``lo_open``/``hi_open`` exclude the end) and its default."""

    field: str
    kind: type = float
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    default: Any = REQUIRED

    @property
    def required(self) -> bool:
        """True when the key has no default."""
        return self.default is REQUIRED

    def bounds_text(self) -> str:
        """The range in words (``"> 0 and <= 1"``; an infinite end is left out)."""
        parts = []
        if self.lo > -math.inf:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi < math.inf:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        return " and ".join(parts)

    def in_range(self, x: float) -> bool:
        """``x`` is finite and inside the range (an int of any size is compared exactly)."""
        if isinstance(x, float) and not math.isfinite(x):
            return False
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def describe(self) -> str:
        """What the key accepts, in words (``"a finite number > 0 and <= 1"``)."""
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "a string"
        kind = "an integer" if self.kind is int else "a finite number"
        bounds = self.bounds_text()
        return f"{kind} {bounds}" if bounds else kind

    def accepts(self, value: object) -> bool:
        """``value`` (as read from TOML) is of the key's type and inside its range."""
        if self.kind is bool:
            return isinstance(value, bool)
        if self.kind is str:
            return isinstance(value, str)
        if not is_number(value):
            return False
        if isinstance(value, int):
            if self.kind is float and abs(value) > _FLOAT_MAX:
                return False  # beyond any float: float(value) would raise
            return self.in_range(value)
        if self.kind is int:
            return False
        return self.in_range(float(value))  # type: ignore[arg-type]

    def check(self, value: object, where: str, error: type[Exception]) -> Any:
        """``value`` converted to the key's type; ``error`` with :func:`message` otherwise.
        ``where`` names the file and the key (``"service.toml: sync.gain"``)."""
        if not self.accepts(value):
            raise error(message(where, self.describe(), value))
        return self.kind(value)


    def pick(self, table: Mapping[str, object], name: str, where: str,
             error: type[Exception]) -> Any:
        """Key ``name`` of ``table`` checked (:meth:`check`, ``where`` naming the file and
        the key), or the default when it is left out; a left-out required key raises
        ``error`` with ``"<where>: missing key"``."""
        if name not in table:
            if self.required:
                raise error(f"{where}: missing key")
            return self.default
        return self.check(table[name], where, error)


def is_number(value: object) -> bool:
    """An int or a float, not a bool (TOML's ``true`` is no number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def message(where: str, allowed: str, value: object) -> str:
    """The one error format: ``"<where> must be <allowed>, got <value>"``."""
    return f"{where} must be {allowed}, got {value!r}"
