"""A campaign task's runs share what depends only on the variant (its scenario, the plant's
parameters and link-motion grid): a variant's controllers build or compute them once, and
the rows are those computed without sharing, to the last bit."""

from __future__ import annotations

import collections
from pathlib import Path

import pytest

from hil.sim import campaign_task
from hil.sim.campaign_spec import make_spec, spec_json
from hil.sim.campaign_task import run_one, run_task, run_variant
from hil.sim.campaign_variants import context
from plant_emulator import plant as pplant
from plant_emulator.jit import compiled_kernels
from tests.hil.sim.test_campaign import comparable, short_scenario

pytestmark = pytest.mark.skipif(compiled_kernels() is None,
                                reason="numba switched off or missing")

#: the short scenario's length [s]: 2400 plant steps, the grid's chunks 0, 1 and 2
DURATION_S = 1.2
CHUNKS_PER_RUN = 3
VARIANTS = 3


def test_a_variants_controllers_share_the_grid_and_the_rows_stay(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec = make_spec(VARIANTS, 7, {}, scenario=short_scenario(tmp_path, DURATION_S))
    text = spec_json(spec)
    computed: list[int] = []
    real = pplant.grid_from_rows

    def counting(*args):  # type: ignore[no-untyped-def]
        computed.append(1)
        return real(*args)

    monkeypatch.setattr(pplant, "grid_from_rows", counting)

    def rows(share: bool) -> list[dict]:
        monkeypatch.setattr(pplant, "_GRID_CACHE", collections.OrderedDict())
        monkeypatch.setattr(pplant, "_STACK_CACHE", collections.OrderedDict())
        monkeypatch.setattr(pplant, "GRID_CACHE_CHUNKS", 64 if share else 0)
        monkeypatch.setattr(pplant, "GRID_STACKS_CACHED", 2 if share else 0)
        computed.clear()
        return comparable(run_task(text, range(VARIANTS)))

    shared = rows(share=True)
    assert len(computed) == VARIANTS * CHUNKS_PER_RUN  # once per variant, not per controller
    alone = rows(share=False)
    assert len(computed) >= VARIANTS * CHUNKS_PER_RUN * len(spec.controllers)  # each run's own
    assert shared == alone
    assert len(shared) == VARIANTS * len(spec.controllers)
    assert len({r["rms_e_w"] for r in shared}) == len(shared)  # distinct runs, not one copied


def test_a_variant_is_built_once_for_its_controllers(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """run_variant (what a task and the calibration runs call) gives run_one's row for each
    controller, in order, with the variant's scenario built once, not once per controller."""
    spec = make_spec(2, 3, {}, scenario=short_scenario(tmp_path, 0.6))
    ctx = context(spec_json(spec))
    alone = [run_one(ctx, 1, c) for c in spec.controllers]
    built: list[int] = []
    real = campaign_task.variant_scenario

    def counting(ctx, variant, v):  # type: ignore[no-untyped-def]
        built.append(variant)
        return real(ctx, variant, v)

    monkeypatch.setattr(campaign_task, "variant_scenario", counting)
    rows = run_variant(ctx, 1, spec.controllers)
    assert [r["controller"] for r in rows] == list(spec.controllers)
    assert comparable(rows) == comparable(alone)
    assert built == [1]
