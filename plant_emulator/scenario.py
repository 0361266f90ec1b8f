"""Scenarios: what the operator commands, how the links move, the ground and the payload.

A scenario is a TOML file (built-ins in ``plant_emulator/scenarios/``; load either with
:func:`load_scenario`, by name or by path). Format, every key checked (unknown keys are errors)::

    name = "paper-flat"            # required, string
    description = "..."            # optional, string
    duration_s = 10.0              # required, > 0 [s]
    slope_deg = 0.0                # optional (default 0), ground slope alpha in (-90, 90) [deg]
    m_L_1000kg = 3.0               # optional (default: params.toml), true payload >= 0 [1000 kg]
                                   # (or payload_1000kg, the campaign's name; not both)
    beta_e_bar = 2625.0            # optional (default: params.toml), true bulk modulus > 0 [bar]
                                   # (or beta_e_scale: times params.toml's; not both)
    machine = "heavier.toml"       # optional (default: plant_emulator/machine.toml), the emulated
                                   # machine's Table 2 polynomials; relative to this file
    inertia_scale = 1.0            # optional (default 1): every I_c and I_cb coefficient of the
                                   # machine times this, (0, 100]

    [operator]                     # required: the operator's omega_input(t) [rad/s]
    interpolation = "step"         # "step": hold each value from its time on;
                                   # "linear": ramps between the points
    points = [[0.0, 0.5], [5.0, 0.0]]   # [t_s, omega_input_rad_s], times strictly increasing;
                                   # before the first point its value, after the last the last

    [links]                        # required: link motion q(t) (see plant_emulator.links)
    kind = "cosine"                # q_i = q0_i + a_i (1 - cos(w t)), paper Section 4
    q0_deg = [30.0, 120.0, 90.0]
    amplitude_deg = [15.0, -30.0, -45.0]
    period_s = 8.0                 # w = 2 pi / period (or give omega_rad_s instead, not both)
    # kind = "constant":  q_deg = [30.0, 120.0, 90.0]
    # kind = "waypoints": points_deg = [[t_s, q1_deg, q2_deg, q3_deg], ...] (>= 2 rows,
    #                     clamped cubic spline, held outside the table)

    [initial]                      # optional: any of theta_rad, omega_rad_s, p1_bar, p2_bar,
    p1_bar = 30.0                  # x_v, v_v_per_s (default: params.toml [initial])

    [sensors]                      # optional: what a controller reads (plant_emulator.sensors)
    preset = "ideal"               # "ideal" (default), "realistic" or "machine" (PRESETS in
                                   # plant_emulator.sensors); then any field overrides:
    # rate_hz, sigma_omega, sigma_theta, sigma_p, sigma_q, quant_omega, quant_theta, quant_p,
    # quant_q, ripple_hz, ripple_bar  (Hz, rad/s, rad, bar; >= 0)

``payload_1000kg``, ``beta_e_scale`` and ``inertia_scale`` mean exactly what the dimensions
of the same names of ``hil campaign`` mean (:data:`TRUTH_KEYS`, the same ranges; the inertia
scaled by :func:`plant_emulator.machine.scaled_inertia`, as the campaign does). The reference
with every key: docs/scenarios.md.

A bad file raises :class:`ScenarioError` with one message naming the file, the key and what is
allowed.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.links import ConstantLinks, CosineLinks, LinkMotion, WaypointLinks
from plant_emulator.machine import (
    MACHINE_FILE,
    MachineFileError,
    MachineTruth,
    default_machine_truth,
    load_machine_truth,
    scaled_inertia,
)
from plant_emulator.sensors import (
    PRESETS,
    SENSOR_FIELDS,
    SENSOR_RULES,
    SensorConfig,
    SensorConfigError,
)
from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

SCENARIO_DIR = Path(__file__).with_name("scenarios")
_DEG = math.pi / 180.0
#: longest scenario [s] (24 h); longer runs are a sequence of scenarios
MAX_DURATION_S = 86400.0
#: largest |omega_input| a scenario may command [rad/s] (a physical sanity limit, about 10x
#: an excavator's swing speed; what a bus can carry is checked by hil against the DBC)
MAX_OMEGA_INPUT_RAD_S = 10.0
#: largest link angle a scenario may give [deg] (two turns)
_MAX_DEG = 720.0

#: the plant's truth in the campaign's terms (hil/sim/campaign_spec.py DIMENSIONS has the same
#: names and ranges): payload [1000 kg], bulk modulus / params.toml's, inertia / the machine's
TRUTH_KEYS: dict[str, Key] = {
    "payload_1000kg": Key("m_L", float, 0.0, 100.0),
    "beta_e_scale": Key("beta_e_scale", float, 0.0, 100.0, lo_open=True),
    "inertia_scale": Key("inertia_scale", float, 0.0, 100.0, lo_open=True),
}
#: the machine's friction and leakage as factors on params.toml's (a machine to identify;
#: not campaign dimensions): b_c and F_c, and C_im, C_em1 and C_em2
LOSS_KEYS: dict[str, Key] = {
    "friction_scale": Key("friction_scale", float, 0.0, 100.0, lo_open=True),
    "leakage_scale": Key("leakage_scale", float, 0.0, 100.0, lo_open=True),
}
_TOP_KEYS = ("name", "description", "duration_s", "slope_deg", "m_L_1000kg", "beta_e_bar",
             *TRUTH_KEYS, *LOSS_KEYS, "machine", "operator", "links", "initial", "sensors",
             "faults")
_OPERATOR_KEYS = ("interpolation", "points")
_INTERPOLATIONS = ("step", "linear")
_LINK_KEYS = {
    "cosine": ("kind", "q0_deg", "amplitude_deg", "period_s", "omega_rad_s"),
    "constant": ("kind", "q_deg"),
    "waypoints": ("kind", "points_deg"),
}
_INITIAL_KEYS = {"theta_rad": "theta", "omega_rad_s": "omega", "p1_bar": "p1", "p2_bar": "p2",
                 "x_v": "x_v", "v_v_per_s": "v_v"}


class ScenarioError(ValueError):
    """A scenario file is malformed (one message: file, key, what is allowed)."""

    user_error = True


@dataclass(frozen=True)
class OperatorProfile:
    """The operator's commanded swing velocity ``omega_input(t)`` [rad/s]."""

    times: tuple[float, ...]  #: [s], strictly increasing
    values: tuple[float, ...]  #: [rad/s]
    interpolation: str = "step"  #: "step" or "linear"

    def __call__(self, t: float) -> float:
        ts, vs = self.times, self.values
        i = bisect.bisect_right(ts, t) - 1
        if i < 0:
            return vs[0]
        if i >= len(ts) - 1 or self.interpolation == "step":
            return vs[i]
        f = (t - ts[i]) / (ts[i + 1] - ts[i])
        return vs[i] + f * (vs[i + 1] - vs[i])


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario (see the module docstring for the file format)."""

    name: str
    duration_s: float  #: [s]
    slope_rad: float  #: ground slope alpha [rad]
    m_L: float  #: true payload [1000 kg]
    beta_e: float | None  #: true bulk modulus [bar]; None = params.toml's
    sensors: SensorConfig
    links: LinkMotion
    operator: OperatorProfile
    initial: Mapping[str, float] = field(default_factory=dict)  #: PlantState field -> value
    description: str = ""
    source: str = ""  #: the file it came from
    #: the emulated machine (Table 2 polynomials, ``inertia_scale`` applied); None:
    #: plant_emulator/machine.toml
    machine: MachineTruth | None = None
    #: the factor the machine's inertia coefficients carry (key ``inertia_scale``)
    inertia_scale: float = 1.0
    #: the ``[[faults]]`` tables as written (kinds and targets are checked by hil, which
    #: injects them: hil/faults/plan.py)
    faults: tuple[Mapping[str, Any], ...] = ()
    #: params.toml's friction (b_c, F_c) times this (key ``friction_scale``)
    friction_scale: float = 1.0
    #: params.toml's leakage (C_im, C_em1, C_em2) times this (key ``leakage_scale``)
    leakage_scale: float = 1.0

    def omega_input(self, t: float) -> float:
        """Operator's commanded swing velocity at ``t`` [rad/s]."""
        return self.operator(t)


def builtin_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


class _Checker:
    """Helpers that raise one clear ScenarioError naming the file and key."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.where}: {key}: {msg}")

    def keys(self, table: Mapping[str, Any], allowed: tuple[str, ...], prefix: str) -> None:
        for k in table:
            if k not in allowed:
                raise self.fail(f"{prefix}{k}", f"unknown key{did_you_mean(k, allowed)}; "
                                f"allowed: {', '.join(allowed)}")

    def number(self, value: Any, key: str, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False) -> float:
        rule = Key(key, float, -math.inf if lo is None else lo, math.inf if hi is None else hi,
                   lo_open=lo_open)
        return self.checked(value, key, rule)

    def checked(self, value: Any, key: str, rule: Key) -> float:
        return float(rule.check(value, f"{self.where}: {key}", ScenarioError))

    def table(self, data: Mapping[str, Any], key: str, required: bool) -> Mapping[str, Any]:
        if key not in data:
            if required:
                raise self.fail(key, "missing required table")
            return {}
        t = data[key]
        if not isinstance(t, dict):
            raise self.fail(key, f"expected a table [{key}], got {t!r}")
        return t

    def vec3(self, value: Any, key: str, lo: float | None = None,
             hi: float | None = None) -> tuple[float, float, float]:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(key, f"expected a list of 3 numbers, got {value!r}")
        a, b, c = (self.number(v, key, lo, hi) for v in value)
        return a, b, c

    def rows(self, value: Any, key: str, width: int, what: str,
             limit: float = 1e7) -> list[list[float]]:
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"expected a non-empty list of {what}, got {value!r}")
        out = []
        for n, row in enumerate(value):
            if not isinstance(row, list) or len(row) != width:
                raise self.fail(f"{key}[{n}]", f"expected {what}, got {row!r}")
            out.append([self.number(v, f"{key}[{n}]", -limit, limit) for v in row])
        times = [r[0] for r in out]
        for n in range(1, len(times)):
            if not times[n] > times[n - 1]:
                raise self.fail(f"{key}[{n}]", f"times must be strictly increasing, got "
                                f"{times[n - 1]:g} then {times[n]:g}")
        return out


def _links(c: _Checker, t: Mapping[str, Any]) -> LinkMotion:
    kind = t.get("kind")
    if kind not in _LINK_KEYS:
        raise c.fail("links.kind", f"got {kind!r}; allowed: {', '.join(_LINK_KEYS)}")
    c.keys(t, _LINK_KEYS[kind], "links.")
    need = {"cosine": ("q0_deg", "amplitude_deg"), "constant": ("q_deg",),
            "waypoints": ("points_deg",)}[kind]
    for k in need:
        if k not in t:
            raise c.fail(f"links.{k}", f"missing (required for kind = {kind!r})")
    if kind == "constant":
        q = c.vec3(t["q_deg"], "links.q_deg", -_MAX_DEG, _MAX_DEG)
        return ConstantLinks(tuple(v * _DEG for v in q))  # type: ignore[arg-type]
    if kind == "waypoints":
        rows = c.rows(t["points_deg"], "links.points_deg", 4, "[t_s, q1_deg, q2_deg, q3_deg]",
                      limit=MAX_DURATION_S)
        if len(rows) < 2:
            raise c.fail("links.points_deg", "need at least 2 waypoints")
        arr = np.asarray(rows)
        return WaypointLinks(arr[:, 0], arr[:, 1:] * _DEG)
    if ("period_s" in t) == ("omega_rad_s" in t):
        raise c.fail("links.period_s", "give exactly one of period_s or omega_rad_s")
    if "period_s" in t:
        w = 2.0 * math.pi / c.number(t["period_s"], "links.period_s", 0.0, 1e7, lo_open=True)
    else:
        w = c.number(t["omega_rad_s"], "links.omega_rad_s", -100.0, 100.0)
    q0 = c.vec3(t["q0_deg"], "links.q0_deg", -_MAX_DEG, _MAX_DEG)
    a = c.vec3(t["amplitude_deg"], "links.amplitude_deg", -_MAX_DEG, _MAX_DEG)
    return CosineLinks(tuple(v * _DEG for v in q0), tuple(v * _DEG for v in a), w)  # type: ignore[arg-type]


def _sensors(c: _Checker, t: Mapping[str, Any]) -> SensorConfig:
    allowed = ("preset", *SENSOR_FIELDS)
    c.keys(t, allowed, "sensors.")
    preset = t.get("preset", "ideal")
    if preset not in PRESETS:
        raise c.fail("sensors.preset", f"unknown preset {preset!r}"
                     f"{did_you_mean(str(preset), tuple(PRESETS))}; "
                     f"allowed: {', '.join(PRESETS)}")
    fields_ = {k: c.checked(v, f"sensors.{k}", SENSOR_RULES[k]) for k, v in t.items()
               if k != "preset"}
    try:
        return SensorConfig.preset(preset, **fields_)
    except SensorConfigError as exc:
        raise c.fail("sensors", str(exc)) from None


def scenario_from_dict(data: Mapping[str, Any], where: str = "<scenario>",
                       base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML data (``where`` names it in errors; a
    relative ``machine`` path is taken from ``base_dir``, default the working directory)."""
    c = _Checker(where)
    c.keys(data, _TOP_KEYS, "")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise c.fail("name", f"expected a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise c.fail("description", f"expected a string, got {description!r}")
    if "duration_s" not in data:
        raise c.fail("duration_s", "missing (scenario length in seconds, > 0)")
    duration = c.number(data["duration_s"], "duration_s", 0.0, MAX_DURATION_S, lo_open=True)
    slope = c.number(data.get("slope_deg", 0.0), "slope_deg")
    if not abs(slope) < 90.0:
        raise c.fail("slope_deg", f"must be in (-90, 90) deg, got {slope:g}")
    for a, b in (("m_L_1000kg", "payload_1000kg"), ("beta_e_bar", "beta_e_scale")):
        if a in data and b in data:
            raise c.fail(b, f"give {a} or {b}, not both (they set the same truth)")
    m_L = (c.number(data["m_L_1000kg"], "m_L_1000kg", 0.0, 100.0) if "m_L_1000kg" in data
           else None)
    if "payload_1000kg" in data:
        m_L = c.checked(data["payload_1000kg"], "payload_1000kg", TRUTH_KEYS["payload_1000kg"])
    beta_e = (c.number(data["beta_e_bar"], "beta_e_bar", 0.0, 1e6, lo_open=True)
              if "beta_e_bar" in data else None)
    beta_e_scale = (c.checked(data["beta_e_scale"], "beta_e_scale", TRUTH_KEYS["beta_e_scale"])
                    if "beta_e_scale" in data else None)
    inertia_scale = (c.checked(data["inertia_scale"], "inertia_scale",
                               TRUTH_KEYS["inertia_scale"])
                     if "inertia_scale" in data else 1.0)
    losses = {k: (c.checked(data[k], k, rule) if k in data else 1.0)
              for k, rule in LOSS_KEYS.items()}

    op = c.table(data, "operator", required=True)
    c.keys(op, _OPERATOR_KEYS, "operator.")
    interp = op.get("interpolation", "step")
    if interp not in _INTERPOLATIONS:
        raise c.fail("operator.interpolation",
                     f"got {interp!r}; allowed: {', '.join(_INTERPOLATIONS)}")
    if "points" not in op:
        raise c.fail("operator.points", "missing ([[t_s, omega_input_rad_s], ...])")
    pts = c.rows(op["points"], "operator.points", 2, "[t_s, omega_input_rad_s]")
    for n, (t_pt, w_pt) in enumerate(pts):
        c.number(t_pt, f"operator.points[{n}] time", 0.0, MAX_DURATION_S)
        c.number(w_pt, f"operator.points[{n}] omega_input", -MAX_OMEGA_INPUT_RAD_S,
                 MAX_OMEGA_INPUT_RAD_S)
    operator = OperatorProfile(tuple(r[0] for r in pts), tuple(r[1] for r in pts), interp)

    links = _links(c, c.table(data, "links", required=True))

    init_t = c.table(data, "initial", required=False)
    c.keys(init_t, tuple(_INITIAL_KEYS), "initial.")
    initial = {_INITIAL_KEYS[k]: c.number(v, f"initial.{k}") for k, v in init_t.items()}
    from plant_emulator.params import initial_rule, load_plant_params

    plant = load_plant_params()
    for k, v in init_t.items():  # pressures: vacuum to the relief setting
        c.checked(v, f"initial.{k}", initial_rule(_INITIAL_KEYS[k], plant.p_relief))

    sensors = _sensors(c, c.table(data, "sensors", required=False))
    machine = None
    if "machine" in data:
        raw = data["machine"]
        if not isinstance(raw, str) or not raw:
            raise c.fail("machine", f"expected a machine file path (a string), got {raw!r}")
        path = Path(raw) if Path(raw).is_absolute() or base_dir is None else base_dir / raw
        if not path.is_file():
            raise c.fail("machine", f"no such file {path} (format: {MACHINE_FILE})")
        try:
            machine = load_machine_truth(path)
        except MachineFileError as exc:
            raise c.fail("machine", str(exc)) from None
    if inertia_scale != 1.0:
        machine = scaled_inertia(machine or default_machine_truth(), inertia_scale)
    if beta_e_scale is not None:
        beta_e = plant.beta_e * beta_e_scale
    raw_faults = data.get("faults", [])
    if not isinstance(raw_faults, list) or not all(isinstance(f, Mapping) for f in raw_faults):
        raise c.fail("faults", "expected [[faults]] tables (kind, target, start_s, "
                     "duration_s, param)")
    for n, f in enumerate(raw_faults):
        for key in ("start_s", "duration_s"):
            if key in f:
                c.number(f[key], f"faults[{n}].{key}", 0.0, MAX_DURATION_S)
    if m_L is None:
        m_L = plant.m_L
    return Scenario(name=name, duration_s=duration, slope_rad=slope * _DEG, m_L=m_L,
                    beta_e=beta_e, sensors=sensors, links=links, operator=operator,
                    initial=initial, description=description, source=where, machine=machine,
                    inertia_scale=inertia_scale, faults=tuple(dict(f) for f in raw_faults),
                    **losses)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name (see :func:`builtin_scenarios`) or a TOML file."""
    s = str(name_or_path)
    builtin = SCENARIO_DIR / f"{s}.toml"
    if "/" not in s and not s.endswith(".toml") and builtin.is_file():
        path = builtin
    else:
        path = Path(name_or_path)
        if not path.is_file():
            names = builtin_scenarios()
            raise ScenarioError(
                f"{s}: no such scenario: not a built-in{did_you_mean(s, names)} "
                f"(allowed: {', '.join(names)}) and no such file"
            )
    return scenario_from_dict(read_toml(path, ScenarioError), str(path), base_dir=path.parent)
