"""Fault plans: the command-line and scenario forms of every fault kind, and plant faults
applied to a plant (hil/faults/plan.py)."""

from __future__ import annotations

import math

import pytest

from hil.faults.inject import FaultError
from hil.faults.plan import (
    ALL_KINDS,
    PLANT_FAULTS,
    FaultPlan,
    PlantFault,
    PlantFaults,
    fault_windows,
    parse_fault_text,
    plan_from_tables,
)
from plant_emulator.params import load_plant_params
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario


@pytest.mark.parametrize(("text", "where", "kind"), [
    ("drop:SWING_STATE@2+0.05", "frame", "drop"),
    ("delay:VALVE_CMD@3+1=8", "frame", "delay"),
    ("silent@4+0.1", "frame", "silent"),
    ("flood@5+1=0.6", "frame", "flood"),
    ("stuck:omega@2+0.2", "sensor", "stuck"),
    ("bias:p1@2+1=5", "sensor", "bias"),
    ("payload@3+5=2", "plant", "payload"),
    ("valve_stuck@3+0.2", "plant", "valve_stuck"),
    ("relief_stuck@3+2", "plant", "relief_stuck"),
])
def test_parse_every_family(text: str, where: str, kind: str) -> None:
    plan = parse_fault_text(text)
    got = getattr(plan, where)
    assert len(got) == 1 and got[0].kind == kind and plan.count == 1


@pytest.mark.parametrize(("text", "words"), [
    ("drop:SWING_STATE", "KIND[:TARGET]@START+DURATION"),
    ("drop@x+1", "KIND[:TARGET]@START+DURATION"),
    ("melt@1+1", "allowed"),
    ("stuck@1+1", "name the signal"),
    ("stuck:theta_dot@1+1", "signal 'theta_dot'"),
    ("payload:SWING_STATE@1+1=2", "takes no target"),
    ("payload@1+1", "param"),
    ("slope@1+1=80", "outside"),
    ("valve_stuck@1+1=2", "outside"),
    ("delay:SWING_STATE@1+1", "delay"),
    ("drop:SWING_STATE@-1+1", ">= 0"),
])
def test_bad_text_one_clear_message(text: str, words: str) -> None:
    with pytest.raises(FaultError, match=None) as exc:
        parse_fault_text(text)
    assert words in str(exc.value)
    assert getattr(exc.value, "user_error", False)


def test_tables_name_the_file_and_index() -> None:
    plan = plan_from_tables([{"kind": "payload", "start_s": 3.0, "duration_s": 5, "param": 2},
                             {"kind": "drop", "target": "SWING_STATE", "start_s": 1.0,
                              "duration_s": 0.1}], "x.toml")
    assert plan.plant[0].param == 2.0 and plan.frame[0].message == "SWING_STATE"
    assert fault_windows(plan) == [(1.0, 1.1, "drop:SWING_STATE"), (3.0, 8.0, "payload")]
    for bad, words in (([{"kind": "drop"}], "faults[0]: missing 'start_s'"),
                       ([{"kind": "drop", "start_s": 1, "duration_s": 1, "colour": 1}],
                        "unknown key(s) colour"),
                       ([{"kind": "payload", "start_s": "3", "duration_s": 1}],
                        "start_s must be a number"),
                       (["drop"], "expected a table"),
                       ([{}, {"kind": "melt", "start_s": 1, "duration_s": 1}], "faults[0]")):
        with pytest.raises(FaultError) as exc:
            plan_from_tables(bad, "x.toml")
        assert "x.toml" in str(exc.value) and words in str(exc.value), str(exc.value)


def test_every_kind_is_reachable() -> None:
    for kind in ALL_KINDS:
        target = {"stuck": "omega", "bias": "p1", "noise": "omega", "spike": "omega"}.get(kind)
        if kind in PLANT_FAULTS or kind in ("silent", "flood"):
            target = None
        elif target is None:
            target = "SWING_STATE"
        param = {"delay": 5.0, "flood": 0.5, "payload": 1.0, "slope": 5.0,
                 "pump_drop": 10.0}.get(kind, math.nan)
        text = f"{kind}{':' + target if target else ''}@1+1" + (
            f"={param}" if param == param else "")
        assert parse_fault_text(text).count == 1, text


def test_plant_faults_apply_and_revert() -> None:
    base = load_plant_params()
    assert PlantFault("payload", 0, 1, 2.0).apply(base).m_L == base.m_L + 2.0
    assert PlantFault("payload", 0, 1, -100.0).apply(base).m_L == 0.0
    assert PlantFault("slope", 0, 1, 10.0).apply(base).alpha == pytest.approx(math.radians(10))
    assert PlantFault("pump_drop", 0, 1, 60.0).apply(base).Ps == base.Ps - 60.0
    leak = PlantFault("leakage", 0, 1).apply(base)
    assert leak.C_im == pytest.approx(10 * base.C_im) and leak.C_em2 == pytest.approx(
        10 * base.C_em2)
    assert PlantFault("relief_stuck", 0, 1).apply(base).p_relief == math.inf
    assert PlantFault("relief_stuck", 0, 1, 120.0).apply(base).p_relief == 120.0

    plant = Plant.from_scenario(load_scenario("paper-flat"))
    m0 = plant.params.m_L
    pf = PlantFaults([PlantFault("payload", 0.01, 0.02, 2.0),
                      PlantFault("slope", 0.015, 0.02, 5.0)])
    seen = []
    for k in range(10):
        t = k * 0.005
        pf.step(plant, t)
        seen.append((round(t, 3), plant.params.m_L, round(math.degrees(plant.params.alpha), 6)))
        plant.advance(0.005)
    assert seen[1] == (0.005, m0, 0.0)
    assert seen[2] == (0.01, m0 + 2.0, 0.0)
    assert seen[3] == (0.015, m0 + 2.0, 5.0)  # overlapping: both
    assert seen[6] == (0.03, m0, 5.0)  # the payload's over, the slope not yet
    assert seen[7] == (0.035, m0, 0.0)
    assert [e[1:] for e in pf.log] == [("payload", None, "begin"), ("slope", None, "begin"),
                                       ("payload", None, "end"), ("slope", None, "end")]


def test_plan_adds_up() -> None:
    a = parse_fault_text("drop:SWING_STATE@1+1")
    b = parse_fault_text("payload@1+1=1")
    assert (a + b).count == 2 and bool(a + b) and not FaultPlan()


def test_the_emulator_reports_every_fault_edge_as_it_happens() -> None:
    """on_fault (telemetry ``plant/faults``) gets each begin/end once, in time order, from
    all three families; fault_log and the result hold the same edges."""
    from hil.can.codec import Codec
    from hil.can.memorybus import MemoryBus
    from hil.emulator.node import Emulator

    plan = (parse_fault_text("drop:SWING_STATE@0.02+0.02") + parse_fault_text(
        "bias:p1@0.03+0.02=5") + parse_fault_text("payload@0.01+0.05=1"))
    bus, other = MemoryBus("t-emu-faults"), MemoryBus("t-emu-faults")
    emu = Emulator(bus, Codec(), load_scenario("paper-flat"), faults=plan)
    edges: list[tuple[float, str, str | None, str]] = []
    emu.on_fault = edges.append
    try:
        for k in range(20):
            emu._send_period(k)
            emu.plant.advance(emu.period)
        res = emu.partial_result()
    finally:
        bus.shutdown()
        other.shutdown()
    got = [(round(t, 3), kind, edge) for t, kind, _target, edge in edges]
    assert sorted(got) == [(0.01, "payload", "begin"), (0.02, "drop", "begin"),
                           (0.03, "bias", "begin"), (0.04, "drop", "end"),
                           (0.05, "bias", "end"), (0.06, "payload", "end")]
    assert [e[0] for e in emu.fault_log] == sorted(e[0] for e in edges)
    assert len(res.faults) == 6 and res.faults[0]["kind"] == "payload"
