"""The controller service's state machine as a pure function (the fault policy of
docs/spec/architecture.md): the tick gathers the input checks, calls :func:`next_state`, and
does what the returned :class:`Decision` says.

    INIT   --all inputs fresh & valid & enabled-------------------> ACTIVE (reset, step)
    ACTIVE --any input stale / invalid / operator disabled--------> SAFE
    SAFE   --inputs fresh for hold_time_s AND operator neutral----> ACTIVE (reset, step)
    any    --max_step_errors step errors (step_failed)------------> FAULT (latched)

Outside ACTIVE the valve command is neutral. A step that raises or returns a non-finite
command goes through :func:`step_failed`: SAFE, or FAULT once ``max_step_errors`` have
happened since start.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.can.frames import State  # the CTRL_STATUS value table; re-exported here


@dataclass(frozen=True, slots=True)
class Machine:
    """The state machine's memory."""

    state: State = State.INIT
    reason: str = "starting"
    fresh_since: float | None = None  #: SAFE: clock time since when every input is fine [s]
    step_errors: int = 0  #: step exceptions / non-finite results since start


@dataclass(frozen=True, slots=True)
class Checks:
    """What the tick found about its inputs (``faults == 0``: every input fresh and valid
    and the operator enabled)."""

    now: float  #: clock time of the tick [s]
    faults: int  #: input fault bits (hil.can.frames), 0 = all fine
    why: str  #: the faults in words ("" when none)
    neutral: bool  #: the operator command is within the neutral band


@dataclass(frozen=True, slots=True)
class Decision:
    """What the tick does: the new machine, and whether it resets and/or steps the
    controller this tick."""

    machine: Machine
    reset: bool = False
    step: bool = False

    @property
    def recovering(self) -> bool:
        """SAFE with all causes gone, waiting for the hold time and operator neutral."""
        return self.machine.state is State.SAFE and self.machine.fresh_since is not None


def next_state(m: Machine, c: Checks, hold_time_s: float) -> Decision:
    """The transition for one tick (module doc); never raises."""
    if m.state is State.FAULT:
        return Decision(m)
    if c.faults:
        if m.state is State.INIT:
            return Decision(Machine(State.INIT, f"waiting for inputs: {c.why}", None,
                                    m.step_errors))
        return Decision(Machine(State.SAFE, c.why, None, m.step_errors))
    if m.state is State.INIT:
        return Decision(Machine(State.ACTIVE, "all inputs fresh", None, m.step_errors),
                        reset=True, step=True)
    if m.state is State.ACTIVE:
        return Decision(m, step=True)
    # SAFE, every input fine
    fresh_since = m.fresh_since if m.fresh_since is not None else c.now
    if c.now - fresh_since >= hold_time_s and c.neutral:
        return Decision(Machine(State.ACTIVE, "inputs fresh for hold time and operator "
                                "neutral", None, m.step_errors), reset=True, step=True)
    return Decision(Machine(State.SAFE, "recovering: waiting for hold time and operator "
                            "neutral", fresh_since, m.step_errors))


def step_failed(m: Machine, reason: str, max_step_errors: int) -> Machine:
    """After a step (or reset) that raised or gave a non-finite command: SAFE, or a latched
    FAULT once ``max_step_errors`` have happened."""
    errors = m.step_errors + 1
    if errors >= max_step_errors:
        return Machine(State.FAULT, f"{reason} ({errors} step errors)", None, errors)
    return Machine(State.SAFE, reason, None, errors)
