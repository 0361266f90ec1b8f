"""Telemetry end to end: the controller service publishes every tick over Zenoh to a recorder
in another process (two Zenoh sessions over loopback, multicast scouting off, explicit
tcp/127.0.0.1 endpoints), while the plant emulator, a third process, closes the loop in
lockstep over python-can-remote. The recorder must hold exactly one record per tick with
contiguous sequence numbers, every record must validate against the shipped JSON Schema, the
events must tell the story (start, state changes, stop) and the status queryable must answer.
The recorder records the events by default and ends by itself when the controller stops.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import jsonschema
import pytest

from hil.runs.join import read_csv
from hil.telemetry.service import file_sha256
from tests.hil.commands.test_demo_cli import short_scenario

from .conftest import PY, free_port, hil

SCHEMA = Path(__file__).resolve().parents[2] / "docs" / "telemetry.schema.json"
#: the loop's length [s] (paper-flat cut short): every tick of a run reaches the recorder
#: whatever its length; 4 s hold the start, the swing and its stop
LOOP_S = 4.0


def wait_for_line(path: Path, text: str, timeout: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            raise AssertionError(f"process exited early:\n{path.read_text()[-3000:]}")
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not seen in {path} within {timeout} s:\n"
                         f"{path.read_text()[-3000:] if path.exists() else ''}")


def schema_for(name: str) -> dict:
    doc = json.loads(SCHEMA.read_text())
    return {"$ref": f"#/$defs/{name}", "$defs": doc.get("$defs", {})} if "$defs" in doc else doc


@pytest.mark.slow
def test_every_tick_reaches_the_recorder_and_status_answers(remote_bus: str, tmp_path: Path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ctrl_log, rec_log, emu_log = (tmp_path / n for n in ("ctrl.log", "rec.log", "emu.log"))
    ctrl = hil("controller", "--interface", "remote", "--channel", remote_bus, "--lockstep",
               "--zenoh-listen", endpoint, "--wait-for-subscriber", "60",
               "--record", str(tmp_path / "ticks.csv"), log=ctrl_log)
    procs = [ctrl]
    try:
        wait_for_line(ctrl_log, "telemetry: zenoh listen", 60, ctrl)
        rec = hil("telemetry", "record", "--connect", endpoint, "--out",
                  str(tmp_path / "rec.jsonl"), log=rec_log)  # the events beside it
        procs.append(rec)
        wait_for_line(ctrl_log, "telemetry subscriber matched", 60, ctrl)
        emu = hil("emulator", "--interface", "remote", "--channel", remote_bus, "--lockstep",
                  "--scenario", str(short_scenario(tmp_path, LOOP_S)), "--sensors", "ideal",
                  "--out", str(tmp_path / "truth.csv"), log=emu_log)
        procs.append(emu)
        assert emu.wait(timeout=240) == 0, emu_log.read_text()[-3000:]
        time.sleep(0.5)
        status = subprocess.run(
            [PY, "-m", "hil.cli", "telemetry", "status", "--connect", endpoint, "--json",
             "--timeout", "10"], capture_output=True, text=True, timeout=60)
        assert status.returncode == 0, status.stderr
        st = json.loads(status.stdout)
        assert rec.poll() is None  # the controller still runs: so does the recorder
        ctrl.send_signal(signal.SIGTERM)
        assert ctrl.wait(timeout=60) == 0, ctrl_log.read_text()[-3000:]
        # the recorder ends by itself on the controller's stop event, every record in
        assert rec.wait(timeout=60) == 0, rec_log.read_text()[-3000:]
        assert "the controller stopped: recording ended" in rec_log.read_text()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()

    ticks = read_csv(tmp_path / "ticks.csv")
    n_ticks = len(ticks["t"])
    assert n_ticks >= round(LOOP_S * 200) + 1  # at 200 Hz (+ the ticks of resent sets, if any)
    records = [json.loads(line) for line in (tmp_path / "rec.jsonl").read_text().splitlines()
               if line.strip()]
    assert len(records) == n_ticks
    assert [r["seq"] for r in records] == list(range(n_ticks))
    validator = jsonschema.Draft202012Validator(schema_for("record"))
    for r in records:
        validator.validate(r)
    assert all(r["dropped"] == 0 for r in records)
    assert records[-1]["state"] == "ACTIVE"
    assert records[100]["omega_d"] == pytest.approx(ticks["omega_d"][100], abs=1e-12)
    events = [json.loads(line)
              for line in (tmp_path / "rec.events.jsonl").read_text().splitlines()
              if line.strip()]
    kinds = [e.get("kind") for e in events]
    assert "start" in kinds and "state" in kinds and kinds[-1] == "stop", kinds
    assert events[-1]["last_seq"] == n_ticks - 1
    # the status queryable answered while the service ran
    assert st["state"] == "ACTIVE"
    assert st["config"]["params"] == "arc-n" and st["config"]["controller"] == "arc"
    from dbc import DEFAULT_DBC

    assert st["config"]["dbc_sha256"] == file_sha256(DEFAULT_DBC)
    assert st["counters"]["ticks"] == n_ticks
    assert st["counters"]["telemetry_dropped"] == 0
    assert "swing-hil" in st["versions"] and "eclipse-zenoh" in st["versions"]
