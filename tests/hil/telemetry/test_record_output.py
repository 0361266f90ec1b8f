"""``hil telemetry record`` never destroys an existing file before the new recording is
complete, checks its arguments before it opens anything, and keeps what it recorded when it
is killed. No Zenoh here: a stand-in session and samples (as in test_recorder_hold.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from hil.cli import main
from hil.telemetry.record import MachineIdError
from hil.telemetry.recorder import Recorder
from hil.telemetry.status import StatusReply

CONTROLLER = "c0" * 16
OLD = '{"schema": 1, "seq": 7, "old": true}\n'


class FakeSession:
    """What Recorder.start/stop use; ``fail`` makes declaring a subscriber fail."""

    def __init__(self, fail: bool = False) -> None:
        self.fail = fail

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        if self.fail:
            raise RuntimeError("zenoh: cannot declare the subscriber")
        return SimpleNamespace(undeclare=lambda: None)


def sample(seq: int) -> Any:
    text = json.dumps({"schema": 1, "seq": seq, "dropped": 0})
    return SimpleNamespace(payload=SimpleNamespace(to_string=lambda: text),
                           source_info=SimpleNamespace(source_id=SimpleNamespace(zid=CONTROLLER)))


def recorder(out: Path, **kw: Any) -> Recorder:
    return Recorder(kw.pop("session", FakeSession()), kw.pop("machine_id", "m"), out,
                    identify=lambda: [StatusReply(CONTROLLER, {"state": "ACTIVE"})],
                    source=CONTROLLER, **kw)


def parts(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.part"))


def test_a_bad_machine_id_leaves_an_existing_file_untouched(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "existing.jsonl"
    out.write_text(OLD)
    with pytest.raises(SystemExit) as info:
        main(["telemetry", "record", "--machine-id", "*", "--out", str(out),
              "--connect", "tcp/127.0.0.1:9", "--duration", "1"])
    assert info.value.code == 2 and "Traceback" not in capsys.readouterr().err
    assert out.read_text() == OLD
    with pytest.raises(MachineIdError):  # the recorder itself checks before opening files
        recorder(out, machine_id="*").start()
    assert out.read_text() == OLD and not parts(tmp_path)


def test_an_existing_file_is_replaced_only_when_the_recording_stops(tmp_path: Path) -> None:
    out = tmp_path / "existing.jsonl"
    out.write_text(OLD)
    out.chmod(0o640)
    rec = recorder(out)
    rec.start()
    for k in range(5):
        rec._on_record(sample(k))
    # while it records (or if it is killed now): the old file is whole, the new lines are
    # on disk in the partial file beside it
    assert out.read_text() == OLD
    (partial,) = parts(tmp_path)
    assert [json.loads(x)["seq"] for x in partial.read_text().splitlines()] == list(range(5))
    summary = rec.stop()
    assert summary.seq.count == 5
    assert [json.loads(x)["seq"] for x in out.read_text().splitlines()] == list(range(5))
    assert not parts(tmp_path) and (out.stat().st_mode & 0o777) == 0o640


def test_a_new_file_is_written_as_records_arrive(tmp_path: Path) -> None:
    out = tmp_path / "new.jsonl"
    rec = recorder(out)
    rec.start()
    rec._on_record(sample(0))
    assert json.loads(out.read_text())["seq"] == 0  # a killed recorder leaves this
    rec.stop()
    assert not parts(tmp_path)


def test_nothing_recorded_keeps_the_old_file(tmp_path: Path) -> None:
    out = tmp_path / "existing.jsonl"
    out.write_text(OLD)
    rec = recorder(out)
    rec.start()
    rec.stop()
    assert out.read_text() == OLD and not parts(tmp_path)
    assert rec.outputs[0].kept_old


def test_a_failed_start_leaves_every_file_as_it_was(tmp_path: Path) -> None:
    out, events = tmp_path / "existing.jsonl", tmp_path / "events.jsonl"
    out.write_text(OLD)
    rec = recorder(out, events_out=events, session=FakeSession(fail=True))
    with pytest.raises(RuntimeError):
        rec.start()
    assert out.read_text() == OLD and not events.exists() and not parts(tmp_path)
    rec.stop()  # still safe to call
    assert out.read_text() == OLD


def test_two_outputs_on_one_file_are_refused(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "r.jsonl"
    code = main(["telemetry", "record", "--out", str(out), "--events", str(out),
                 "--connect", "tcp/127.0.0.1:9", "--duration", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--events" in err, err
    assert not out.exists()


@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_a_recorder_stopped_or_killed_mid_stream_over_an_existing_file(tmp_path: Path,
                                                                      how: str) -> None:
    """Over Zenoh on loopback: SIGINT replaces the old file with the recording; SIGKILL
    leaves the old file whole and what was recorded in the partial file beside it."""
    from tests.hil.telemetry.test_record_status import free_port, recorder_cmd, start_producer

    port = free_port()
    prod = start_producer(port, "--n", "3000", "--rate", "500")
    out = tmp_path / "rec.jsonl"
    out.write_text(OLD)
    rec = subprocess.Popen(recorder_cmd(port, out), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            found = parts(tmp_path)
            if found and found[0].read_text().count("\n") >= 100:
                break
            time.sleep(0.05)
        else:
            pytest.fail("recorder received fewer than 100 records in 30 s")
        assert out.read_text() == OLD  # untouched while it records
        rec.send_signal(getattr(signal, how))
        _, stderr = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            rec.kill()
        prod.kill()
        prod.communicate()
    if how == "SIGINT":
        assert rec.returncode == 0, stderr
        seqs = [json.loads(x)["seq"] for x in out.read_text().splitlines()]
        assert len(seqs) >= 100 and not parts(tmp_path)
    else:
        assert out.read_text() == OLD
        (partial,) = parts(tmp_path)
        lines = partial.read_text().splitlines()
        assert len(lines) >= 100 and all(json.loads(x)["schema"] == 1 for x in lines[:-1])
