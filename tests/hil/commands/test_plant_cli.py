"""``hil plant step``: numbers printed, PNG and JSON written, bad input as one line."""

from __future__ import annotations

import json
import math

import pytest

from hil.cli import main


def test_plant_step_writes_png_and_json(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["plant", "step", "--opening", "0.3", "--duration", "1.0", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    png, js = out / "plant_step.png", out / "plant_step.json"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert str(png) in printed and str(js) in printed
    assert "spool overshoot" in printed and "steady omega" in printed
    nb = json.loads(js.read_text())
    assert nb["scenario"] == "paper-flat" and nb["opening"] == 0.3
    assert nb["duration_s"] == pytest.approx(1.0)
    assert 3.9 < nb["spool_overshoot_pct"] < 4.6  # 50 Hz, zeta 0.71
    # 10-90 % rise time of a 2nd-order system: (1 - 0.4167 z + 2.917 z^2) / w_n = 6.9 ms
    z, wn = 0.71, 2 * math.pi * 50
    assert nb["spool_rise_time_ms"] == pytest.approx(1e3 * (1 - 0.4167 * z + 2.917 * z * z) / wn,
                                                     rel=0.03)
    assert nb["steady_omega_rad_s"] > 0.2  # a positive opening swings positive
    assert nb["peak_p1_bar"] > nb["peak_p2_bar"]
    assert nb["peak_p1_bar"] <= 255.0 and nb["relief_open_s"] == 0.0


def test_plant_step_negative_opening_on_slope(tmp_path):
    out = tmp_path / "neg"
    assert main(["plant", "step", "--scenario", "paper-slope", "--opening", "-0.2",
                 "--duration", "0.5", "--out", str(out)]) == 0
    nb = json.loads((out / "plant_step.json").read_text())
    assert nb["scenario"] == "paper-slope" and nb["final_omega_rad_s"] < 0.0
    assert nb["i_b_mA"] > 0.0 and nb["i_a_mA"] == 0.0


@pytest.mark.parametrize(("args", "needle"), [
    (["--opening", "1.5"], "--opening: expected a finite number >= -1 and <= 1"),
    (["--duration", "0"], "--duration"),
    (["--scenario", "no-such"], "no such scenario"),
])
def test_plant_step_bad_input_is_one_line(tmp_path, capsys, args, needle):
    try:
        rc = main(["plant", "step", "--out", str(tmp_path / "x"), *args])
    except SystemExit as exc:  # argparse: a usage line, then one error line
        rc = exc.code
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert rc == 2 and len(errors) == 1 and needle in errors[0], err
    assert "Traceback" not in err
    assert not (tmp_path / "x").exists()
