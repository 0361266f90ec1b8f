"""The service's pure state machine: the whole transition table, written down by hand."""

from __future__ import annotations

import pytest

from hil.service.state import Checks, Machine, State, next_state, step_failed

HOLD = 0.5
OK = Checks(now=10.0, faults=0, why="", neutral=True)
OK_MOVING = Checks(now=10.0, faults=0, why="", neutral=False)
BAD = Checks(now=10.0, faults=1, why="SWING_STATE stale", neutral=True)

# (state, fresh_since, checks) -> (new state, reset, step, fresh_since after)
TABLE = [
    (State.INIT, None, OK, State.ACTIVE, True, True, None),
    (State.INIT, None, OK_MOVING, State.ACTIVE, True, True, None),
    (State.INIT, None, BAD, State.INIT, False, False, None),
    (State.ACTIVE, None, OK, State.ACTIVE, False, True, None),
    (State.ACTIVE, None, BAD, State.SAFE, False, False, None),
    (State.SAFE, None, BAD, State.SAFE, False, False, None),
    (State.SAFE, 9.9, BAD, State.SAFE, False, False, None),  # a new fault restarts the hold
    (State.SAFE, None, OK, State.SAFE, False, False, 10.0),  # the hold starts now
    (State.SAFE, 9.6, OK, State.SAFE, False, False, 9.6),  # 0.4 s < hold
    (State.SAFE, 9.5, OK, State.ACTIVE, True, True, None),  # held and neutral
    (State.SAFE, 9.0, OK_MOVING, State.SAFE, False, False, 9.0),  # held, lever not neutral
    (State.FAULT, None, OK, State.FAULT, False, False, None),
    (State.FAULT, None, BAD, State.FAULT, False, False, None),
]


@pytest.mark.parametrize(("state", "since", "checks", "new", "reset", "step", "since_after"),
                         TABLE)
def test_transition(state: State, since: float | None, checks: Checks, new: State,
                    reset: bool, step: bool, since_after: float | None) -> None:
    d = next_state(Machine(state, "x", since, 0), checks, HOLD)
    assert (d.machine.state, d.reset, d.step, d.machine.fresh_since) == (
        new, reset, step, since_after)
    assert d.recovering == (new is State.SAFE and since_after is not None)


def test_reasons_say_why() -> None:
    assert next_state(Machine(), BAD, HOLD).machine.reason == "waiting for inputs: " \
        "SWING_STATE stale"
    assert next_state(Machine(State.ACTIVE), BAD, HOLD).machine.reason == "SWING_STATE stale"


def test_step_errors_latch_a_fault_after_the_limit() -> None:
    m = Machine(State.ACTIVE)
    m = step_failed(m, "boom", 3)
    assert (m.state, m.step_errors) == (State.SAFE, 1)
    m = step_failed(step_failed(m, "boom", 3), "boom", 3)
    assert (m.state, m.step_errors) == (State.FAULT, 3) and "3 step errors" in m.reason
    assert next_state(m, OK, HOLD).machine is m  # latched
