"""The swing_hil plugin's rig on a real SocketCAN vcan0 (``--hil-interface socketcan
--hil-channel vcan0``, the way a user points it at a real bus): a user's test file through
pytester, the lockstep co-simulation's two nodes each on its own kernel CAN socket. The
expectations are the fault policy's (docs/faults.md), as on the default bus."""

from __future__ import annotations

import pytest

USER_TEST = '''
import pytest

@pytest.mark.hil(duration_s=1.5)
def test_drop_on_vcan0(rig):
    assert (rig.config.interface, rig.config.channel) == ("socketcan", "vcan0")
    rig.inject("drop:SWING_STATE", at=1.0, duration=0.1)
    rig.expect_state("ACTIVE", throughout=(0.05, 0.995))
    rig.expect_state("SAFE", within_cycles=3, after=1.0)
    rig.expect_signal("e_w", abs_max=2e-3, between=(0.2, 1.0))
    rig.expect_no_reject()
    assert len(rig.ctrl_status) >= 25  # every 50 ms and on change, from the kernel's socket
'''


@pytest.mark.vcan
def test_a_lockstep_rig_on_vcan0(pytester: pytest.Pytester, vcan_channel: str) -> None:
    pytester.makepyfile(test_user=USER_TEST)
    # the inner session loads only what the rig needs: the hypothesis and anyio plugins cost
    # tens of seconds of start-up in the VM (docs/vcan-vm.md) and no user test here uses them
    result = pytester.runpytest_inprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                          "-p", "no:xdist", "-p", "no:hypothesispytest",
                                          "-p", "no:anyio", "--hil-interface", "socketcan",
                                          "--hil-channel", vcan_channel)
    result.assert_outcomes(passed=1)
