"""One run and one task of a campaign: what the command's process, a local worker process or
a Dask worker computes.

Every variant runs once per controller through :func:`hil.sim.loop.closed_loop` (the one
closed-loop core: RK4 plant at 0.5 ms, the controller at 200 Hz with the supervisory limits,
valve dynamics, sensors; compiled in one call per run by :mod:`hil.sim.compiled_loop`, to the
same bits), exactly as ``hil simulate`` runs it (:func:`hil.sim.batch.run_batch`: same
scenario, seed and delay give the same numbers; ``tests/hil/sim/test_campaign.py`` checks it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from controller.factory import make_controller
from controller.limits import CommandLimiter
from hil.runs.run import COLUMNS as ROW_COLUMNS
from hil.sim.campaign_metrics import run_metrics
from hil.sim.campaign_variants import Context, context, variant_scenario, variant_seed
from hil.sim.compiled_loop import loop_rows
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel

_E_W, _P1, _P2, _U = (ROW_COLUMNS.index(c) for c in ("e_w", "p1", "p2", "u"))


def run_one(ctx: Context, variant: int, controller: str) -> dict[str, Any]:
    """One row: ``controller`` on the variant's plant through the batch closed loop."""
    return run_variant(ctx, variant, (controller,))[0]


def run_variant(ctx: Context, variant: int, controllers: Sequence[str]) -> list[dict[str, Any]]:
    """The rows of ``controllers`` on one variant, in order: each on a fresh plant of the
    variant's truth and fresh sensors of its seed, as :func:`run_one` runs it. What depends
    only on the variant is built once: its scenario and plant parameters here, and the
    plant's link-motion grids are computed by the first run and shared with the others
    (:mod:`plant_emulator.plant`'s grid cache)."""
    v = ctx.variants[variant]
    sc = variant_scenario(ctx, variant, v)
    p = ctx.params
    seed = variant_seed(ctx.spec.seed, variant)
    delay = v["delay_ms"] * 1e-3
    truth = Plant.scenario_params(sc, ctx.plant_params)
    out = []
    for controller in controllers:
        plant = Plant(truth, sc.links, ctx.spec.plant_dt, machine=sc.machine)
        sensors = SensorModel(sc.sensors, seed=seed)
        ctrl = make_controller(controller, p)
        t0 = time.perf_counter()
        blocks = list(loop_rows(sc, plant, sensors, ctrl, p.dt_s, delay=delay,
                                limiter=CommandLimiter(p)))
        rows = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
        seconds = time.perf_counter() - t0
        m = run_metrics(rows[:, _E_W], rows[:, _P1], rows[:, _P2], rows[:, _U],
                        plant.relief_open_time_s, (rows.shape[0] - 1) * p.dt_s)
        out.append({"variant": variant, "controller": controller, **v, **m,
                    "seconds": seconds})
    return out


def run_task(spec_text: str, variants: Sequence[int]) -> list[dict[str, Any]]:
    """A task of a campaign (what a worker process or a Dask worker runs): every controller
    on each of ``variants``; returns their rows."""
    ctx = context(spec_text)
    return [r for k in variants for r in run_variant(ctx, k, ctx.spec.controllers)]
