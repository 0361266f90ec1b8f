"""``hil demo --j1939`` in lockstep (both sides in this process): the controller and the
plant emulator claim their addresses before their first frames, and the run completes as
without J1939."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from controller.params import load_controller_params
from hil.app.j1939 import node_of
from hil.harness import demo
from plant_emulator.scenario import load_scenario


def test_a_lockstep_demo_with_both_sides_as_j1939_nodes(tmp_path: Path) -> None:
    scenario = dataclasses.replace(load_scenario("const-flat"), duration_s=1.0)
    res = demo.run_demo(scenario, "arc", load_controller_params(), lockstep=True,
                        out_dir=tmp_path, j1939=True)
    assert res.run.metrics["complete"] is True
    node = node_of(res.service)
    assert node is not None and node.address == 0x21 and node.state == "claimed"
    assert res.service.held.get("VALVE_CMD", 0) == 0  # lockstep: the plant waited for it
    assert res.service.health.j1939_address == 0x21
    assert res.service.codec.source_rejects == 0
