"""Design-parameter search for ARC-N under a sensor noise model (``hil tune``; docs/tuning.md §5).

Every candidate is a grid point of :data:`DEFAULT_GRID` (or the caller's grid) applied on a
base parameter set. It runs the batch closed loop (:func:`hil.sim.batch.run_batch`) on every
scenario x seed with the scenario's sensors replaced by the named preset and the given loop
delay, and once per scenario with ideal sensors. Figures (units: rad/s, count, fraction, s):

* ``rms``: the worst scenario's mean over seeds of RMS true e_w (noisy sensors) divided by
  that scenario's goal (``goals``; a scenario without a goal counts in rad/s), so flat
  ground and slope weigh by their own goals (<= 1: the mean meets every goal);
* ``valve_activity``: mean number of spool sign changes per run (noisy sensors);
* feasibility: spool never saturated, relief never open (noisy and ideal), and the ideal-
  sensor RMS of every scenario within ``ideal_tolerance`` (5 %) of the reference controller's
  (ARC with the reference set, by default the paper's ARC ``arc-paper``, ideal sensors,
  same delay) — "no worse with good sensors".

With ``margin_s`` > 0 a candidate must also keep the spool out of saturation and the relief
shut with ``margin_s`` more loop delay (first seed): the phase budget of the observers and
the gains. A candidate *meets the goals* when every seed's RMS is within its scenario's goal
(``goals``: the issue states them as limits, not as something to minimise);
``meets_sign_goal`` says whether, in addition, no run has more valve sign changes than the
reference with ideal sensors.

The Pareto front is taken over the feasible candidates (both objectives minimised). The
chosen candidate is the one with the least valve activity among those that meet the goals
(RMS breaks ties); if none does, the least valve activity among the front's points whose
``rms`` is within ``rms_slack`` (1 %) of the front's best.
Deterministic: the same grid, seeds and scenarios give the same rows.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from controller.params import (
    FIELD_KEYS,
    PAPER_SET,
    ControllerParams,
    check_field,
    load_controller_params,
)
from hil.sim.batch import run_batch
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorConfig

#: the reference of "no worse with good sensors" and the base of ARC-N's set files: the
#: paper's ARC law on raw measurements
REFERENCE_SET = PAPER_SET

OBJECTIVES = ("rms", "valve_activity")

#: the searched design parameters of ARC-N and their candidate values
DEFAULT_GRID: dict[str, tuple[object, ...]] = {
    "observer_f_Hz": (1.0, 1.1, 1.25),  # velocity observer bandwidth [Hz]
    "k_w": (75.0, 80.0, 85.0, 90.0),  # velocity feedback gain, eq. (14) [1/s]
    "u_reversal_band": (0.02, 0.03, 0.04),  # valve reversal hysteresis [-]
    "pressure_observer_f_Hz": (1.0, 1.6, 2.5),  # load-pressure observer correction [Hz]
}
#: the issue's goals: largest RMS true e_w per scenario [rad/s] (machine sensors, 2 ms)
DEFAULT_GOALS: dict[str, float] = {"paper-flat": 3.5e-4, "paper-slope": 4.5e-4}


class TuneError(ValueError):
    """Bad tune request (unknown parameter or objective, empty grid)."""

    user_error = True


@dataclass(frozen=True)
class Candidate:
    """One grid point's results (figures in the module doc)."""

    index: int
    values: dict[str, object]
    rms: float  #: worst scenario's mean RMS e_w / its goal, noisy sensors [-] (module doc)
    valve_activity: float  #: mean spool sign changes per run, noisy sensors
    feasible: bool
    reasons: tuple[str, ...]  #: why not feasible
    per_scenario: dict[str, dict[str, Any]]  #: scenario -> figures (noisy means, ideal)
    meets_goals: bool = False  #: every seed within its scenario's RMS goal
    meets_sign_goal: bool = False  #: and no more valve sign changes than the reference
    pareto: bool = False

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def parse_objectives(text: str) -> tuple[str, ...]:
    """``"rms,valve_activity"`` -> the names; ``rms`` must be among them."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [n for n in names if n not in OBJECTIVES]
    if bad or "rms" not in names or len(set(names)) != len(names):
        raise TuneError(f"--objective {text!r}: give rms and optionally valve_activity, "
                        f"comma-separated (allowed: {', '.join(OBJECTIVES)})")
    return names


def check_grid(grid: Mapping[str, Sequence[object]]) -> dict[str, tuple[object, ...]]:
    """Each value checked by the parameter file's rule for its field."""
    out: dict[str, tuple[object, ...]] = {}
    fields = {f.name for f in dataclasses.fields(ControllerParams)}
    for name, values in grid.items():
        if name not in fields or name in ("name", "description", "source"):
            raise TuneError(f"unknown design parameter {name!r}")
        if not values:
            raise TuneError(f"design parameter {name!r}: no values")
        out[name] = tuple(check_field(name, v, f"tune grid {name}") for v in values)
    return out


def with_sensors(sc: Scenario, sensors: SensorConfig) -> Scenario:
    """``sc`` with its sensors replaced."""
    return dataclasses.replace(sc, sensors=sensors)


def _figures(run_metrics: dict[str, Any]) -> tuple[float, float, float, int]:
    m = run_metrics
    return (float(m["rms_e_w"]), float(m["spool_saturated_fraction"]),
            float(m["relief_open_s"]), int(m["spool_sign_changes"]))


def reference(scenarios: Sequence[Scenario], params: ControllerParams, delay_s: float,
              plant_dt: float) -> dict[str, dict[str, float]]:
    """The reference controller's ideal-sensor figures per scenario: ``rms_e_w`` [rad/s]
    and ``sign_changes``."""
    ideal = SensorConfig()
    out = {}
    for sc in scenarios:
        r, _sat, _rel, sign = _figures(run_batch(with_sensors(sc, ideal), "arc", params,
                                                 plant_dt=plant_dt, delay_s=delay_s).metrics)
        out[sc.name] = {"rms_e_w": r, "sign_changes": float(sign)}
    return out


def evaluate(params: ControllerParams, scenarios: Sequence[Scenario], sensors: SensorConfig,
             seeds: Sequence[int], delay_s: float, ref: Mapping[str, Mapping[str, float]],
             ideal_tolerance: float = 0.05, plant_dt: float = 0.0005, margin_s: float = 0.0,
             goals: Mapping[str, float] | None = None
             ) -> tuple[float, float, bool, tuple[str, ...], dict[str, dict[str, Any]], bool,
                        bool]:
    """``(rms, valve_activity, feasible, reasons, per_scenario, meets_goals,
    meets_sign_goal)`` of one parameter set (module doc; ``goals``: scenario -> largest RMS
    e_w [rad/s])."""
    goals = goals or {}
    met = True
    sign_met = True
    per: dict[str, dict[str, Any]] = {}
    reasons: list[str] = []
    sign_total = 0
    n_runs = 0
    for sc in scenarios:
        rms_s, sat_s, rel_s, sign_s = [], [], [], []
        for seed in seeds:
            r, sat, rel, sign = _figures(run_batch(with_sensors(sc, sensors), "arc", params,
                                                   plant_dt=plant_dt, seed=seed,
                                                   delay_s=delay_s).metrics)
            rms_s.append(r)
            sat_s.append(sat)
            rel_s.append(rel)
            sign_s.append(sign)
        ri, sati, reli, signi = _figures(run_batch(with_sensors(sc, SensorConfig()), "arc",
                                                   params, plant_dt=plant_dt,
                                                   delay_s=delay_s).metrics)
        sign_total += sum(sign_s)
        n_runs += len(seeds)
        mean = sum(rms_s) / len(rms_s)
        per[sc.name] = {"rms_e_w_mean": mean, "rms_e_w_max": max(rms_s),
                        "rms_e_w_per_seed": rms_s, "spool_saturated_max": max(sat_s),
                        "relief_open_s_max": max(rel_s), "sign_changes_per_seed": sign_s,
                        "ideal_rms_e_w": ri, "ideal_sign_changes": signi,
                        "reference_ideal_rms_e_w": ref[sc.name]["rms_e_w"],
                        "reference_ideal_sign_changes": ref[sc.name]["sign_changes"]}
        if margin_s > 0.0:  # the phase budget: still no saturation/relief with more delay
            rm, satm, relm, _ = _figures(run_batch(with_sensors(sc, sensors), "arc", params,
                                                   plant_dt=plant_dt, seed=seeds[0],
                                                   delay_s=delay_s + margin_s).metrics)
            per[sc.name]["margin_rms_e_w"] = rm
            if satm > 0.0 or relm > 0.0:
                reasons.append(f"{sc.name}: saturates/relief with "
                               f"{(delay_s + margin_s) * 1e3:g} ms delay")
        goal = goals.get(sc.name)
        if goal is not None and not max(rms_s) <= goal:
            met = False
        if max(sign_s) > ref[sc.name]["sign_changes"]:
            sign_met = False
        if not all(math.isfinite(x) for x in rms_s):
            reasons.append(f"{sc.name}: not finite")
        if max(sat_s) > 0.0 or sati > 0.0:
            reasons.append(f"{sc.name}: spool saturated")
        if max(rel_s) > 0.0 or reli > 0.0:
            reasons.append(f"{sc.name}: relief opened")
        r_ref = ref[sc.name]["rms_e_w"]
        if not ri <= (1.0 + ideal_tolerance) * r_ref:
            reasons.append(f"{sc.name}: ideal-sensor RMS {ri:.3e} > "
                           f"{1.0 + ideal_tolerance:g} x {r_ref:.3e}")
    rms = max(v["rms_e_w_mean"] / goals.get(name, 1.0) for name, v in per.items())
    activity = sign_total / n_runs
    ok = not reasons
    return rms, activity, ok, tuple(reasons), per, met and ok, sign_met and met and ok


def pareto_front(points: Sequence[tuple[float, float]]) -> list[bool]:
    """Which points no other point dominates (both coordinates minimised)."""
    out = []
    for i, (a, b) in enumerate(points):
        dominated = any((c <= a and d <= b and (c < a or d < b))
                        for j, (c, d) in enumerate(points) if j != i)
        out.append(not dominated)
    return out


def grid_points(grid: Mapping[str, Sequence[object]]) -> list[dict[str, object]]:
    """Every combination of the grid, in a fixed order."""
    keys = list(grid)
    return [dict(zip(keys, vals, strict=True)) for vals in itertools.product(*grid.values())]


def tune(base: ControllerParams, grid: Mapping[str, Sequence[object]],
         scenarios: Sequence[Scenario], sensors: SensorConfig, seeds: Sequence[int],
         delay_s: float, objectives: Sequence[str] = OBJECTIVES,
         reference_params: ControllerParams | None = None, ideal_tolerance: float = 0.05,
         plant_dt: float = 0.0005, on_progress: Callable[[float], None] | None = None,
         margin_s: float = 0.0, goals: Mapping[str, float] | None = None,
         rms_slack: float = 0.01
         ) -> tuple[list[Candidate], int | None, dict[str, dict[str, float]]]:
    """Search ``grid`` on ``base`` (module doc). Returns the candidates (Pareto flags set),
    the index of the chosen one (None if no candidate is feasible) and the reference RMS."""
    grid = check_grid(grid)
    if not seeds:
        raise TuneError("give at least one seed")
    ref_p = reference_params or load_controller_params(REFERENCE_SET)
    ref = reference(scenarios, ref_p, delay_s, plant_dt)
    points = grid_points(grid)
    cands: list[Candidate] = []
    for i, values in enumerate(points):
        p = dataclasses.replace(base, **values)  # type: ignore[arg-type]
        rms, act, ok, why, per, met, sign_met = evaluate(
            p, scenarios, sensors, seeds, delay_s, ref, ideal_tolerance, plant_dt, margin_s,
            goals)
        cands.append(Candidate(i, values, rms, act, ok, why, per, met, sign_met))
        if on_progress is not None:
            on_progress((i + 1) / len(points))
    feasible = [c for c in cands if c.feasible]
    use_activity = "valve_activity" in objectives
    flags = pareto_front([(c.rms, c.valve_activity if use_activity else 0.0)
                          for c in feasible])
    front = {c.index for c, f in zip(feasible, flags, strict=True) if f}
    cands = [dataclasses.replace(c, pareto=c.index in front) for c in cands]
    pool = [c for c in cands if c.meets_goals]
    if not pool:
        front_pts = [c for c in cands if c.pareto]
        best = min((c.rms for c in front_pts), default=math.inf)
        pool = [c for c in front_pts if c.rms <= (1.0 + rms_slack) * best]
    chosen = min(pool, key=lambda c: (c.valve_activity, c.rms), default=None)
    return cands, (chosen.index if chosen is not None else None), ref


# -- outputs ------------------------------------------------------------------------------------


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def parameter_file(base: ControllerParams, values: Mapping[str, object], name: str,
                   header: str, base_set: str = REFERENCE_SET) -> str:
    """A parameter file ``base = base_set`` that sets every field of ``base`` (the tune's
    base set with the chosen values applied) that differs from ``base_set``'s, by section."""
    p = dataclasses.replace(base, **values)  # type: ignore[arg-type]
    ref = load_controller_params(base_set)
    by_section: dict[str, list[str]] = {}
    for f in dataclasses.fields(ControllerParams):
        if f.name in ("name", "description", "source"):
            continue
        v, r = getattr(p, f.name), getattr(ref, f.name)
        if v == r:
            continue
        section, key = FIELD_KEYS[f.name]
        by_section.setdefault(section, []).append(f"{key} = {_toml_value(v)}")
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += ["", f'base = "{base_set}"', f'name = "{name}"',
              f'description = "{name}: chosen by hil tune (ARC-N, docs/tuning.md §5)"']
    for section in sorted(by_section):
        lines += ["", f"[{section}]", *by_section[section]]
    return "\n".join(lines) + "\n"


def pareto_markdown(cands: Sequence[Candidate], chosen: int | None,
                    keys: Sequence[str]) -> str:
    """The candidates as a Markdown table, Pareto front first (rms ascending)."""
    names = list(cands[0].per_scenario) if cands else []
    head = ("| # | " + " | ".join(keys) + " | RMS / goal | "
            + " | ".join(f"RMS e_w {n} per seed [rad/s]" for n in names)
            + " | valve sign changes / run | feasible | goals met | Pareto | chosen |")
    lines = [head, "|" + "---|" * (len(keys) + 7 + len(names))]
    order = sorted(cands, key=lambda c: (c.index != chosen, not c.pareto, not c.meets_goals,
                                         not c.feasible, c.rms))
    for c in order:
        vals = " | ".join(f"{c.values[k]:g}" if isinstance(c.values[k], float)
                          else str(c.values[k]) for k in keys)
        why = "yes" if c.feasible else "no: " + "; ".join(c.reasons)
        per = " | ".join(", ".join(f"{x:.2e}" for x in c.per_scenario[n]["rms_e_w_per_seed"])
                         for n in names)
        goal = ("yes, and sign changes" if c.meets_sign_goal
                else ("yes" if c.meets_goals else ""))
        lines.append(f"| {c.index} | {vals} | {c.rms:.3f} | {per} | {c.valve_activity:.1f} | "
                     f"{why} | {goal} | {'yes' if c.pareto else ''} | "
                     f"{'**yes**' if c.index == chosen else ''} |")
    return "\n".join(lines) + "\n"


def plot_pareto(cands: Sequence[Candidate], chosen: int | None, path: Any, title: str) -> None:
    """Tracking (RMS e_w) against valve activity; the front joined, the choice marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.runs.plots import save_png

    fig, ax = plt.subplots(figsize=(8.0, 5.5))
    inf = [c for c in cands if not c.feasible and math.isfinite(c.rms)]
    fea = [c for c in cands if c.feasible]
    front = sorted((c for c in cands if c.pareto), key=lambda c: c.valve_activity)
    if inf:
        ax.scatter([c.valve_activity for c in inf], [c.rms for c in inf], marker="x",
                   color="0.6", label="not feasible")
    if fea:
        ax.scatter([c.valve_activity for c in fea], [c.rms for c in fea], color="C0",
                   label="feasible")
    if front:
        ax.plot([c.valve_activity for c in front], [c.rms for c in front], "o-", color="C1",
                label="Pareto front")
    for c in cands:
        if c.index == chosen:
            ax.scatter([c.valve_activity], [c.rms], s=160, facecolors="none",
                       edgecolors="C3", linewidths=2, label="chosen")
    ax.set_xlabel("valve sign changes per 10 s run")
    ax.set_ylabel("RMS true e_w / goal, worst scenario, mean over seeds [-]")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    save_png(fig, path, dpi=120)
    plt.close(fig)
