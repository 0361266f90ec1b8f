"""Robustness campaigns: the batch closed loop over a sampled box of plant truths.

Every *variant* changes the emulated machine's truth (payload, bulk modulus, ground slope,
every inertia coefficient of Table 2, sensor noise, loop delay) while the controller keeps
its nominal model and parameter set; every variant runs once per controller through
:func:`hil.sim.loop.closed_loop` (the one closed-loop core: RK4 plant at 0.5 ms, the
controller at 200 Hz with the supervisory limits, valve dynamics, sensors; compiled in one
call per run by :mod:`hil.sim.compiled_loop`, to the same bits), exactly as
``hil simulate`` runs it (:func:`hil.sim.batch.run_batch`: same scenario, seed and delay give
the same numbers; ``tests/hil/sim/test_campaign.py`` checks it).

The box (:data:`DIMENSIONS`, option names as in ``hil campaign``): ``payload_1000kg`` (true
m_L), ``beta_e_scale`` (true bulk modulus / nominal), ``slope_deg``, ``inertia_scale`` (every
I_c and I_cb coefficient of the machine multiplied), ``sigma_omega`` [rad/s], ``sigma_p_bar``
[bar] (white noise on p1, p2, Ps), ``delay_ms`` (sample-to-valve delay, any value >= 0,
rounded to the plant step as the loop applies it). Sampling: seeded Latin hypercube over the
given ranges (:func:`latin_hypercube`), or a full grid over two of them with the others at
the middle of their range (a 2-D slice through the box). Without any range the default box
:data:`DEFAULT_BOX` is sampled.

Per run the metrics of :class:`hil.runs.collector.Metrics` (same definitions, same
arithmetic) plus two flags (docs/campaign.md):

* ``chatter``: the spool command reverses with a large swing at least
  :data:`CHATTER_REVERSALS_PER_S` times per second on average: cut u (without its
  ``|u| <= 1e-9`` samples, as ``spool_sign_changes`` counts) into half-waves of one sign; a
  half-wave is large when its peak ``|u| >= CHATTER_PEAK`` (a quarter of the full opening);
  a *large reversal* is a sign change between two large half-waves (:func:`large_reversals`);
* ``unstable``: the loop did not stay bounded near the command: a non-finite e_w, p1, p2 or
  u, or ``max |e_w| >= UNSTABLE_MAX_E_W`` rad/s, or a line relief open for at least
  :data:`UNSTABLE_RELIEF_FRACTION` of the run.

A run *passes* when ``rms_e_w <= bound`` (default :data:`DEFAULT_BOUND`) and neither flag is
set. Files, resuming and distribution: :mod:`hil.sim.campaign_store`,
:func:`hil.sim.campaign_run.run_campaign`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.factory import CONTROLLER_KINDS, make_controller
from controller.limits import CommandLimiter
from controller.params import DEFAULT_SET, ControllerParams, load_controller_params
from hil.runs.collector import Metrics
from hil.runs.run import COLUMNS as ROW_COLUMNS
from hil.sim.compiled_loop import loop_rows
from plant_emulator.machine import MachineTruth, default_machine_truth
from plant_emulator.params import PlantParams, load_plant_params
from plant_emulator.plant import Plant
from plant_emulator.scenario import SCENARIO_DIR, Scenario, load_scenario
from plant_emulator.sensors import SensorModel

#: the tracking bound of the pass criterion [rad/s] (RMS e_w)
DEFAULT_BOUND = 5e-4
#: chatter: large spool reversals per second of run, and the peak |u| of a large half-wave
CHATTER_REVERSALS_PER_S = 2.0
CHATTER_PEAK = 0.25
#: unstable: largest |e_w| [rad/s] (half the paper's 0.5 rad/s command) and relief-open share
UNSTABLE_MAX_E_W = 0.25
UNSTABLE_RELIEF_FRACTION = 0.1
#: the rows' definitions (metrics, flags, sampling); part of the resume key, so a folder
#: written under other definitions is refused instead of mixed (bump on any change)
ROWS_VERSION = 1
#: most variants one campaign may have
MAX_VARIANTS = 1_000_000
#: runs (variant x controller) one task holds, about a second of work
RUNS_PER_TASK = 12
#: variants run first in the command's own process to time them (the first pays for loading
#: or compiling the loop, so the others are the ones timed); their rows are kept
CALIBRATION_VARIANTS = 4


class CampaignError(ValueError):
    """A campaign request cannot be run (the message names the option and what is allowed)."""

    user_error = True


@dataclass(frozen=True)
class Dimension:
    """One axis of the box: option name, unit, the physically admissible interval."""

    name: str  #: column name (the option without ``--``, ``_`` for ``-``)
    unit: str
    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    help: str = ""

    @property
    def option(self) -> str:
        return "--" + self.name.replace("_", "-")

    def admits(self, x: float) -> bool:
        return (math.isfinite(x) and (x > self.lo if self.lo_open else x >= self.lo)
                and (x < self.hi if self.hi_open else x <= self.hi))

    def allowed(self) -> str:
        return (f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                f"{')' if self.hi_open else ']'} {self.unit}")


DIMENSIONS: dict[str, Dimension] = {d.name: d for d in (
    Dimension("payload_1000kg", "1000 kg", 0.0, 100.0, help="true payload m_L"),
    Dimension("beta_e_scale", "x nominal", 0.0, 100.0, lo_open=True,
              help="true bulk modulus / the plant's nominal (2625 bar)"),
    Dimension("slope_deg", "deg", -90.0, 90.0, lo_open=True, hi_open=True,
              help="ground slope alpha"),
    Dimension("inertia_scale", "x nominal", 0.0, 100.0, lo_open=True,
              help="every I_c and I_cb coefficient of the emulated machine (Table 2)"),
    Dimension("sigma_omega", "rad/s", 0.0, 3.0, help="white noise on the measured omega"),
    Dimension("sigma_p_bar", "bar", 0.0, 100.0, help="white noise on p1, p2 and Ps"),
    Dimension("delay_ms", "ms", 0.0, 1000.0,
              help="sample-to-valve loop delay (rounded to the plant step)"),
)}

#: the box sampled when no range is given (see docs/campaign.md for the reasons)
DEFAULT_BOX: dict[str, tuple[float, float]] = {
    "payload_1000kg": (0.0, 6.0), "beta_e_scale": (0.5, 1.5), "slope_deg": (-10.0, 10.0),
    "inertia_scale": (0.8, 1.2), "sigma_omega": (0.0, 4e-4), "sigma_p_bar": (0.0, 0.4),
    "delay_ms": (0.0, 6.0),
}

#: results.parquet columns, in order
METRIC_COLUMNS = ("rms_e_w", "max_abs_e_w", "max_p1", "max_p2", "relief_open_s",
                  "spool_saturated_fraction", "spool_sign_changes", "chatter", "unstable",
                  "seconds")
COLUMNS: tuple[str, ...] = ("variant", "controller", *DIMENSIONS, *METRIC_COLUMNS)


# -- the request ------------------------------------------------------------------------------

def parse_range(dim: str, text: str) -> tuple[float, float]:
    """``"LO:HI"`` (or one number for a fixed value) for dimension ``dim``, checked."""
    d = DIMENSIONS[dim]
    parts = text.split(":")
    try:
        if len(parts) == 1:
            lo = hi = float(parts[0])
        elif len(parts) == 2:
            lo, hi = float(parts[0]), float(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise CampaignError(f"{d.option} {text!r}: expected LO:HI, two numbers "
                            f"(e.g. {d.option} 0:6)") from None
    for x in (lo, hi):
        if not d.admits(x):
            raise CampaignError(f"{d.option} {text!r}: {x:g} is outside {d.allowed()}")
    if lo > hi:
        raise CampaignError(f"{d.option} {text!r}: LO must be <= HI")
    return lo, hi


def parse_controllers(text: str) -> tuple[str, ...]:
    """``"arc,drc,pi"`` -> ``("arc", "drc", "pi")``, checked, duplicates refused."""
    names = [s.strip().lower() for s in text.split(",") if s.strip()]
    if not names:
        raise CampaignError(f"--controller {text!r}: give one or more of "
                            f"{', '.join(CONTROLLER_KINDS)}, comma-separated")
    for n in names:
        if n not in CONTROLLER_KINDS:
            raise CampaignError(f"--controller {text!r}: unknown controller {n!r}; allowed: "
                                f"{', '.join(CONTROLLER_KINDS)}")
    if len(set(names)) != len(names):
        raise CampaignError(f"--controller {text!r}: each controller at most once")
    return tuple(names)


#: the modules outside ``controller/`` and ``plant_emulator/`` (hashed whole) whose code
#: computes a row; part of the code digest that a resume checks (:func:`code_digest`)
ROW_CODE_MODULES = ("hil.sim.campaign", "hil.sim.compiled_loop", "hil.sim.loop",
                    "hil.runs.collector")
#: what each entry of :attr:`CampaignSpec.inputs` is, for the message when one changed
INPUT_NAMES: dict[str, str] = {
    "params": "the controller parameters (--params: the values of the set or file)",
    "scenario": "the scenario (--scenario: its values)",
    "plant": "the plant parameters (plant_emulator/params.toml)",
    "machine": "the emulated machine (plant_emulator/machine.toml or the scenario's own)",
    "code": "the code that computes a row (controller/, plant_emulator/, the batch loop)",
}


def _plain(x: Any) -> Any:
    """JSON for what :func:`dataclasses.asdict` leaves (arrays, mappings, paths)."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Mapping):
        return dict(x)
    return str(x)


def _value_digest(obj: Any) -> str:
    """A digest of a loaded parameter object's values (a frozen dataclass): what a run uses,
    not the file's bytes, so a comment edit keeps it and a base set's change is seen."""
    doc = dataclasses.asdict(obj)
    for label in ("source", "description"):  # where it came from, not what it is
        doc.pop(label, None)
    text = json.dumps(doc, sort_keys=True, default=_plain)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A digest of the source that computes a row: every ``.py`` file of ``controller/`` and
    ``plant_emulator/`` and the modules of :data:`ROW_CODE_MODULES`, with the version (once
    per process: the code that runs is the code that was imported)."""
    import importlib

    import controller
    import plant_emulator
    from hil import version

    files: list[Path] = []
    for pkg in (controller, plant_emulator):
        files += sorted(Path(pkg.__file__).parent.rglob("*.py"))
    files += [Path(importlib.import_module(m).__file__ or "") for m in ROW_CODE_MODULES]
    h = hashlib.sha256(version().encode())
    for f in files:
        h.update(f"{f.parent.name}/{f.name}".encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def input_digests(params: str, scenario: str) -> dict[str, str]:
    """The digests of everything a row depends on besides the request's own numbers: the
    loaded controller parameters, scenario, plant parameters and machine, and the code."""
    sc = load_scenario(scenario)
    return {"params": _value_digest(load_controller_params(params)),
            "scenario": _value_digest(sc), "plant": _value_digest(load_plant_params()),
            "machine": _value_digest(sc.machine or default_machine_truth()),
            "code": code_digest()}


def _scenario_digest(name_or_path: str) -> str:
    s = str(name_or_path)
    builtin = SCENARIO_DIR / f"{s}.toml"
    path = builtin if ("/" not in s and not s.endswith(".toml") and builtin.is_file()) \
        else Path(s)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that decides a campaign's rows (JSON: :meth:`to_doc` / :meth:`from_doc`)."""

    samples: int
    seed: int
    ranges: Mapping[str, tuple[float, float]]  #: dimension -> (lo, hi); only these vary
    controllers: tuple[str, ...] = ("arc", "drc", "pi")
    scenario: str = "paper-flat"
    params: str = DEFAULT_SET
    grid: tuple[str, str] | None = None
    plant_dt: float = 0.0005
    bound: float = DEFAULT_BOUND  #: only for the summary (may change on a resume)
    scenario_digest: str = ""
    #: digests of the inputs the rows depend on (:func:`input_digests`; keys: INPUT_NAMES)
    inputs: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.samples <= MAX_VARIANTS:
            raise CampaignError(f"--samples {self.samples}: must be 1 .. {MAX_VARIANTS}")
        if not 0 <= self.seed <= 2**32 - 1:
            raise CampaignError(f"--seed {self.seed}: must be an integer 0 .. 2^32 - 1")
        for name, (lo, hi) in self.ranges.items():
            if name not in DIMENSIONS:
                raise CampaignError(f"unknown dimension {name!r}; allowed: "
                                    f"{', '.join(DIMENSIONS)}")
            parse_range(name, f"{lo!r}:{hi!r}")
        if self.grid is not None:
            a, b = self.grid
            for g in (a, b):
                if g not in self.ranges:
                    raise CampaignError(
                        f"--grid {a},{b}: {g!r} needs its range option "
                        f"({DIMENSIONS[g].option if g in DIMENSIONS else 'unknown dimension'})")
            if a == b:
                raise CampaignError(f"--grid {a},{b}: name two different dimensions")
            if self.samples**2 > MAX_VARIANTS:
                raise CampaignError(f"--samples {self.samples} with --grid: the grid has "
                                    f"{self.samples}^2 variants, at most {MAX_VARIANTS}")
        if not (math.isfinite(self.bound) and self.bound > 0.0):
            raise CampaignError(f"--bound {self.bound!r}: must be a number > 0 [rad/s]")
        parse_controllers(",".join(self.controllers))

    @property
    def n_variants(self) -> int:
        return self.samples**2 if self.grid is not None else self.samples

    def to_doc(self) -> dict[str, Any]:
        return {"version": ROWS_VERSION, "samples": self.samples, "seed": self.seed,
                "ranges": {k: [lo, hi] for k, (lo, hi) in self.ranges.items()},
                "controllers": list(self.controllers), "scenario": self.scenario,
                "params": self.params, "grid": list(self.grid) if self.grid else None,
                "plant_dt": self.plant_dt, "bound": self.bound,
                "scenario_digest": self.scenario_digest, "inputs": dict(self.inputs)}

    @classmethod
    def from_doc(cls, doc: Mapping[str, Any]) -> CampaignSpec:
        if doc.get("version") != ROWS_VERSION:
            raise CampaignError(f"a campaign written under other row definitions (version "
                                f"{doc.get('version')!r}, this is {ROWS_VERSION})")
        return cls(samples=int(doc["samples"]), seed=int(doc["seed"]),
                   ranges={k: (float(v[0]), float(v[1])) for k, v in doc["ranges"].items()},
                   controllers=tuple(doc["controllers"]), scenario=str(doc["scenario"]),
                   params=str(doc["params"]),
                   grid=tuple(doc["grid"]) if doc.get("grid") else None,
                   plant_dt=float(doc["plant_dt"]), bound=float(doc["bound"]),
                   scenario_digest=str(doc.get("scenario_digest", "")),
                   inputs={str(k): str(v) for k, v in (doc.get("inputs") or {}).items()})

    def rows_key(self) -> dict[str, Any]:
        """What must match for finished rows to be reused (everything but the bound)."""
        doc = self.to_doc()
        doc.pop("bound")
        if self.inputs:  # the scenario's values are in there: a comment edit of its file
            doc.pop("scenario_digest")  # (a change of its bytes only) must not refuse
        return doc

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.rows_key(), sort_keys=True).encode()
                              ).hexdigest()[:16]


def make_spec(samples: int, seed: int, ranges: Mapping[str, tuple[float, float]],
              controllers: Sequence[str] = ("arc", "drc", "pi"), scenario: str = "paper-flat",
              params: str = DEFAULT_SET, grid: tuple[str, str] | None = None,
              plant_dt: float = 0.0005, bound: float = DEFAULT_BOUND) -> CampaignSpec:
    """A checked :class:`CampaignSpec` (the default box when ``ranges`` is empty)."""
    return CampaignSpec(samples=samples, seed=seed, ranges=dict(ranges or DEFAULT_BOX),
                        controllers=tuple(controllers), scenario=scenario, params=params,
                        grid=grid, plant_dt=plant_dt, bound=bound,
                        scenario_digest=_scenario_digest(scenario),
                        inputs=input_digests(params, scenario))


# -- sampling ---------------------------------------------------------------------------------

def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, d)`` points in ``[0, 1)^d``, one in each of the n strata of every axis."""
    u = np.empty((n, d))
    for j in range(d):
        u[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return u


@dataclass(frozen=True)
class Context:
    """What every run of a campaign shares (built once per process)."""

    spec: CampaignSpec
    scenario: Scenario
    params: ControllerParams
    nominal: dict[str, float]  #: the value of every dimension when it is not varied
    beta_e: float  #: the plant's nominal bulk modulus [bar]
    machine: MachineTruth
    variants: list[dict[str, float]] = field(repr=False)
    #: the shipped plant parameters, read once per process (every run's plant starts from
    #: them; reading the TOML per run cost ~9 % of a run)
    plant_params: PlantParams | None = field(default=None, repr=False)


def _nominal(scenario: Scenario) -> dict[str, float]:
    return {"payload_1000kg": scenario.m_L, "beta_e_scale": 1.0,
            "slope_deg": math.degrees(scenario.slope_rad), "inertia_scale": 1.0,
            "sigma_omega": scenario.sensors.sigma_omega,
            "sigma_p_bar": scenario.sensors.sigma_p, "delay_ms": 0.0}


def variants_of(spec: CampaignSpec, nominal: Mapping[str, float]) -> list[dict[str, float]]:
    """Every variant's value of every dimension (deterministic in the spec)."""
    step_ms = spec.plant_dt * 1e3
    names = [d for d in DIMENSIONS if d in spec.ranges]
    n = spec.n_variants
    table = np.empty((n, len(names)))
    if spec.grid is None:
        u = latin_hypercube(n, len(names), np.random.default_rng(spec.seed))
        for j, name in enumerate(names):
            lo, hi = spec.ranges[name]
            table[:, j] = lo + u[:, j] * (hi - lo)
    else:
        a, b = spec.grid
        axes = {g: np.linspace(*spec.ranges[g], spec.samples) for g in (a, b)}
        ga, gb = np.meshgrid(axes[a], axes[b], indexing="ij")
        for j, name in enumerate(names):
            lo, hi = spec.ranges[name]
            table[:, j] = (ga.ravel() if name == a else gb.ravel() if name == b
                           else 0.5 * (lo + hi))
    out = []
    for row in table.tolist():
        v = dict(nominal)
        v.update(zip(names, row, strict=True))
        # the loop applies whole plant steps: report the delay that ran
        v["delay_ms"] = round(v["delay_ms"] / step_ms) * step_ms
        out.append(v)
    return out


@functools.lru_cache(maxsize=4)
def context(spec_json: str) -> Context:
    """The shared part of the runs of a campaign (cached per process).

    A process whose inputs differ from the request's (:attr:`CampaignSpec.inputs`: a Dask
    worker on another checkout, a file edited since the command started) refuses with a
    :class:`CampaignError` instead of computing rows of another campaign."""
    spec = CampaignSpec.from_doc(json.loads(spec_json))
    if spec.inputs:
        here = input_digests(spec.params, spec.scenario)
        changed = [INPUT_NAMES.get(k, k) for k in spec.inputs if here.get(k) != spec.inputs[k]]
        if changed:
            import socket

            raise CampaignError(
                f"a process on {socket.gethostname()} (pid {os.getpid()}) has other inputs "
                f"than the campaign was started with: {'; '.join(changed)}; run every worker "
                "from the same checkout and files, and leave them unchanged while it runs")
    scenario = load_scenario(spec.scenario)
    nominal = _nominal(scenario)
    plant_params = load_plant_params()
    beta_e = scenario.beta_e if scenario.beta_e is not None else plant_params.beta_e
    return Context(spec, scenario, load_controller_params(spec.params), nominal, beta_e,
                   scenario.machine or default_machine_truth(), variants_of(spec, nominal),
                   plant_params)


def spec_json(spec: CampaignSpec) -> str:
    return json.dumps(spec.to_doc(), sort_keys=True)


def variant_seed(seed: int, variant: int) -> int:
    """The sensor-noise seed of a variant (the same for each controller of it)."""
    return int(np.random.SeedSequence([seed, variant]).generate_state(1)[0])


def scaled_machine(m: MachineTruth, scale: float) -> MachineTruth:
    """``m`` with every inertia coefficient (I_c and I_cb terms) times ``scale``."""
    return dataclasses.replace(m, I_c=tuple((c * scale, i, j) for c, i, j in m.I_c),
                               I_cb=tuple((c * scale, i, j) for c, i, j in m.I_cb))


def variant_scenario(ctx: Context, variant: int, v: Mapping[str, float]) -> Scenario:
    """The scenario whose plant has the variant's truth (the nominal values keep the
    scenario's own numbers exactly, so the nominal variant is ``hil simulate``'s run)."""
    sc, nom = ctx.scenario, ctx.nominal
    changes: dict[str, Any] = {"name": f"{sc.name}#{variant}", "m_L": v["payload_1000kg"]}
    if v["slope_deg"] != nom["slope_deg"]:
        changes["slope_rad"] = math.radians(v["slope_deg"])
    if v["beta_e_scale"] != 1.0:
        changes["beta_e"] = ctx.beta_e * v["beta_e_scale"]
    if v["inertia_scale"] != 1.0:
        changes["machine"] = scaled_machine(ctx.machine, v["inertia_scale"])
    if (v["sigma_omega"], v["sigma_p_bar"]) != (nom["sigma_omega"], nom["sigma_p_bar"]):
        changes["sensors"] = dataclasses.replace(sc.sensors, sigma_omega=v["sigma_omega"],
                                                 sigma_p=v["sigma_p_bar"])
    return dataclasses.replace(sc, **changes)


# -- one run ----------------------------------------------------------------------------------

def large_reversals(u: np.ndarray) -> int:
    """Sign changes of the spool command between two *large* half-waves: the series without
    its ``|u| <= 1e-9`` samples, cut where the sign changes; a half-wave is large when its
    peak ``|u| >= CHATTER_PEAK`` (so a large reversal swings at least ``2 CHATTER_PEAK``)."""
    nz = u[np.abs(u) > 1e-9]
    if nz.size < 2:
        return 0
    starts = np.concatenate(([0], np.flatnonzero(np.sign(nz[1:]) != np.sign(nz[:-1])) + 1))
    big = np.maximum.reduceat(np.abs(nz), starts) >= CHATTER_PEAK
    return int(np.count_nonzero(big[1:] & big[:-1]))


def run_metrics(e_w: np.ndarray, p1: np.ndarray, p2: np.ndarray, u: np.ndarray,
                relief_open_s: float, duration_s: float) -> dict[str, Any]:
    """The row's metrics from the per-period series (definitions: module doc; the shared
    ones computed by :class:`hil.runs.collector.Metrics`, as for ``hil simulate``)."""
    n = e_w.shape[0]
    finite = bool(np.all(np.isfinite(e_w)) and np.all(np.isfinite(p1))
                  and np.all(np.isfinite(p2)) and np.all(np.isfinite(u)))
    acc = Metrics()  # the shared figures, with the run collector's arithmetic
    acc.add_block(e_w, p1, p2, np.zeros(n), u, ())
    shared = acc.as_dict(relief_open_s)
    rms = float(shared["rms_e_w"])
    max_abs = float(shared["max_abs_e_w"]) if finite else math.nan
    chatter = bool(large_reversals(u) >= CHATTER_REVERSALS_PER_S * duration_s)
    unstable = bool(not finite or max_abs >= UNSTABLE_MAX_E_W
                    or relief_open_s >= UNSTABLE_RELIEF_FRACTION * duration_s)
    return {
        "rms_e_w": rms, "max_abs_e_w": max_abs,
        "max_p1": shared["max_p1"] if finite else math.nan,
        "max_p2": shared["max_p2"] if finite else math.nan,
        "relief_open_s": float(relief_open_s),
        "spool_saturated_fraction": shared["spool_saturated_fraction"],
        "spool_sign_changes": shared["spool_sign_changes"], "chatter": chatter,
        "unstable": unstable,
    }


_E_W, _P1, _P2, _U = (ROW_COLUMNS.index(c) for c in ("e_w", "p1", "p2", "u"))


def run_one(ctx: Context, variant: int, controller: str) -> dict[str, Any]:
    """One row: ``controller`` on the variant's plant through the batch closed loop."""
    v = ctx.variants[variant]
    sc = variant_scenario(ctx, variant, v)
    p = ctx.params
    plant = Plant.from_scenario(sc, params=ctx.plant_params, dt=ctx.spec.plant_dt)
    sensors = SensorModel(sc.sensors, seed=variant_seed(ctx.spec.seed, variant))
    ctrl = make_controller(controller, p)
    t0 = time.perf_counter()
    rows = np.concatenate(list(loop_rows(sc, plant, sensors, ctrl, p.dt_s,
                                         delay=v["delay_ms"] * 1e-3, limiter=CommandLimiter(p))))
    seconds = time.perf_counter() - t0
    m = run_metrics(rows[:, _E_W], rows[:, _P1], rows[:, _P2], rows[:, _U],
                    plant.relief_open_time_s, (rows.shape[0] - 1) * p.dt_s)
    return {"variant": variant, "controller": controller, **v, **m, "seconds": seconds}


def run_task(spec_text: str, variants: Sequence[int]) -> list[dict[str, Any]]:
    """A task of a campaign (what a worker process or a Dask worker runs): every controller
    on each of ``variants``; returns their rows."""
    ctx = context(spec_text)
    return [run_one(ctx, k, c) for k in variants for c in ctx.spec.controllers]
