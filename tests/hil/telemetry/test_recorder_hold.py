"""The recorder while it does not yet know the controller's session: nothing is lost silently.

No Zenoh here: a stand-in session and samples, and an ``identify`` that answers only when the
test says so (a busy machine where the status answer comes late).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from hil.telemetry import recorder
from hil.telemetry.recorder import Recorder
from hil.telemetry.status import StatusReply

CONTROLLER = "a1" * 16


class FakeSession:
    """Only what Recorder.start/stop use: subscribers that are never called by Zenoh."""

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        return SimpleNamespace(undeclare=lambda: None)


def sample(seq: int, zid: str = CONTROLLER) -> Any:
    text = json.dumps({"schema": 1, "seq": seq, "dropped": 0})
    return SimpleNamespace(
        payload=SimpleNamespace(to_string=lambda: text),
        source_info=SimpleNamespace(source_id=SimpleNamespace(zid=zid)))


class LateStatus:
    """An identify callable that answers (with the controller's session) once released."""

    def __init__(self) -> None:
        self.asked = threading.Event()
        self.release = threading.Event()

    def __call__(self) -> list[StatusReply]:
        self.asked.set()
        assert self.release.wait(30)
        return [StatusReply(CONTROLLER, {"state": "ACTIVE", "session": {"zid": CONTROLLER}})]


def test_records_held_while_the_status_answers_late_are_all_written(tmp_path: Path) -> None:
    late = LateStatus()
    out = tmp_path / "rec.jsonl"
    rec = Recorder(FakeSession(), "m", out, identify=late)
    rec.start()
    n = 2000  # a full-speed burst (the two-process test) before the status answer arrives
    for k in range(n):
        rec._on_record(sample(k))
    assert late.asked.wait(10)
    late.release.set()
    summary = rec.stop()
    seqs = [json.loads(x)["seq"] for x in out.read_text().splitlines()]
    assert seqs == list(range(n))
    assert summary.as_dict()["held_dropped"] == 0 and summary.controller == CONTROLLER


def test_held_records_beyond_the_bound_are_counted_and_reported(tmp_path: Path,
                                                                monkeypatch) -> None:
    monkeypatch.setattr(recorder, "PENDING_RECORDS", 10)
    late = LateStatus()
    out = tmp_path / "rec.jsonl"
    rec = Recorder(FakeSession(), "m", out, identify=late)
    rec.start()
    for k in range(25):
        rec._on_record(sample(k))
    assert late.asked.wait(10)
    late.release.set()
    summary = rec.stop()
    seqs = [json.loads(x)["seq"] for x in out.read_text().splitlines()]
    assert seqs == list(range(15, 25))  # the oldest went; the file says where it starts
    assert summary.as_dict()["held_dropped"] == 15
    lines: list[str] = []
    recorder.print_record_summary(summary, SimpleNamespace(print=lambda x: lines.append(str(x))))
    assert any("15 record(s) dropped" in x for x in lines)
