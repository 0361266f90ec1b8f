"""``hil demo`` and ``hil simulate``/``hil compare`` as a user runs them: files written,
metrics complete, summary printed. (Tracking numbers are checked in tests/integration and
tests/test_closed_loop.py; nothing here asserts timing.)"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hil.cli import main
from hil.runs.run import COLUMNS
from plant_emulator.scenario import SCENARIO_DIR

METRICS = ("rms_e_w", "max_abs_e_w", "max_p1", "max_p2", "max_abs_P_L", "relief_open_s",
           "spool_saturated_fraction", "spool_sign_changes", "beta_hat_final", "sim_seconds",
           "wall_seconds", "realtime_factor", "scenario", "params", "version")
FIGURES = ("velocity.png", "pressures.png", "tracking_error.png")


def short_scenario(tmp_path: Path, seconds: float) -> Path:
    text = (SCENARIO_DIR / "paper-flat.toml").read_text()
    lines = [f"duration_s = {seconds}" if ln.startswith("duration_s") else ln
             for ln in text.splitlines()]
    lines = [ln.replace('name = "paper-flat"', 'name = "short-flat"') for ln in lines]
    path = tmp_path / "short.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def check_run_dir(out: Path) -> dict:
    doc = json.loads((out / "metrics.json").read_text())
    for key in METRICS:
        assert key in doc, key
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert set(COLUMNS) <= set(header)
    for fig in FIGURES:
        assert (out / fig).stat().st_size > 10_000, fig
    return doc


def test_demo_lockstep_writes_the_run(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "demo"
    sc = short_scenario(tmp_path, 3.0)
    assert main(["demo", "--lockstep", "--scenario", str(sc), "--out", str(out),
                 "--no-telemetry", "--quiet"]) == 0
    doc = check_run_dir(out)
    assert doc["mode"] == "lockstep" and doc["bus"]["ticks"] == 601
    assert doc["bus"]["final_state"] == "ACTIVE"
    assert doc["bus"]["state_at_plant_end"] == "ACTIVE"
    assert doc["rms_e_w"] < 1e-3
    # judged against the stated bounds; the sensors it ran with said
    assert doc["verdict"]["result"] == "pass" and doc["verdict"]["failed"] == []
    assert doc["bounds"]["rms_e_w_max_rad_s"] > 0
    assert doc["sensors"] == "scenario" and doc["sensors_used"] == "scenario (ideal)"
    captured = capsys.readouterr()
    printed = captured.out
    assert "RMS e_w [rad/s]" in printed and f"results in {out}" in printed
    assert "verdict: PASS (rms_e_w " in printed and "scenario (ideal)" in printed
    # the header names the law and the set it runs: the default is ARC-N, not the paper's ARC
    assert "hil demo: ARC-N (parameter set arc-n) on " in captured.err


def _scheduling() -> tuple[int, set[int]] | None:
    """This thread's scheduling policy and CPUs (None where Linux's calls are missing)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    return os.sched_getscheduler(0), os.sched_getaffinity(0)


@pytest.mark.realtime
def test_demo_realtime_with_telemetry_default(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rt"
    sc = short_scenario(tmp_path, 1.0)
    before = _scheduling()
    assert main(["demo", "--scenario", str(sc), "--out", str(out), "--quiet"]) == 0
    # the in-process demo's tick thread put this (main) thread at SCHED_FIFO 5 on its CPU while
    # it ran; it must be back as it was (else every later test and the browser they start run
    # at SCHED_FIFO on one CPU)
    assert _scheduling() == before
    doc = check_run_dir(out)
    assert doc["mode"] == "real time"
    # the real-time figures under their stable keys (values are not asserted:
    # they depend on the machine's load; hil bench measures them)
    for key in ("active_fraction", "plant_clock_slips", "plant_stalls_caught_up",
                "safe_episodes"):
        assert isinstance(doc[key], (int, float)), key
    for key in ("overruns", "lateness_p50_ms", "lateness_p99_ms", "compute_p50_ms",
                "compute_p99_ms", "sample_to_command_p99_ms"):
        assert isinstance(doc["bus"][key], (int, float)), key
    bus = doc["bus"]  # how the ticks used the sensor sets
    for key in ("ticks_without_new_set", "sets_unused", "late_sets", "late_sets_caught"):
        assert isinstance(bus[key], int) and 0 <= bus[key] <= bus["ticks"], key
    assert bus["late_sets_caught"] <= bus["late_sets"]
    # how often the tick grid jumped to the sets (timing-dependent: only its type is checked
    # here; tests/hil/rt/test_phaselock.py tests the lock itself)
    assert isinstance(bus["phase_lock_acquisitions"], int)
    assert 0 <= bus["phase_lock_acquisitions"] <= bus["ticks"]
    # the plant's side of E2E (docs/realtime.md, the plant rejecting the first commands): its
    # rejects per reason, and the stale frames it dropped at its start
    from hil.can.codec import REASONS

    rej = bus["frames_rejected_emulator"]
    assert set(rej) == set(REASONS) and all(isinstance(v, int) and v >= 0 for v in rej.values())
    assert isinstance(bus["frames_discarded_at_start_emulator"], int)
    assert bus["frames_discarded_at_start_emulator"] >= 0
    assert doc["plant_in_own_process"] is True  # the plant ran as a separate process
    rt = doc["bus"]["realtime"]
    assert set(rt) == {"applied", "refused"} and rt["applied"]  # what was applied is said
    assert (out / "emulator.log").is_file() and (out / "truth.csv").is_file()
    assert doc["telemetry"]["endpoint"].startswith("listen tcp/127.0.0.1:")
    assert doc["telemetry"]["published"]["sent"] == doc["bus"]["ticks"] > 150
    assert "telemetry: zenoh listen tcp/127.0.0.1:" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_and_compare(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, 2.0)
    assert main(["simulate", "--scenario", str(sc), "--controller", "drc",
                 "--out", str(tmp_path / "s")]) == 0
    doc = check_run_dir(tmp_path / "s")
    assert doc["controller"] == "drc" and doc["params"] == "arc-n"
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--out", str(out)]) == 0
    table = json.loads((out / "comparison.json").read_text())
    # by default ARC-N (the default set) beside the paper's ARC, DRC and PI
    assert [(d["law"], d["controller"], d["params"]) for d in table] == [
        ("ARC-N", "arc", "arc-n"), ("ARC", "arc", "arc-paper"), ("DRC", "drc", "arc-paper"),
        ("PI", "pi", "arc-paper")]
    # each row labelled by its set as well
    assert [d["label"] for d in table] == ["ARC-N (arc-n)", "ARC (arc-paper)",
                                           "DRC (arc-paper)", "PI (arc-paper)"]
    md = (out / "comparison.md").read_text()
    assert md.count("| short-flat |") == 4
    assert "| short-flat | ARC-N (arc-n) |" in md and "| short-flat | ARC (arc-paper) |" in md
    assert "RMS vs ARC-N (arc-n)" in md
    assert (out / "tracking_error_short-flat.png").stat().st_size > 10_000
    for folder in ("arc-n/arc-n", "arc-paper/arc", "arc-paper/drc", "arc-paper/pi"):
        check_run_dir(out / "short-flat" / folder)


def test_compare_with_params_runs_the_controllers_on_that_set(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, 0.5)
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--params", "arc-paper",
                 "--controller", "arc", "--controller", "pi", "--out", str(out)]) == 0
    table = json.loads((out / "comparison.json").read_text())
    assert [(d["label"], d["params"]) for d in table] == [("ARC (arc-paper)", "arc-paper"),
                                                          ("PI (arc-paper)", "arc-paper")]
    check_run_dir(out / "short-flat" / "arc-paper" / "arc")


def test_status_line_says_it_waits_for_the_plant(capsys: pytest.CaptureFixture) -> None:
    """Before the plant process's first frame the line says what it waits for (a first start
    compiles the plant for seconds), not w=nan; once frames arrive, the measured values."""
    from types import SimpleNamespace

    from hil.commands.demo import _status_line

    latest: dict = {}
    svc = SimpleNamespace(
        last_command=None, stats=SimpleNamespace(ticks=40, overruns=0), dt_s=0.005,
        inputs=SimpleNamespace(latest=latest), state=SimpleNamespace(name="INIT"),
        sent={"VALVE_CMD": 0}, codec=SimpleNamespace(reject_totals=lambda: {}))
    _status_line(svc, None)
    err = capsys.readouterr().err
    assert "waiting for the plant emulator" in err and "nan" not in err
    latest["SWING_STATE"] = SimpleNamespace(values={"omega": 0.25})
    latest["MOTOR_PRESSURES"] = SimpleNamespace(values={"p1": 120.0, "p2": 80.0})
    _status_line(svc, None)
    err = capsys.readouterr().err
    assert "w=+0.2500 rad/s p1= 120.0 p2=  80.0 bar (measured)" in err


def test_the_summary_says_why_a_demo_ends_safe_after_the_plant() -> None:
    """SAFE after the plant's end is the design, not an alarm: the summary says what the
    service did at its stop (neutral valve command, final status) and why it is SAFE."""
    from hil.commands.demo import state_rows

    stopped = "neutral valve command and final status sent"
    assert state_rows({"final_state": "ACTIVE", "state_at_plant_end": "ACTIVE"}) == [
        ("state at the plant's end", "ACTIVE"), ("stopped", f"{stopped} (state ACTIVE)")]
    rows = dict(state_rows({"final_state": "SAFE", "state_at_plant_end": "ACTIVE"}))
    assert rows["state at the plant's end"] == "ACTIVE"
    assert rows["stopped"] == (f"{stopped} (SAFE once the plant stopped: its inputs went "
                               "stale, by design)")
    assert "final state" not in rows  # no bare "final state SAFE" to alarm anyone
    # SAFE during the run as well: no excuse given, the state at the plant's end says it
    assert state_rows({"final_state": "SAFE", "state_at_plant_end": "SAFE"}) == [
        ("state at the plant's end", "SAFE"), ("stopped", f"{stopped} (state SAFE)")]
    assert state_rows({"final_state": "SAFE"}) == [("stopped", f"{stopped} (state SAFE)")]


def test_the_summary_explains_ticks_beside_the_commands_the_plant_applied() -> None:
    from hil.commands.demo import tick_rows

    rows = dict(tick_rows({"ticks": 2459, "overruns": 0,
                           "valve_cmds_accepted_emulator": 2000}))
    assert rows["controller ticks / overruns"] == "2459 / 0"
    assert rows["VALVE_CMDs the plant applied"] == (
        "2000 (about one per plant period while it ran); 459 ticks before its first frames "
        "or after its end")
    rows = dict(tick_rows({"ticks": 601, "overruns": 0, "valve_cmds_accepted_emulator": 601}))
    assert rows["VALVE_CMDs the plant applied"] == "601 (about one per plant period while it ran)"
    # a plant that left no count: no number that was not measured
    assert tick_rows({"ticks": 5, "overruns": 1, "valve_cmds_accepted_emulator": None}) == [
        ("controller ticks / overruns", "5 / 1")]
