"""The fault matrix (hil/harness/faultmatrix.py, ``hil faults``): every row meets the expectation
written down *here*, by hand, from the fault policy (docs/spec/architecture.md, "Fault
policy"; docs/faults.md), not taken from the matrix module or from a run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hil.cli import main
from hil.harness import faultmatrix
from hil.harness.faultmatrix import CASES, Row, run_matrix

CYCLE_MS = 5.0  #: SWING_STATE / MOTOR_PRESSURES / LINK_ANGLES cycle
OPERATOR_CYCLE_MS = 20.0
REACTION_LIMIT_MS = 250.0  #: hil/configs/safety.toml
#: the shipped policy's bound: 3 x the slowest input's (OPERATOR_CMD) cycle + one period + the
#: phase lock's largest deadline move (offset 0.5 ms + wait 2 ms) and its 2 ms wait
REACTION_BOUND_MS = 3 * OPERATOR_CYCLE_MS + CYCLE_MS + (0.5 + 2.0) + 2.0
#: the measured reaction (last fresh frame -> neutral VALVE_CMD) in the co-simulation, where
#: ticks come exactly one period apart: a stale input is seen at the first tick after its
#: limit (3 cycles + at most one period), an invalid value at the next tick (one period)
#: (keyed by the word the reason names; the MOTOR_PRESSURES row is the out-of-range one)
REACTION_MS = {"SWING_STATE": 3 * CYCLE_MS + CYCLE_MS, "MOTOR_PRESSURES": CYCLE_MS,
               "LINK_ANGLES": 3 * CYCLE_MS + CYCLE_MS,
               "OPERATOR_CMD": 3 * OPERATOR_CYCLE_MS + CYCLE_MS, "stale": 3 * CYCLE_MS + CYCLE_MS}

#: fault -> ("safe", at most this long to SAFE [ms], a word the reason must contain) or
#: ("ride", |e_w| bound [rad/s], relief allowed)
EXPECTED: dict[str, tuple[str, float, str | bool]] = {
    "drop SWING_STATE 100 ms": ("safe", 3 * CYCLE_MS, "SWING_STATE"),
    "delay SWING_STATE 30 ms": ("safe", 3 * CYCLE_MS, "SWING_STATE"),
    "duplicate MOTOR_PRESSURES": ("ride", 0.005, False),
    "corrupt LINK_ANGLES (CRC)": ("safe", 3 * CYCLE_MS, "LINK_ANGLES"),
    "freeze counter SWING_STATE": ("safe", 3 * CYCLE_MS, "SWING_STATE"),
    "jump counter MOTOR_PRESSURES": ("ride", 0.005, False),
    "out of range MOTOR_PRESSURES": ("safe", CYCLE_MS, "MOTOR_PRESSURES"),
    "wrong length SWING_STATE": ("safe", 3 * CYCLE_MS, "SWING_STATE"),
    "drop OPERATOR_CMD 200 ms": ("safe", 4 * OPERATOR_CYCLE_MS, "OPERATOR_CMD"),
    "silent bus 100 ms (plant side)": ("safe", 3 * CYCLE_MS, "stale"),
    "flood 50 % (plant side)": ("ride", 0.005, False),
    "drop VALVE_CMD 100 ms": ("ride", 0.2, True),
    "delay VALVE_CMD 8 ms": ("ride", 0.005, False),
    "spike omega +2.5 rad/s": ("safe", CYCLE_MS, "SWING_STATE"),
    "stuck omega 200 ms": ("ride", 0.15, True),
    "bias p1 +5 bar 1 s": ("ride", 0.005, False),
    "noise omega 2e-3 rad/s 1 s": ("ride", 0.02, False),
}

#: plant faults are not input faults: keep tracking within these bounds, never SAFE
PLANT_EXPECTED: dict[str, tuple[str, float, str | bool]] = {
    "payload +2 t (3 -> 5 t) 3 s": ("ride", 0.01, False),
    "payload -2 t (3 -> 1 t) 3 s": ("ride", 0.01, False),
    "slope 0 -> 10 deg 3 s": ("ride", 0.03, False),
    "valve stuck 200 ms": ("ride", 0.05, True),
    "pump drop 100 bar 1 s": ("ride", 0.01, False),
    "leakage x10 1 s": ("ride", 0.01, False),
    "relief stuck shut 3.5 s": ("ride", 0.01, False),
    "relief cracking at 150 bar 1 s": ("ride", 0.01, True),
}


#: the DTCs (hil/configs/dtc_table.toml keys) each fault must make active, from the fault
#: policy: a stale or invalid input its own; a frame the receiver rejects its reject class
#: too; what the controller cannot see (an output fault, a plant fault, a valid but wrong
#: reading, foreign frames) none. More may be reported (a delayed frame also jumps the
#: counter; a silent bus also starves OPERATOR_CMD).
EXPECTED_DTCS: dict[str, set[str]] = {
    "drop SWING_STATE 100 ms": {"swing_state_stale"},
    "delay SWING_STATE 30 ms": {"swing_state_stale"},
    "duplicate MOTOR_PRESSURES": {"counter_reject"},
    "corrupt LINK_ANGLES (CRC)": {"crc_reject", "link_angles_stale"},
    "freeze counter SWING_STATE": {"counter_reject", "swing_state_stale"},
    "jump counter MOTOR_PRESSURES": {"counter_reject"},
    "out of range MOTOR_PRESSURES": {"range_reject", "motor_pressures_invalid"},
    "wrong length SWING_STATE": {"length_reject", "swing_state_stale"},
    "drop OPERATOR_CMD 200 ms": {"operator_cmd_stale"},
    "silent bus 100 ms (plant side)": {"swing_state_stale", "motor_pressures_stale",
                                       "link_angles_stale"},
    "spike omega +2.5 rad/s": {"swing_state_invalid"},
}


@pytest.fixture(scope="module")
def rows() -> dict[str, Row]:
    return {r.fault: r for r in run_matrix()}


def test_every_fault_of_the_issue_has_a_row() -> None:
    """The matrix covers every frame, bus and sensor fault kind (and nothing unexpected)."""
    assert {c.name for c in CASES} == set(EXPECTED) | set(PLANT_EXPECTED)
    text = " ".join(c.name for c in CASES)
    for word in ("drop", "delay", "duplicate", "corrupt", "freeze counter", "jump counter",
                 "out of range", "wrong length", "silent", "flood", "stuck", "bias", "noise",
                 "spike", "payload", "slope", "valve stuck", "pump drop", "leakage",
                 "relief stuck"):
        assert word in text, word


@pytest.mark.parametrize("name", sorted(EXPECTED) + sorted(PLANT_EXPECTED))
def test_row_meets_its_written_expectation(rows: dict[str, Row], name: str) -> None:
    r = rows[name]
    kind, bound, extra = {**EXPECTED, **PLANT_EXPECTED}[name]
    assert r.expected == kind
    assert r.lost_records == 0
    if kind == "safe":
        assert r.detected, f"{name}: did not go SAFE"
        assert r.time_to_safe_ms is not None and r.time_to_safe_ms <= bound + 1e-6, r
        assert isinstance(extra, str) and extra in r.reason, r.reason
        assert r.fault_bits != 0  # the reason reaches CTRL_STATUS
        assert r.recovered, f"{name}: not ACTIVE again after the fault and lever neutral"
        assert isinstance(extra, str)
        assert r.reaction_ms is not None and r.reaction_ms <= REACTION_MS[extra] + 1e-6, r
        assert r.reaction_bound_ms == pytest.approx(REACTION_BOUND_MS)
        assert r.reaction_limit_ms == REACTION_LIMIT_MS
    else:
        assert not r.detected, f"{name}: went SAFE ({r.reason})"
        assert r.max_abs_e_w <= bound, r
        if extra is False:
            assert r.max_p_bar < 250.0, r
    assert r.ok, r.why


@pytest.mark.parametrize("name", sorted(EXPECTED) + sorted(PLANT_EXPECTED))
def test_row_reports_the_dtcs_of_the_table(rows: dict[str, Row], name: str) -> None:
    """The fault memory fed from the running service reports the fault's DTCs (and a fault
    the controller cannot see reports none)."""
    r = rows[name]
    want = EXPECTED_DTCS.get(name, set())
    assert set(r.expected_dtcs) == want
    assert want <= set(r.dtcs), r.dtcs
    if name in PLANT_EXPECTED or name in ("drop VALVE_CMD 100 ms", "stuck omega 200 ms",
                                          "flood 50 % (plant side)"):
        assert r.dtcs == [], r.dtcs


def test_a_row_without_its_dtc_is_not_ok(rows: dict[str, Row]) -> None:
    """judge() fails a row whose expected DTC the memory did not report."""
    from controller.params import load_controller_params
    from hil.harness.cosim import run_cosim

    case = next(c for c in CASES if c.name == "drop SWING_STATE 100 ms")
    res = run_cosim(faultmatrix.scenario(), load_controller_params(),
                    plant_faults=case.plant_faults)
    row = faultmatrix.judge(case, res, 0.02, dtcs={"crc_reject"})
    assert not row.ok
    assert any("swing_state_stale 520192/9 (0xFE0009) not reported" in w for w in row.why)
    assert faultmatrix.judge(case, res, 0.02, dtcs={"swing_state_stale"}).ok


def test_a_clean_run_tracks_and_the_faults_change_it(rows: dict[str, Row]) -> None:
    """The judge sees the faults: a fault-free run of the same scenario is better than the
    worst faulted rides, and its e_w is nowhere near a ride bound (so the bounds can fail)."""
    from controller.params import load_controller_params
    from hil.harness.cosim import run_cosim

    clean = run_cosim(faultmatrix.scenario(), load_controller_params())
    e = clean.run.columns["e_w"]
    e_clean = float(max(abs(x) for x in e if math.isfinite(x)))
    assert e_clean < 0.005
    assert rows["drop VALVE_CMD 100 ms"].max_abs_e_w > 10 * e_clean
    assert rows["stuck omega 200 ms"].max_abs_e_w > 10 * e_clean
    assert clean.service.safe_episodes == 0


def test_hil_faults_writes_the_matrix(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    out = tmp_path / "m"
    # one row through the command (every row's run is judged by the tests above)
    only = "drop SWING_STATE"
    assert main(["faults", "--out", str(out), "--only", only, "--keep-runs"]) == 0
    doc = json.loads((out / "matrix.json").read_text())
    assert [d["fault"] for d in doc] == [c.name for c in CASES if only in c.name]
    assert len(doc) == 1
    for d in doc:
        assert set(d) >= {"fault", "expected", "detected", "time_to_safe_ms", "max_abs_e_w",
                          "max_p_bar", "recovered", "lost_records", "ok", "reaction_ms",
                          "reaction_bound_ms", "reaction_limit_ms"}
        assert d["reaction_limit_ms"] == REACTION_LIMIT_MS
        if d["expected"] == "safe":
            assert 0.0 < d["reaction_ms"] <= d["reaction_bound_ms"] <= REACTION_LIMIT_MS, d
        else:
            assert d["reaction_ms"] is None, d
    md = (out / "matrix.md").read_text()
    assert md.count("\n") == len(doc) + 2
    assert doc[0]["expected_dtcs"] == [{"key": "swing_state_stale", "spn": 520192, "fmi": 9,
                                        "uds_dtc": "0xFE0009"}]
    assert doc[0]["dtcs"] == doc[0]["expected_dtcs"]
    assert "swing_state_stale 520192/9 (0xFE0009)" in md
    assert "520192/9 (0xFE0009)" in capsys.readouterr().out
    log = (out / "00" / "faults.csv").read_text().splitlines()
    assert log[0] == "t,kind,target,edge"
    assert log[1].startswith("2.000000,drop,SWING_STATE,begin")


def test_hil_faults_exits_1_when_a_row_is_not_ok(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A row whose expectation the run cannot meet (a dropped SWING_STATE claimed to be
    ridden through) makes the command fail and says which row."""
    import dataclasses

    wrong = dataclasses.replace(CASES[0], expected="ride")
    monkeypatch.setattr(faultmatrix, "CASES", (wrong,))
    assert main(["faults", "--out", str(tmp_path / "m")]) == 1
    doc = json.loads((tmp_path / "m" / "matrix.json").read_text())
    assert doc[0]["ok"] is False and "went SAFE" in doc[0]["why"]


def test_a_reaction_beyond_the_limit_fails_the_row(monkeypatch: pytest.MonkeyPatch) -> None:
    """The judge holds each "safe" row's measured reaction time against the safety limit: with
    a limit below what the run measures (20 ms for a dropped SWING_STATE) the row fails."""
    from hil.common.safety import SafetyLimits

    case = next(c for c in CASES if c.name == "drop SWING_STATE 100 ms")
    monkeypatch.setattr(faultmatrix, "safety_limits", lambda: SafetyLimits(10.0, 1.0, 100.0))
    [row] = run_matrix([case])
    assert row.reaction_ms == pytest.approx(REACTION_MS["SWING_STATE"])
    assert not row.ok and any("> the 10 ms limit" in w for w in row.why), row.why
    assert row.reaction_limit_ms == 10.0


def test_hil_faults_unknown_filter(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["faults", "--out", str(tmp_path / "m"), "--only", "no-such-fault"]) == 2
    assert "no fault name contains" in capsys.readouterr().err
