"""The machine-sensor figures at fixed seeds (docs/tuning.md, the default parameter set):
ARC-N (set arc-n) with the sensors of a real excavator (preset ``machine``) and 2 ms of
loop delay, against the paper's ARC and DRC.

Batch runs are deterministic, so the tests assert the goals themselves (RMS on every
seed, saturation, relief, ideal sensors, DRC, the valve sign changes on both grounds: on flat
ground 46-58 before the valve was parked at rest, 0-2 since; docs/tuning.md §5).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from controller.params import load_controller_params
from hil.harness.demo import run_demo
from hil.sim.batch import run_batch
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorConfig, sensor_preset

DELAY_S = 0.002
SEEDS = tuple(range(8))
#: the issue's goal for the RMS of the true e_w [rad/s] with machine sensors and 2 ms
GOAL = {"paper-flat": 3.5e-4, "paper-slope": 4.5e-4}
#: valve sign changes of today's ARC with ideal sensors and 2 ms (the issue's valve goal)
IDEAL_SIGN_CHANGES = {"paper-flat": 2, "paper-slope": 3}


@cache
def _run(scenario: str, controller: str, params: str, sensors: str, seed: int,
         delay_s: float = DELAY_S) -> dict:
    sc = dataclasses.replace(load_scenario(scenario), sensors=sensor_preset(sensors))
    return run_batch(sc, controller, load_controller_params(params), seed=seed,
                     delay_s=delay_s).metrics


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
@pytest.mark.parametrize("seed", SEEDS)
def test_machine_sensors_track_without_saturation_or_relief(scenario: str, seed: int) -> None:
    m = _run(scenario, "arc", "arc-n", "machine", seed)
    assert m["rms_e_w"] <= GOAL[scenario], m["rms_e_w"]
    assert m["spool_saturated_fraction"] == 0.0
    assert m["relief_open_s"] == 0.0
    assert m["max_p1"] < 250.0 and m["max_p2"] < 250.0


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
@pytest.mark.parametrize("seed", SEEDS)
def test_five_times_better_than_drc_and_than_todays_arc(scenario: str, seed: int) -> None:
    new = _run(scenario, "arc", "arc-n", "machine", seed)["rms_e_w"]
    drc = _run(scenario, "drc", "arc-paper", "machine", seed)["rms_e_w"]
    today = _run(scenario, "arc", "arc-paper", "machine", seed)["rms_e_w"]
    assert drc >= 5.0 * new, (drc, new)
    assert today >= 5.0 * new, (today, new)  # today's ARC saturates and opens the relief


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_ideal_sensors_no_more_than_5_percent_worse(scenario: str) -> None:
    for delay in (0.0, DELAY_S):
        new = _run(scenario, "arc", "arc-n", "ideal", 0, delay)["rms_e_w"]
        today = _run(scenario, "arc", "arc-paper", "ideal", 0, delay)["rms_e_w"]
        assert new <= 1.05 * today, (delay, new, today)


@pytest.mark.parametrize("seed", SEEDS)
def test_valve_sign_changes(seed: int) -> None:
    today = _run("paper-slope", "arc", "arc-paper", "ideal", 0)["spool_sign_changes"]
    assert today == IDEAL_SIGN_CHANGES["paper-slope"]
    slope = _run("paper-slope", "arc", "arc-n", "machine", seed)
    assert slope["spool_sign_changes"] <= IDEAL_SIGN_CHANGES["paper-slope"]
    # flat ground: 46-58 before the rest park (all at standstill); today's ARC 142-164
    flat = _run("paper-flat", "arc", "arc-n", "machine", seed)
    assert flat["spool_sign_changes"] <= IDEAL_SIGN_CHANGES["paper-flat"], flat
    assert _run("paper-flat", "arc", "arc-paper", "ideal", 0)["spool_sign_changes"] == (
        IDEAL_SIGN_CHANGES["paper-flat"])


#: seeds beyond SEEDS on which ARC-N must meet every goal too (0-63 measured, docs/tuning.md §5)
MORE_SEEDS = tuple(range(8, 32))


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_every_goal_on_more_seeds(scenario: str) -> None:
    """RMS, saturation, relief and valve sign changes on seeds 8-31: before the loss
    feedforward 6 of these 48 runs missed a goal (flat 23, 28; slope 11, 17, 23, 28)."""
    sc = dataclasses.replace(load_scenario(scenario), sensors=sensor_preset("machine"))
    p = load_controller_params("arc-n")
    misses = []
    for seed in MORE_SEEDS:
        m = run_batch(sc, "arc", p, seed=seed, delay_s=DELAY_S).metrics
        if not (m["rms_e_w"] <= GOAL[scenario] and m["spool_saturated_fraction"] == 0.0
                and m["relief_open_s"] == 0.0
                and m["spool_sign_changes"] <= IDEAL_SIGN_CHANGES[scenario]):
            misses.append((seed, m["rms_e_w"], m["spool_sign_changes"]))
    assert not misses


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_loss_feedforward_shrinks_the_start_transient(scenario: str) -> None:
    """The first 0.25 s (the trajectory starts at full jerk against Coulomb friction the
    law's T_loss^ = 0 does not know): its share of the error, RMS-equivalent over the run,
    falls by a third or more with the loss feedforward (measured: 1.44 -> 0.83e-4 flat seed
    0, 1.92 -> 1.27e-4 flat seed 23; docs/tuning.md §5, item 9)."""
    sc = dataclasses.replace(load_scenario(scenario), sensors=sensor_preset("machine"))
    p = load_controller_params("arc-n")
    off = dataclasses.replace(p, friction_feedforward=False, disturbance_feedforward=False,
                              u_reversal_band=0.02)

    def start(params: object, seed: int) -> float:
        r = run_batch(sc, "arc", params, seed=seed, delay_s=DELAY_S)  # type: ignore[arg-type]
        t, e = r.columns["t"], r.columns["e_w"]
        return float(np.sqrt(np.sum(e[t < 0.25] ** 2) / e.size))

    for seed in (0, 23):
        assert start(p, seed) <= 0.7 * start(off, seed), seed


def test_delay_margin_of_the_machine_set() -> None:
    # the phase budget: 4.5 ms (where the service switches to its long-delay gains) still
    # neither saturates nor opens the relief (hil tune's --margin-ms 2.5)
    for scenario in ("paper-flat", "paper-slope"):
        m = _run(scenario, "arc", "arc-n", "machine", 0, 0.0045)
        assert m["spool_saturated_fraction"] == 0.0 and m["relief_open_s"] == 0.0


def test_seed_selects_the_noise_and_scenario_overrides_apply() -> None:
    a = _run("paper-flat", "arc", "arc-n", "machine", 0)
    b = _run("paper-flat", "arc", "arc-n", "machine", 1)
    assert a["rms_e_w"] != b["rms_e_w"]
    quiet = dataclasses.replace(load_scenario("paper-flat"),
                                sensors=SensorConfig.preset("machine", sigma_omega=2e-4))
    q = run_batch(quiet, "arc", load_controller_params("arc-n"), seed=0,
                  delay_s=DELAY_S).metrics
    assert q["rms_e_w"] < a["rms_e_w"]


@pytest.mark.parametrize(("sensors", "band", "lsb"), [
    ("ideal", None, 1), ("machine", 0.0, 1), ("machine", None, 3)])
def test_lockstep_bus_loop_reproduces_the_batch_run(sensors: str, band: float | None,
                                                    lsb: int) -> None:
    """The service path (hil demo --lockstep) with ARC-N reproduces the batch run within
    one LSB of omega (1e-4 rad/s), with ideal sensors and with machine sensors (already on
    the DBC's grid, so the bus changes only the last bits of the decoded floats) when the
    valve reversal band and the rest park are off. With them (the shipped set) a command
    within a rounding error of a band's edge can be held in one loop and not in the other,
    and the traces part by a few LSB with the same RMS to 1 %: discontinuous rules."""
    p = load_controller_params("arc-n")
    if band is not None:  # both discontinuous rules off: the reversal band and the rest park
        p = dataclasses.replace(p, u_reversal_band=band, u_rest_band=band)
    sc = load_scenario("paper-flat")
    batch = run_batch(dataclasses.replace(sc, sensors=sensor_preset(sensors)), "arc", p, seed=1)
    bus = run_demo(sc, "arc", p, lockstep=True, sensors=sensor_preset(sensors), seed=1)
    cb, cd = batch.columns, bus.run.columns
    assert len(cd["t"]) == len(cb["t"])
    assert float(np.max(np.abs(cd["omega"] - cb["omega"]))) <= lsb * 1e-4
    rb, rd = batch.metrics["rms_e_w"], bus.run.metrics["rms_e_w"]
    assert abs(rd - rb) <= 0.01 * rb, (rb, rd)
