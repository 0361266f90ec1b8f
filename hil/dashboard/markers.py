"""The dashboard's timeline markers of one machine: what goes on the timeline, where, and which
sightings are one marker.

Sources: the controller's events (``start``, ``stop``, ``state`` with reason and faults,
``gains``, any other kind) and what the records themselves show: state changes, rejected CAN
frames (growth of the cumulative ``rejects`` counters), lost records (gaps in ``seq``) and a
restart of the publisher. Merging: a controller ``state`` event and the same change seen in
the records within :data:`MERGE_STATE_S` are one marker (placed at the record's tick); lost
records or rejects closer than :data:`MERGE_BURST_S` are one marker per burst.

The pure functions (:func:`place_event`, :func:`rejects_delta`, :func:`event_detail`,
:func:`event_label`, :func:`state_label`) derive; a :class:`Timeline` keeps one machine's
markers and their revisions (a browser is resent the markers changed since its last
revision). Not thread-safe: the hub calls it under its lock.
"""

from __future__ import annotations

import bisect
import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

#: a controller ``state`` event and a state change seen in the records within this time [s]
#: are one marker
MERGE_STATE_S = 1.0
#: reject / gap markers closer than this [s] are merged into one (a burst is one marker)
MERGE_BURST_S = 0.5
#: markers kept per machine
MAX_MARKERS = 2000
#: how many of the newest markers a state change looks through for its twin
STATE_LOOKBACK = 32
#: how many of the newest markers a burst looks through for the one it continues
BURST_LOOKBACK = 8
#: a detail that names the first of a burst, not a count to add up
FIRST_MISSING_SEQ = "first_missing_seq"


@dataclass
class Marker:
    """One mark on the timeline."""

    id: int
    x: float  #: position on the machine's time axis [s]
    kind: str  #: start, stop, state, gains, reject, gap, restart, or the event's own kind
    label: str  #: short text on the chart
    detail: dict[str, Any]  #: everything known about it (the event's fields, counts, ...)
    source: str  #: "controller" (an event), "records" (seen in the records) or "both"
    rev: int = 0  #: revision of its last change (clients resend changed markers)
    new: str | None = None  #: for state markers: the state entered

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "kind": self.kind, "label": self.label,
                "detail": self.detail, "source": self.source, "new": self.new}


# -- pure derivation -------------------------------------------------------------------------

def place_event(x: Sequence[float], t_wall: Sequence[float], when: float,
                force: bool) -> float | None:
    """Where on the time axis ``x`` [s] an event of wall time ``when`` [s] goes, given each
    record's ``t_wall`` [s] (ascending with ``x``): interpolated between the two records that
    bracket it; at the first record if it is older than all, at the newest if it has no wall
    time; None while no record after it has arrived (unless ``force``: then the newest)."""
    n = len(x)
    if n == 0:
        return None
    if not math.isfinite(when):
        return x[-1]
    i = bisect.bisect_left(t_wall, when)
    if i >= n:
        return x[-1] if force else None
    if i == 0:
        return x[0]
    w0, w1 = t_wall[i - 1], t_wall[i]
    if not (math.isfinite(w0) and math.isfinite(w1)) or w1 <= w0:
        return x[i]
    f = (when - w0) / (w1 - w0)
    return x[i - 1] + f * (x[i] - x[i - 1])


def rejects_delta(last: Mapping[str, int] | None, now: Mapping[str, int]) -> dict[str, int]:
    """The growth of each cumulative reject counter since ``last`` (reason -> frames); empty
    for the first record (``last`` None) and for counters that did not grow."""
    if last is None:
        return {}
    return {k: v - last.get(k, 0) for k, v in now.items() if v > last.get(k, 0)}


def fault_names(faults: Any) -> list[str]:
    """A ``faults`` field (CTRL_STATUS bits as an int, or already a list of names) as names."""
    if isinstance(faults, list):
        return [str(f) for f in faults]
    if isinstance(faults, int) and not isinstance(faults, bool):
        from hil.can.frames import fault_list

        return fault_list(faults)
    return []


def event_detail(ev: Mapping[str, Any]) -> dict[str, Any]:
    """An event's fields for its marker (without the publisher's bookkeeping), with the fault
    bits also as names."""
    detail = {k: v for k, v in ev.items() if k not in ("schema", "seq", "t_mono")}
    if "faults" in detail:
        with contextlib.suppress(Exception):  # a foreign faults value: shown as it is
            detail["fault_names"] = fault_names(detail["faults"])
    return detail


def state_label(old: str, new: str, detail: Mapping[str, Any]) -> str:
    """``OLD→NEW``, with the reason if the detail gives one."""
    label = f"{old}→{new}"
    reason = detail.get("reason")
    return f"{label}: {reason}" if reason else label


def event_label(kind: str, detail: Mapping[str, Any]) -> str:
    """The chart text of a controller event that is not a state change."""
    if kind == "gains":
        return f"gains ×{detail.get('scale', '?')}"
    if kind == "stop" and detail.get("reason"):
        return f"stop ({detail['reason']})"
    if kind == "bus":  # the CAN interface (CTRL_HEALTH): a new state, TX stalled/resumed
        what = detail.get("what")
        if what == "state":
            return f"CAN {str(detail.get('new', '?')).replace('_', '-')}"
        if what in ("tx_stalled", "tx_resumed"):
            return f"TX {what[3:]} ({detail.get('cycles', '?')} cycles)"
    return kind


def gap_label(n: int) -> str:
    return f"lost {n} record{'s' if n != 1 else ''}"


def reject_label(n: int) -> str:
    return f"{n} CAN frame{'s' if n != 1 else ''} rejected"


# -- one machine's markers ---------------------------------------------------------------------

class Timeline:
    """One machine's markers; ``next_id`` hands out marker ids (unique across machines)."""

    def __init__(self, next_id: Callable[[], int]) -> None:
        self._next_id = next_id
        self.markers: dict[int, Marker] = {}
        self.rev = 0  #: +1 at every change (a browser has seen up to some revision)

    def changed_since(self, rev: int) -> list[dict[str, Any]]:
        """The markers added or changed after revision ``rev``, as JSON-able dicts."""
        return [mk.as_dict() for mk in self.markers.values() if mk.rev > rev]

    def clear(self) -> None:
        """Forget every marker (the machine's data starts over)."""
        self.markers.clear()
        self.rev += 1

    def forget_before(self, x: float) -> None:
        """Drop the markers placed before ``x`` [s] (their rows were trimmed)."""
        for k in [k for k, mk in self.markers.items() if mk.x < x]:
            del self.markers[k]

    def add(self, x: float, kind: str, label: str, detail: dict[str, Any], source: str,
            new: str | None = None) -> Marker:
        """A new marker; the oldest go beyond :data:`MAX_MARKERS`."""
        self.rev += 1
        mk = Marker(self._next_id(), x, kind, label, detail, source, self.rev, new)
        self.markers[mk.id] = mk
        if len(self.markers) > MAX_MARKERS:
            for old in sorted(self.markers)[: len(self.markers) - MAX_MARKERS]:
                del self.markers[old]
        return mk

    def _touch(self, mk: Marker) -> None:
        self.rev += 1
        mk.rev = self.rev

    def _recent(self, n: int) -> list[Marker]:
        return [self.markers[k] for k in sorted(self.markers)[-n:]]

    def from_record(self, x: float, *, restart_why: str | None, gap: tuple[int, int] | None,
                    old_state: str | None, state: str, rejected: Mapping[str, int]) -> None:
        """What one record at ``x`` [s] shows: the restart it is the first record after, the
        (first, last) ``seq`` lost before it, a change from ``old_state`` (None: the first
        record) and the frames ``rejected`` since the record before (:func:`rejects_delta`)."""
        if restart_why is not None:
            self.add(x, "restart", "restart", {"why": restart_why}, "records")
        if gap is not None:
            self.burst(x, "gap", gap[1] - gap[0] + 1, {FIRST_MISSING_SEQ: gap[0]}, gap_label)
        if old_state is not None and state != old_state:
            self.state_change(x, old_state, state, None, "records")
        if rejected:
            self.burst(x, "reject", sum(rejected.values()), dict(rejected), reject_label)

    def from_event(self, x: float, ev: Mapping[str, Any]) -> None:
        """A controller event placed at ``x`` [s] (:func:`place_event`)."""
        kind = str(ev.get("kind", "event"))
        if kind in ("state", "state_change"):
            old = str(ev.get("old", ev.get("from", "?")))
            new = str(ev.get("new", ev.get("to", "?")))
            self.state_change(x, old, new, ev, "controller")
            return
        detail = event_detail(ev)
        self.add(x, kind, event_label(kind, detail), detail, "controller")

    def burst(self, x: float, kind: str, n: int, detail: dict[str, Any],
              label: Callable[[int], str]) -> None:
        """``n`` lost records or rejected frames at ``x`` [s]: added to the marker of the same
        kind within :data:`MERGE_BURST_S` before, else a marker of their own."""
        for mk in reversed(self._recent(BURST_LOOKBACK)):
            if mk.kind == kind and x - mk.x <= MERGE_BURST_S:
                mk.detail["count"] = mk.detail.get("count", 0) + n
                for k, v in detail.items():
                    if isinstance(v, int) and k != FIRST_MISSING_SEQ:
                        mk.detail[k] = mk.detail.get(k, 0) + v
                mk.label = label(mk.detail["count"])
                self._touch(mk)
                return
        self.add(x, kind, label(n), {"count": n, **detail}, "records")

    def state_change(self, x: float, old: str, new: str, ev: Mapping[str, Any] | None,
                     source: str) -> None:
        """A state change seen in the records (``ev`` None) or announced by an event: one
        marker with its twin from the other source within :data:`MERGE_STATE_S`."""
        for mk in reversed(self._recent(STATE_LOOKBACK)):
            if (mk.kind == "state" and mk.new == new and mk.source != "both"
                    and mk.source != source and abs(mk.x - x) <= MERGE_STATE_S):
                if source == "records":
                    mk.x = x  # the records give the exact tick
                else:
                    mk.detail.update(event_detail(ev or {}))
                    mk.label = state_label(old, new, mk.detail)
                mk.source = "both"
                self._touch(mk)
                return
        detail = event_detail(ev) if ev is not None else {"old": old, "new": new}
        self.add(x, "state", state_label(old, new, detail), detail, source, new)
