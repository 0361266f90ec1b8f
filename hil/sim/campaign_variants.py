"""A campaign's variants: every variant's plant truth, sampled from the request's box, and the
scenario that carries it (the controller keeps its nominal model and parameter set).

Sampling: seeded Latin hypercube over the given ranges (:func:`latin_hypercube`), or a full
grid over two of them with the others at the middle of their range (a 2-D slice through the
box). The values of the dimensions that are not varied are the scenario's own, so the
nominal variant is ``hil simulate``'s run. :func:`context` is what every run of a campaign
shares, built once per process (and refused when the process's inputs differ from the
request's).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.params import ControllerParams, load_controller_params
from hil.sim.campaign_spec import (
    DIMENSIONS,
    INPUT_NAMES,
    CampaignError,
    CampaignSpec,
    input_digests,
)
from plant_emulator.machine import MachineTruth, default_machine_truth, scaled_inertia
from plant_emulator.params import PlantParams, load_plant_params
from plant_emulator.scenario import Scenario, load_scenario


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
    beta_e: float  #: the plant's nominal bulk modulus [bar] (params.toml: beta_e_scale 1)
    machine: MachineTruth  #: the scenario's machine (its ``inertia_scale`` applied)
    variants: list[dict[str, float]] = field(repr=False)
    #: the shipped plant parameters, read once per process (every run's plant starts from
    #: them; reading the TOML per run cost ~9 % of a run)
    plant_params: PlantParams | None = field(default=None, repr=False)


def _nominal(scenario: Scenario, beta_e_nominal: float) -> dict[str, float]:
    """The scenario's own value of every dimension (its ``inertia_scale``, and its bulk
    modulus over the plant's nominal ``beta_e_nominal`` [bar]: the dimensions' meaning)."""
    beta_scale = 1.0 if scenario.beta_e is None else scenario.beta_e / beta_e_nominal
    return {"payload_1000kg": scenario.m_L, "beta_e_scale": beta_scale,
            "slope_deg": math.degrees(scenario.slope_rad),
            "inertia_scale": scenario.inertia_scale,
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
    plant_params = load_plant_params()
    beta_e = plant_params.beta_e
    nominal = _nominal(scenario, beta_e)
    return Context(spec, scenario, load_controller_params(spec.params), nominal, beta_e,
                   scenario.machine or default_machine_truth(), variants_of(spec, nominal),
                   plant_params)


def variant_seed(seed: int, variant: int) -> int:
    """The sensor-noise seed of a variant (the same for each controller of it)."""
    return int(np.random.SeedSequence([seed, variant]).generate_state(1)[0])


#: ``m`` with every inertia coefficient (I_c and I_cb terms) times ``scale``: the one
#: definition, shared with a scenario's ``inertia_scale``
scaled_machine = scaled_inertia


def variant_scenario(ctx: Context, variant: int, v: Mapping[str, float]) -> Scenario:
    """The scenario whose plant has the variant's truth (the nominal values keep the
    scenario's own numbers exactly, so the nominal variant is ``hil simulate``'s run)."""
    sc, nom = ctx.scenario, ctx.nominal
    changes: dict[str, Any] = {"name": f"{sc.name}#{variant}", "m_L": v["payload_1000kg"]}
    if v["slope_deg"] != nom["slope_deg"]:
        changes["slope_rad"] = math.radians(v["slope_deg"])
    if v["beta_e_scale"] != nom["beta_e_scale"]:  # the dimension: / the plant's nominal
        changes["beta_e"] = ctx.beta_e * v["beta_e_scale"]
    if v["inertia_scale"] != nom["inertia_scale"]:  # ... / the machine file's inertia
        changes["machine"] = scaled_inertia(ctx.machine,
                                            v["inertia_scale"] / nom["inertia_scale"])
        changes["inertia_scale"] = v["inertia_scale"]
    if (v["sigma_omega"], v["sigma_p_bar"]) != (nom["sigma_omega"], nom["sigma_p_bar"]):
        changes["sensors"] = dataclasses.replace(sc.sensors, sigma_omega=v["sigma_omega"],
                                                 sigma_p=v["sigma_p_bar"])
    return dataclasses.replace(sc, **changes)
