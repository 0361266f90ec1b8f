"""The emulated machine's true parameters (paper Table 2 plus the valve), from ``params.toml``.

Units are the paper's Table 1 units (bar, L/min, rad/s, kN*m, 1000 kg, 1000 kg*m^2, s); the TOML
keys carry their units, the dataclass fields carry the paper's names. Load with
:func:`load_plant_params`; override single fields (``m_L``, ``beta_e``, ``alpha``, the initial
state, or anything else) with ``overrides={"m_L": 2.0, "initial": {"p1": 50.0}}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from purekit.schema import Key, is_number, message
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

PARAMS_FILE = Path(__file__).with_name("params.toml")


class PlantParamsError(ValueError):
    """A plant parameter file or override is malformed (message names file, key, what is ok)."""

    user_error = True


@dataclass(frozen=True, slots=True)
class PlantState:
    """The plant's integrated state."""

    theta: float  #: swing angle [rad]
    omega: float  #: swing velocity [rad/s], positive = counter-clockwise seen from above
    p1: float  #: chamber 1 (port A) pressure [bar]
    p2: float  #: chamber 2 (port B) pressure [bar]
    x_v: float  #: spool opening [-1, 1]; > 0 connects P->port 1 and port 2->T
    v_v: float  #: spool velocity [1/s]


@dataclass(frozen=True, slots=True)
class PlantParams:
    """True plant parameters (see ``params.toml`` for sources and comments)."""

    # eq. (1)
    m_L: float  #: payload [1000 kg]
    D_mp: float  #: torque per load pressure [kN*m/bar]
    b_c: float  #: viscous friction [kN*m/(rad/s)]
    F_c: float  #: Coulomb friction [kN*m]
    omega_smooth: float  #: smooth-sign width [rad/s]
    alpha: float  #: ground slope [rad]
    # eq. (3)
    V0: float  #: control volume (Table 1 units: beta_e/V0 in (bar/s)/(L/min))
    beta_e: float  #: bulk modulus [bar]
    D_m: float  #: motor displacement [(L/min)/(rad/s)]
    C_im: float  #: cross-port leakage [(L/min)/bar]
    C_em1: float  #: external leakage, chamber 1 [(L/min)/bar]
    C_em2: float  #: external leakage, chamber 2 [(L/min)/bar]
    Ps: float  #: supply pressure [bar]
    p_ref: float  #: tank pressure [bar]
    # valve
    Kq: float  #: orifice coefficient [(L/min)/sqrt(bar)]
    dp_linear: float  #: linearisation band of the orifice sqrt [bar]
    spool_freq_hz: float  #: spool natural frequency [Hz]
    spool_zeta: float  #: spool damping ratio [-]
    i_deadband: float  #: deadband current [mA]
    i_sat: float  #: saturation current [mA]
    i_max: float  #: driver's maximum current [mA]
    watchdog_s: float  #: valve command watchdog [s]
    p_relief: float  #: relief cracking pressure [bar]
    G_relief: float  #: relief flow gain above cracking [(L/min)/bar]
    G_anticav: float  #: anti-cavitation flow gain below p_ref [(L/min)/bar]
    initial: PlantState  #: initial state

    @property
    def spool_wn(self) -> float:
        """Spool natural frequency [rad/s]."""
        return 2.0 * math.pi * self.spool_freq_hz


#: (section, key) in params.toml -> dataclass field (and a scale to the field's unit)
_TOML_MAP: dict[tuple[str, str], tuple[str, float]] = {
    ("motion", "m_L_1000kg"): ("m_L", 1.0),
    ("motion", "D_mp_kNm_per_bar"): ("D_mp", 1.0),
    ("motion", "b_c_kNm_per_rad_s"): ("b_c", 1.0),
    ("motion", "F_c_kNm"): ("F_c", 1.0),
    ("motion", "omega_smooth_rad_s"): ("omega_smooth", 1.0),
    ("motion", "slope_deg"): ("alpha", math.pi / 180.0),
    ("motor", "V0_table1_units"): ("V0", 1.0),
    ("motor", "beta_e_bar"): ("beta_e", 1.0),
    ("motor", "D_m_Lmin_per_rad_s"): ("D_m", 1.0),
    ("motor", "C_im_Lmin_per_bar"): ("C_im", 1.0),
    ("motor", "C_em1_Lmin_per_bar"): ("C_em1", 1.0),
    ("motor", "C_em2_Lmin_per_bar"): ("C_em2", 1.0),
    ("supply", "Ps_bar"): ("Ps", 1.0),
    ("supply", "p_ref_bar"): ("p_ref", 1.0),
    ("valve", "Kq_Lmin_per_sqrt_bar"): ("Kq", 1.0),
    ("valve", "dp_linear_bar"): ("dp_linear", 1.0),
    ("valve", "spool_freq_hz"): ("spool_freq_hz", 1.0),
    ("valve", "spool_zeta"): ("spool_zeta", 1.0),
    ("valve", "i_deadband_mA"): ("i_deadband", 1.0),
    ("valve", "i_sat_mA"): ("i_sat", 1.0),
    ("valve", "i_max_mA"): ("i_max", 1.0),
    ("valve", "watchdog_ms"): ("watchdog_s", 1e-3),
    ("relief", "p_crack_bar"): ("p_relief", 1.0),
    ("relief", "gain_Lmin_per_bar"): ("G_relief", 1.0),
    ("anticavitation", "gain_Lmin_per_bar"): ("G_anticav", 1.0),
}
_INITIAL_MAP = {
    "theta_rad": "theta", "omega_rad_s": "omega", "p1_bar": "p1", "p2_bar": "p2",
    "x_v": "x_v", "v_v_per_s": "v_v",
}
_STATE_FIELDS = tuple(f.name for f in fields(PlantState))
_PARAM_FIELDS = tuple(f.name for f in fields(PlantParams))


#: an override's type: any finite number (its range is checked with the whole set)
_FINITE = Key("value", float)


def _number(value: object, where: str) -> float:
    return float(_FINITE.check(value, where, PlantParamsError))


#: field -> rule: the physical range of every parameter (in the field's unit, after the key's
#: scale); NaN, inf and anything outside are refused naming the field
RANGES: dict[str, Key] = {f: Key(f, float, lo, hi, lo_open=lo_open) for f, (lo, hi, lo_open) in {
    "m_L": (0.0, 100.0, False), "D_mp": (0.0, 100.0, True), "b_c": (0.0, 1e4, False),
    "F_c": (0.0, 1e4, False), "omega_smooth": (0.0, 10.0, True),
    "alpha": (-math.pi / 2, math.pi / 2, True),
    "V0": (0.0, 1e5, True), "beta_e": (0.0, 1e6, True), "D_m": (0.0, 1e5, True),
    "C_im": (0.0, 1e3, False), "C_em1": (0.0, 1e3, False), "C_em2": (0.0, 1e3, False),
    "Ps": (0.0, 1000.0, True), "p_ref": (0.0, 100.0, False),
    "Kq": (0.0, 1e5, True), "dp_linear": (0.0, 100.0, True), "spool_freq_hz": (0.0, 1e4, True),
    "spool_zeta": (0.0, 100.0, True), "i_deadband": (0.0, 1e4, False),
    "i_sat": (0.0, 1e4, True), "i_max": (0.0, 1e4, True), "watchdog_s": (0.0, 60.0, True),
    "p_relief": (0.0, 1000.0, True), "G_relief": (0.0, 1e5, False),
    "G_anticav": (0.0, 1e5, False),
}.items()}
#: initial state field -> rule (closed ranges); pressures additionally at most the relief
#: setting (:func:`initial_rule`)
INITIAL_RANGES: dict[str, Key] = {f: Key(f, float, lo, hi) for f, (lo, hi) in {
    "theta": (-1e4, 1e4), "omega": (-3.0, 3.0), "p1": (0.0, 1000.0), "p2": (0.0, 1000.0),
    "x_v": (-1.0, 1.0), "v_v": (-1e4, 1e4),
}.items()}


def initial_rule(name: str, p_relief: float) -> Key:
    """The rule of initial state field ``name``: its range, for the pressures p1, p2 also at
    most the relief setting ``p_relief`` [bar] (physical: vacuum to the relief setting)."""
    rule = INITIAL_RANGES[name]
    if name in ("p1", "p2"):
        return replace(rule, hi=min(rule.hi, p_relief))
    return rule


def _scaled(rule: Key, scale: float) -> Key:
    """``rule`` in the unit of a file key that is ``scale`` times the field's unit."""
    return replace(rule, lo=rule.lo / scale, hi=rule.hi / scale)


def _validate(p: PlantParams, where: str) -> PlantParams:
    for name, rule in RANGES.items():
        rule.check(getattr(p, name), f"{where}: {name}", PlantParamsError)
    for name in INITIAL_RANGES:
        initial_rule(name, p.p_relief).check(getattr(p.initial, name), f"{where}: initial {name}",
                                              PlantParamsError)
    if not p.i_deadband < p.i_sat <= p.i_max:
        raise PlantParamsError(
            f"{where}: currents must satisfy i_deadband < i_sat <= i_max, got "
            f"{p.i_deadband}, {p.i_sat}, {p.i_max} mA"
        )
    if not p.p_ref < p.p_relief:
        raise PlantParamsError(f"{where}: need p_ref < p_relief, got {p.p_ref}, {p.p_relief}")
    if abs(p.alpha) >= math.pi / 2:
        raise PlantParamsError(f"{where}: slope must be within (-90, 90) deg, got {p.alpha} rad")
    if abs(p.initial.x_v) > 1.0:
        raise PlantParamsError(f"{where}: initial x_v must be in [-1, 1], got {p.initial.x_v}")
    return p


def _parse(data: Mapping[str, Any], where: str) -> PlantParams:
    sections = sorted({s for s, _ in _TOML_MAP} | {"initial"})
    for section, table in data.items():
        if section not in sections:
            raise PlantParamsError(
                f"{where}: unknown section [{section}]{did_you_mean(section, sections)}; "
                f"allowed: {', '.join(sections)}"
            )
        if not isinstance(table, dict):
            raise PlantParamsError(f"{where}: [{section}] must be a table")
        keys = ([k for s, k in _TOML_MAP if s == section] if section != "initial"
                else list(_INITIAL_MAP))
        for key in table:
            if key not in keys:
                raise PlantParamsError(
                    f"{where}: unknown key {section}.{key}{did_you_mean(key, keys)}; "
                    f"allowed: {', '.join(keys)}"
                )
    values: dict[str, Any] = {}
    for (section, key), (name, scale) in _TOML_MAP.items():
        try:
            raw = data[section][key]
        except KeyError:
            raise PlantParamsError(f"{where}: missing key {section}.{key}") from None
        rule = RANGES[name]
        if not (is_number(raw) and rule.in_range(float(raw) * scale)):
            raise PlantParamsError(message(f"{where}: {section}.{key}",
                                           _scaled(rule, scale).describe(), raw))
        values[name] = float(raw) * scale
    init = {}
    for key, name in _INITIAL_MAP.items():
        try:
            raw = data["initial"][key]
        except KeyError:
            raise PlantParamsError(f"{where}: missing key initial.{key}") from None
        init[name] = INITIAL_RANGES[name].check(raw, f"{where}: initial.{key}", PlantParamsError)
    values["initial"] = PlantState(**init)
    return PlantParams(**values)


def with_overrides(
    params: PlantParams, overrides: Mapping[str, Any] | None, where: str = "overrides"
) -> PlantParams:
    """``params`` with some fields replaced; ``initial`` may be a PlantState or a partial dict.

    Keys are :class:`PlantParams` field names (``m_L``, ``beta_e``, ``alpha`` [rad], ...).
    """
    if not overrides:
        return params
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if key not in _PARAM_FIELDS:
            raise PlantParamsError(
                f"{where}: unknown parameter {key!r}{did_you_mean(key, _PARAM_FIELDS)}; "
                f"allowed: {', '.join(_PARAM_FIELDS)}"
            )
        if key == "initial":
            if isinstance(value, PlantState):
                changes[key] = value
                continue
            if not isinstance(value, Mapping):
                raise PlantParamsError(f"{where}: initial must be a PlantState or a mapping")
            for k in value:
                if k not in _STATE_FIELDS:
                    raise PlantParamsError(
                        f"{where}: unknown initial state {k!r}{did_you_mean(k, _STATE_FIELDS)};"
                        f" allowed: {', '.join(_STATE_FIELDS)}"
                    )
            changes[key] = replace(
                params.initial, **{k: _number(v, f"{where}: initial.{k}") for k, v in value.items()}
            )
        else:
            changes[key] = _number(value, f"{where}: {key}")
    return _validate(replace(params, **changes), where)


def load_plant_params(
    path: Path | str | None = None, overrides: Mapping[str, Any] | None = None
) -> PlantParams:
    """Load the true plant parameters (default: the shipped ``params.toml``), then overrides."""
    path = Path(path) if path is not None else PARAMS_FILE
    data = read_toml(path, PlantParamsError)
    params = _validate(_parse(data, str(path)), str(path))
    return with_overrides(params, overrides)
