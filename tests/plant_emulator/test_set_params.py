"""Plant.set_params: the plant faults' way of changing the true plant mid-run."""

from __future__ import annotations

import dataclasses

from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario


def _run(p: Plant, i_a: float, i_b: float, seconds: float) -> None:
    for _ in range(round(seconds / 0.005)):
        p.set_valve_currents(i_a, i_b)
        p.advance(0.005)


def _pair() -> tuple[Plant, Plant]:
    sc = load_scenario("paper-flat")
    a, b = Plant.from_scenario(sc), Plant.from_scenario(sc)
    for p in (a, b):
        _run(p, 350.0, 0.0, 1.0)
    return a, b


def test_same_params_change_nothing() -> None:
    a, b = _pair()
    b.set_params(b.params)
    for p in (a, b):
        _run(p, 350.0, 0.0, 0.5)
    assert a.state == b.state
    assert a.truth() == b.truth()


def test_payload_step_changes_inertia_and_truth() -> None:
    a, b = _pair()
    b.set_params(dataclasses.replace(b.params, m_L=b.params.m_L + 5.0))
    assert b.truth().m_L == a.params.m_L + 5.0
    assert b.truth().I > a.truth().I  # eq. (8): I = I_c + I_cb m_L
    for p in (a, b):
        _run(p, 350.0, 0.0, 0.3)
    assert a.state.omega != b.state.omega


def test_supply_drop_lowers_the_driving_pressure() -> None:
    a, b = _pair()
    b.set_params(dataclasses.replace(b.params, Ps=b.params.Ps - 150.0))
    for p in (a, b):
        _run(p, 600.0, 0.0, 0.5)
    assert b.state.p1 < a.state.p1 - 20.0
    assert b.truth().Ps == a.params.Ps - 150.0


def test_stuck_spool_holds_then_frees() -> None:
    _, b = _pair()
    x = b.state.x_v
    assert x > 0.1
    b.set_params(b.params, spool_stuck_at=x)
    _run(b, 0.0, 350.0, 0.3)  # commanded the other way
    assert b.state.x_v == x and b.state.v_v == 0.0
    b.set_params(b.params)
    _run(b, 0.0, 350.0, 0.3)
    assert b.state.x_v < -0.1
