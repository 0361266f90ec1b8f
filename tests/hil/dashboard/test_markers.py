"""Marker derivation on its own: where an event goes, what a record shows, which sightings
are one marker (the hub's tests check the same through its messages)."""

from __future__ import annotations

import itertools
import math

import pytest

from hil.dashboard.markers import (
    MAX_MARKERS,
    MERGE_BURST_S,
    MERGE_STATE_S,
    Timeline,
    event_detail,
    event_label,
    place_event,
    rejects_delta,
    state_label,
)


def timeline() -> Timeline:
    return Timeline(itertools.count(1).__next__)


def test_an_event_is_interpolated_between_the_records_that_bracket_its_wall_time() -> None:
    x, wall = [0.0, 0.005, 0.010], [50.0, 50.1, 50.2]
    assert place_event(x, wall, 50.05, force=False) == pytest.approx(0.0025)
    assert place_event(x, wall, 49.0, force=False) == 0.0  # older than every record
    assert place_event(x, wall, math.nan, force=False) == 0.010  # no wall time: the newest
    assert place_event(x, wall, 50.3, force=False) is None  # wait for a later record
    assert place_event(x, wall, 50.3, force=True) == 0.010
    assert place_event([], [], 50.0, force=True) is None
    assert place_event(x, [50.0, math.nan, 50.2], 50.05, force=False) == 0.005


def test_rejects_delta_is_the_growth_of_each_counter() -> None:
    assert rejects_delta(None, {"crc": 3}) == {}
    assert rejects_delta({"crc": 3, "length": 1}, {"crc": 5, "length": 1, "range": 2}) == {
        "crc": 2, "range": 2}


def test_event_texts() -> None:
    assert event_label("gains", {"scale": 0.5}) == "gains ×0.5"
    assert event_label("stop", {"reason": "sigterm"}) == "stop (sigterm)"
    assert event_label("start", {"reason": "x"}) == "start"
    assert event_label("custom", {}) == "custom"
    assert event_label("bus", {"what": "state", "new": "bus_off"}) == "CAN bus-off"
    assert event_label("bus", {"what": "tx_stalled", "cycles": 4}) == "TX stalled (4 cycles)"
    assert state_label("ACTIVE", "SAFE", {"reason": "stale"}) == "ACTIVE→SAFE: stale"
    detail = event_detail({"schema": 1, "seq": 4, "t_mono": 1.0, "t_wall": 2.0, "faults": 0b1})
    assert detail == {"t_wall": 2.0, "faults": 1, "fault_names": ["swing_state_stale"]}
    assert event_detail({"faults": {"odd": 1}})["faults"] == {"odd": 1}  # shown as it is


def test_a_burst_is_one_marker_and_a_later_one_its_own() -> None:
    tl = timeline()
    tl.from_record(1.0, restart_why=None, gap=(10, 12), old_state="ACTIVE", state="ACTIVE",
                   rejected={})
    tl.from_record(1.0 + MERGE_BURST_S / 2, restart_why=None, gap=(20, 20),
                   old_state="ACTIVE", state="ACTIVE", rejected={"crc": 2})
    tl.from_record(1.0 + MERGE_BURST_S * 0.9, restart_why=None, gap=None,
                   old_state="ACTIVE", state="ACTIVE", rejected={"crc": 1, "length": 1})
    tl.from_record(1.0 + MERGE_BURST_S * 3, restart_why=None, gap=(40, 41),
                   old_state="ACTIVE", state="ACTIVE", rejected={})
    gaps = [m for m in tl.markers.values() if m.kind == "gap"]
    assert [(g.label, g.detail) for g in gaps] == [
        ("lost 4 records", {"count": 4, "first_missing_seq": 10}),
        ("lost 2 records", {"count": 2, "first_missing_seq": 40})]
    [rej] = [m for m in tl.markers.values() if m.kind == "reject"]
    assert rej.label == "4 CAN frames rejected"
    assert rej.detail == {"count": 4, "crc": 3, "length": 1}


def test_a_state_change_and_its_event_are_one_marker_at_the_records_tick() -> None:
    tl = timeline()
    tl.from_event(2.1, {"kind": "state", "old": "ACTIVE", "new": "SAFE", "reason": "stale"})
    tl.from_record(2.0, restart_why=None, gap=None, old_state="ACTIVE", state="SAFE",
                   rejected={})
    [mk] = tl.markers.values()
    assert (mk.x, mk.source, mk.label, mk.new) == (2.0, "both", "ACTIVE→SAFE: stale", "SAFE")
    tl.from_record(2.0 + MERGE_STATE_S * 2, restart_why=None, gap=None, old_state="SAFE",
                   state="ACTIVE", rejected={})
    tl.from_event(2.0 + MERGE_STATE_S * 4, {"kind": "state", "old": "SAFE", "new": "ACTIVE"})
    assert [m.source for m in tl.markers.values()] == ["both", "records", "controller"]


def test_a_first_record_and_an_unchanged_state_make_no_marker_a_restart_does() -> None:
    tl = timeline()
    tl.from_record(0.0, restart_why=None, gap=None, old_state=None, state="ACTIVE",
                   rejected={})
    assert tl.markers == {}
    tl.from_record(0.0, restart_why="seq 9 -> 0", gap=None, old_state=None, state="ACTIVE",
                   rejected={})
    [mk] = tl.markers.values()
    assert (mk.kind, mk.detail) == ("restart", {"why": "seq 9 -> 0"})


def test_revisions_say_what_changed_and_the_oldest_markers_go() -> None:
    ids = itertools.count(1).__next__
    a, b = Timeline(ids), Timeline(ids)
    a.from_event(0.0, {"kind": "start"})
    b.from_event(0.0, {"kind": "start"})
    assert [m["id"] for m in a.changed_since(0)] == [1] and list(b.markers) == [2]
    seen = a.rev
    a.from_record(0.1, restart_why=None, gap=(1, 1), old_state="A", state="A", rejected={})
    assert [m["kind"] for m in a.changed_since(seen)] == ["gap"]
    seen = a.rev
    a.from_record(0.2, restart_why=None, gap=(3, 3), old_state="A", state="A", rejected={})
    assert [m["label"] for m in a.changed_since(seen)] == ["lost 2 records"]  # merged: resent
    a.forget_before(0.05)
    assert [m.kind for m in a.markers.values()] == ["gap"]
    rev = a.rev
    a.clear()
    assert a.markers == {} and a.rev > rev
    for k in range(MAX_MARKERS + 5):
        a.from_event(float(k), {"kind": "gains", "scale": 1})
    assert len(a.markers) == MAX_MARKERS and min(a.markers) > 5
