"""The recorder ends by itself on the controller's stop event, with every record and the
events (recorded by default); another session's stop does not end it.

No Zenoh here: a stand-in session and samples (as in test_recorder_hold.py); the end-to-end
run over Zenoh is tests/integration/test_telemetry_loop.py.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from hil.telemetry import recorder
from hil.telemetry.recorder import Recorder, default_events_path
from hil.telemetry.service import ServiceTelemetry

CONTROLLER = "a1" * 16
OTHER = "b2" * 16


class FakeSession:
    """Subscribers that Zenoh never calls: the test calls the handlers."""

    def __init__(self) -> None:
        self.keys: list[str] = []

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        self.keys.append(key)
        return SimpleNamespace(undeclare=lambda: None)


def _sample(doc: dict[str, Any], zid: str = CONTROLLER) -> Any:
    text = json.dumps(doc)
    return SimpleNamespace(
        payload=SimpleNamespace(to_string=lambda: text),
        source_info=SimpleNamespace(source_id=SimpleNamespace(zid=zid)))


def record(seq: int, zid: str = CONTROLLER) -> Any:
    return _sample({"schema": 1, "seq": seq, "dropped": 0}, zid)


def event(kind: str, seq: int, zid: str = CONTROLLER, **fields: Any) -> Any:
    return _sample({"schema": 1, "seq": seq, "t_mono": 0.0, "t_wall": 0.0, "kind": kind,
                    **fields}, zid)


def _recorder(tmp_path: Path, done: threading.Event) -> Recorder:
    return Recorder(FakeSession(), "m", tmp_path / "run.jsonl",
                    events_out=default_events_path(tmp_path / "run.jsonl"), source=CONTROLLER,
                    on_done=done.set, stop_on_controller_stop=True)


def test_the_default_events_file_sits_beside_the_recording() -> None:
    assert default_events_path(Path("/x/run.jsonl")) == Path("/x/run.events.jsonl")
    assert default_events_path(Path("rec")) == Path("rec.events.jsonl")


def test_stop_event_before_its_last_records_ends_once_they_are_in(tmp_path: Path) -> None:
    done = threading.Event()
    rec = _recorder(tmp_path, done)
    rec.start()
    rec._on_event(event("start", 1))
    for k in range(10):
        rec._on_record(record(k))
    rec._on_event(event("stop", 2, state="ACTIVE", reason="", last_seq=12))
    assert not done.is_set() and not rec.poll_controller_stop()  # 10..12 still on their way
    for k in range(10, 13):
        rec._on_record(record(k))
    assert done.is_set() and rec.poll_controller_stop()
    summary = rec.stop()
    seqs = [json.loads(x)["seq"] for x in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert seqs == list(range(13))
    kinds = [json.loads(x)["kind"]
             for x in (tmp_path / "run.events.jsonl").read_text().splitlines()]
    assert kinds == ["start", "stop"]
    d = summary.as_dict()
    assert d["stopped_by_controller"] is True and d["controller_last_seq"] == 12
    assert d["events"] == 2


def test_stop_event_after_the_last_record_ends_at_once(tmp_path: Path) -> None:
    done = threading.Event()
    rec = _recorder(tmp_path, done)
    rec.start()
    for k in range(5):
        rec._on_record(record(k))
    rec._on_event(event("stop", 1, last_seq=4))
    assert done.is_set()
    assert rec.stop().stopped_by_controller


def test_records_that_never_come_end_the_wait_after_the_grace(tmp_path: Path) -> None:
    done = threading.Event()
    rec = _recorder(tmp_path, done)
    rec.start()
    for k in range(5):
        rec._on_record(record(k))
    rec._on_event(event("stop", 1, last_seq=9))
    assert not done.is_set()
    assert not rec.poll_controller_stop(grace_s=60.0)
    assert rec.poll_controller_stop(grace_s=0.0)
    summary = rec.stop()
    assert summary.stopped_by_controller and summary.seq.last == 4


def test_a_stop_without_last_seq_ends_once_the_records_pause(tmp_path: Path,
                                                             monkeypatch) -> None:
    done = threading.Event()
    rec = _recorder(tmp_path, done)
    rec.start()
    rec._on_event(event("stop", 1))  # an older controller: its stop names no last record
    for k in range(3):  # the records queued behind it still come
        rec._on_record(record(k))
    assert not done.is_set() and not rec.poll_controller_stop()
    monkeypatch.setattr(recorder, "STOP_QUIET_S", 0.0)
    assert rec.poll_controller_stop()
    summary = rec.stop()
    assert summary.stopped_by_controller and summary.seq.count == 3


def test_a_stop_of_another_session_does_not_end_the_recording(tmp_path: Path) -> None:
    done = threading.Event()
    rec = _recorder(tmp_path, done)
    rec.start()
    rec._on_record(record(0))
    rec._on_event(event("stop", 1, zid=OTHER, last_seq=0))
    assert not done.is_set() and not rec.poll_controller_stop(grace_s=0.0)
    summary = rec.stop()
    assert not summary.stopped_by_controller and summary.events == 0


def test_without_the_option_the_stop_event_is_only_recorded(tmp_path: Path) -> None:
    done = threading.Event()
    rec = Recorder(FakeSession(), "m", tmp_path / "run.jsonl",
                   events_out=tmp_path / "ev.jsonl", source=CONTROLLER, on_done=done.set)
    rec.start()
    rec._on_record(record(0))
    rec._on_event(event("stop", 1, last_seq=0))
    assert not done.is_set() and not rec.poll_controller_stop(grace_s=0.0)
    assert rec.stop().events == 1


def test_the_stop_event_ends_even_without_an_events_file(tmp_path: Path) -> None:
    done = threading.Event()
    session = FakeSession()
    rec = Recorder(session, "m", tmp_path / "run.jsonl", source=CONTROLLER, on_done=done.set,
                   stop_on_controller_stop=True)
    rec.start()
    assert any(k.endswith("/controller/events") for k in session.keys)
    rec._on_record(record(0))
    rec._on_event(event("stop", 1, last_seq=0))
    assert done.is_set()
    rec.stop()


class _Publisher:
    """Takes the events ServiceTelemetry publishes."""

    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def publish_event(self, kind: str, **fields: Any) -> bool:
        self.events.append((kind, fields))
        return True


def test_the_controllers_stop_event_names_its_last_record() -> None:
    pub = _Publisher()
    tel = ServiceTelemetry(pub)  # type: ignore[arg-type]
    tel.service = SimpleNamespace(stats=SimpleNamespace(ticks=801))  # type: ignore[assignment]
    tel.on_event("start", {"state": "INIT"})
    tel.on_event("stop", {"state": "ACTIVE", "reason": ""})
    assert pub.events[0] == ("start", {"state": "INIT"})
    assert pub.events[1] == ("stop", {"state": "ACTIVE", "reason": "", "last_seq": 800})
    tel.service.stats.ticks = 0  # type: ignore[union-attr]
    tel.on_event("stop", {"state": "INIT", "reason": ""})
    assert pub.events[2][1]["last_seq"] is None
