"""The verdict of a run against stated bounds: ``metrics.json``'s ``bounds`` and ``verdict``.

The bounds are data (``hil/configs/bounds.toml``: a ``[default]`` table and optional
``[scenario.NAME]`` tables that change some keys for one scenario; units in the key names),
loaded into :class:`Bounds`. :func:`judge` checks a run's metrics against them and returns
the verdict: ``"pass"`` when every check holds, else ``"fail"`` with the failing checks,
each naming its value and its bound. A check whose metric the run does not have (SAFE
episodes of a batch run) is left out, and says so in ``not_judged``.

docs/outputs.md ("The verdict") describes the keys; the bounds file's header says where each
value comes from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

#: the shipped bounds
DEFAULT_BOUNDS_FILE = Path(__file__).resolve().parents[1] / "configs" / "bounds.toml"


class BoundsError(ValueError):
    """The bounds file is invalid (one line naming the file, the table and the key)."""

    user_error = True


@dataclass(frozen=True)
class Bounds:
    """What a run must stay within (units in the names)."""

    rms_e_w_max_rad_s: float  #: RMS of e_w = w - w_d [rad/s]
    max_abs_e_w_max_rad_s: float  #: largest |e_w| [rad/s]
    spool_saturated_fraction_max: float  #: periods with the spool command at its limit [-]
    relief_open_max_s: float  #: time the line relief stood open [s]
    safe_episodes_max: int  #: ACTIVE -> SAFE transitions in a run on the bus [-]
    scenario: str = ""  #: the scenario they were chosen for ("" : the default table)
    source: str = ""  #: the file they came from


#: the keys of a bounds table (every key of [default]; any of them in a [scenario.NAME])
KEYS: dict[str, Key] = {
    "rms_e_w_max_rad_s": Key("rms_e_w_max_rad_s", float, 0.0, 10.0, lo_open=True),
    "max_abs_e_w_max_rad_s": Key("max_abs_e_w_max_rad_s", float, 0.0, 10.0, lo_open=True),
    "spool_saturated_fraction_max": Key("spool_saturated_fraction_max", float, 0.0, 1.0),
    "relief_open_max_s": Key("relief_open_max_s", float, 0.0, 1e7),
    "safe_episodes_max": Key("safe_episodes_max", int, 0, 2**31 - 1),
}


def _table(path: Path, where: str, body: object) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise BoundsError(f"{path}: [{where}] must be a table of bounds")
    out: dict[str, Any] = {}
    for key, value in body.items():
        rule = KEYS.get(key)
        if rule is None:
            raise BoundsError(f"{path}: unknown key {where}.{key}{did_you_mean(key, KEYS)}; "
                              f"allowed: {', '.join(KEYS)}")
        out[rule.field] = rule.check(value, f"{path}: {where}.{key}", BoundsError)
    return out


def load_bounds(scenario: str, path: Path | str | None = None) -> Bounds:
    """The bounds for the scenario named ``scenario`` from ``path`` (default: the shipped
    file): ``[default]`` with the scenario's own table on top."""
    path = Path(path) if path is not None else DEFAULT_BOUNDS_FILE
    data = read_toml(path, BoundsError, "bounds")
    unknown = [s for s in data if s not in ("default", "scenario")]
    if unknown:
        raise BoundsError(f"{path}: unknown table [{unknown[0]}]; allowed: [default], "
                          "[scenario.NAME]")
    values = _table(path, "default", data.get("default", {}))
    missing = [k for k in KEYS if k not in values]
    if missing:
        raise BoundsError(f"{path}: [default] must give every bound; missing {missing[0]}")
    per = data.get("scenario", {})
    if not isinstance(per, dict):
        raise BoundsError(f"{path}: scenario must be tables [scenario.NAME]")
    own = scenario in per
    if own:
        values.update(_table(path, f"scenario.{scenario}", per[scenario]))
    return Bounds(**values, scenario=scenario if own else "", source=str(path))


@dataclass(frozen=True)
class Check:
    """One check of a verdict."""

    name: str  #: the metric (a metrics.json key)
    value: float
    bound: float
    unit: str
    ok: bool

    def text(self) -> str:
        """``"rms_e_w 4.82e-03 > 5e-04 rad/s"`` (the sign says which way it went)."""
        sign = "<=" if self.ok else ">"
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} {_fmt(self.value)} {sign} {_fmt(self.bound)}{unit}"


def _fmt(x: float) -> str:
    """A value of a check: small magnitudes (rad/s) in e-notation as the tables have them."""
    return f"{x:.2e}" if x != 0 and abs(x) < 1e-2 else f"{x:.3g}"


#: metric -> (bound field, unit)
CHECKS: tuple[tuple[str, str, str], ...] = (
    ("rms_e_w", "rms_e_w_max_rad_s", "rad/s"),
    ("max_abs_e_w", "max_abs_e_w_max_rad_s", "rad/s"),
    ("spool_saturated_fraction", "spool_saturated_fraction_max", ""),
    ("relief_open_s", "relief_open_max_s", "s"),
    ("safe_episodes", "safe_episodes_max", ""),
)


def _number(x: object) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x)


def judge(metrics: Mapping[str, object], bounds: Bounds) -> dict[str, Any]:
    """The verdict of a run's ``metrics`` (a metrics.json document) against ``bounds``:
    ``{"result": "pass"|"fail", "failed": [text, ...], "failed_checks": [metric, ...],
    "checks": [...], "not_judged": [...]}``. A run that did not run to its end (``complete``
    false) fails its ``complete`` check: its figures are over part of the scenario. A
    non-finite value (a loop that blew up) fails its check. SAFE episodes are not judged in
    a run with injected faults."""
    checks: list[Check] = []
    not_judged: list[str] = []
    for metric, field, unit in CHECKS:
        if metric == "safe_episodes" and metrics.get("faults"):
            not_judged.append(f"{metric}: the run had injected faults (hil faults judges "
                              "those)")
            continue
        value = _number(metrics.get(metric))
        if value is None:
            not_judged.append(f"{metric}: not measured by this kind of run")
            continue
        bound = float(getattr(bounds, field))
        checks.append(Check(metric, value, bound, unit, math.isfinite(value) and value <= bound))
    failed = [c.text() for c in checks if not c.ok]
    names = [c.name for c in checks if not c.ok]
    if metrics.get("complete") is False:
        failed.insert(0, "complete false: the run stopped before the scenario's end")
        names.insert(0, "complete")
    return {
        "result": "fail" if failed else "pass",
        "failed": failed,
        "failed_checks": names,
        "checks": [asdict(c) for c in checks],
        "not_judged": not_judged,
    }


def bounds_document(bounds: Bounds) -> dict[str, object]:
    """``metrics.json``'s ``bounds``: every bound, the scenario table used and the file."""
    return {f.name: getattr(bounds, f.name) for f in fields(bounds)}


def verdict_line(verdict: Mapping[str, Any], bounds: Bounds) -> str:
    """One line for a summary: ``verdict: PASS (RMS e_w ..., bounds from FILE)`` or
    ``verdict: FAIL: <failing checks>``."""
    where = f"bounds: {bounds.source}" + (f" [scenario.{bounds.scenario}]" if bounds.scenario
                                          else " [default]")
    if verdict["result"] == "pass":
        held = ", ".join(Check(**c).text() for c in verdict["checks"])
        return f"verdict: PASS ({held}; {where})"
    return f"verdict: FAIL: {'; '.join(verdict['failed'])} ({where})"
