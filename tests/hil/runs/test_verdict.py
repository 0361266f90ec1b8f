"""The verdict of a run against the stated bounds (hil/configs/bounds.toml): the keys of
metrics.json, a pass and a fail, the bounds drawn on the error plot, and a bad bounds file
refused with one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.runs.verdict import (
    DEFAULT_BOUNDS_FILE,
    KEYS,
    BoundsError,
    judge,
    load_bounds,
)
from tests.hil.commands.test_demo_cli import short_scenario

GOOD = {"rms_e_w": 1e-4, "max_abs_e_w": 1e-3, "spool_saturated_fraction": 0.0,
        "relief_open_s": 0.0, "complete": True}


def test_the_shipped_rms_bound_is_the_campaigns() -> None:
    """One meaning of "passes" across hil simulate, hil demo and hil campaign."""
    from hil.sim.campaign_spec import DEFAULT_BOUND

    assert load_bounds("paper-flat").rms_e_w_max_rad_s == DEFAULT_BOUND


def test_a_scenario_table_changes_only_its_keys(tmp_path: Path) -> None:
    path = tmp_path / "b.toml"
    path.write_text(DEFAULT_BOUNDS_FILE.read_text()
                    + '\n[scenario.heavy]\nrms_e_w_max_rad_s = 1e-3\n')
    heavy, other = load_bounds("heavy", path), load_bounds("paper-flat", path)
    assert heavy.rms_e_w_max_rad_s == 1e-3 and heavy.scenario == "heavy"
    assert heavy.max_abs_e_w_max_rad_s == other.max_abs_e_w_max_rad_s
    assert other.rms_e_w_max_rad_s == 5e-4 and other.scenario == ""


@pytest.mark.parametrize(("text", "says"), [
    ("[default]\nrms_e_w_max_rad_s = 5e-4\n", "missing max_abs_e_w_max_rad_s"),
    ("[default]\nrms_e_w_max = 5e-4\n", "unknown key default.rms_e_w_max"),
    ("[default]\nrms_e_w_max_rad_s = nan\n", "default.rms_e_w_max_rad_s must be"),
    ("[bounds]\n", "unknown table [bounds]"),
])
def test_a_bad_bounds_file_is_one_line(tmp_path: Path, text: str, says: str) -> None:
    path = tmp_path / "b.toml"
    path.write_text(text)
    with pytest.raises(BoundsError) as err:
        load_bounds("paper-flat", path)
    msg = str(err.value)
    assert says in msg and str(path) in msg and "\n" not in msg


def test_judge_names_the_failing_checks() -> None:
    b = load_bounds("paper-flat")
    ok = judge(GOOD, b)
    assert ok["result"] == "pass" and ok["failed"] == [] and ok["failed_checks"] == []
    assert {c["name"] for c in ok["checks"]} == {"rms_e_w", "max_abs_e_w",
                                                  "spool_saturated_fraction", "relief_open_s"}
    assert ok["not_judged"] == ["safe_episodes: not measured by this kind of run"]
    bad = judge({**GOOD, "rms_e_w": 4.8e-3, "relief_open_s": 0.8}, b)
    assert bad["result"] == "fail"
    assert bad["failed_checks"] == ["rms_e_w", "relief_open_s"]
    assert bad["failed"] == ["rms_e_w 4.80e-03 > 5.00e-04 rad/s", "relief_open_s 0.8 > 0 s"]
    # a loop that blew up, a run cut short, SAFE episodes on the bus
    assert judge({**GOOD, "rms_e_w": float("nan")}, b)["failed_checks"] == ["rms_e_w"]
    assert judge({**GOOD, "complete": False}, b)["failed_checks"] == ["complete"]
    assert judge({**GOOD, "safe_episodes": 2}, b)["failed_checks"] == ["safe_episodes"]
    # injected faults are hil faults' to judge
    faulted = judge({**GOOD, "safe_episodes": 2, "faults": [{"t_s": 1.0}]}, b)
    assert faulted["result"] == "pass" and "safe_episodes" in faulted["not_judged"][0]


def test_simulate_stores_and_prints_the_verdict(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    sc = short_scenario(tmp_path, 1.0)
    out = tmp_path / "s"
    assert main(["simulate", "--scenario", str(sc), "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert set(KEYS) <= set(doc["bounds"]) and doc["bounds"]["source"].endswith("bounds.toml")
    assert doc["verdict"]["result"] == "pass"
    assert doc["sensors_used"] == "scenario (ideal)"
    printed = capsys.readouterr().out
    assert "verdict: PASS (rms_e_w " in printed and "sensors scenario (ideal)" in printed


def test_a_detuned_set_fails_its_verdict(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Table 3 as printed (paper-literal) saturates the spool: a fail naming the checks."""
    sc = short_scenario(tmp_path, 1.0)
    out = tmp_path / "s"
    assert main(["simulate", "--scenario", str(sc), "--params", "paper-literal",
                 "--out", str(out)]) == 0  # the run worked; its result fails the bounds
    v = json.loads((out / "metrics.json").read_text())["verdict"]
    assert v["result"] == "fail" and "spool_saturated_fraction" in v["failed_checks"]
    assert "verdict: FAIL: " in capsys.readouterr().out


def test_the_bounds_reach_the_error_plot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """write_run hands the run's bounds on e_w to the figure code, which draws them as ±
    lines on tracking_error.png (the call and its data, not pixels)."""
    from hil.runs import plots
    from hil.runs.results import write_run
    from hil.runs.run import RunResult
    from hil.runs.verdict import Bounds

    seen: list[tuple[str, list]] = []
    real = plots._figure

    def spy(t, lines, ylabel, title, out_path, hlines=(), spans=()):  # type: ignore[no-untyped-def]
        seen.append((Path(out_path).name, list(hlines)))
        return real(t, lines, ylabel, title, out_path, hlines=hlines, spans=spans)

    monkeypatch.setattr(plots, "_figure", spy)
    t = np.linspace(0.0, 1.0, 201)
    cols = {"t": t, "omega_d": np.zeros_like(t), "omega": 1e-3 * np.sin(t),
            "e_w": 1e-3 * np.sin(t)}
    metrics = {"rms_e_w": 7e-4, "max_abs_e_w": 8.4e-4, "spool_saturated_fraction": 0.0,
               "relief_open_s": 0.0}
    bounds = Bounds(6e-4, 2e-3, 0.01, 0.0, 0, source="test")
    write_run(RunResult("x", "arc", "arc-n", cols, metrics), tmp_path, bounds=bounds)
    lines = dict(seen)["tracking_error.png"]
    assert sorted(v for v, *_ in lines) == [-2e-3, -6e-4, 6e-4, 2e-3]
    assert [lab for _, lab, *_ in lines if lab] == ["bound on |e_ω| ±0.002 rad/s",
                                                   "RMS bound ±0.0006 rad/s"]
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["verdict"]["failed_checks"] == ["rms_e_w"]
    assert doc["bounds"]["rms_e_w_max_rad_s"] == 6e-4
