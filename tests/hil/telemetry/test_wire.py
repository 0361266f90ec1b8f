"""The wire helpers: seq gaps, payloads as records, recordings read back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.telemetry.plot import load_recording
from hil.telemetry.wire import SeqTracker, TelemetryToolError, parse_payload, read_jsonl


def test_seq_tracker_gaps_and_restarts() -> None:
    t = SeqTracker()
    got = [t.update(s) for s in (5, 6, 7, 10, 11, 20, 3, 4)]
    assert got == [None, None, None, (8, 9), None, (12, 19), None, None]
    assert t.summary() == {"records": 8, "first_seq": 5, "last_seq": 4, "gaps": 2,
                           "missing": 10, "restarts": 1}


def test_parse_payload_object_or_array() -> None:
    assert parse_payload('{"seq": 1}') == [{"seq": 1}]
    assert parse_payload('[{"seq": 1}, {"seq": 2}]') == [{"seq": 1}, {"seq": 2}]
    with pytest.raises(ValueError):
        parse_payload("[1, 2]")


def test_bad_recording_names_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.jsonl"
    f.write_text('{"seq": 0}\nnot json\n')
    with pytest.raises(TelemetryToolError, match=r"bad\.jsonl:2"):
        read_jsonl(f)
    f.write_text("")
    with pytest.raises(TelemetryToolError, match="no records"):
        load_recording(f)


def test_the_dashboards_replay_loads_the_wire_helpers_and_no_tool() -> None:
    """Replaying a file needs the record schema and the wire helpers: no Zenoh session,
    publisher, recorder, status, watch, router or plot code."""
    code = ("import json, sys; import hil.dashboard.recording; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('hil.telemetry', "
            "'zenoh', 'rich')))))")
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True,
                                       text=True, check=True, timeout=60).stdout)
    assert loaded == ["hil.telemetry", "hil.telemetry.record", "hil.telemetry.wire"]
