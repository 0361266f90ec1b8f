"""ARC-N's delay prediction in the batch loop (controller.arc_n, item 8; docs/tuning.md,
"The delay prediction"): told the loop delay, the law loses little to it.

Batch runs are deterministic, so the bound is asserted on the RMS itself: realistic sensors,
seeds 0-2, RMS of the true e_w at 1.5 ms of loop delay against the same run without delay.
Without the prediction ARC-N lost 11.7-13.4 % on flat ground and 3.8-4.4 % on the slope; with
it 1.4-2.1 % and 1.5-1.9 %."""

from __future__ import annotations

import dataclasses

import pytest

from controller.params import load_controller_params
from hil.sim.batch import run_batch
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import sensor_preset

#: the largest RMS cost of 1.5 ms of loop delay [-] (the paper's ARC: +2.5 % on flat ground)
MAX_COST_AT_1_5_MS = 0.03


def _rms(scenario: str, params: object, seed: int, delay_s: float) -> float:
    sc = dataclasses.replace(load_scenario(scenario), sensors=sensor_preset("realistic"))
    return float(run_batch(sc, "arc", params, seed=seed, delay_s=delay_s).metrics["rms_e_w"])


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_delay_of_1_5_ms_costs_arc_n_at_most_3_percent(scenario: str, seed: int) -> None:
    p = load_controller_params("arc-n")
    assert p.delay_prediction_max_ms >= 1.5
    cost = _rms(scenario, p, seed, 0.0015) / _rms(scenario, p, seed, 0.0) - 1.0
    assert cost <= MAX_COST_AT_1_5_MS, cost


def test_without_the_prediction_the_delay_costs_more() -> None:
    """The same runs with the prediction off (the set before it): the bound above fails."""
    p = dataclasses.replace(load_controller_params("arc-n"), delay_prediction_max_ms=0.0)
    cost = _rms("paper-flat", p, 2, 0.0015) / _rms("paper-flat", p, 2, 0.0) - 1.0
    assert cost > 0.1, cost
