"""The soak (hil/harness/soak.py, ``hil soak``): a 90 s soak through the command in every test
run, the CI's 5 simulated minutes under tracemalloc (marked ``soak_long``: deselected by
default, ``pytest -m soak_long``; .ci/run runs it), and the judge's checks on made-up results.
The full hour is ``hil soak --minutes 60`` (docs/faults.md)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from hil.harness.soak import (
    CYCLE_S,
    GROWTH_BOUND_MB,
    SOAK_FAULTS,
    judge_soak,
    random_schedule,
    run_soak,
    soak_scenario,
)


def test_schedule_is_seeded_one_fault_per_cycle_inside_a_swing() -> None:
    a, b = random_schedule(3600.0, 7), random_schedule(3600.0, 7)
    assert a == b
    frame, sensor = a
    assert len(frame) + len(sensor) == 3600 / CYCLE_S
    kinds = {f.kind for f in frame} | {f.kind for f in sensor}
    assert kinds == set(SOAK_FAULTS)  # an hour draws every kind
    for f in [*frame, *sensor]:
        into = f.start_s % CYCLE_S
        assert 1.0 <= into % 10.0 <= 4.0  # during a swing, the lever returns to neutral after
        assert 0.02 <= f.duration_s <= 0.4
    assert random_schedule(3600.0, 8) != a


def test_soak_scenario_cycles() -> None:
    sc = soak_scenario(60.0)
    assert sc.duration_s == 60.0
    assert [sc.omega_input(t) for t in (1.0, 6.0, 11.0, 16.0, 21.0)] == [0.5, 0.0, -0.5, 0.0,
                                                                          0.5]


def _fake(events: list[tuple[float, str, dict[str, Any]]], lost: int = 0,
          state: str = "ACTIVE") -> Any:
    return SimpleNamespace(events=events, periods=100, ticks_written=100 - lost,
                           truth_written=100, lost_records=lost, complete=True,
                           service=SimpleNamespace(safe_episodes=1,
                                                   state=SimpleNamespace(name=state)),
                           run=SimpleNamespace(metrics={"rms_e_w": 1e-4}))


def test_judge_flags_safe_without_fault_lost_records_and_growth() -> None:
    safe = [(0.0, "state", {"new": "ACTIVE"}), (12.0, "state", {"new": "SAFE"})]
    samples = [(0.0, 10.0), (60.0, 20.0), (120.0, 20.5)]
    ok = judge_soak(_fake(safe), 1, 120.0, 1, samples, 30.0, [(11.95, 0.02)])
    assert ok.ok and ok.unexplained_safe == [] and ok.growth_mb == pytest.approx(0.5)
    late = judge_soak(_fake(safe), 1, 120.0, 1, samples, 30.0, [(10.0, 0.1)])
    assert not late.ok and late.unexplained_safe == [12.0]
    lost = judge_soak(_fake(safe, lost=3), 1, 120.0, 1, samples, 30.0, [(11.95, 0.1)])
    assert not lost.ok and "3 records lost" in lost.why
    grown = judge_soak(_fake(safe), 1, 120.0, 1,
                       [*samples[:2], (120.0, 20.0 + GROWTH_BOUND_MB + 0.1)], 30.0,
                       [(11.95, 0.1)])
    assert not grown.ok and "traced memory grew" in grown.why[0]
    stuck = judge_soak(_fake(safe, state="SAFE"), 1, 120.0, 1, samples, 30.0, [(11.95, 0.1)])
    assert not stuck.ok


@pytest.mark.soak_long
def test_soak_five_simulated_minutes(tmp_path: Path) -> None:
    """The CI soak: 5 simulated minutes, 15 random faults, under tracemalloc."""
    rep = run_soak(300.0, seed=1, out_dir=tmp_path)
    assert rep.ok, rep.why
    assert rep.periods == 60001 and rep.ticks_written == rep.truth_written == rep.periods
    assert rep.faults == 15 and rep.safe_episodes >= 1
    assert rep.growth_mb <= GROWTH_BOUND_MB
    assert len(rep.traced_mb) >= 10
    log = (tmp_path / "faults.csv").read_text().splitlines()
    assert len(log) == 1 + 2 * 15  # every fault's begin and end
    ticks = (tmp_path / "ticks.csv").read_text().count("\n")
    assert ticks == rep.periods + 1  # header + every tick on disk


#: the soak of every test run [min]: 4 work cycles, the traced memory judged from the sample at
#: 60 s (the end of the warm-up) to the end
SHORT_SOAK_MIN = 1.5


@pytest.mark.slow
def test_hil_soak_command(tmp_path: Path) -> None:
    """``hil soak`` for 90 simulated seconds: the soak's properties on the files it wrote (the
    same checks as the 5-minute soak, on 4 faults and 30 s of memory after the warm-up)."""
    from hil.cli import main

    out = tmp_path / "s"
    assert main(["soak", "--minutes", str(SHORT_SOAK_MIN), "--out", str(out)]) == 0
    doc = json.loads((out / "soak.json").read_text())
    cycles = int(SHORT_SOAK_MIN * 60.0 // CYCLE_S)
    periods = 18001  # 90 s at 200 Hz, both ends
    assert doc["ok"] is True and doc["simulated_s"] == SHORT_SOAK_MIN * 60.0, doc["why"]
    assert doc["periods"] == periods
    assert doc["ticks_written"] == doc["truth_written"] == periods
    assert doc["faults"] == cycles and doc["safe_episodes"] >= 1
    assert doc["unexplained_safe"] == [] and doc["final_state"] == "ACTIVE"
    # growth measured (a number: NaN, written as null, would mean no sample after the warm-up)
    assert isinstance(doc["growth_mb"], float) and doc["growth_mb"] <= GROWTH_BOUND_MB
    assert [t for t, _mb in doc["traced_mb"]][-2:] == [60.0, 90.0]
    log = (out / "faults.csv").read_text().splitlines()
    assert len(log) == 1 + 2 * cycles  # every fault's begin and end
    assert (out / "ticks.csv").read_text().count("\n") == periods + 1  # header + every tick
    assert (out / "memory.png").stat().st_size > 1000


def test_judge_names_a_record_that_could_not_be_written() -> None:
    res = _fake([(0.0, "state", {"new": "ACTIVE"})])
    res.complete = False
    res.run.metrics["write_error"] = "writing /x/ticks.csv failed: No space left on device"
    rep = judge_soak(res, 1, 120.0, 0, [(0.0, 1.0)], 1.0, [])
    assert not rep.ok and not rep.complete
    assert rep.why == ["writing /x/ticks.csv failed: No space left on device"]
