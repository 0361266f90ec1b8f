"""The telemetry record, event and status schema in code (docs/telemetry.schema.json is the spec).

One record per controller tick, published as JSON on
``swing-hil/<machine_id>/controller/telemetry``.
Units are the paper's (Table 1): rad/s, rad/s², bar, L/min, mA, s. JSON has no NaN or infinity:
every non-finite number (a signal not available this tick, e.g. in SAFE with stale inputs, or
a Diagnostics field a controller does not use) is written as ``null``.

Field list (see docs/telemetry.md for the full table):

- ``schema`` (int, :data:`SCHEMA_VERSION`), ``seq`` (+1 per tick), ``t_mono`` (monotonic clock
  of the tick start [s], ``time.monotonic`` or the lockstep clock), ``t_wall`` (Unix time [s]),
  ``t`` (controller time of the measurement [s] or null), ``state`` (INIT/ACTIVE/SAFE/FAULT);
- from the :class:`~controller.types.Measurement`: ``omega_input``, ``omega`` [rad/s], ``p1``,
  ``p2``, ``Ps`` [bar], ``q`` (3 link angles [rad]);
- from the :class:`~controller.types.Command` and its Diagnostics: ``omega_d`` [rad/s],
  ``omega_d_dot`` [rad/s²], ``e_w`` [rad/s], ``P_L``, ``P_Ld``, ``e_p`` [bar], ``Q_Ld``
  [L/min], ``i_a_mA``, ``i_b_mA`` [mA], ``beta_hat`` (6 estimates, eq. 23), ``robust_gain``
  [(L/min)/bar, eq. 28], ``u`` (normalised spool command, -1..1);
- timing and health: ``lateness_s``, ``compute_s`` [s], ``rejects`` (rejected CAN frames by
  reason, cumulative), ``dropped`` (telemetry records dropped so far, cumulative; the
  publisher overwrites it with its own count when it sends the record), ``clipped`` (values
  the controller's sends saturated to their DBC range, cumulative).
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Iterable, Mapping
from typing import Any

from controller.types import Command, Measurement
from hil.common.jsonsafe import json_safe

#: version of the record/event/status layout; bump on any incompatible change
SCHEMA_VERSION = 1

#: reasons a CAN frame is rejected (hil.can.codec.RejectReason); always present in ``rejects``
REJECT_REASONS: tuple[str, ...] = (
    "crc", "counter_repeat", "counter_jump", "out_of_range", "length", "unknown_id", "source",
)

#: a machine id: one Zenoh key chunk of ``swing-hil/<id>/...``, 1..64 characters, no space
#: or control character (an id is printed in logs and summaries: a newline would forge a
#: line), none of Zenoh's separators and wildcards / * $ ? #, not starting with @ (Zenoh's
#: verbatim chunks). The one rule for every place an id enters: the command line, the
#: gateway configuration ([machine] id), the telemetry tools and the dashboard.
MACHINE_ID_PATTERN = r"(?!@)[^/*$?#\s\x00-\x1f\x7f-\x9f]{1,64}"
#: the rule in words (the error messages say it)
MACHINE_ID_RULE = ("1-64 characters without spaces, control characters or / * $ ? #, not "
                   "starting with @ (e.g. excavator-1)")
_MACHINE_ID = re.compile(MACHINE_ID_PATTERN)


class MachineIdError(ValueError):
    """A machine id that breaks :data:`MACHINE_ID_PATTERN` (the message says the rule)."""

    user_error = True


def is_machine_id(value: object) -> bool:
    """True if ``value`` is a usable machine id (:data:`MACHINE_ID_PATTERN`)."""
    return isinstance(value, str) and _MACHINE_ID.fullmatch(value) is not None


def check_machine_id(value: object, what: str = "machine id") -> str:
    """``value`` if it is a usable machine id, else :class:`MachineIdError` naming ``what``
    (the option or field) and the rule in one line."""
    if not is_machine_id(value):
        raise MachineIdError(f"{what} {value!r}: use {MACHINE_ID_RULE}")
    return str(value)


#: the known controller states (CTRL_STATUS value table)
STATES: tuple[str, ...] = ("INIT", "ACTIVE", "SAFE", "FAULT")
#: the status queryable's ``state`` while the controller has no service yet (it waits for a
#: subscriber, or is still building it): such an answer has no configuration or counters
STARTING_STATE = "STARTING"

#: the numeric fields of every record (null when not available)
NUMERIC_FIELDS: tuple[str, ...] = (
    "t", "omega_input", "omega_d", "omega_d_dot", "omega", "e_w", "p1", "p2", "Ps",
    "P_L", "P_Ld", "e_p", "Q_Ld", "i_a_mA", "i_b_mA", "robust_gain", "u",
    "lateness_s", "compute_s",
)

#: every key of a record made by :func:`make_record`
RECORD_FIELDS: tuple[str, ...] = (
    "schema", "seq", "t_mono", "t_wall", "state", *NUMERIC_FIELDS,
    "q", "beta_hat", "rejects", "dropped", "clipped",
)


def finite_or_none(x: float | None) -> float | None:
    """``float(x)`` if it is finite, else None (JSON null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _vector(xs: Iterable[float] | None, n: int) -> list[float | None] | None:
    if xs is None:
        return None
    out = [finite_or_none(x) for x in xs]
    return out if len(out) == n else None


def state_name(state: object) -> str:
    """An enum member's name, or the string itself (``State.SAFE`` -> ``"SAFE"``)."""
    if isinstance(state, enum.Enum):
        return state.name
    return str(state)


def make_record(
    seq: int,
    t_mono: float,
    t_wall: float,
    state: object,
    m: Measurement | None,
    cmd: Command | None,
    lateness_s: float,
    compute_s: float,
    rejects: Mapping[str, int],
    dropped: int,
    clipped: int = 0,
) -> dict[str, Any]:
    """One telemetry record (a JSON-ready dict with no NaN/inf) for tick ``seq``.

    ``m`` None: no valid measurement this tick (inputs null); ``cmd`` None: no controller
    step ran (controller outputs null). ``rejects`` holds cumulative counts by reason; the
    reasons of :data:`REJECT_REASONS` are always present (0 if absent), other keys are kept.
    Cost: ~5 µs per call on the build machine (it runs in the control loop).
    """
    d = cmd.diag if cmd is not None else None
    if d is not None:
        P_L = d.P_L
    elif m is not None:
        P_L = m.p1 - m.p2  # measured load pressure [bar]
    else:
        P_L = None
    rej = {k: int(rejects.get(k, 0)) for k in REJECT_REASONS}
    for k, v in rejects.items():
        if k not in rej:
            rej[str(k)] = int(v)
    return {
        "schema": SCHEMA_VERSION,
        "seq": int(seq),
        "t_mono": float(t_mono),
        "t_wall": float(t_wall),
        "state": state_name(state),
        "t": finite_or_none(m.t) if m is not None else None,
        "omega_input": finite_or_none(m.omega_input) if m is not None else None,
        "omega_d": finite_or_none(d.omega_d) if d is not None else None,  # eq. (7)
        "omega_d_dot": finite_or_none(d.omega_d_dot) if d is not None else None,
        "omega": finite_or_none(m.omega) if m is not None else None,
        "e_w": finite_or_none(d.e_w) if d is not None else None,
        "p1": finite_or_none(m.p1) if m is not None else None,
        "p2": finite_or_none(m.p2) if m is not None else None,
        "Ps": finite_or_none(m.Ps) if m is not None else None,
        "P_L": finite_or_none(P_L),
        "P_Ld": finite_or_none(d.P_Ld) if d is not None else None,  # eq. (14)+(20)
        "e_p": finite_or_none(d.e_p) if d is not None else None,
        "Q_Ld": finite_or_none(d.Q_Ld) if d is not None else None,  # eq. (24)+(28)
        "i_a_mA": finite_or_none(cmd.i_a_mA) if cmd is not None else None,
        "i_b_mA": finite_or_none(cmd.i_b_mA) if cmd is not None else None,
        "robust_gain": finite_or_none(d.robust_gain) if d is not None else None,  # eq. (28)
        "u": finite_or_none(d.u) if d is not None else None,
        "lateness_s": finite_or_none(lateness_s),
        "compute_s": finite_or_none(compute_s),
        "q": _vector(m.q, 3) if m is not None else None,
        "beta_hat": _vector(d.beta_hat, 6) if d is not None else None,  # eq. (23)
        "rejects": rej,
        "dropped": int(dropped),
        "clipped": int(clipped),
    }


def make_event(seq: int, t_mono: float, t_wall: float, kind: str,
               fields: Mapping[str, Any]) -> dict[str, Any]:
    """One event (``kind``: start, stop, state_change, fault, recovery, ...) with its fields."""
    ev: dict[str, Any] = {k: json_safe(v) for k, v in fields.items()}
    ev.update(schema=SCHEMA_VERSION, seq=int(seq), t_mono=float(t_mono), t_wall=float(t_wall),
              kind=str(kind))
    return ev
