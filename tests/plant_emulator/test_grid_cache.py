"""The compiled plant's link-motion grids (and their stacks, what the compiled batch loop
reads) are shared between plants of one truth (the runs of a campaign variant, one per
controller): computed once, the same numbers as computed anew."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest

from plant_emulator import plant as pplant
from plant_emulator.jit import compiled_kernels
from plant_emulator.machine import default_machine_truth
from plant_emulator.plant import CHUNK_STEPS, Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.valve import currents_for_opening

pytestmark = pytest.mark.skipif(compiled_kernels() is None,
                                reason="numba switched off or missing")

#: steps of each run: into the second chunk of the grid
STEPS = CHUNK_STEPS + CHUNK_STEPS // 2


def _run(p: Plant) -> tuple[list[float], pplant.PlantTruth]:
    """The plant's state and truth after STEPS steps with the spool at 0.4."""
    p.set_valve_currents(*currents_for_opening(0.4, p.params))
    p.advance_steps(STEPS)
    return list(p._x), p.truth()


@pytest.fixture
def computed(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """An empty grid cache; the payload of every grid computed from now on."""
    monkeypatch.setattr(pplant, "_GRID_CACHE", collections.OrderedDict())
    monkeypatch.setattr(pplant, "_STACK_CACHE", collections.OrderedDict())
    calls: list[float] = []
    real = pplant.grid_from_rows

    def counting(machine, fT, fdT, m_L, g_sin_alpha, kernel):  # type: ignore[no-untyped-def]
        calls.append(m_L)
        return real(machine, fT, fdT, m_L, g_sin_alpha, kernel)

    monkeypatch.setattr(pplant, "grid_from_rows", counting)
    return calls


def test_plants_of_one_truth_compute_the_grid_once(computed: list[float],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("paper-slope")
    first = _run(Plant.from_scenario(sc))
    assert len(computed) == 2  # chunks 0 and 1
    assert _run(Plant.from_scenario(sc)) == first  # a second plant of that truth ...
    assert len(computed) == 2  # ... computed none
    pplant._GRID_CACHE.clear()
    monkeypatch.setattr(pplant, "GRID_CACHE_CHUNKS", 0)  # no sharing: computed anew
    assert _run(Plant.from_scenario(sc)) == first  # the same numbers, to the last bit
    assert len(computed) == 4


def test_another_payload_slope_or_machine_gets_its_own_grid(computed: list[float]) -> None:
    """The grid holds the payload, the slope and the machine's polynomials: a plant that
    differs in any of them computes its own (and gets what a lone plant of it gets)."""
    sc = load_scenario("paper-slope")
    m = default_machine_truth()
    heavier = dataclasses.replace(m, I_c=tuple((c * 1.1, i, j) for c, i, j in m.I_c))
    others = [dataclasses.replace(sc, m_L=sc.m_L + 1.0),
              dataclasses.replace(sc, slope_rad=sc.slope_rad + 0.05),
              dataclasses.replace(sc, machine=heavier)]
    base = _run(Plant.from_scenario(sc))
    shared = [_run(Plant.from_scenario(s)) for s in others]
    assert len(computed) == 2 * (1 + len(others))
    assert all(r != base for r in shared)
    pplant._GRID_CACHE.clear()
    assert [_run(Plant.from_scenario(s)) for s in others] == shared


def test_the_stacked_grids_are_the_chunks_and_shared_by_one_truth(computed: list[float]
                                                                  ) -> None:
    """link_grids (the compiled batch loop's link terms for a block) stacks the chunks as
    the plant loads them; a second plant of that truth gets the same stack without computing
    or copying, a plant of another payload its own."""
    sc = load_scenario("paper-slope")
    a, b = Plant.from_scenario(sc), Plant.from_scenario(sc)
    stack = a.link_grids(1, 3)
    assert stack.shape == (3, 3, 2 * CHUNK_STEPS + 1) and len(computed) == 3
    assert b.link_grids(1, 3) is stack and len(computed) == 3
    for ch in (1, 2, 3):
        b._load_chunk(ch)
        assert np.array_equal(stack[ch - 1], b._grid)
    other = Plant.from_scenario(dataclasses.replace(sc, m_L=sc.m_L + 1.0)).link_grids(1, 3)
    assert other is not stack and not np.array_equal(other, stack)
