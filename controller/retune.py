"""New parameters for a running controller, without a reset (online calibration).

A calibration tool changes gains while the loop runs (docs/calibration.md). Only the fields a
controller reads afresh in every step can change that way: the law's gains and adaptation
rates, whose new values take effect in the next step with the trajectory, the filters, the
observers and the estimates kept as they are. Every other field (the period, the filters'
and observers' design, the bounds the estimates live in, the valve model, the supervisory
limits) shapes state built at construction and needs a restart; :func:`changed_fields` and
:func:`check_live` say which fields a new set changes and refuse the others.

Theorem 1 of the paper holds for any ``k_w, k_p > 0``, ``w_p > 0`` and ``Gamma >= 0``, so a
change of these between two steps keeps the proof's assumptions (the robust gains of eq. (28)
follow from their formulas).
"""

from __future__ import annotations

import dataclasses

from controller.params import ControllerParams

__all__ = ["ARC_LIVE_FIELDS", "PI_LIVE_FIELDS", "RetuneError", "changed_fields", "check_live"]

#: the fields ARC, ARC-N and DRC take between two steps (controller.arc_law.Gains and eq. 28)
ARC_LIVE_FIELDS = frozenset({"k_w", "k_p", "w_p", "C_s1", "eps_p", "Gamma", "include_Cs4"})
#: the fields the PI baseline takes between two steps
PI_LIVE_FIELDS = frozenset({"pi_Kp", "pi_Ki"})
#: fields that describe the set, not the law (never a reason to refuse)
_LABELS = frozenset({"name", "description", "source"})


class RetuneError(ValueError):
    """A new parameter set changes a field the running controller cannot take."""


def changed_fields(old: ControllerParams, new: ControllerParams) -> dict[str, tuple[object,
                                                                                      object]]:
    """``field -> (old, new)`` for every field that differs (labels included)."""
    out: dict[str, tuple[object, object]] = {}
    for f in dataclasses.fields(ControllerParams):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if a != b:
            out[f.name] = (a, b)
    return out


def check_live(old: ControllerParams, new: ControllerParams, live: frozenset[str]) -> None:
    """:class:`RetuneError` naming the first changed field outside ``live``."""
    for name in changed_fields(old, new):
        if name not in live and name not in _LABELS:
            raise RetuneError(f"parameter {name!r} cannot change while the controller runs "
                              f"(only {', '.join(sorted(live))}); restart with the new set")
