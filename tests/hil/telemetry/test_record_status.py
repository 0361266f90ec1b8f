"""hil telemetry record/status/plot across two processes over loopback Zenoh; tool logic."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.telemetry.status import query_status
from hil.telemetry.wire import TelemetryToolError
from hil.telemetry.zenoh_config import ZenohConfigError, ZenohOptions

HERE = Path(__file__).resolve().parent
PRODUCER = HERE / "telemetry_producer.py"
MACHINE = "test-machine"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_producer(port: int, *args: str) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, str(PRODUCER), "--listen", f"tcp/127.0.0.1:{port}",
         "--machine-id", MACHINE, *args],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert json.loads(p.stdout.readline()) == {"ready": True}  # session open, listening
    return p


def recorder_cmd(port: int, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "hil.cli", "telemetry", "record", "--connect",
            f"tcp/127.0.0.1:{port}", "--machine-id", MACHINE, "--out", str(out), *args]


def finish(p: subprocess.Popen) -> dict:
    out, _ = p.communicate(input="", timeout=60)
    assert p.returncode == 0
    return json.loads(out.strip().splitlines()[-1])


def test_every_record_arrives_contiguous_and_status_answers(tmp_path: Path) -> None:
    n = 2000
    port = free_port()
    prod = start_producer(port, "--n", str(n), "--hold")
    try:
        out = tmp_path / "rec.jsonl"
        events = tmp_path / "events.jsonl"
        rec = subprocess.run(recorder_cmd(port, out, "--count", str(n), "--duration", "60",
                                          "--events", str(events), "--json"),
                             capture_output=True, text=True, timeout=90)
        assert rec.returncode == 0, rec.stderr
        summary = json.loads(rec.stdout.strip().splitlines()[-1])
        assert summary["records"] == n and summary["missing"] == 0 and summary["gaps"] == 0
        lines = out.read_text().splitlines()
        assert len(lines) == n
        records = [json.loads(x) for x in lines]
        assert [r["seq"] for r in records] == list(range(n))
        assert all(r["dropped"] == 0 for r in records)
        assert all(r["beta_hat"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0] for r in records)
        # status from a third session (this process)
        doc = query_status(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",)), MACHINE, 10.0)
        assert doc["state"] == "ACTIVE" and doc["config"]["dbc_hash"] == "abc123"
        assert doc["machine_id"] == MACHINE and doc["telemetry"]["dropped"] == 0
        assert doc["telemetry"]["sent"] == n
    finally:
        result = finish(prod)  # closes its stdin: it stops serving status and exits
    assert result["matched"] and result["sent"] == n and result["dropped"] == 0
    kinds = [json.loads(x)["kind"] for x in events.read_text().splitlines()]
    assert "start" in kinds  # the recorder subscribed to events before the producer started


def test_recorder_survives_sigint_mid_stream(tmp_path: Path) -> None:
    port = free_port()
    prod = start_producer(port, "--n", "3000", "--rate", "500")
    out = tmp_path / "rec.jsonl"
    rec = subprocess.Popen(recorder_cmd(port, out, "--json"), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if out.exists() and out.read_text().count("\n") >= 200:
                break
            time.sleep(0.05)
        else:
            pytest.fail("recorder received fewer than 200 records in 30 s")
        rec.send_signal(signal.SIGINT)
        stdout, stderr = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            rec.kill()
        prod.kill()
        prod.communicate()
    assert rec.returncode == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    text = out.read_text()
    assert text.endswith("\n")  # no torn last line
    seqs = [json.loads(x)["seq"] for x in text.splitlines()]
    assert len(seqs) == summary["records"] >= 200
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(seqs) < 3000  # it really was interrupted mid-stream


def test_status_with_nobody_answering_is_a_clear_user_error() -> None:
    port = free_port()  # nothing listens there; a peer keeps retrying in the background
    with pytest.raises(TelemetryToolError, match="no answer on swing-hil/nobody/controller/status"):
        query_status(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",)), "nobody", 0.5)


def test_tools_need_an_endpoint() -> None:
    with pytest.raises(ZenohConfigError, match="--connect"):
        query_status(ZenohOptions(), MACHINE, 0.1)
