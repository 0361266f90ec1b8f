"""What the panel shows: a record's age is never negative, wall times read as times."""

from __future__ import annotations

import math

import pytest

from hil.dashboard.hub import Hub, wall_time_text, with_wall_times_as_text
from tests.hil.dashboard import synth
from tests.hil.dashboard.test_hub import FakeClock, Page, feed


def counters_now(hub: Hub) -> dict:
    page = Page()
    page.apply(hub.poll(hub.new_client(), 0.0))
    return page.counters


def test_the_last_record_age_is_never_negative() -> None:
    clock = FakeClock()
    hub = Hub(clock=clock)
    feed(hub, synth.records(3))
    # the poll read its clock just before the record came in (another thread): 0.535 ms back
    clock.t -= 5.35e-4
    assert counters_now(hub)["last_record_age_s"] == 0.0
    clock.t += 5.35e-4 + 1.5
    assert counters_now(hub)["last_record_age_s"] == pytest.approx(1.5)


def test_wall_times_are_shown_as_iso_utc_to_the_millisecond() -> None:
    assert wall_time_text(1_798_000_000.25) == "2026-12-23T04:26:40.250Z"
    assert wall_time_text(0) == "1970-01-01T00:00:00.000Z"
    for bad in (None, math.nan, math.inf, "1798000000", True, 1e300):
        assert wall_time_text(bad) is None, bad


def test_the_status_and_counters_carry_readable_wall_times() -> None:
    hub = Hub()
    feed(hub, synth.records(2))
    hub.set_status("m1", {"state": "ACTIVE", "t_wall": 1_798_000_000.25,
                          "last": [{"t_wall": 0.0, "kind": "start"}],
                          "config": {"controller": "arc", "t_wall": None}})
    page = Page()
    page.apply(hub.poll(hub.new_client(), 0.0))
    assert page.status == {"state": "ACTIVE", "t_wall": "2026-12-23T04:26:40.250Z",
                           "last": [{"t_wall": "1970-01-01T00:00:00.000Z", "kind": "start"}],
                           "config": {"controller": "arc", "t_wall": None}}
    assert page.counters["t_wall"] == wall_time_text(synth.wall_of(1))
    assert page.counters["t_wall"].endswith("Z")


def test_the_conversion_leaves_the_stored_document_alone() -> None:
    doc = {"t_wall": 5.0, "n": {"t_wall": 6.0}}
    assert with_wall_times_as_text(doc)["n"]["t_wall"] == "1970-01-01T00:00:06.000Z"
    assert doc == {"t_wall": 5.0, "n": {"t_wall": 6.0}}
