"""A campaign's variants: Latin hypercube and grid sampling, the nominal values kept, the
delay in whole plant steps, the variant's truth in the plant it runs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.sim.campaign_spec import DIMENSIONS, make_spec, spec_json
from hil.sim.campaign_variants import context, latin_hypercube, variant_scenario
from tests.hil.sim.test_campaign import short_scenario


def test_latin_hypercube_has_one_point_per_stratum_and_is_seeded() -> None:
    u = latin_hypercube(50, 3, np.random.default_rng(7))
    assert u.shape == (50, 3) and np.all((u >= 0.0) & (u < 1.0))
    for j in range(3):
        assert sorted(np.floor(u[:, j] * 50).astype(int).tolist()) == list(range(50))
    assert np.array_equal(u, latin_hypercube(50, 3, np.random.default_rng(7)))
    assert not np.array_equal(u, latin_hypercube(50, 3, np.random.default_rng(8)))


def test_variants_keep_the_nominal_values_and_round_the_delay(tmp_path: Path) -> None:
    spec = make_spec(20, 3, {"payload_1000kg": (1.0, 2.0), "delay_ms": (0.0, 7.0)},
                     scenario=short_scenario(tmp_path))
    ctx = context(spec_json(spec))
    assert len(ctx.variants) == 20
    for v in ctx.variants:
        assert 1.0 <= v["payload_1000kg"] <= 2.0
        assert v["delay_ms"] / 0.5 == round(v["delay_ms"] / 0.5)  # whole plant steps
        assert v["beta_e_scale"] == 1.0 and v["inertia_scale"] == 1.0
        assert v["slope_deg"] == 0.0 and v["sigma_omega"] == 0.0 and v["sigma_p_bar"] == 0.0
    assert set(ctx.variants[0]) == set(DIMENSIONS)


def test_grid_is_the_full_grid_with_the_others_at_their_middle(tmp_path: Path) -> None:
    spec = make_spec(3, 0, {"payload_1000kg": (0.0, 6.0), "slope_deg": (-4.0, 4.0),
                            "inertia_scale": (0.8, 1.0)}, grid=("slope_deg", "payload_1000kg"),
                     scenario=short_scenario(tmp_path))
    vs = context(spec_json(spec)).variants
    assert sorted({(v["slope_deg"], v["payload_1000kg"]) for v in vs}) == sorted(
        (s, m) for s in (-4.0, 0.0, 4.0) for m in (0.0, 3.0, 6.0))
    assert all(v["inertia_scale"] == pytest.approx(0.9) for v in vs)


def test_variant_truth_reaches_the_plant(tmp_path: Path) -> None:
    from plant_emulator.plant import Plant

    spec = make_spec(1, 0, {"payload_1000kg": (1.5, 1.5), "beta_e_scale": (0.5, 0.5),
                            "slope_deg": (5.0, 5.0), "inertia_scale": (2.0, 2.0),
                            "sigma_omega": (1e-3, 1e-3), "sigma_p_bar": (0.3, 0.3)},
                     scenario=short_scenario(tmp_path))
    ctx = context(spec_json(spec))
    sc = variant_scenario(ctx, 0, ctx.variants[0])
    plant = Plant.from_scenario(sc)
    nominal = Plant.from_scenario(ctx.scenario)
    assert plant.params.m_L == 1.5 and plant.params.beta_e == 0.5 * nominal.params.beta_e
    assert plant.params.alpha == pytest.approx(math.radians(5.0))
    assert sc.sensors.sigma_omega == 1e-3 and sc.sensors.sigma_p == 0.3
    assert [c for c, _, _ in plant.machine.I_c] == [2.0 * c for c, _, _ in
                                                     nominal.machine.I_c]
    assert plant.machine.A == nominal.machine.A  # gravity moments unchanged
