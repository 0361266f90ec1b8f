"""Packing and parsing at the edge: DBC signal dicts <-> the controller's numbers.

Signal names are those of ``dbc/excavator_swing.dbc`` (the one source of truth for frames).
Nothing here does I/O; :mod:`hil.can.codec` turns these dicts into CAN frames and back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import IntEnum

from controller.types import Command, Measurement, new_measurement
from hil.can.codec import Codec, Frame
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorReading


class State(IntEnum):
    """CTRL_STATUS state (the DBC's value table)."""

    INIT = 0
    ACTIVE = 1
    SAFE = 2
    FAULT = 3


#: the controller's input messages and the lockstep "sensor set" (one per control period)
INPUTS: tuple[str, ...] = ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES", "OPERATOR_CMD")
SENSOR_SET: tuple[str, ...] = ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES")

_FAULT_SIGNALS: dict[tuple[str, str], str] = {
    (name, kind): f"flt_{name.lower()}_{kind}" for name in INPUTS for kind in ("stale", "invalid")
}
#: CTRL_STATUS fault bit names in bit order (bit k of the ``faults`` integer)
FAULT_NAMES: tuple[str, ...] = (
    *(_FAULT_SIGNALS[(n, k)] for n in INPUTS for k in ("stale", "invalid")),
    "flt_step_error",
    "flt_recovery_pending",
    "flt_operator_disabled",
    "flt_input_delay",
)
_BIT = {name: 1 << k for k, name in enumerate(FAULT_NAMES)}
FAULT_STEP_ERROR = _BIT["flt_step_error"]
FAULT_RECOVERY_PENDING = _BIT["flt_recovery_pending"]
FAULT_OPERATOR_DISABLED = _BIT["flt_operator_disabled"]
FAULT_INPUT_DELAY = _BIT["flt_input_delay"]

#: CTRL_HEALTH fault bit names: in the same ``faults`` integer, above CTRL_STATUS's 16 bits
#: (CTRL_STATUS carries the low bits, CTRL_HEALTH these; hil.service.health)
HEALTH_FAULT_NAMES: tuple[str, ...] = (
    "flt_bus_off", "flt_error_passive", "flt_tx_queue_full", "flt_tx_stalled", "flt_addr_lost",
)
_HEALTH_BIT_BASE = 16
_HEALTH_BIT = {name: 1 << (_HEALTH_BIT_BASE + k) for k, name in enumerate(HEALTH_FAULT_NAMES)}
FAULT_BUS_OFF = _HEALTH_BIT["flt_bus_off"]
FAULT_ERROR_PASSIVE = _HEALTH_BIT["flt_error_passive"]
FAULT_TX_QUEUE_FULL = _HEALTH_BIT["flt_tx_queue_full"]
FAULT_TX_STALLED = _HEALTH_BIT["flt_tx_stalled"]
FAULT_ADDR_LOST = _HEALTH_BIT["flt_addr_lost"]
#: the health faults that make the controller SAFE (error-passive and a full queue alone
#: do not: the frames still go out, later; docs/spec/architecture.md, "Fault policy")
HEALTH_SAFE_FAULTS = FAULT_BUS_OFF | FAULT_TX_STALLED | FAULT_ADDR_LOST
#: every fault bit by name (CTRL_STATUS's and CTRL_HEALTH's)
ALL_FAULT_BITS: dict[str, int] = {**_BIT, **_HEALTH_BIT}


def fault_bit(message: str, kind: str) -> int:
    """The fault bit for input ``message`` being ``kind`` ('stale' or 'invalid')."""
    return _BIT[_FAULT_SIGNALS[(message, kind)]]


def fault_list(faults: int) -> list[str]:
    """Names of the set fault bits (without the ``flt_`` prefix)."""
    return [name[4:] for name, bit in ALL_FAULT_BITS.items() if faults & bit]


def measurement(latest: Mapping[str, Frame], t: float) -> Measurement:
    """A :class:`Measurement` from the latest valid input frames (all must be present)."""
    s = latest["SWING_STATE"].values  # (every tick: no generator, the positional constructor)
    p = latest["MOTOR_PRESSURES"].values
    q = latest["LINK_ANGLES"].values
    return new_measurement(t, s["omega"], p["p1"], p["p2"], p["Ps"], (q["q1"], q["q2"], q["q3"]),
                           latest["OPERATOR_CMD"].values["omega_input"])


def operator_enabled(latest: Mapping[str, Frame]) -> bool:
    return bool(latest["OPERATOR_CMD"].values.get("enable", 1))


#: VALVE_CMD's data signals in the order :func:`valve_args` gives them (the DBC's order)
VALVE_SIGNALS = ("i_a", "i_b", "enable")
_NEUTRAL_ARGS = (0.0, 0.0, 0)  #: both solenoids off, disabled


def valve_args(cmd: Command | None) -> tuple[float, float, int]:
    """:func:`valve_values` as a tuple in :data:`VALVE_SIGNALS` order (``i_a``, ``i_b`` [mA],
    ``enable``), for :meth:`hil.can.codec.Sender.encode_args` when the DBC has that order."""
    if cmd is None:
        return _NEUTRAL_ARGS
    return cmd.i_a_mA, cmd.i_b_mA, 1


def valve_values(cmd: Command | None) -> dict[str, float]:
    """VALVE_CMD signals; ``None`` is the neutral command (both solenoids off, disabled)."""
    if cmd is None:
        return {"i_a": 0.0, "i_b": 0.0, "enable": 0}
    return {"i_a": cmd.i_a_mA, "i_b": cmd.i_b_mA, "enable": 1}


def valve_currents(frame: Frame) -> tuple[float, float]:
    """Solenoid currents (A, B) [mA] of a VALVE_CMD frame; a disabled command is neutral."""
    v = frame.values
    if not v.get("enable", 1):
        return 0.0, 0.0
    return float(v["i_a"]), float(v["i_b"])


def status_values(state: int, faults: int, overruns: int, rejects: Mapping[str, int],
                  cmd_clipped: int = 0, *, test_slow_fault_reaction: bool = False) -> dict:
    """CTRL_STATUS signals; the counters saturate at their DBC maximum here (so that the
    codec's clip, which counts every saturation, never sees them out of range).
    ``test_slow_fault_reaction``: the service runs with the test-bench switch."""
    values: dict[str, float] = {"state": state, "overruns": min(overruns, 255),
                                "test_slow_fault_reaction": int(test_slow_fault_reaction)}
    for name, bit in _BIT.items():
        values[name] = 1 if faults & bit else 0
    values["rej_crc"] = min(rejects.get("crc", 0), 63)
    values["rej_counter"] = min(
        rejects.get("counter_repeat", 0) + rejects.get("counter_jump", 0), 63
    )
    values["rej_range"] = min(rejects.get("out_of_range", 0), 63)
    values["rej_length"] = min(rejects.get("length", 0), 15)
    values["cmd_clipped"] = min(cmd_clipped, 63)
    return values


class StatusValues:
    """:func:`status_values` built again only when what it reads changed; otherwise the same
    dict as the last call (CTRL_STATUS at its cycle mostly repeats the frame before, and the
    codec then reuses that payload: hil.can.codec, Sender.encode). Do not modify the dict.

    ``order``: the values as a tuple in this signal order instead (the DBC's, for
    :meth:`hil.can.codec.Sender.encode_args`), again the same object until a change, so the
    sender's comparison with the last frame's values is an identity check."""

    __slots__ = ("_key", "_order", "_values")

    def __init__(self, order: tuple[str, ...] | None = None) -> None:
        self._key: tuple | None = None
        self._order = order
        self._values: dict[str, float] | tuple[float, ...] = {}

    def __call__(self, state: int, faults: int, overruns: int, rejects: Mapping[str, int],
                 cmd_clipped: int = 0, *, test_slow_fault_reaction: bool = False
                 ) -> dict[str, float] | tuple[float, ...]:
        """The values of :func:`status_values` for these arguments (a tuple in ``order``
        when one was given)."""
        get = rejects.get
        key = (state, faults, overruns, get("crc", 0), get("counter_repeat", 0),
               get("counter_jump", 0), get("out_of_range", 0), get("length", 0), cmd_clipped,
               test_slow_fault_reaction)
        if key != self._key:
            values = status_values(state, faults, overruns, rejects, cmd_clipped,
                                   test_slow_fault_reaction=test_slow_fault_reaction)
            order = self._order
            self._values = values if order is None else tuple(values[n] for n in order)
            self._key = key
        return self._values


def health_values(bus_state: int, faults: int, rx_err: int, tx_err: int, err_frames: int,
                  tx_full: int, rej_source: int, j1939_address: int) -> dict[str, float]:
    """CTRL_HEALTH signals; ``faults``: the service's fault bits (its CTRL_HEALTH bits are
    taken); the counters saturate at their DBC maximum here, like :func:`status_values`."""
    values: dict[str, float] = {"bus_state": bus_state}
    for name, bit in _HEALTH_BIT.items():
        values[name] = 1 if faults & bit else 0
    values["rx_err"] = min(max(rx_err, 0), 255)
    values["tx_err"] = min(max(tx_err, 0), 255)
    values["err_frames"] = min(err_frames, 255)
    values["tx_full"] = min(tx_full, 63)
    values["rej_source"] = min(rej_source, 63)
    values["j1939_address"] = min(max(j1939_address, 0), 255)
    return values


def wrap_angle(theta: float) -> float:
    """theta wrapped into [-pi, pi) [rad] (SWING_STATE carries the wrapped angle)."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


def sensor_values(reading: SensorReading) -> dict[str, dict[str, float]]:
    """SWING_STATE, MOTOR_PRESSURES and LINK_ANGLES signals of one sensor reading."""
    r = reading
    q = r.q
    return {
        "SWING_STATE": {"omega": r.omega, "theta": wrap_angle(r.theta)},
        "MOTOR_PRESSURES": {"p1": r.p1, "p2": r.p2, "Ps": r.Ps},
        "LINK_ANGLES": {"q1": q[0], "q2": q[1], "q3": q[2]},
    }


class ScenarioBusError(ValueError):
    """A scenario asks for something its frames cannot carry (message names file and value)."""

    user_error = True


def check_scenario_fits(scenario: Scenario, codec: Codec) -> None:
    """Every operator command of ``scenario`` must fit OPERATOR_CMD.omega_input's DBC range:
    a command the bus cannot carry would be clipped (or rejected as out of range) and the
    run would not be the one the file describes."""
    sig = codec.signal("OPERATOR_CMD", "omega_input")
    op = scenario.operator
    for n, v in enumerate(op.values):
        if not sig.minimum <= v <= sig.maximum:
            raise ScenarioBusError(
                f"{scenario.source or scenario.name}: operator.points[{n}]: omega_input "
                f"{v:g} rad/s is outside what OPERATOR_CMD carries ([{sig.minimum:g}, "
                f"{sig.maximum:g}] rad/s in {codec.path.name}); lower the command")


def operator_values(omega_input: float, enable: bool) -> dict[str, float]:
    return {"omega_input": omega_input, "enable": 1 if enable else 0}
