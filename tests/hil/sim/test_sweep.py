"""hil.sim.sweep and ``hil sweep``: a small, fast sweep through the CLI, and errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller.params import load_controller_params
from hil.cli import main
from hil.sim.sweep import ROW_KEYS, SweepError, parse_value, sweep, with_param
from plant_emulator.scenario import scenario_from_dict

SHORT = {  # 0.5 s of the paper command on level ground, links fixed: ~100 control steps
    "name": "short-flat",
    "duration_s": 0.5,
    "operator": {"interpolation": "step", "points": [[0.0, 0.5]]},
    "links": {"kind": "constant", "q_deg": [30.0, 120.0, 90.0]},
}


def _write_short(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(
        'name = "short-flat"\nduration_s = 0.5\n[operator]\ninterpolation = "step"\n'
        "points = [[0.0, 0.5]]\n[links]\nkind = \"constant\"\nq_deg = [30.0, 120.0, 90.0]\n"
    )
    return path


def test_cli_sweep_writes_json_png_and_table(tmp_path: Path, capsys: pytest.CaptureFixture
                                             ) -> None:
    out = tmp_path / "out"
    sc = _write_short(tmp_path)
    rc = main(["sweep", "--param", "w_p", "--values", "4e-8,4e-5", "--scenario", str(sc),
               "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["param"] == "w_p" and doc["values"] == [4e-8, 4e-5]
    assert doc["scenarios"] == ["short-flat"] and doc["controller"] == "arc"
    rows = doc["rows"]
    assert [r["value"] for r in rows] == [4e-8, 4e-5]
    assert all(set(r) == set(ROW_KEYS) for r in rows)
    # the parameter really changed the run: the literal w_p saturates the spool, 4e-8 does not
    assert rows[0]["spool_saturated_fraction"] < rows[1]["spool_saturated_fraction"]
    assert rows[0]["rms_e_w"] < rows[1]["rms_e_w"]
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    text = capsys.readouterr().out
    assert "short-flat" in text and "RMS e_w" in text and str(out / "sweep.json") in text


def test_cli_sweep_switch_with_fixed_override(tmp_path: Path) -> None:
    out = tmp_path / "pi"
    rc = main(["sweep", "--controller", "pi", "--param", "pi_feedforward", "--values",
               "true,false", "--set", "pi_Kp=2000", "--scenario", str(_write_short(tmp_path)),
               "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["overrides"] == {"pi_Kp": 2000.0}
    on, off = doc["rows"]
    assert (on["value"], off["value"]) == (True, False)
    assert on["rms_e_w"] < off["rms_e_w"]  # the feedforward D_m w_d helps the PI
    assert (out / "sweep.png").is_file()


def test_sweep_api_matches_single_runs() -> None:
    from hil.sim.batch import run_batch

    p = load_controller_params("arc-paper")
    sc = scenario_from_dict(SHORT)
    rows = sweep(p, "k_w", [31.4, 62.8], [sc], show_progress=False)
    assert [r["value"] for r in rows] == [31.4, 62.8]
    direct = run_batch(sc, "arc", with_param(p, "k_w", 31.4)).metrics
    assert rows[0]["rms_e_w"] == direct["rms_e_w"]
    assert rows[0]["rms_e_w"] != rows[1]["rms_e_w"]


def test_with_param_recomputes_derived_gains() -> None:
    p = load_controller_params("arc-paper")
    q = with_param(p, "w_p", 4e-5)
    assert q.w_p == 4e-5 and q.C_s5 == pytest.approx(4e-5 / p.w_p * p.C_s5)
    assert p.w_p == 1e-8  # the original is untouched (frozen dataclass)


@pytest.mark.parametrize(
    ("name", "text", "fragment"),
    [
        ("w_p", "-1", "w_p"),
        ("w_p", "abc", "expected a finite number > 0"),
        ("name", "x", "cannot be swept"),
        ("Gamma", "1", "cannot be swept"),
        ("include_Cs4", "yes", "true or false"),
        ("pi_anti_windup", "maybe", "conditional"),
        ("trajectory_substeps", "2.5", "integer"),
    ],
)
def test_parse_value_rejects(name: str, text: str, fragment: str) -> None:
    with pytest.raises(SweepError, match=fragment):
        parse_value(name, text)


def test_parse_value_accepts() -> None:
    assert parse_value("w_p", " 4e-8 ") == 4e-8
    assert parse_value("include_Cs4", "False") is False
    assert parse_value("trajectory_substeps", "10") == 10


def test_inconsistent_value_is_a_user_error() -> None:
    p = load_controller_params("arc-paper")
    with pytest.raises(SweepError, match="I_min"):
        with_param(p, "I_min", 1000.0)  # above I_max = 752


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--param", "nope", "--values", "1"], "cannot be swept"),
        (["--param", "w_p", "--values", ","], "at least one value"),
        (["--param", "w_p", "--values", "1e-8", "--set", "pi_Ki"], "NAME=VALUE"),
        (["--param", "w_p", "--values", "0"], "> 0"),
    ],
)
def test_cli_errors_are_one_line(argv: list[str], fragment: str,
                                 capsys: pytest.CaptureFixture) -> None:
    assert main(["sweep", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil sweep: error: ") and fragment in err
    assert "Traceback" not in err
