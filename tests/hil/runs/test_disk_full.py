"""Results on a disk that fills up: one line naming the file and what to do (never a
traceback), the result marked incomplete with a non-zero exit, and every whole row that
reached the disk kept under the file's name (no ``.part`` left behind).

Each path runs twice: with an ENOSPC injected into one writer (runs everywhere) and, where a
512 KiB tmpfs can be mounted, on a real full disk."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.runs.collector import RunCollector
from hil.runs.rowstream import RowStream
from tests.hil.commands.test_demo_cli import short_scenario
from tests.hil.small_disk import FillingFile, small_disk  # noqa: F401 - a fixture

NAMES = ("t", "omega_d", "e_w", "p1", "p2", "P_L", "u", "state",
         *(f"beta_hat_{k}" for k in range(1, 7)))


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


def _whole_rows(path: Path, width: int) -> int:
    """The data rows of CSV ``path``, checking each one is whole (every cell a number)."""
    rows = _rows(path)
    assert rows and len(rows[0]) == width
    for r in rows[1:]:
        assert len(r) == width
        [float(x) if x else 0.0 for x in r]  # a cut line would not parse (or be short)
    return len(rows) - 1


def _one_error_line(stderr: str, *needles: str) -> str:
    lines = [ln for ln in stderr.splitlines() if "error" in ln.lower()]
    assert "Traceback" not in stderr, stderr[-3000:]
    assert len(lines) == 1, stderr[-3000:]
    for n in needles:
        assert n in lines[0], lines[0]
    assert "free space" in lines[0]
    return lines[0]


def _fill_file_of(monkeypatch: pytest.MonkeyPatch, cls: type, name: str, room: int) -> None:
    """Make the file ``name`` of every new ``cls`` writer fill up after ``room`` bytes."""
    init = cls.__init__

    def patched(self, *a, **kw) -> None:  # type: ignore[no-untyped-def]
        init(self, *a, **kw)
        path = getattr(self, "csv_path", None) or getattr(self, "path", None)
        if path is not None and Path(path).name == name and self._fh is not None:
            self._fh = FillingFile(self._fh, room)
            if getattr(self, "_writer", None) is not None:
                self._writer = csv.writer(self._fh)

    monkeypatch.setattr(cls, "__init__", patched)


# -- the writers -------------------------------------------------------------------------------

def test_collector_keeps_the_whole_rows_a_full_disk_took(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    _fill_file_of(monkeypatch, RunCollector, "ts.csv", 40_000)
    out = RunCollector(NAMES, tmp_path / "ts.csv")
    rng = np.random.default_rng(1)
    out.add_rows(rng.normal(size=(3000, len(NAMES))))  # ~0.9 MB of CSV
    assert out.error is not None and "No space left on device" in out.error
    assert out.close() == tmp_path / "ts.csv"
    kept = _whole_rows(tmp_path / "ts.csv", len(NAMES))
    assert 0 < kept < 3000 and f"its first {kept} rows are kept" in out.error
    assert out.rows == 3000 and out.metrics.active == 3000  # the metrics went on
    assert not list(tmp_path.glob("*.part"))


def test_rowstream_keeps_the_whole_rows_and_never_raises(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    _fill_file_of(monkeypatch, RowStream, "ticks.csv", 20_000)
    seen: list[str] = []
    stream = RowStream(tmp_path / "ticks.csv", ("a", "b", "c"))
    stream.on_error = seen.append
    for k in range(5000):
        stream.append((k, 0.1 * k, 1.0 / (k + 1)))
    stream.close()  # no exception: the caller's thread is a control loop
    assert stream.error is not None and str(tmp_path / "ticks.csv") in stream.error
    assert len(seen) == 1 and "No space left on device" in seen[0]
    kept = _whole_rows(tmp_path / "ticks.csv", 3)
    assert 0 < kept == stream.written < 5000
    assert f"its first {kept} rows are kept" in stream.error


# -- the commands, an ENOSPC injected ----------------------------------------------------------

def test_simulate_on_a_full_disk_injected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture) -> None:
    _fill_file_of(monkeypatch, RunCollector, "timeseries.csv", 150_000)
    out = tmp_path / "sim"
    rc = main(["simulate", "--scenario", str(short_scenario(tmp_path, 3.0)), "--out", str(out)])
    assert rc != 0
    _one_error_line(capsys.readouterr().err, str(out / "timeseries.csv"), "No space left")
    doc = json.loads((out / "metrics.json").read_text())  # that file had room
    assert doc["complete"] is False and "timeseries.csv" in doc["write_error"]
    kept = _whole_rows(out / "timeseries.csv", len(_rows(out / "timeseries.csv")[0]))
    assert 0 < kept < 601
    assert not list(out.glob(".*.part"))


@pytest.mark.parametrize("extra", [(), ("--fault", "drop:SWING_STATE@0.2+0.1")],
                         ids=["lockstep", "cosim"])
@pytest.mark.parametrize("name", ["ticks.csv", "truth.csv"])
def test_lockstep_demo_on_a_full_disk_injected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture,
                                               name: str, extra: tuple[str, ...]) -> None:
    _fill_file_of(monkeypatch, RowStream, name, 100_000)
    out = tmp_path / "demo"
    rc = main(["demo", "--lockstep", "--no-telemetry", "--quiet", "--scenario",
               str(short_scenario(tmp_path, 30.0)), "--out", str(out), *extra])
    assert rc != 0
    _one_error_line(capsys.readouterr().err, str(out / name), "No space left")
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is False and name in doc["write_error"]
    assert doc["sim_seconds"] < 30.0  # the run stopped there, not 30 s later
    _whole_rows(out / name, len(_rows(out / name)[0]))


# -- the commands on a real full disk ----------------------------------------------------------

@pytest.mark.parametrize("command", [("simulate",), ("demo", "--lockstep", "--no-telemetry",
                                                     "--quiet")], ids=["simulate", "demo"])
def test_a_real_full_disk(small_disk: Path, tmp_path: Path,  # noqa: F811
                          command: tuple[str, ...]) -> None:
    out = small_disk / "run"
    res = subprocess.run([sys.executable, "-m", "hil.cli", *command, "--scenario",
                          str(short_scenario(tmp_path, 30.0)), "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    _one_error_line(res.stderr, str(out), "No space left")
    assert not list(out.glob(".*.part"))
    for f in out.glob("*.csv"):  # what reached the disk is there, whole rows only
        _whole_rows(f, len(_rows(f)[0]))
    assert any(f.stat().st_size > 100_000 for f in out.glob("*.csv"))



def test_a_disk_error_anywhere_is_one_line(monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture) -> None:
    """A write this module does not wrap (any command, any file) still gives one line."""
    from hil.commands import simulate
    from tests.hil.small_disk import enospc

    def full(_args: object, _plotter: object) -> int:
        raise enospc("/some/where/file.csv")

    monkeypatch.setattr(simulate, "_simulate", full)
    assert main(["simulate"]) == 2
    _one_error_line(capsys.readouterr().err, "/some/where/file.csv", "No space left")


def test_controller_record_and_can_log_on_a_full_disk(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture) -> None:
    """``hil controller`` keeps controlling when its logs cannot be written (a log is not a
    reason to stop a machine's controller), and at its end says so: one line, non-zero."""
    from hil.can.logtap import LoggingBus, frames_in_log

    init = LoggingBus.__init__

    def filling(self, *a, **kw) -> None:  # type: ignore[no-untyped-def]
        init(self, *a, **kw)
        self._writer.file = FillingFile(self._writer.file, 6_000)

    monkeypatch.setattr(LoggingBus, "__init__", filling)
    log = tmp_path / "ctrl.asc"
    rc = main(["controller", "--interface", "virtual", "--channel", "disk-full-ctrl",
               "--no-telemetry", "--duration", "1", "--log", str(log)])
    assert rc != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    # a service logs the failure when it happens (its journal), and ends with one line
    line = err.strip().splitlines()[-1]
    assert line.startswith("hil controller: error: ") and f"CAN log {log}" in line
    assert "No space left on device" in line and "free space" in line
    held = frames_in_log(log)
    assert held > 0 and f"the file holds the first {held} frames" in line
