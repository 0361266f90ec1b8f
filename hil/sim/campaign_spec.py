"""A robustness campaign's request: the box of plant truths, the controllers, the scenario and
parameter set, and the digests of every input a row depends on (what a resume checks).

The box (:data:`DIMENSIONS`, option names as in ``hil campaign``): ``payload_1000kg`` (true
m_L), ``beta_e_scale`` (true bulk modulus / nominal), ``slope_deg``, ``inertia_scale`` (every
I_c and I_cb coefficient of the machine multiplied), ``sigma_omega`` [rad/s], ``sigma_p_bar``
[bar] (white noise on p1, p2, Ps), ``delay_ms`` (sample-to-valve delay, any value >= 0,
rounded to the plant step as the loop applies it). Without any range the default box
:data:`DEFAULT_BOX` is sampled (:mod:`hil.sim.campaign_variants`).

A run *passes* when ``rms_e_w <= bound`` (default :data:`DEFAULT_BOUND`) and neither flag of
:mod:`hil.sim.campaign_metrics` is set (docs/campaign.md). The rows:
:mod:`hil.sim.campaign_task`; files, resuming and distribution: :mod:`hil.sim.campaign_store`,
:func:`hil.sim.campaign_run.run_campaign`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.factory import CONTROLLER_KINDS
from controller.params import DEFAULT_SET, load_controller_params
from plant_emulator.machine import default_machine_truth
from plant_emulator.params import load_plant_params
from plant_emulator.scenario import SCENARIO_DIR, load_scenario

#: the tracking bound of the pass criterion [rad/s] (RMS e_w)
DEFAULT_BOUND = 5e-4
#: the rows' definitions (metrics, flags, sampling); part of the resume key, so a folder
#: written under other definitions is refused instead of mixed (bump on any change)
ROWS_VERSION = 1
#: most variants one campaign may have
MAX_VARIANTS = 1_000_000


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


#: the packages whose every ``.py`` file computes a row (the pure layers and their helpers:
#: purekit builds the per-step records); part of the code digest a resume checks
ROW_CODE_PACKAGES = ("controller", "plant_emulator", "purekit")
#: the modules outside :data:`ROW_CODE_PACKAGES` (hashed whole) whose code computes a row;
#: part of the code digest that a resume checks (:func:`code_digest`)
ROW_CODE_MODULES = ("hil.sim.campaign_spec", "hil.sim.campaign_variants",
                    "hil.sim.campaign_metrics", "hil.sim.campaign_task",
                    "hil.sim.compiled_loop", "hil.sim.loop", "hil.runs.collector")
#: what each entry of :attr:`CampaignSpec.inputs` is, for the message when one changed
INPUT_NAMES: dict[str, str] = {
    "params": "the controller parameters (--params: the values of the set or file)",
    "scenario": "the scenario (--scenario: its values)",
    "plant": "the plant parameters (plant_emulator/params.toml)",
    "machine": "the emulated machine (plant_emulator/machine.toml or the scenario's own)",
    "code": "the code that computes a row (controller/, plant_emulator/, purekit/, the batch "
            "loop)",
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
    """A digest of the source that computes a row: every ``.py`` file of the packages of
    :data:`ROW_CODE_PACKAGES` and the modules of :data:`ROW_CODE_MODULES`, with the version
    (once per process: the code that runs is the code that was imported)."""
    import importlib

    from hil import version

    files: list[Path] = []
    for name in ROW_CODE_PACKAGES:
        pkg_file = importlib.import_module(name).__file__ or ""
        files += sorted(Path(pkg_file).parent.rglob("*.py"))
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


def spec_json(spec: CampaignSpec) -> str:
    """The request as the JSON text a worker is given (keys sorted: one text per request)."""
    return json.dumps(spec.to_doc(), sort_keys=True)
