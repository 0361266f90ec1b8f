"""hil tune (hil/sim/tune.py, hil/commands/tune.py): Pareto front, choice, the written
parameter file, the command's outputs and its bad input."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from controller.params import load_controller_params
from hil.commands import tune as tune_cmd
from hil.sim.tune import (
    TuneError,
    check_grid,
    parameter_file,
    pareto_front,
    parse_objectives,
)


def test_pareto_front_keeps_only_undominated_points() -> None:
    pts = [(1.0, 5.0), (2.0, 1.0), (1.5, 3.0), (2.0, 5.0), (1.0, 5.0), (3.0, 0.5)]
    assert pareto_front(pts) == [True, True, True, False, True, True]


def test_objectives_and_grid_are_checked() -> None:
    assert parse_objectives("rms,valve_activity") == ("rms", "valve_activity")
    assert parse_objectives("rms") == ("rms",)
    for bad in ("valve_activity", "rms,rms", "rms,speed", ""):
        with pytest.raises(TuneError):
            parse_objectives(bad)
    with pytest.raises(TuneError):
        check_grid({"no_such_field": (1.0,)})
    with pytest.raises(ValueError):
        check_grid({"observer_f_Hz": (-1.0,)})


def test_parameter_file_round_trips(tmp_path: Path) -> None:
    base = load_controller_params("arc-n")
    text = parameter_file(base, {"observer_f_Hz": 1.1, "k_w": 85.0}, "arc-n",
                          "a header\nsecond line")
    path = tmp_path / "chosen.toml"
    path.write_text(text)
    p = load_controller_params(path)
    assert p.observer_f_Hz == 1.1 and p.k_w == 85.0
    for f in ("Gamma", "svf_f_n_Hz", "observer_order", "Q_loss_C_im", "ripple_notch_f_Hz"):
        assert getattr(p, f) == getattr(base, f), f
    assert text.startswith("# a header\n# second line\n")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser()
    tune_cmd.register(ap.add_subparsers())
    return ap


def test_tune_command_writes_front_plot_json_and_the_chosen_set(tmp_path: Path) -> None:
    out = tmp_path / "tune"
    args = _parser().parse_args([
        "tune", "--sensors", "machine", "--objective", "rms,valve_activity",
        "--scenario", "paper-flat", "--seeds", "0", "--grid", "observer_f_Hz=1.1",
        "--grid", "k_w=80", "--grid", "u_reversal_band=0,0.01",
        "--grid", "pressure_observer_f_Hz=1.0", "--out", str(out)])
    assert args.func(args) == 0
    doc = json.loads((out / "tune.json").read_text())
    assert len(doc["candidates"]) == 2 and doc["chosen"] in (0, 1)
    assert all(c["feasible"] for c in doc["candidates"])
    assert any(c["pareto"] for c in doc["candidates"])
    assert (out / "pareto.png").stat().st_size > 1000
    assert "| # |" in (out / "pareto.md").read_text()
    p = load_controller_params(out / "chosen.toml")
    assert p.conditioned and p.observer_f_Hz == 1.1 and p.k_w == 80.0
    assert p.pressure_observer_f_Hz == 1.0
    # both meet the flat goal on seed 0; the choice is the quieter valve (the band)
    assert all(c["meets_goals"] for c in doc["candidates"])
    assert p.u_reversal_band == 0.01


@pytest.mark.parametrize("argv", [
    ["--objective", "speed"], ["--seeds", "a,b"], ["--grid", "k_w"], ["--goal", "x=-1"],
])
def test_bad_input_is_one_user_error(argv: list[str], tmp_path: Path) -> None:
    args = _parser().parse_args(["tune", *argv, "--out", str(tmp_path / "o")])
    with pytest.raises(TuneError) as exc:
        args.func(args)
    assert exc.value.user_error
