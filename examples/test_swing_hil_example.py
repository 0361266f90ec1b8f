"""A user's HIL test file, written with the swing-hil pytest plugin (docs/testing.md).

Run it with the plugin enabled (it is off unless asked for)::

    pytest -p swing_hil examples/test_swing_hil_example.py
    pytest -p swing_hil --hil-report report/ --junitxml=report/junit.xml examples/

Each test gets its own rig: the plant emulator and the controller service on a bus channel of
its own, in lockstep (deterministic, faster than real time), torn down after the test. The
stimuli are given first; the first assertion runs the rig; each assertion says, when it fails,
the time and the value where it failed.
"""

import pytest

#: every test of this file: the paper's level-ground scenario, cut to 3 s, ARC-N
pytestmark = pytest.mark.hil(scenario="paper-flat", params="arc-n", duration_s=3.0)


def test_a_payload_step_is_absorbed(rig):
    """A 2 t load picked up at 2 s: e_w stays under 1e-3 rad/s, the controller ACTIVE."""
    rig.payload_step(at=2.0, delta_1000kg=2.0)
    rig.expect_state("ACTIVE", throughout=(0.05, 3.0))
    rig.expect_signal("e_w", abs_max=1e-3, between=(0.5, 3.0))
    rig.expect_no_reject()


def test_a_lost_swing_state_goes_safe_within_three_cycles(rig):
    """SWING_STATE missing for 100 ms from 2 s: stale after 3 cycles (15 ms), SAFE at once,
    and the fault memory reports its DTC (what DM1 and UDS read)."""
    rig.inject("drop:SWING_STATE", at=2.0, duration=0.1)
    rig.expect_state("ACTIVE", throughout=(0.05, 1.995))
    rig.expect_state("SAFE", within_cycles=3, after=2.0)
    rig.expect_dtc("swing_state_stale", after=2.0)
    assert any(s["flt_swing_state_stale"] for s in rig.ctrl_status)


@pytest.mark.hil(sensors="machine", seed=1)
def test_a_slower_swing_with_machine_sensors(rig):
    """The operator commands 0.3 rad/s, machine-grade sensor noise: the RMS error stays low."""
    rig.operator([(0.0, 0.3), (2.5, 0.0)])
    rig.expect_signal("omega", max=0.35, between=(0.0, 3.0))
    rig.expect_signal("e_w", rms_max=1e-3, between=(0.5, 3.0))
