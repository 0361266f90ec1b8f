"""Bad input that used to get through (probing the CLI and files): each case gets one clear
message, a safe state, and nothing lost. One test (or a few) per finding. Commands whose
error is the point run in process (``hil_cli``); the interrupted and killed runs run as
``hil`` processes."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dbc import DEFAULT_DBC
from hil.can.codec import Codec, DbcError
from hil.common.outputs import atomic_write
from hil.runs.rowstream import RowStream
from plant_emulator.scenario import SCENARIO_DIR, ScenarioError, load_scenario
from tests.conftest import CliRun
from tests.tomlwrite import dumps

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


# -- a DBC signal narrower than its declared range ---------------------------------------------

def test_dbc_signal_too_narrow_for_its_range_is_an_error_naming_it(tmp_path: Path) -> None:
    text = DEFAULT_DBC.read_text()
    narrow = re.sub(r"SG_ omega : 0\|16@1- \(0\.0001,0\) \[-3\|3\]",
                    "SG_ omega : 0|12@1- (0.0001,0) [-3|3]", text)
    assert narrow != text
    bad = tmp_path / "narrow.dbc"
    bad.write_text(narrow)
    with pytest.raises(DbcError) as info:
        Codec(bad)
    msg = str(info.value)
    assert "SWING_STATE" in msg and "signal omega" in msg and "12-bit" in msg, msg
    assert "[-3|3]" in msg and "\n" not in msg


def test_every_clip_at_encode_is_counted() -> None:
    codec = Codec()
    codec.encode("SWING_STATE", {"omega": 1.0, "theta": 0.0}, clip=True)
    assert codec.clip_totals() == {} and codec.clipped_total == 0
    codec.encode("SWING_STATE", {"omega": 7.0, "theta": 0.0}, clip=True)
    codec.encode("SWING_STATE", {"omega": -7.0, "theta": 0.0}, clip=True)
    assert codec.clip_totals() == {"SWING_STATE.omega": 2}
    assert codec.clipped_total == 2


# -- helpers -----------------------------------------------------------------------------------

def run_hil(*args: str, timeout: float = 120, cwd: Path | None = None
            ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def assert_one_line_error(res: subprocess.CompletedProcess | CliRun, *fragments: str
                          ) -> None:
    assert res.returncode == 2, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
    assert "Traceback" not in res.stderr, res.stderr
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, res.stderr
    for f in fragments:
        assert f in errors[0], (f, errors[0])


def scenario_file(tmp_path: Path, name: str = "long", **changes: object) -> Path:
    """paper-flat with some top-level keys or [initial]/[operator] entries changed."""
    data = tomllib.loads((SCENARIO_DIR / "paper-flat.toml").read_text())
    data["name"] = name
    for key, value in changes.items():
        if "." in key:
            section, sub = key.split(".")
            data[section][sub] = value
        else:
            data[key] = value
    path = tmp_path / f"{name}.toml"
    path.write_text(dumps(data))
    return path


# -- output paths are checked at start-up ------------------------------------------------------

@pytest.mark.parametrize("args", [
    ("demo", "--lockstep", "--no-telemetry", "--out", "/proc/x"),
    ("simulate", "--out", "/proc/x"),
    ("compare", "--scenario", "const-flat", "--controller", "arc", "--out", "/proc/x"),
    ("sweep", "--param", "w_p", "--values", "1e-8", "--out", "/proc/x"),
    ("controller", "--interface", "virtual", "--channel", "c", "--no-telemetry",
     "--duration", "30", "--record", "/proc/x/ticks.csv"),
    ("emulator", "--interface", "virtual", "--channel", "c", "--out", "/proc/x/t.csv"),
    ("telemetry", "record", "--connect", "tcp/127.0.0.1:1", "--duration", "30",
     "--out", "/proc/x/r.jsonl"),
    ("plant", "step", "--out", "/proc/x"),
])
def test_an_unusable_output_path_is_refused_before_any_work(args: tuple[str, ...],
                                                            hil_cli) -> None:
    res = hil_cli(*args)
    assert_one_line_error(res, "/proc/x")
    assert "results in" not in res.stdout


def test_out_naming_a_file_is_refused(tmp_path: Path, hil_cli) -> None:
    f = tmp_path / "a-file"
    f.write_text("x")
    res = hil_cli("simulate", "--out", str(f))
    assert_one_line_error(res, str(f), "is a file, not a folder")
    d = tmp_path / "a-folder"
    d.mkdir()
    res = hil_cli("emulator", "--interface", "virtual", "--channel", "c", "--out", str(d))
    assert_one_line_error(res, str(d), "is a folder, not a file")


# -- atomic results, and what an interrupt leaves ----------------------------------------------

def test_atomic_write_leaves_nothing_half_written(tmp_path: Path) -> None:
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write("new, half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def _csv_rows(path: Path) -> list[list[str]]:
    with path.open() as fh:
        return list(csv.reader(fh))


def _wait_for_rows(path: Path, proc: subprocess.Popen, min_rows: int = 300,
                   timeout_s: float = 120.0) -> None:
    """Until the run has streamed ``min_rows`` complete rows into CSV ``path``, polling: not a
    fixed sleep, which is too short on a loaded machine."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        # streamed into a hidden .part file, renamed when the file is complete
        for f in (path, *path.parent.glob(f".{path.name}.*.part")):
            with contextlib.suppress(OSError):
                if f.read_bytes().count(b"\n") > min_rows:
                    return
        time.sleep(0.05)
    raise AssertionError(f"the run streamed fewer than {min_rows} rows into {path} in "
                         f"{timeout_s:g} s (exit {proc.poll()})")


@pytest.mark.slow
@pytest.mark.parametrize(("command", "sig", "code"), [
    (("simulate",), signal.SIGINT, 130),
    (("simulate",), signal.SIGTERM, 143),
    pytest.param(("demo", "--no-telemetry", "--quiet"), signal.SIGTERM, 143,
                 marks=pytest.mark.realtime),
    (("demo", "--no-telemetry", "--quiet", "--lockstep"), signal.SIGINT, 130),
])
def test_an_interrupted_run_writes_what_ran(tmp_path: Path, command: tuple[str, ...],
                                            sig: int, code: int) -> None:
    sc = scenario_file(tmp_path, duration_s=600.0)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", *command, "--scenario", str(sc),
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # running a while: the batch run streams timeseries.csv; in the demo the plant process
    # streams truth.csv (joined with the controller's ticks.csv into timeseries.csv at the end)
    _wait_for_rows(out / ("timeseries.csv" if command[0] == "simulate" else "truth.csv"), proc)
    proc.send_signal(sig)
    _stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, (proc.returncode, stderr[-3000:])
    assert "Traceback" not in stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is False
    rows = _csv_rows(out / "timeseries.csv")
    assert len(rows) > 10
    assert all(len(r) == len(rows[0]) for r in rows)  # no half-written line
    t_last = float(rows[-1][rows[0].index("t")])
    assert 0.0 < t_last < 600.0
    assert not list(out.glob("*.part"))


# -- tracebacks and silent success -------------------------------------------------------------

def test_busload_help_prints(hil_cli) -> None:
    res = hil_cli("dbc", "busload", "--help")
    assert res.returncode == 0 and "30 %" in res.stdout, res.stderr


@pytest.mark.parametrize("args", [
    ("demo", "--seed", "-1"), ("emulator", "--seed", "-1"), ("simulate", "--seed", "-1"),
    ("telemetry", "status", "--connect", "tcp/127.0.0.1:1", "--timeout", "-5"),
    ("telemetry", "status", "--connect", "tcp/127.0.0.1:1", "--timeout", "nan"),
    ("telemetry", "status", "--connect", "tcp/127.0.0.1:1", "--timeout", "inf"),
    ("controller", "--duration", "nan"), ("simulate", "--plant-dt", "0"),
])
def test_bad_numbers_on_the_command_line(args: tuple[str, ...], hil_cli) -> None:
    res = hil_cli(*args)
    assert_one_line_error(res, args[-2])


def test_plot_of_a_binary_file(tmp_path: Path, hil_cli) -> None:
    f = tmp_path / "run.jsonl"
    f.write_bytes(bytes(range(256)) * 4)
    assert_one_line_error(hil_cli("telemetry", "plot", str(f)), str(f), "not a text file")


def test_plot_of_json_lines_of_the_wrong_shape(tmp_path: Path, hil_cli) -> None:
    f = tmp_path / "other.jsonl"
    f.write_text('{"a": 1}\n{"b": [1, 2]}\n')
    res = hil_cli("telemetry", "plot", str(f), "--out", str(tmp_path / "plots"))
    assert_one_line_error(res, str(f), "no telemetry record")


def test_watch_without_a_peer_says_it_is_not_connected(hil_cli) -> None:
    res = hil_cli("telemetry", "watch", "--connect", "tcp/127.0.0.1:1", "--duration", "4")
    assert res.returncode == 0, res.stderr
    assert "not connected" in res.stdout, res.stdout[-2000:]


# -- physically impossible scenarios -----------------------------------------------------------

@pytest.mark.parametrize(("changes", "fragment"), [
    ({"initial.p1_bar": -1000.0}, "initial.p1_bar"),
    ({"initial.p2_bar": 400.0}, "initial.p2_bar"),  # above the 250 bar relief
    ({"duration_s": 1e9}, "duration_s"),
    ({"operator.points": [[0.0, 50.0], [5.0, 0.0]]}, "operator.points"),
])
def test_impossible_scenarios_are_refused_at_load(tmp_path: Path, changes: dict,
                                                  fragment: str) -> None:
    sc = scenario_file(tmp_path, "bad", **changes)
    with pytest.raises(ScenarioError, match=re.escape(fragment)):
        load_scenario(sc)


def test_a_command_the_bus_cannot_carry_is_refused(tmp_path: Path, hil_cli) -> None:
    sc = scenario_file(tmp_path, "fast", **{"operator.points": [[0.0, 5.0], [5.0, 0.0]]})
    load_scenario(sc)  # physically possible...
    for cmd in (("simulate",), ("demo", "--lockstep", "--no-telemetry")):
        res = hil_cli(*cmd, "--scenario", str(sc), "--out", str(sc.parent / "o"))
        assert_one_line_error(res, "omega_input 5", "OPERATOR_CMD")  # ...but not on the bus


def test_controller_record_streams_instead_of_holding_ticks(tmp_path: Path) -> None:
    path = tmp_path / "ticks.csv"
    stream = RowStream(path, ("a", "b"))
    for k in range(500):
        stream.append((k, 2.0 * k))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and len(_csv_rows(path)) < 501:
        time.sleep(0.1)
    assert len(_csv_rows(path)) == 501  # on disk while still open, nothing held back
    assert stream.close() == path
    assert _csv_rows(path)[-1] == ["499.0", "998.0"]


@pytest.mark.realtime
def test_the_demo_keeps_what_ran_when_the_plant_process_dies(tmp_path: Path) -> None:
    sc = scenario_file(tmp_path, duration_s=60.0)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "demo", "--no-telemetry",
                             "--quiet", "--scenario", str(sc), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children: list[int] = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not children:
        time.sleep(0.5)
        with contextlib.suppress(OSError):
            text = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text()
            children = [int(p) for p in text.split()]
    assert children, "the demo did not start its plant process"
    _wait_for_rows(out / "truth.csv", proc)  # the plant ran a while (1.5 s of its rows)
    os.kill(children[0], signal.SIGKILL)
    _out, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, (proc.returncode, stderr[-3000:])
    assert "Traceback" not in stderr and "plant emulator process exited with -9" in stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is False and "-9" in doc["plant_error"]
    rows = _csv_rows(out / "timeseries.csv")
    assert len(rows) > 100 and all(len(r) == len(rows[0]) for r in rows)
    assert doc["bus"]["final_state"] == "SAFE"  # its inputs went stale: neutral valve
