"""The hub: what a browser is sent equals a fresh decimation of the window; events land where
they happened (by wall time, lockstep too); state changes, rejects, gaps and restarts become
markers; the CSV export has the raw rows."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import numpy as np
import pytest

from hil.dashboard.decimate import minmax_decimate
from hil.dashboard.hub import SERIES, STORED, Client, Hub, ctrl_status_rejects
from hil.dashboard.markers import fault_names
from tests.hil.dashboard import synth


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def feed(hub: Hub, recs: list[dict[str, Any]], mid: str = "m1") -> None:
    for r in recs:
        hub.add_record(mid, r)


class Page:
    """What the page does with the messages (dashboard.js onData/onMessage), in Python."""

    def __init__(self) -> None:
        self.x: list[float] = []
        self.y: dict[str, list[float | None]] = {s.name: [] for s in SERIES}
        self.states: list[list[Any]] = []
        self.markers: dict[int, dict[str, Any]] = {}
        self.counters: dict[str, Any] = {}
        self.status: dict[str, Any] | None = None
        self.resets = 0

    def apply(self, msgs: list[dict[str, Any]]) -> None:
        for msg in msgs:
            if msg["type"] == "data":
                if msg["reset"]:
                    self.resets += 1
                    self.x.clear()
                    for v in self.y.values():
                        v.clear()
                    self.states.clear()
                    self.markers.clear()
                elif msg["drop"]:
                    del self.x[len(self.x) - msg["drop"]:]
                    for v in self.y.values():
                        del v[len(v) - msg["drop"]:]
                self.x += msg["x"]
                for k, vals in msg["y"].items():
                    self.y[k] += vals
            elif msg["type"] == "states":
                self.states += msg["states"]
            elif msg["type"] == "markers":
                self.markers.update({m["id"]: m for m in msg["markers"]})
            elif msg["type"] == "counters":
                self.counters = msg["counters"]
            elif msg["type"] == "status":
                self.status = msg["status"]


def expected(hub: Hub, client: Client, recs: list[dict[str, Any]], window_start_k: int,
             ) -> tuple[list[float], list[float | None]]:
    """A one-pass decimation of e_w from bucket ``window_start_k`` on."""
    w = hub.bucket_s(client)
    x = np.array([r["t_mono"] - recs[0]["t_mono"] for r in recs])
    y = np.array([r["e_w"] for r in recs], dtype=float)
    keep = np.floor(x / w) >= window_start_k
    dec = minmax_decimate(x[keep], {"e_w": y[keep]}, w)
    return dec.x, dec.y["e_w"]


def test_a_page_fed_incrementally_holds_the_decimation_of_all_it_was_sent() -> None:
    hub = Hub(window_s=30.0, history_s=60.0)
    client = hub.new_client()
    hub.set_columns(client, 200)  # 0.15 s per column
    page = Page()
    recs = synth.records(600)
    for a, b in ((0, 1), (1, 37), (37, 38), (38, 300), (300, 600)):
        feed(hub, recs[a:b])
        page.apply(hub.poll(client, 0.0))
    ex, ey = expected(hub, client, recs, 0)
    assert page.x == ex
    assert page.y["e_w"] == ey
    assert max(v for v in page.y["e_w"] if v is not None) == synth.SPIKE_E_W
    assert len(page.x) < len(recs) / 2  # decimated: 20 columns of 30 ticks
    assert page.resets == 1  # only the first message starts over
    assert hub.poll(client) == [] or all(m["type"] == "counters" for m in hub.poll(client))


def test_a_new_page_gets_only_the_last_window() -> None:
    hub = Hub(window_s=1.0, history_s=2.0)
    client = hub.new_client()
    hub.set_columns(client, 100)  # 10 ms columns: 2 ticks each
    recs = synth.records(600)  # 3 s
    feed(hub, recs)
    page = Page()
    page.apply(hub.poll(client, 0.0))
    assert page.x[0] >= 3.0 - 1.0 - 0.01 - 1e-9
    assert page.x[-1] == pytest.approx(599 * synth.DT)
    ex, ey = expected(hub, client, recs, math.floor((599 * synth.DT - 1.0) / 0.01))
    assert page.x == ex and page.y["e_w"] == ey
    # a resize starts the page over at the new resolution
    hub.set_columns(client, 50)
    page.apply(hub.poll(client, 0.0))
    assert page.resets == 2
    assert len(page.x) <= 2 * 50 + 2


def test_values_are_scaled_to_display_units() -> None:
    hub = Hub()
    client = hub.new_client()
    feed(hub, synth.records(3))
    page = Page()
    page.apply(hub.poll(client, 0.0))
    assert page.y["lateness_ms"][0] == pytest.approx(0.1)  # 1e-4 s
    assert page.y["compute_ms"][0] == pytest.approx(0.3)
    assert page.y["beta_hat_3"][0] == pytest.approx(110.0)


def test_state_changes_and_events_are_one_marker_each_where_they_happened() -> None:
    """Lockstep-like: the wall clock runs 4x slower than t_mono; events are stamped with
    another monotonic clock entirely (as the publisher does)."""
    wall = synth.DT / 4
    hub = Hub()
    client = hub.new_client()
    recs = synth.records(600, wall_per_tick=wall)
    evs = synth.events(wall_per_tick=wall)
    hub.add_event("m1", evs[0])  # start: before any record
    for k, r in enumerate(recs):
        if k == synth.SAFE_SEQ[0]:
            hub.add_event("m1", evs[1])  # arrives before the first SAFE record
        hub.add_record("m1", r)
        if k == synth.SAFE_SEQ[1] + 3:
            hub.add_event("m1", evs[2])  # arrives after the record that shows it
    hub.add_event("m1", evs[3])
    page = Page()
    page.apply(hub.poll(client, 0.0))
    assert page.states == [[0.0, "ACTIVE"], [pytest.approx(400 * synth.DT), "SAFE"],
                           [pytest.approx(500 * synth.DT), "ACTIVE"]]
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for mk in page.markers.values():
        by_kind.setdefault(mk["kind"], []).append(mk)
    assert [m["x"] for m in by_kind["start"]] == [0.0]
    states = sorted(by_kind["state"], key=lambda m: m["x"])
    assert [(m["new"], m["source"]) for m in states] == [("SAFE", "both"), ("ACTIVE", "both")]
    assert states[0]["x"] == pytest.approx(400 * synth.DT)  # the records' exact tick
    assert states[0]["detail"]["reason"] == "SWING_STATE stale"
    assert states[0]["detail"]["fault_names"] == ["swing_state_stale"]
    assert states[0]["label"] == "ACTIVE→SAFE: SWING_STATE stale"
    assert states[1]["x"] == pytest.approx(500 * synth.DT)
    [rej] = by_kind["reject"]
    assert rej["x"] == pytest.approx(synth.REJECT_SEQ * synth.DT)
    assert rej["detail"] == {"count": 2, "crc": 2}
    # the stop event waits for a later record, then is placed at the last one
    assert "stop" not in by_kind
    assert page.counters["events"] == 4
    assert page.counters["rej_crc"] == 2


def test_an_event_between_two_records_is_interpolated_by_wall_time() -> None:
    wall = synth.DT / 4
    hub = Hub()
    recs = synth.records(10, wall_per_tick=wall)
    feed(hub, recs[:5])
    hub.add_event("m1", {"kind": "gains", "scale": 0.5, "t_wall": synth.wall_of(3.25, wall),
                         "t_mono": 9.0})
    client = hub.new_client()
    page = Page()
    page.apply(hub.poll(client, 0.0))
    [mk] = page.markers.values()
    assert mk["x"] == pytest.approx(3.25 * synth.DT, abs=1e-5)  # t_wall ~1.8e9: µs resolution
    assert mk["label"] == "gains ×0.5"


def test_a_late_event_is_placed_at_the_last_record_after_a_while() -> None:
    clock = FakeClock()
    hub = Hub(clock=clock)
    feed(hub, synth.records(10))
    hub.add_event("m1", synth.events(n=10)[3])  # stop, after the last record
    client = hub.new_client()
    page = Page()
    page.apply(hub.poll(client, 0.0))
    assert page.markers == {}
    clock.t += 1.5
    hub.flush_pending()
    page.apply(hub.poll(client, 0.0))
    [mk] = page.markers.values()
    assert (mk["kind"], mk["x"], mk["label"]) == ("stop", pytest.approx(9 * synth.DT),
                                                  "stop (end)")


def test_a_controller_state_event_without_a_change_in_the_records_is_its_own_marker() -> None:
    hub = Hub()
    feed(hub, synth.records(300))  # ACTIVE all along
    hub.add_event("m1", {"kind": "state", "old": "ACTIVE", "new": "SAFE", "reason": "injected",
                         "t_wall": synth.wall_of(100)})
    page = Page()
    page.apply(hub.poll(hub.new_client(), 0.0))
    [mk] = [m for m in page.markers.values() if m["kind"] == "state"]
    assert (mk["new"], mk["source"], mk["x"]) == ("SAFE", "controller", pytest.approx(0.5))


def test_lost_records_and_reject_bursts_are_one_marker_per_burst() -> None:
    hub = Hub()
    recs = synth.records(400)
    for r in recs[:100] + recs[103:110] + recs[112:400]:
        hub.add_record("m1", r)
    for k in (300, 301, 302):  # a burst of rejects on three ticks
        hub.add_record("m1", {**recs[-1], "seq": 400 + k, "t_mono": (400 + k) * synth.DT,
                              "rejects": {"crc": 2 + k - 299, "length": k - 300}})
    page = Page()
    page.apply(hub.poll(hub.new_client(), 0.0))
    kinds = sorted((m["kind"], m["label"]) for m in page.markers.values())
    assert ("gap", "lost 5 records") in kinds  # 3 + 2 within 0.5 s: one marker
    rejects = [m for m in page.markers.values() if m["kind"] == "reject"]
    assert len(rejects) == 2  # the one at tick 250, and the burst at the end
    burst = max(rejects, key=lambda m: m["x"])
    assert burst["detail"] == {"count": 5, "crc": 3, "length": 2}
    assert ("gap", "lost 300 records") in kinds  # 400..699: far from the others
    assert page.counters["gaps"] == 3 and page.counters["missing"] == 305


def test_a_restart_starts_the_machine_over_and_keeps_its_early_events() -> None:
    hub = Hub()
    client = hub.new_client()
    page = Page()
    feed(hub, synth.records(100, t_mono0=50.0))
    page.apply(hub.poll(client, 0.0))
    start = {"kind": "start", "t_wall": synth.T_WALL0 + 10.0, "state": "INIT"}
    hub.add_event("m1", start)  # the new run announces itself before its first record
    later = synth.records(50, t_mono0=7.0)
    for r in later:
        r["t_wall"] += 10.5
    feed(hub, later)
    page.apply(hub.poll(client, 0.0))
    assert page.resets == 2
    assert page.x[0] == 0.0 and page.x[-1] == pytest.approx(49 * synth.DT)
    kinds = sorted(m["kind"] for m in page.markers.values())
    assert kinds == ["restart", "start"]
    assert page.counters["restarts"] == 1


def test_duplicates_and_unusable_records_are_counted_not_stored() -> None:
    hub = Hub()
    recs = synth.records(3)
    feed(hub, recs)
    assert not hub.add_record("m1", recs[-1])
    assert not hub.add_record("m1", {**recs[0], "t_mono": None})
    assert not hub.add_record("m1", {**recs[0], "seq": "7"})
    hub.add_invalid("m1")
    h = hub.health()["machines"]["m1"]
    assert (h["rows"], h["invalid"]) == (3, 3)


def test_unknown_fields_and_nulls_are_tolerated() -> None:
    hub = Hub()
    r = {**synth.records(1)[0], "omega": None, "beta_hat": None, "rejects": "odd",
         "new_field": {"x": 1}, "state": "WEIRD"}
    assert hub.add_record("m1", r)
    page = Page()
    page.apply(hub.poll(hub.new_client(), 0.0))
    assert page.y["omega"] == [None] and page.y["beta_hat_1"] == [None]
    assert page.states == [[0.0, "WEIRD"]]


def test_rows_beyond_the_history_are_trimmed() -> None:
    hub = Hub(window_s=1.0, history_s=1.0)
    feed(hub, synth.records(600))  # 3 s
    rows = list(csv.reader(io.StringIO(hub.export_csv("m1"))))[1:]
    assert 200 <= len(rows) <= 251  # 1 s (+25 % before a trim)
    assert float(rows[-1][0]) == pytest.approx(599 * synth.DT)


def test_the_csv_export_holds_the_raw_rows_of_the_window() -> None:
    hub = Hub()
    feed(hub, synth.records(600))
    text = hub.export_csv("m1", 1.0, 2.0)
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0]) == ["x_s", "seq", "t_mono", "t_wall", "state", *STORED]
    assert len(rows) == 201  # every tick of [1, 2] s: not decimated
    assert rows[0]["seq"] == "200" and rows[-1]["seq"] == "400"
    spike = next(r for r in rows if r["seq"] == str(synth.SPIKE_SEQ))
    assert float(spike["e_w"]) == synth.SPIKE_E_W
    assert rows[0]["beta_hat_3"] == "112.0" and rows[0]["rejects_total"] == "0.0"
    assert {r["state"] for r in rows} == {"ACTIVE", "SAFE"}
    assert rows[0]["omega_d_dot"] == "0.0"
    with pytest.raises(KeyError):
        hub.export_csv("nobody")


def test_status_answers_reach_the_page_once_per_change() -> None:
    hub = Hub()
    client = hub.new_client()
    feed(hub, synth.records(2))
    hub.set_status("m1", {"state": "ACTIVE", "config": {"controller": "arc"}})
    page = Page()
    page.apply(hub.poll(client, 0.0))
    assert page.status == {"state": "ACTIVE", "config": {"controller": "arc"}}
    assert not [m for m in hub.poll(client) if m["type"] == "status"]
    hub.set_status("m1", None, "no answer")
    msgs = [m for m in hub.poll(client) if m["type"] == "status"]
    assert msgs[0]["error"] == "no answer" and msgs[0]["status"]["config"]


def test_a_starting_answer_is_shown_but_asked_again_soon() -> None:
    # the controller answers STARTING while it waits for a subscriber: no configuration yet,
    # so the poller must keep asking at its short retry period (a lockstep demo can end
    # within the long one, and the page would never show the configuration)
    hub = Hub()
    feed(hub, synth.records(2))
    assert not hub.has_status("m1")
    hub.set_status("m1", {"state": "STARTING"})
    assert not hub.has_status("m1")
    hub.set_status("m1", None, "no answer")
    assert not hub.has_status("m1")
    hub.set_status("m1", {"state": "ACTIVE", "config": {"controller": "arc"}})
    assert hub.has_status("m1")
    hub.set_status("m1", None, "no answer")
    assert hub.has_status("m1")  # the last full answer is kept


def test_ctrl_status_counters_and_fault_names() -> None:
    assert ctrl_status_rejects({"crc": 1, "counter_repeat": 2, "counter_jump": 3,
                                "out_of_range": 4, "length": 5, "unknown_id": 9}) == {
        "rej_crc": 1, "rej_counter": 5, "rej_range": 4, "rej_length": 5}
    assert fault_names(0b11) == ["swing_state_stale", "swing_state_invalid"]
    assert fault_names(["a"]) == ["a"] and fault_names(None) == []


def test_window_and_history_are_checked() -> None:
    with pytest.raises(ValueError):
        Hub(window_s=10.0, history_s=5.0)
