"""hil telemetry record/status/plot across two processes over loopback Zenoh; tool logic."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.telemetry.tools import (
    SeqTracker,
    TelemetryToolError,
    WatchState,
    load_recording,
    parse_payload,
    plot_recording,
    query_status,
    read_jsonl,
    records_to_columns,
)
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


def _write_recording(path: Path, n: int, with_t: bool = True) -> None:
    with path.open("w") as fh:
        for k in range(n):
            rec = {"schema": 1, "seq": k, "t_mono": 100.0 + 0.005 * k, "state": "ACTIVE",
                   "omega_input": 0.5, "omega_d": 0.5 * np.tanh(k / 100), "omega": None,
                   "e_w": 1e-4, "p1": 120.0, "p2": 20.0, "beta_hat": [1, 2, 3, 4, 5, None],
                   "q": [0.1, 0.2, 0.3], "rejects": {"crc": k // 10}}
            if with_t:
                rec["t"] = 0.005 * k + 7.0
            fh.write(json.dumps(rec) + "\n")
        fh.write("\n")


def test_records_to_columns(tmp_path: Path) -> None:
    f = tmp_path / "r.jsonl"
    _write_recording(f, 50)
    cols = load_recording(f)
    assert cols["t"][0] == pytest.approx(7.0) and cols["t"].size == 50
    assert np.all(np.isnan(cols["omega"]))
    assert np.isnan(cols["beta_hat_6"][0]) and cols["beta_hat_5"][0] == 5
    assert cols["q3"][0] == pytest.approx(0.3) and cols["rejects_crc"][-1] == 4
    assert "state" not in cols
    _write_recording(f, 10, with_t=False)
    cols = load_recording(f)
    assert cols["t"][0] == 0.0 and cols["t"][-1] == pytest.approx(0.045)
    assert records_to_columns([]) == {}


def test_plot_recording_writes_the_simulate_figures(tmp_path: Path) -> None:
    f = tmp_path / "run.jsonl"
    _write_recording(f, 200)
    paths = plot_recording(f)
    assert sorted(p.name for p in paths) == ["pressures.png", "tracking_error.png",
                                             "velocity.png"]
    assert all(p.parent == tmp_path / "run-plots" and p.stat().st_size > 1000 for p in paths)


def test_bad_recording_names_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.jsonl"
    f.write_text('{"seq": 0}\nnot json\n')
    with pytest.raises(TelemetryToolError, match=r"bad\.jsonl:2"):
        read_jsonl(f)
    f.write_text("")
    with pytest.raises(TelemetryToolError, match="no records"):
        load_recording(f)


def test_plot_cli_on_bad_file_is_one_line_error(tmp_path: Path) -> None:
    f = tmp_path / "bad.jsonl"
    f.write_text("[1]\n")
    r = subprocess.run([sys.executable, "-m", "hil.cli", "telemetry", "plot", str(f)],
                       capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert r.returncode == 2
    assert r.stderr.strip().startswith("hil telemetry: error:") and "bad.jsonl:1" in r.stderr
    assert "Traceback" not in r.stderr


def test_watch_state_rate_and_gaps() -> None:
    now = [0.0]
    w = WatchState(clock=lambda: now[0])
    for k in range(400):
        now[0] = k * 0.005
        if k != 100:
            w.on_record({"seq": k, "state": "ACTIVE", "omega": 0.1})
    snap = w.snapshot()
    assert snap["latest"]["seq"] == 399 and snap["seq"]["missing"] == 1
    assert w.rate_hz() == pytest.approx(200.0, rel=0.02)
    now[0] += 10.0
    assert w.rate_hz() == 0.0
