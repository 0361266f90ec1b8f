"""``hil faults`` (hil/harness/faultmatrix.py) as a command and its judge: the matrix's files,
exit codes and filters, and a row failed by what it must hold (a DTC not reported, a
reaction beyond the limit, a wrong expectation). Every row's behaviour, against the
expectation written down by hand from the fault policy, is tested with the swing_hil plugin
in tests/hil/regression/test_fault_matrix.py (which also checks that this matrix states the
same expectations)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.harness import faultmatrix
from hil.harness.faultmatrix import CASES, run_matrix

CYCLE_MS = 5.0  #: SWING_STATE / MOTOR_PRESSURES / LINK_ANGLES cycle
OPERATOR_CYCLE_MS = 20.0
REACTION_LIMIT_MS = 250.0  #: hil/configs/safety.toml
#: the measured reaction (last fresh frame -> neutral VALVE_CMD) in the co-simulation, where
#: ticks come exactly one period apart: a stale input is seen at the first tick after its
#: limit (3 cycles + at most one period), an invalid value at the next tick (one period)
#: (keyed by the word the reason names; the MOTOR_PRESSURES row is the out-of-range one)
REACTION_MS = {"SWING_STATE": 3 * CYCLE_MS + CYCLE_MS, "MOTOR_PRESSURES": CYCLE_MS,
               "LINK_ANGLES": 3 * CYCLE_MS + CYCLE_MS,
               "OPERATOR_CMD": 3 * OPERATOR_CYCLE_MS + CYCLE_MS, "stale": 3 * CYCLE_MS + CYCLE_MS}


def test_a_row_without_its_dtc_is_not_ok() -> None:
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
