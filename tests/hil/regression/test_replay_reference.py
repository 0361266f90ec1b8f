"""The replay regression written with the swing_hil plugin (docs/testing.md): the reference
scenario run on a rig, in lockstep, and the valve commands its controller sent compared tick
by tick with the committed reference log (tests/data/paper-flat-ref.blf, what ``hil replay``
replays open-loop; recorded by ``hil replay --update-ref``: ``hil controller --lockstep
--log`` and ``hil emulator --lockstep`` as two processes). Closed loop: the rig's plant
answers the commands, so the run reproduces the reference only while the controller, its
parameters, the service and the plant all do what they did when it was recorded, within one
LSB of the current signal (0.02 mA). The open-loop replay of the same log and its command
are tests/hil/commands/test_replay.py."""

from __future__ import annotations

import inspect

import pytest

from hil.harness.replay import REFERENCE_LOG, make_reference
from hil.testing.rig import Rig

#: the reference's recipe (hil/harness/replay.py make_reference; docs/gateway.md, "Replay
#: regression"): paper-flat, realistic sensors, the ARC controller with ARC-N, 10 s
REFERENCE_SCENARIO = "paper-flat"
REFERENCE_SENSORS = "realistic"
REFERENCE_CONTROLLER = "arc"
REFERENCE_PARAMS = "arc-n"
REFERENCE_DURATION_S = 10.0
REFERENCE_TICKS = 2001  #: 10 s at 200 Hz and the first tick at 0

pytestmark = pytest.mark.hil(scenario=REFERENCE_SCENARIO, sensors=REFERENCE_SENSORS,
                             controller=REFERENCE_CONTROLLER, params=REFERENCE_PARAMS,
                             duration_s=REFERENCE_DURATION_S)


def test_the_reference_run_commands_what_the_reference_log_recorded(rig: Rig) -> None:
    """Every VALVE_CMD of the rig's run equals the reference log's within one LSB, the same
    enable bit, as many ticks; no frame rejected, ACTIVE from the first period on."""
    rig.expect_commands_match(REFERENCE_LOG)
    assert len(rig.decoded("VALVE_CMD")) == REFERENCE_TICKS
    rig.expect_no_reject()
    rig.expect_state("ACTIVE", throughout=(0.05, REFERENCE_DURATION_S))


def test_the_reference_recipe_is_the_rigs() -> None:
    """The rig runs what ``hil replay --update-ref`` records (a changed recipe must change
    this file too)."""
    defaults = {k: p.default for k, p in inspect.signature(make_reference).parameters.items()}
    assert (defaults["scenario"], defaults["sensors"], defaults["controller"],
            defaults["params"]) == (REFERENCE_SCENARIO, REFERENCE_SENSORS,
                                    REFERENCE_CONTROLLER, REFERENCE_PARAMS)
