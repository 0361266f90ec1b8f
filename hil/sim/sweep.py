"""Parameter sweeps on the batch simulation: one controller parameter over values x scenarios.

:func:`sweep` runs :func:`hil.sim.batch.run_batch` once per (value, scenario) with the parameter
set changed by :func:`with_param` (a :func:`dataclasses.replace`, so the derived robust gains
``C_s2 .. C_s5`` of eq. (28) follow a changed ``w_p``, ``k_w``, ``k_p`` ...) and returns one
flat row per run (keys :data:`ROW_KEYS`, units rad/s, bar, s, fraction). ``hil sweep`` is the
command-line face (``hil/commands/sweep.py``); this module does no file or terminal output
apart from the optional progress bar.

Parameter names are :class:`controller.params.ControllerParams` field names (``w_p``,
``pi_Kp``, ``pi_Ki``, ``include_Cs4``, ``k_w`` ...). Values are checked with the same rules as
the parameter file (e.g. ``w_p`` must be a finite number > 0); every bad input raises
:class:`SweepError` (``user_error = True``) naming the parameter and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from controller.params import (
    FIELD_SPECS,
    SCALAR_KINDS,
    ControllerParams,
    ControllerParamsError,
    check_consistency,
    check_field,
    describe_field,
)
from hil.common.progress import progress_bar
from hil.sim.batch import run_batch
from plant_emulator.scenario import Scenario

#: field name -> value kind (the parameter file's schema; only scalar kinds can be swept)
_FIELD_KIND: dict[str, str] = {f: kind for f, (kind, _r) in FIELD_SPECS.items()}
_SCALAR_KINDS = SCALAR_KINDS

#: one sweep row, in this order (units: rad/s, bar, s, fraction, -)
ROW_KEYS: tuple[str, ...] = (
    "param", "value", "scenario", "controller", "rms_e_w", "max_abs_e_w", "max_p", "min_p",
    "relief_open_s", "spool_saturated_fraction", "spool_sign_changes", "realtime_factor",
)

Value = float | int | bool | str


class SweepError(ValueError):
    """A sweep request is invalid (message names the parameter or value and what is allowed)."""

    user_error = True


def sweepable_params() -> list[str]:
    """Names of the scalar :class:`ControllerParams` fields a sweep may change."""
    return sorted(f for f, kind in _FIELD_KIND.items() if kind in _SCALAR_KINDS)


def _kind(name: str) -> str:
    kind = _FIELD_KIND.get(name)
    if kind is None or kind not in _SCALAR_KINDS:
        raise SweepError(
            f"parameter {name!r} cannot be swept; allowed: {', '.join(sweepable_params())}"
        )
    return kind


def parse_value(name: str, text: str) -> Value:
    """Parse one command-line value for parameter ``name`` (``"4e-8"``, ``"true"``, ...)."""
    kind = _kind(name)
    s = text.strip()
    value: object
    if kind == "bool":
        low = s.lower()
        if low not in ("true", "false"):
            raise SweepError(f"parameter {name!r}: value {text!r}: expected true or false")
        value = low == "true"
    elif kind == "aw":
        value = s
    elif kind == "int":
        try:
            value = int(s)
        except ValueError:
            raise SweepError(
                f"parameter {name!r}: value {text!r}: expected {describe_field(name)}"
            ) from None
    else:
        try:
            value = float(s)
        except ValueError:
            raise SweepError(
                f"parameter {name!r}: value {text!r}: expected {describe_field(name)}"
            ) from None
    return check_value(name, value)


def check_value(name: str, value: object) -> Value:
    """``value`` converted and checked by the parameter file's rule for ``name``."""
    _kind(name)
    try:
        return check_field(name, value, f"parameter {name!r}")  # type: ignore[no-any-return]
    except ControllerParamsError as exc:
        raise SweepError(str(exc)) from None


def with_param(params: ControllerParams, name: str, value: object) -> ControllerParams:
    """A copy of ``params`` with field ``name`` set to ``value`` (checked; C_s terms follow)."""
    v = check_value(name, value)
    p = dataclasses.replace(params, **{name: v})
    try:
        check_consistency(p, Path(f"{params.name} with {name}={v!r}"))
    except ControllerParamsError as exc:
        raise SweepError(str(exc)) from None
    return p


def sweep(
    params: ControllerParams,
    name: str,
    values: Sequence[object],
    scenarios: Sequence[Scenario],
    controller: str = "arc",
    overrides: Mapping[str, object] | None = None,
    plant_dt: float = 0.0005,
    seed: int = 0,
    show_progress: bool = True,
) -> list[dict[str, object]]:
    """Run ``controller`` for every value of parameter ``name`` on every scenario.

    ``overrides`` (field name -> value) are applied first and held fixed (e.g. ``pi_Ki`` while
    ``pi_Kp`` is swept). Returns one row per (value, scenario), value-major, keys
    :data:`ROW_KEYS`; ``max_p``/``min_p`` are over both chambers [bar].
    """
    if not values:
        raise SweepError(f"parameter {name!r}: no values given")
    if not scenarios:
        raise SweepError("no scenarios given")
    base = params
    for key, v in (overrides or {}).items():
        base = with_param(base, key, v)
    sets = [(check_value(name, v), with_param(base, name, v)) for v in values]
    total = len(sets) * len(scenarios)
    rows: list[dict[str, object]] = []
    with progress_bar(f"sweep {name}: {total} runs", enabled=show_progress) as update:
        n = 0
        for v, p in sets:
            for sc in scenarios:
                run = run_batch(sc, controller, p, plant_dt=plant_dt, seed=seed,
                                on_progress=lambda f, n=n: update((n + f) / total))
                n += 1
                rows.append(_row(name, v, sc.name, controller, run.metrics))
    return rows


def _num(x: object) -> float:
    return float(x) if isinstance(x, (int, float)) else math.nan


def _row(name: str, value: Value, scenario: str, controller: str,
         m: Mapping[str, object]) -> dict[str, object]:
    return {
        "param": name,
        "value": value,
        "scenario": scenario,
        "controller": controller,
        "rms_e_w": _num(m["rms_e_w"]),
        "max_abs_e_w": _num(m["max_abs_e_w"]),
        "max_p": max(_num(m["max_p1"]), _num(m["max_p2"])),
        "min_p": min(_num(m["min_p1"]), _num(m["min_p2"])),
        "relief_open_s": _num(m["relief_open_s"]),
        "spool_saturated_fraction": _num(m["spool_saturated_fraction"]),
        "spool_sign_changes": int(m["spool_sign_changes"]),  # type: ignore[call-overload]
        "realtime_factor": _num(m["realtime_factor"]),
    }
