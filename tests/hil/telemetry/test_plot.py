"""hil telemetry plot: a recording back into columns and the hil simulate figures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.telemetry.plot import load_recording, plot_recording, records_to_columns


def _write_recording(path: Path, n: int, with_t: bool = True) -> None:
    with path.open("w") as fh:
        for k in range(n):
            rec = {"schema": 1, "seq": k, "t_mono": 100.0 + 0.005 * k, "state": "ACTIVE",
                   "omega_input": 0.5, "omega_d": 0.5 * np.tanh(k / 100), "omega": None,
                   "e_w": 1e-4, "p1": 120.0, "p2": 20.0, "beta_hat": [1, 2, 3, 4, 5, None],
                   "q": [0.1, 0.2, 0.3], "rejects": {"crc": k // 10}}
            if with_t:
                rec["t"] = 0.005 * k + 7.0
            fh.write(json.dumps(rec) + "\n")
        fh.write("\n")


def test_records_to_columns(tmp_path: Path) -> None:
    f = tmp_path / "r.jsonl"
    _write_recording(f, 50)
    cols = load_recording(f)
    assert cols["t"][0] == pytest.approx(7.0) and cols["t"].size == 50
    assert np.all(np.isnan(cols["omega"]))
    assert np.isnan(cols["beta_hat_6"][0]) and cols["beta_hat_5"][0] == 5
    assert cols["q3"][0] == pytest.approx(0.3) and cols["rejects_crc"][-1] == 4
    assert "state" not in cols
    _write_recording(f, 10, with_t=False)
    cols = load_recording(f)
    assert cols["t"][0] == 0.0 and cols["t"][-1] == pytest.approx(0.045)
    assert records_to_columns([]) == {}


def test_plot_recording_writes_the_simulate_figures(tmp_path: Path) -> None:
    f = tmp_path / "run.jsonl"
    _write_recording(f, 200)
    paths = plot_recording(f)
    assert sorted(p.name for p in paths) == ["pressures.png", "tracking_error.png",
                                             "velocity.png"]
    assert all(p.parent == tmp_path / "run-plots" and p.stat().st_size > 1000 for p in paths)


def test_plot_cli_on_bad_file_is_one_line_error(tmp_path: Path) -> None:
    f = tmp_path / "bad.jsonl"
    f.write_text("[1]\n")
    r = subprocess.run([sys.executable, "-m", "hil.cli", "telemetry", "plot", str(f)],
                       capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert r.returncode == 2
    assert r.stderr.strip().startswith("hil telemetry: error:") and "bad.jsonl:1" in r.stderr
    assert "Traceback" not in r.stderr
