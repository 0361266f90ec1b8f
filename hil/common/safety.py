"""The fault policy's fixed safety limits (``hil/configs/safety.toml``): the longest allowed
fault reaction time and the allowed cycle times of the controller's input frames.

They are read once from the data file and are not settings: nothing the user configures can
raise them (docs/spec/architecture.md, "Fault policy").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from purekit.schema import Key
from purekit.tomlfile import read_toml

SAFETY_FILE = Path(__file__).resolve().parents[1] / "configs" / "safety.toml"
#: every limit: a positive finite number of milliseconds
_LIMIT = Key("limit_ms", float, 0.0, lo_open=True)


@dataclass(frozen=True)
class SafetyLimits:
    """The limits of ``safety.toml`` (units in the names)."""

    fault_reaction_max_ms: float  #: last fresh input frame -> neutral VALVE_CMD, at most [ms]
    input_cycle_min_ms: float  #: an input frame's GenMsgCycleTime, at least [ms]
    input_cycle_max_ms: float  #: an input frame's GenMsgCycleTime, at most [ms]

    @property
    def fault_reaction_max_s(self) -> float:
        """:attr:`fault_reaction_max_ms` in seconds."""
        return self.fault_reaction_max_ms * 1e-3


def read_safety_limits(path: Path = SAFETY_FILE) -> SafetyLimits:
    """The limits of ``path``; a ValueError naming the file and key when one is missing,
    not a positive finite number, or the cycle range is empty."""
    data = read_toml(path, ValueError, "the safety limits")

    def get(section: str, key: str) -> float:
        table = data.get(section)
        return float(_LIMIT.pick(table if isinstance(table, dict) else {}, key,
                                 f"{path}: {section}.{key}", ValueError))

    limits = SafetyLimits(get("fault_reaction", "max_ms"), get("input_cycle", "min_ms"),
                          get("input_cycle", "max_ms"))
    if limits.input_cycle_min_ms > limits.input_cycle_max_ms:
        raise ValueError(f"{path}: input_cycle.min_ms > input_cycle.max_ms")
    return limits


@lru_cache(maxsize=1)
def safety_limits() -> SafetyLimits:
    """The shipped limits (read once per process)."""
    return read_safety_limits()
