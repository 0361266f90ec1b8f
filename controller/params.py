"""Controller parameter sets (paper Table 3 plus swing-hil's implementation settings).

The data live in ``controller/params/<set>.toml``; this module loads one into a frozen
:class:`ControllerParams`. Units are the paper's Table 1 units (bar, L/min, rad/s, kN*m,
1000 kg, m, s), see ``docs/spec/arc.md``. The robust gains ``C_s2 .. C_s5`` of eq. (28) are
computed from their formulas (properties below), never stored, so a changed ``w_p`` or bound
changes them consistently (also through :func:`dataclasses.replace`).

A file may name ``base = "<set>"`` and override only some keys; unknown keys are errors.
Every bad-input error is a :class:`ControllerParamsError` (``user_error = True``) whose message
names the file, the key and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from purekit.schema import Key, message
from purekit.tomlfile import read_toml

PARAMS_DIR = Path(__file__).with_name("params")

#: shipped parameter sets: name -> data file
PARAM_SETS: dict[str, Path] = {
    "arc-n": PARAMS_DIR / "arc-n.toml",
    "arc-paper": PARAMS_DIR / "arc-paper.toml",
    "arc-paper-tight": PARAMS_DIR / "arc-paper-tight.toml",
    "paper-literal": PARAMS_DIR / "paper-literal.toml",
}
#: ARC-N (the paper's law on conditioned measurements): with a real excavator's sensors the
#: paper's ARC on raw measurements drives the pressures into the relief (docs/tuning.md)
DEFAULT_SET = "arc-n"
#: the paper's ARC law (Table 3 with w_p = 1e-8) on the raw measurements: the reference ARC-N
#: is measured against and the base its set file builds on
PAPER_SET = "arc-paper"
#: the sets' former names, still accepted: old name -> set. Loading an alias gives exactly
#: that set, and its ``name`` is the set's (new) name, so results are labelled with it.
PARAM_ALIASES: dict[str, str] = {
    "swing-hil": "arc-paper",
    "swing-hil-tight": "arc-paper-tight",
    "swing-hil-machine": "arc-n",
}


def set_file(name: str) -> Path | None:
    """The data file of the shipped set (or former name, :data:`PARAM_ALIASES`) ``name``;
    None when ``name`` is neither."""
    return PARAM_SETS.get(PARAM_ALIASES.get(name, name))


ANTI_WINDUP_MODES = ("conditional", "none")


class ControllerParamsError(ValueError):
    """A controller parameter file or set name is invalid (message names file, key, allowed)."""

    user_error = True


Vec6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class ControllerParams:
    """One complete controller parameter set. Units in the field comments."""

    name: str
    description: str
    source: str  #: file the set was loaded from
    # timing
    dt_s: float  #: control period [s]
    trajectory_substeps: int  #: piecewise-constant-jerk sub-steps per period
    # trajectory generator, eq. (7)
    omega_t: float  #: filter natural frequency [rad/s]
    zeta_t: float  #: filter damping ratio [-]
    A: float  #: acceleration limit [rad/s^2]
    J: float  #: jerk limit [rad/s^3]
    # ARC gains, Table 3
    k_w: float  #: eq. (14) [1/s]
    k_p: float  #: eq. (22) [1/s]
    w_p: float  #: eq. (21) weight
    C_s1: float  #: eq. (20)
    eps_p: float  #: eq. (25)
    Gamma: Vec6  #: adaptation rates, eq. (23)
    include_Cs4: bool  #: keep the -C_s4 I_c term of eq. (28)
    # bounds, A3
    beta_min: Vec6
    beta_max: Vec6
    I_max: float  #: [1000 kg*m^2]
    I_min: float  #: [1000 kg*m^2]
    # nominal model
    D_mp: float  #: [kN*m/bar]
    D_m: float  #: [(L/min)/(rad/s)]
    beta_e_hat: float  #: estimated bulk modulus [bar]
    V0: float  #: control volume [L]
    m_L_hat: float  #: initial payload estimate [1000 kg]
    # valve
    Kq: float  #: [(L/min)/sqrt(bar)]
    Ps: float  #: nominal supply [bar] (fallback when the measured Ps is not finite)
    p_ref: float  #: [bar]
    ssqrt_linear_bar: float  #: linearisation half-width of ssqrt [bar]
    denominator_floor: float  #: floor of the inversion's ssqrt sum [sqrt(bar)]
    i_deadband_mA: float  #: [mA]
    i_saturation_mA: float  #: [mA]
    # state-variable filter on q
    svf_f_n_Hz: float  #: [Hz]
    svf_zeta: float  #: [-]
    use_raw_q_for_inertia: bool
    # PI baseline
    pi_Kp: float  #: [(L/min)/(rad/s)]
    pi_Ki: float  #: [(L/min)/rad]
    pi_feedforward: bool
    pi_anti_windup: str  #: one of ANTI_WINDUP_MODES
    # supervisory limits (controller.limits)
    p_relief: float  #: the machine's line relief setting [bar]
    relief_margin: float  #: the pressure limit acts this far below it [bar]
    i_max_mA: float  #: largest solenoid current ever commanded [mA]
    di_max_mA_per_tick: float  #: largest change of a solenoid current per period [mA]
    # measurement conditioning of ARC-N (controller.arc_n; optional table [noise], all off by
    # default: a set without it is today's ARC, bit for bit)
    observer_f_Hz: float = 0.0  #: velocity observer bandwidth [Hz]; 0 = use the measured w
    pressure_pair_average: bool = False  #: p1, p2, Ps as the mean of their last two samples
    u_reversal_band: float = 0.0  #: hold u = 0 on a reversal with |u| below this [-]
    #: at rest (operator neutral, |omega_d| < rest_omega_d_rad_s) park the valve (u = 0, the
    #: adaptation frozen) once |u| is below this; leave the park above twice this [-]
    u_rest_band: float = 0.0
    #: ... only while |P_Ld| is below this: no load to hold (on a slope the law holds it) [bar]
    rest_load_max_bar: float = 20.0
    #: the trajectory counts as at rest below this |omega_d| (its tail decays exponentially,
    #: never to exactly 0) [rad/s]
    rest_omega_d_rad_s: float = 2e-3
    observer_order: int = 2  #: 2: w + disturbance; 3: + its rate; 4: + payload (EKF)
    observer_kalman: bool = False  #: order 3: steady-state Kalman gains, not a triple pole
    observer_b_c: float = 0.0  #: nominal viscous friction in the observer [kN*m/(rad/s)]
    observer_F_c: float = 0.0  #: nominal Coulomb friction in the observer [kN*m]
    observer_w_s: float = 1e-3  #: width of the observer's smooth sign(w) [rad/s]
    observer_sigma_omega: float = 1e-3  #: order 4: velocity noise the EKF assumes [rad/s]
    observer_payload_sigma0: float = 3.4  #: order 4: initial payload std [1000 kg]
    robust_gain_max: float = 0.0  #: bound on the braces of eq. (28) [(L/min)/bar]; 0 = none
    ripple_notch_f_Hz: float = 0.0  #: pump ripple frequency the notch cancels [Hz]; 0 = off
    ripple_notch_bandwidth_Hz: float = 1.0  #: width of that notch [Hz]
    pressure_observer_f_Hz: float = 0.0  #: load-pressure observer correction [Hz]; 0 = off
    pressure_observer_beta3: float = 55.26  #: its 2 beta_e / V0, Table 2 [bar/s per L/min]
    valve_f_n_Hz: float = 50.0  #: its nominal spool natural frequency [Hz]
    valve_zeta: float = 0.71  #: its nominal spool damping [-]
    Q_loss_C_im: float = 0.0  #: nominal cross-port leakage in Q_loss^ of eq. (24) [(L/min)/bar]
    Q_loss_C_em: float = 0.0  #: nominal external leakage per port in Q_loss^ [(L/min)/bar]
    #: T_loss^ of eq. (14) gets the observer's friction (observer_b_c, observer_F_c,
    #: observer_w_s) on the desired velocity w_d
    friction_feedforward: bool = False
    #: ... and the disturbance torque the velocity observer estimates (order 3 or 4)
    disturbance_feedforward: bool = False
    #: the law predicts its states over the loop delay it is told, at most this far [ms];
    #: 0 = no prediction (controller.arc_n, item 8)
    delay_prediction_max_ms: float = 0.0

    # ---- derived quantities (formulas of eq. 28 and Table 3) ----
    @property
    def beta_M(self) -> Vec6:
        """``beta_M = beta_max - beta_min`` (P2)."""
        lo, hi = self.beta_min, self.beta_max
        return tuple(hi[i] - lo[i] for i in range(6))  # type: ignore[return-value]

    @property
    def C_s2(self) -> float:
        """``C_s2 = w_p I_max / (2 k_w I_min b3min)``, eq. (28)."""
        return self.w_p * self.I_max / (2.0 * self.k_w * self.I_min * self.beta_min[2])

    @property
    def C_s3(self) -> float:
        """``C_s3 = w_p / b3min``, eq. (28)."""
        return self.w_p / self.beta_min[2]

    @property
    def C_s4(self) -> float:
        """``C_s4 = k_p / (2 I_max b3max)``, eq. (28)."""
        return self.k_p / (2.0 * self.I_max * self.beta_max[2])

    @property
    def C_s5(self) -> float:
        """``C_s5 = w_p / (4 I_min b3min eps_p)``, eq. (28)."""
        return self.w_p / (4.0 * self.I_min * self.beta_min[2] * self.eps_p)

    @property
    def beta_hat_0(self) -> Vec6:
        """Initial estimates (docs/spec/arc.md), clipped into the bounds.

        ``b1 = m_L^``, ``b2 = 0``, ``b3 = beta_e^/V0``, ``b4 = 0``, ``b5 = b1 b3``, ``b6 = 0``.
        """
        lo, hi = self.beta_min, self.beta_max
        b1 = min(max(self.m_L_hat, lo[0]), hi[0])
        b3 = min(max(self.beta_e_hat / self.V0, lo[2]), hi[2])  # 4 beta_e/V0 = 110.52 -> 110.5
        raw = (b1, 0.0, b3, 0.0, b1 * b3, 0.0)
        return tuple(min(max(b, lo[i]), hi[i]) for i, b in enumerate(raw))  # type: ignore[return-value]

    @property
    def conditioned(self) -> bool:
        """True when the set turns on any of ARC-N's measurement conditioning ([noise])."""
        return (self.observer_f_Hz > 0.0 or self.pressure_pair_average
                or self.u_reversal_band > 0.0 or self.u_rest_band > 0.0
                or self.robust_gain_max > 0.0
                or self.Q_loss_C_im > 0.0 or self.Q_loss_C_em > 0.0
                or self.ripple_notch_f_Hz > 0.0 or self.pressure_observer_f_Hz > 0.0
                or self.friction_feedforward or self.disturbance_feedforward
                or self.delay_prediction_max_ms > 0.0)

    @property
    def svf_omega_n(self) -> float:
        """SVF natural frequency [rad/s]."""
        return 2.0 * math.pi * self.svf_f_n_Hz


# (section, key) -> (field, kind, range); kind: "float", "int", "bool", "str", "vec6", "aw";
# range (lo, hi, lo_open) for numbers and for every element of a vec6, checked by the field's
# purekit.schema.Key (RULES): a value outside it, NaN or inf is refused with one line naming
# the file and key (the ranges are generous physical/numerical limits, not tuning advice).
Range = tuple[float, float, bool]
_POS = (0.0, 1e9, True)  #: > 0, at most 1e9
_NONNEG = (0.0, 1e9, False)  #: >= 0, at most 1e9
_SCHEMA: dict[tuple[str, str], tuple[str, str, Range | None]] = {
    ("", "name"): ("name", "str", None),
    ("", "description"): ("description", "str", None),
    ("timing", "dt_s"): ("dt_s", "float", (0.0, 1.0, True)),
    ("timing", "trajectory_substeps"): ("trajectory_substeps", "int", (1, 1000, False)),
    ("trajectory", "omega_t_rad_s"): ("omega_t", "float", (0.0, 1e4, True)),
    ("trajectory", "zeta_t"): ("zeta_t", "float", (0.0, 100.0, True)),
    ("trajectory", "A_rad_s2"): ("A", "float", (0.0, 1e3, True)),
    ("trajectory", "J_rad_s3"): ("J", "float", (0.0, 1e5, True)),
    ("arc", "k_w"): ("k_w", "float", (0.0, 1e6, True)),
    ("arc", "k_p"): ("k_p", "float", (0.0, 1e6, True)),
    ("arc", "w_p"): ("w_p", "float", (0.0, 1.0, True)),
    ("arc", "C_s1"): ("C_s1", "float", (0.0, 1e12, False)),
    ("arc", "eps_p"): ("eps_p", "float", (0.0, 1e12, True)),
    ("arc", "Gamma"): ("Gamma", "vec6", (0.0, 1e12, False)),
    ("arc", "include_Cs4"): ("include_Cs4", "bool", None),
    ("bounds", "beta_min"): ("beta_min", "vec6", (-1e9, 1e9, False)),
    ("bounds", "beta_max"): ("beta_max", "vec6", (-1e9, 1e9, False)),
    ("bounds", "I_max_1000kgm2"): ("I_max", "float", (0.0, 1e5, True)),
    ("bounds", "I_min_1000kgm2"): ("I_min", "float", (0.0, 1e5, True)),
    ("nominal", "D_mp"): ("D_mp", "float", (0.0, 100.0, True)),
    ("nominal", "D_m"): ("D_m", "float", (0.0, 1e5, True)),
    ("nominal", "beta_e_hat_bar"): ("beta_e_hat", "float", (0.0, 1e6, True)),
    ("nominal", "V0_L"): ("V0", "float", (0.0, 1e5, True)),
    ("nominal", "m_L_hat_1000kg"): ("m_L_hat", "float", (0.0, 100.0, False)),
    ("valve", "Kq_Lmin_sqrtbar"): ("Kq", "float", (0.0, 1e5, True)),
    ("valve", "Ps_bar"): ("Ps", "float", (0.0, 1000.0, True)),
    ("valve", "p_ref_bar"): ("p_ref", "float", (0.0, 100.0, False)),
    ("valve", "ssqrt_linear_bar"): ("ssqrt_linear_bar", "float", (0.0, 100.0, True)),
    ("valve", "denominator_floor_sqrtbar"): ("denominator_floor", "float", (0.0, 100.0, True)),
    ("valve", "i_deadband_mA"): ("i_deadband_mA", "float", (0.0, 1e4, False)),
    ("valve", "i_saturation_mA"): ("i_saturation_mA", "float", (0.0, 1e4, True)),
    ("svf", "f_n_Hz"): ("svf_f_n_Hz", "float", (0.0, 1e4, True)),
    ("svf", "zeta"): ("svf_zeta", "float", (0.0, 100.0, True)),
    ("svf", "use_raw_q_for_inertia"): ("use_raw_q_for_inertia", "bool", None),
    ("pi", "Kp_Lmin_per_rad_s"): ("pi_Kp", "float", _NONNEG),
    ("pi", "Ki_Lmin_per_rad"): ("pi_Ki", "float", _NONNEG),
    ("pi", "feedforward"): ("pi_feedforward", "bool", None),
    ("pi", "anti_windup"): ("pi_anti_windup", "aw", None),
    ("limits", "p_relief_bar"): ("p_relief", "float", (0.0, 1000.0, True)),
    ("limits", "relief_margin_bar"): ("relief_margin", "float", (0.0, 1000.0, False)),
    ("limits", "i_max_mA"): ("i_max_mA", "float", (0.0, 1e4, True)),
    ("limits", "di_max_mA_per_tick"): ("di_max_mA_per_tick", "float", (0.0, 1e4, True)),
    ("noise", "observer_f_Hz"): ("observer_f_Hz", "float", (0.0, 1e3, False)),
    ("noise", "pressure_pair_average"): ("pressure_pair_average", "bool", None),
    ("noise", "u_reversal_band"): ("u_reversal_band", "float", (0.0, 1.0, False)),
    ("noise", "u_rest_band"): ("u_rest_band", "float", (0.0, 1.0, False)),
    ("noise", "rest_load_max_bar"): ("rest_load_max_bar", "float", (0.0, 1000.0, False)),
    ("noise", "rest_omega_d_rad_s"): ("rest_omega_d_rad_s", "float", (0.0, 1.0, False)),
    ("noise", "observer_order"): ("observer_order", "int", (2, 4, False)),
    ("noise", "observer_kalman"): ("observer_kalman", "bool", None),
    ("noise", "observer_b_c_kNm_per_rad_s"): ("observer_b_c", "float", (0.0, 1e4, False)),
    ("noise", "observer_F_c_kNm"): ("observer_F_c", "float", (0.0, 1e4, False)),
    ("noise", "observer_w_s_rad_s"): ("observer_w_s", "float", (0.0, 1.0, True)),
    ("noise", "observer_sigma_omega_rad_s"): ("observer_sigma_omega", "float", (0.0, 1.0, True)),
    ("noise", "observer_payload_sigma0_1000kg"): ("observer_payload_sigma0", "float",
                                                  (0.0, 100.0, True)),
    ("noise", "ripple_notch_f_Hz"): ("ripple_notch_f_Hz", "float", (0.0, 1e5, False)),
    ("noise", "ripple_notch_bandwidth_Hz"): ("ripple_notch_bandwidth_Hz", "float",
                                             (0.0, 100.0, True)),
    ("noise", "pressure_observer_f_Hz"): ("pressure_observer_f_Hz", "float", (0.0, 1e3, False)),
    ("noise", "pressure_observer_beta3_bar_per_s_per_Lmin"): ("pressure_observer_beta3", "float",
                                                              (0.0, 1e4, True)),
    ("noise", "valve_f_n_Hz"): ("valve_f_n_Hz", "float", (0.0, 1e4, True)),
    ("noise", "valve_zeta"): ("valve_zeta", "float", (0.0, 100.0, True)),
    ("noise", "Q_loss_C_im_Lmin_per_bar"): ("Q_loss_C_im", "float", (0.0, 1e3, False)),
    ("noise", "Q_loss_C_em_Lmin_per_bar"): ("Q_loss_C_em", "float", (0.0, 1e3, False)),
    ("noise", "robust_gain_max_Lmin_per_bar"): ("robust_gain_max", "float", (0.0, 1e6, False)),
    ("noise", "friction_feedforward"): ("friction_feedforward", "bool", None),
    ("noise", "disturbance_feedforward"): ("disturbance_feedforward", "bool", None),
    ("noise", "delay_prediction_max_ms"): ("delay_prediction_max_ms", "float",
                                           (0.0, 1e3, False)),
}
#: keys that may be left out (their dataclass defaults: ARC-N's conditioning off)
_OPTIONAL = {key for key in _SCHEMA if key[0] == "noise"}
_SECTIONS = {s for s, _ in _SCHEMA if s}
#: field name -> (kind, range), for code that sets single fields (sweeps, tuning)
FIELD_SPECS: dict[str, tuple[str, Range | None]] = {f: (k, r) for f, k, r in _SCHEMA.values()}
#: field name -> (table, key) in a parameter file (for code that writes parameter files)
FIELD_KEYS: dict[str, tuple[str, str]] = {f: sk for sk, (f, _, _) in _SCHEMA.items()}
SCALAR_KINDS = ("float", "int", "bool", "aw")


_KIND_TYPES: dict[str, type] = {"float": float, "int": int, "vec6": float, "bool": bool,
                                "str": str, "aw": str}


def _rule(field: str, kind: str, r: Range | None) -> Key:
    """The :class:`purekit.schema.Key` of a schema entry (a vec6's range is each element's)."""
    lo, hi, lo_open = r if r is not None else (-math.inf, math.inf, False)
    return Key(field, _KIND_TYPES[kind], lo, hi, lo_open=lo_open)


#: field name -> its rule (type and range)
RULES: dict[str, Key] = {f: _rule(f, k, r) for f, k, r in _SCHEMA.values()}


def _kind_text(kind: str, rule: Key) -> str:
    if kind == "vec6":
        bounds = rule.bounds_text()
        return f"a list of 6 finite numbers, each {bounds}" if bounds else "6 numbers"
    if kind == "aw":
        return "one of " + ", ".join(repr(m) for m in ANTI_WINDUP_MODES)
    return rule.describe()


def _convert(value: Any, kind: str, rule: Key, where: str) -> Any:
    if kind == "vec6":
        if not isinstance(value, list) or len(value) != 6 or not all(
                rule.accepts(x) for x in value):
            raise ControllerParamsError(message(where, _kind_text(kind, rule), value))
        return tuple(float(x) for x in value)
    if kind == "aw":
        if value not in ANTI_WINDUP_MODES:
            raise ControllerParamsError(message(where, _kind_text(kind, rule), value))
        return value
    return rule.check(value, where, ControllerParamsError)


def check_field(name: str, value: Any, where: str) -> Any:
    """``value`` for field ``name`` converted and checked by the file's rule (kind and
    range); :class:`ControllerParamsError` naming ``where`` otherwise."""
    return _convert(value, FIELD_SPECS[name][0], RULES[name], where)


def describe_field(name: str) -> str:
    """What field ``name`` accepts, in words (``"a finite number > 0 and <= 1"``)."""
    return _kind_text(FIELD_SPECS[name][0], RULES[name])


def _read(path: Path) -> dict[str, Any]:
    return read_toml(path, ControllerParamsError, "controller parameters")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _resolve(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """Read a file and, recursively, its ``base`` set; return the merged raw data."""
    if path in chain:
        raise ControllerParamsError(f"{path}: key 'base': circular base chain")
    data = _read(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ControllerParamsError(
            f"{path}: key 'base': expected a set name or file, got {base!r}"
        )
    base_path = set_file(base)
    if base_path is None:
        candidate = Path(base)
        if not candidate.is_absolute():
            candidate = path.parent / candidate
        if not candidate.is_file():
            raise ControllerParamsError(
                f"{path}: key 'base': unknown set {base!r}; allowed: "
                f"{', '.join(PARAM_SETS)} or an existing .toml file"
            )
        base_path = candidate
    return _merge(_resolve(base_path, (*chain, path)), data)


def _build(data: dict[str, Any], path: Path) -> ControllerParams:
    fields: dict[str, Any] = {"source": str(path)}
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in _SECTIONS:
                raise ControllerParamsError(
                    f"{path}: unknown table [{key}]; allowed: {', '.join(sorted(_SECTIONS))}"
                )
            for sub, v in value.items():
                spec = _SCHEMA.get((key, sub))
                if spec is None:
                    allowed = ", ".join(k for s, k in _SCHEMA if s == key)
                    raise ControllerParamsError(
                        f"{path}: unknown key '{key}.{sub}'; allowed in [{key}]: {allowed}"
                    )
                fields[spec[0]] = _convert(v, spec[1], RULES[spec[0]], f"{path}: key '{key}.{sub}'")
        else:
            spec = _SCHEMA.get(("", key))
            if spec is None:
                raise ControllerParamsError(
                    f"{path}: unknown top-level key '{key}'; allowed: base, name, description, "
                    f"and the tables {', '.join(sorted(_SECTIONS))}"
                )
            fields[spec[0]] = _convert(value, spec[1], RULES[spec[0]], f"{path}: key '{key}'")
    missing = [
        (f"{s}.{k}" if s else k) for (s, k), (f, _, _) in _SCHEMA.items()
        if f not in fields and (s, k) not in _OPTIONAL
    ]
    if missing:
        raise ControllerParamsError(f"{path}: missing key(s): {', '.join(missing)}")
    p = ControllerParams(**fields)
    check_consistency(p, path)
    return p


def check_consistency(p: ControllerParams, path: Path) -> None:
    """Relations between fields (bounds ordered, Nyquist, ...); raises ControllerParamsError."""
    for i, (lo, hi) in enumerate(zip(p.beta_min, p.beta_max, strict=True)):
        if not lo < hi:
            raise ControllerParamsError(
                f"{path}: key 'bounds.beta_min'/'bounds.beta_max': element {i + 1} needs "
                f"beta_min < beta_max, got {lo} >= {hi}"
            )
    if p.beta_min[2] <= 0.0:
        raise ControllerParamsError(
            f"{path}: key 'bounds.beta_min': element 3 (beta_e/V0 bound) must be > 0, "
            f"got {p.beta_min[2]}"
        )
    if p.beta_min[0] < 0.0 or p.beta_min[4] < 0.0:
        raise ControllerParamsError(
            f"{path}: key 'bounds.beta_min': elements 1 and 5 (payload terms) must be >= 0 so "
            "that I_c b3^ + I_cb b5^ > 0 (eq. 22)"
        )
    if not p.I_min < p.I_max:
        raise ControllerParamsError(
            f"{path}: keys 'bounds.I_min_1000kgm2' < 'bounds.I_max_1000kgm2' required, "
            f"got {p.I_min} and {p.I_max}"
        )
    if not p.i_deadband_mA < p.i_saturation_mA:
        raise ControllerParamsError(
            f"{path}: keys 'valve.i_deadband_mA' < 'valve.i_saturation_mA' required, "
            f"got {p.i_deadband_mA} and {p.i_saturation_mA}"
        )
    if p.Ps <= p.p_ref:
        raise ControllerParamsError(
            f"{path}: key 'valve.Ps_bar' must exceed 'valve.p_ref_bar', got {p.Ps} <= {p.p_ref}"
        )
    if not p.p_ref < p.p_relief - p.relief_margin:
        raise ControllerParamsError(
            f"{path}: keys 'limits.p_relief_bar' - 'limits.relief_margin_bar' must exceed "
            f"'valve.p_ref_bar', got {p.p_relief} - {p.relief_margin} <= {p.p_ref}"
        )
    nyquist = 0.5 / p.dt_s
    if p.observer_f_Hz >= nyquist:
        raise ControllerParamsError(
            f"{path}: key 'noise.observer_f_Hz' must be below the Nyquist frequency "
            f"{nyquist:g} Hz, got {p.observer_f_Hz}"
        )
    if p.svf_f_n_Hz >= nyquist:
        raise ControllerParamsError(
            f"{path}: key 'svf.f_n_Hz' must be below the Nyquist frequency {nyquist:g} Hz, "
            f"got {p.svf_f_n_Hz}"
        )
    if not p.delay_prediction_max_ms < 1e3 * p.dt_s:
        raise ControllerParamsError(
            f"{path}: key 'noise.delay_prediction_max_ms' must be below the control period "
            f"{1e3 * p.dt_s:g} ms, got {p.delay_prediction_max_ms}"
        )
    if p.disturbance_feedforward and not p.observer_f_Hz > 0.0:
        raise ControllerParamsError(
            f"{path}: key 'noise.disturbance_feedforward' needs the velocity observer whose "
            "disturbance it feeds forward: set 'noise.observer_f_Hz' > 0 (or turn it off)"
        )


def load_controller_params(name_or_path: str | Path = DEFAULT_SET) -> ControllerParams:
    """Load a parameter set by name (``"arc-n"``, ``"arc-paper"``, a former name of
    :data:`PARAM_ALIASES`) or from a TOML file.

    Raises:
        ControllerParamsError: unknown name, unreadable file, bad key or value (the message
        names the file, the key and what is allowed).
    """
    key = str(name_or_path)
    shipped = set_file(key)
    if shipped is not None:
        path = shipped
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ControllerParamsError(
                f"controller parameters {key!r}: no such set or file; allowed set names: "
                f"{', '.join(PARAM_SETS)}, or a path to a .toml file"
            )
    return _build(_resolve(path, ()), path)
