"""JSON nested too deeply to parse, from the network (a sample), a recording or a Zenoh
config file: counted as invalid or one error line naming the file, never a RecursionError."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil.telemetry.recorder import Recorder
from hil.telemetry.wire import TelemetryToolError, parse_payload, read_jsonl
from hil.telemetry.zenoh_config import ZenohConfigError, load_config_file

DEPTH = 100_000  # far beyond the interpreter's recursion limit
DEEP = "[" * DEPTH + "]" * DEPTH
ZID = "d0" * 16


class FakeSession:
    def declare_subscriber(self, key: str, handler: object) -> object:
        return SimpleNamespace(undeclare=lambda: None)


def sample(text: str) -> object:
    return SimpleNamespace(payload=SimpleNamespace(to_string=lambda: text),
                           source_info=SimpleNamespace(source_id=SimpleNamespace(zid=ZID)))


def test_a_deep_payload_is_invalid_not_a_crash(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="nested too deeply"):
        parse_payload(DEEP)
    rec = Recorder(FakeSession(), "m", tmp_path / "r.jsonl", source=ZID)
    rec.start()
    rec._on_record(sample(DEEP))  # a Zenoh callback: it must not raise
    rec._on_record(sample(json.dumps({"schema": 1, "seq": 0})))
    summary = rec.stop()
    assert summary.invalid == 1 and summary.seq.count == 1


def test_a_deep_recording_line_names_the_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "deep.jsonl"
    f.write_text(json.dumps({"schema": 1, "seq": 0}) + "\n" + DEEP + "\n")
    with pytest.raises(TelemetryToolError) as info:
        read_jsonl(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}:2: ") and "nested too deeply" in msg and "\n" not in msg


def test_a_deep_zenoh_config_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "deep.json5"
    f.write_text("{a: " + DEEP + "}")
    with pytest.raises(ZenohConfigError, match="nested too deeply") as info:
        load_config_file(f)
    assert str(f) in str(info.value)
