"""The replay reader (files written by hil telemetry record, and the ways they can be wrong)
and the player (paced by t_mono at a speed, stepping, restarting)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.dashboard.hub import Hub
from hil.dashboard.recording import ReplayError, ReplayPlayer, load_replay, machine_id_for
from tests.hil.dashboard import synth


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture()
def recording(tmp_path: Path) -> tuple[Path, Path]:
    rec = synth.write_jsonl(tmp_path / "run-7.jsonl", synth.records(600))
    ev = synth.write_jsonl(tmp_path / "ev.jsonl", synth.events())
    return rec, ev


def test_a_recording_and_its_events_file(recording: tuple[Path, Path]) -> None:
    rec, ev = recording
    r = load_replay(rec, ev)
    assert r.machine_id == "run-7"
    assert len(r.records) == 600 and len(r.events) == 4
    assert r.duration_s == pytest.approx(599 * synth.DT)
    assert [e["kind"] for e in r.events] == ["start", "state", "state", "stop"]
    assert load_replay(rec, machine_id="exc-9").machine_id == "exc-9"


def test_events_in_the_same_file_and_foreign_objects_are_sorted_out(tmp_path: Path) -> None:
    objs = [*synth.events()[:2], *synth.records(20), {"state": "ACTIVE", "config": {}},
            {**synth.records(1)[0], "t_mono": None}]
    r = load_replay(synth.write_jsonl(tmp_path / "mixed.jsonl", objs))
    assert (len(r.records), len(r.events), r.skipped) == (20, 2, 2)
    # the events come out in wall time order whatever the file's order
    assert [e["kind"] for e in r.events] == ["start", "state"]


@pytest.mark.parametrize(("content", "message"), [
    (None, "cannot read"),
    ("", "empty: no telemetry record"),
    ('{"schema": 1, "seq": 0, "t_mono": 0.0, "state": "ACTIVE"}\nnot json\n',
     r"bad\.jsonl:2: not a JSON telemetry record"),
    ('{"kind": "start", "t_wall": 1.0}\n', "1 JSON object.* but no telemetry record"),
    (b"\x89PNG\r\n\x1a\n\x00\xff", "not a text file"),
])
def test_a_file_that_cannot_be_played_says_why_in_one_line(
        tmp_path: Path, content: str | bytes | None, message: str) -> None:
    path = tmp_path / "bad.jsonl"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(ReplayError, match=message) as info:
        load_replay(path)
    assert "\n" not in str(info.value)
    assert info.value.user_error


def test_a_folder_or_a_wrong_events_file_is_refused(tmp_path: Path,
                                                    recording: tuple[Path, Path]) -> None:
    rec, _ = recording
    with pytest.raises(ReplayError, match="is a folder"):
        load_replay(tmp_path)
    with pytest.raises(ReplayError, match="no event"):
        load_replay(rec, rec)  # records given as the events file


def test_machine_id_from_a_file_name() -> None:
    assert machine_id_for(Path("/x/run 3#a.jsonl")) == "run_3_a"


def test_the_player_paces_by_t_mono_at_its_speed(recording: tuple[Path, Path]) -> None:
    rec, ev = recording
    clock = FakeClock()
    hub = Hub(clock=clock)
    player = ReplayPlayer(hub, load_replay(rec, ev), speed=10.0, clock=clock)
    assert player.advance() == pytest.approx(0.0005)  # the first record at once, then 5 ms/10
    assert player.position == 1
    clock.t = 0.1  # 1 s of data at 10x
    wait = player.advance()
    assert player.position == 201
    assert wait == pytest.approx(0.0005)  # the next tick is 5 ms of data away: 0.5 ms
    player.set_speed(1.0)
    clock.t = 0.6  # 0.5 s later at 1x
    player.advance()
    assert player.position == 301
    clock.t = 100.0
    player.advance()
    assert player.finished
    assert player.advance() is None  # at the end it stops playing
    info = player.info()
    assert (info["playing"], info["finished"], info["records"]) == (False, True, 600)
    assert hub.health()["machines"]["run-7"]["records"] == 600
    assert hub.source_info["finished"]


def test_events_are_fed_with_the_record_after_them(recording: tuple[Path, Path]) -> None:
    rec, ev = recording
    hub = Hub()
    player = ReplayPlayer(hub, load_replay(rec, ev), paused=True)
    player.step(records=synth.SAFE_SEQ[0])  # up to the last ACTIVE record
    client = hub.new_client()
    msgs = [m for m in hub.poll(client, 0.0) if m["type"] == "markers"]
    assert [m["kind"] for m in msgs[0]["markers"]] == ["start", "reject"]  # no state yet
    player.step(records=1)  # the first SAFE record, and the event before it
    markers = [m for msg in hub.poll(client, 0.0) if msg["type"] == "markers"
               for m in msg["markers"]]
    assert [(m["kind"], m["new"]) for m in markers] == [("state", "SAFE")]
    assert markers[0]["x"] == pytest.approx(synth.SAFE_SEQ[0] * synth.DT)


def test_stepping_and_restarting(recording: tuple[Path, Path]) -> None:
    rec, _ = recording
    clock = FakeClock()
    hub = Hub(clock=clock)
    player = ReplayPlayer(hub, load_replay(rec), paused=True, clock=clock)
    assert player.advance() is None and player.position == 0  # paused: nothing fed
    assert player.step(records=1) == 1
    assert player.step(seconds=1.0) == 200
    assert player.info()["x"] == pytest.approx(1.0)
    player.control({"action": "step", "records": 3})
    assert player.position == 204
    player.control({"action": "restart"})
    assert player.position == 0
    assert hub.health()["machines"]["run-7"] == {
        "records": 204, "rows": 0, "epoch": 1, "markers": 0, "state": None, "invalid": 0,
        "events": 0}
    player.control({"action": "speed", "speed": 10})
    player.control({"action": "play"})
    assert player.speed == 10.0 and player.info()["playing"]
    player.control({"action": "pause"})
    assert not player.info()["playing"]
    player.control({"action": "bogus"})  # ignored
    player.control({"action": "speed", "speed": "fast"})  # ignored
    assert player.speed == 10.0
    with pytest.raises(ValueError):
        player.set_speed(0.0)


def test_play_at_the_end_plays_again(recording: tuple[Path, Path]) -> None:
    rec, _ = recording
    hub = Hub()
    player = ReplayPlayer(hub, load_replay(rec), paused=True)
    player.step(records=10_000)
    assert player.finished
    player.play()
    assert player.position == 0 and player.info()["playing"]


def test_the_player_thread_plays_to_the_end(recording: tuple[Path, Path]) -> None:
    rec, ev = recording
    hub = Hub()
    player = ReplayPlayer(hub, load_replay(rec, ev), speed=100.0)
    player.start()
    try:
        deadline = time.monotonic() + 30.0
        while not player.finished and time.monotonic() < deadline:
            time.sleep(0.02)
        assert player.finished
    finally:
        player.stop()
    h = hub.health()["machines"]["run-7"]
    assert (h["records"], h["events"]) == (600, 4)


def test_a_replay_waiting_for_its_page_starts_when_the_first_connects(
        recording: tuple[Path, Path]) -> None:
    rec, ev = recording
    clock = FakeClock()
    hub = Hub(clock=clock)
    player = ReplayPlayer(hub, load_replay(rec, ev), speed=10.0, clock=clock,
                          wait_for_page=True)
    clock.t = 1000.0  # long after the start: nobody looked yet
    assert player.advance() is None and player.position == 0
    assert player.info()["waiting_for_page"] and not player.info()["playing"]
    player.page_connected()  # the first page: playback from the first record, from now
    assert player.advance() == pytest.approx(0.0005) and player.position == 1
    clock.t = 1000.1  # 1 s of data at 10x
    player.advance()
    assert player.position == 201 and not player.info()["waiting_for_page"]
    player.pause()
    player.page_connected()  # a second page changes nothing
    assert player.advance() is None and player.position == 201


def test_a_paused_replay_stays_paused_when_a_page_connects(recording: tuple[Path, Path]) -> None:
    rec, _ = recording
    player = ReplayPlayer(Hub(), load_replay(rec), paused=True, wait_for_page=True)
    assert not player.info()["waiting_for_page"]
    player.page_connected()
    assert player.advance() is None and player.position == 0
