"""Loop equivalence: the CAN loop (emulator + controller service exchanging DBC frames over
python-can's virtual bus, lockstep) reproduces the batch simulation of the same scenario.

The two loops run the same plant, the same controller and the same sample-and-hold timing;
the only difference is that every measurement crosses the bus through the DBC's scaling:
omega at 1e-4 rad/s, pressures at 0.02 bar, link angles at 1e-4 rad, so each reading carries a
quantisation error of at most half a step. The closed loop passes measurement errors to the
true velocity through its complementary sensitivity, which stays near 1 in the tracking band;
the pressure and angle errors reach omega only through the much slower P_L and inertia paths.
So the omega traces may differ by about one omega step: we assert
``max |omega_bus - omega_batch| <= 1e-4 rad/s`` (one LSB of SWING_STATE.omega; measured
5.4e-5 flat, 5.1e-5 slope with w_p = 1e-8) and RMS e_w within 10 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.params import DEFAULT_SET, load_controller_params
from hil.can.codec import Codec
from hil.harness.demo import run_demo
from hil.sim.batch import run_batch
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import sensor_preset

OMEGA_LSB = Codec().signal("SWING_STATE", "omega").scale


@pytest.mark.parametrize("pset", ["arc-paper", DEFAULT_SET])
@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_lockstep_bus_loop_reproduces_batch(scenario: str, pset: str) -> None:
    params = load_controller_params(pset)
    sc = load_scenario(scenario)
    batch = run_batch(sc, "arc", params)
    bus = run_demo(sc, "arc", params, lockstep=True, sensors=sensor_preset("ideal"))
    cb, cd = batch.columns, bus.run.columns
    assert len(cd["t"]) == len(cb["t"])
    np.testing.assert_allclose(cd["t"], cb["t"], atol=1e-9)
    d_omega = np.max(np.abs(cd["omega"] - cb["omega"]))
    assert d_omega <= OMEGA_LSB, d_omega
    assert d_omega > 0.0  # the bus really quantised something (not the batch loop in disguise)
    rb, rd = batch.metrics["rms_e_w"], bus.run.metrics["rms_e_w"]
    assert abs(rd - rb) <= 0.10 * rb, (rb, rd)
    assert bus.service.codec.reject_totals()["crc"] == 0
    assert bus.emulator.valve_cmds == len(cb["t"])


@pytest.mark.parametrize(("scenario", "bound"), [("paper-flat", 4.0e-4), ("paper-slope", 5.5e-4)])
def test_realistic_sensors_still_meet_targets(scenario: str, bound: float) -> None:
    params = load_controller_params("arc-paper")
    res = run_demo(load_scenario(scenario), "arc", params, lockstep=True,
                   sensors=sensor_preset("realistic"), seed=1)
    m = res.run.metrics
    assert m["rms_e_w"] <= bound, m["rms_e_w"]
    assert m["relief_open_s"] == 0.0
    assert m["max_p1"] < 250.0 and m["max_p2"] < 250.0
