"""``hil campaign`` on the command line: help, one-line errors (exit 2), a kill midway with
local worker processes, and the same command resuming to the complete table."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.sim.campaign_store import read_rows
from tests.hil.sim.test_campaign import short_scenario

REPO = Path(__file__).resolve().parents[3]


def test_help_lists_the_contract(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--samples", "--seed", "--payload-1000kg", "--beta-e-scale", "--slope-deg",
                "--inertia-scale", "--sigma-omega", "--sigma-p-bar", "--delay-ms", "--grid",
                "--controller", "--scenario", "--workers", "--scheduler", "--out"):
        assert opt in text


@pytest.mark.parametrize(("change", "needle"), [
    ({"--payload-1000kg": "5:1"}, "--payload-1000kg '5:1': LO must be <= HI"),
    ({"--beta-e-scale": "nan:2"}, "--beta-e-scale 'nan:2'"),
    ({"--sigma-omega": "-1:0"}, "--sigma-omega '-1:0': -1 is outside"),
    ({"--delay-ms": "0:1e9"}, "--delay-ms '0:1e9'"),
    ({"--controller": "arc,lqr"}, "unknown controller 'lqr'"),
    ({"--grid": "payload-1000kg,delay-ms"}, "--grid"),
    ({"--samples": "0"}, "--samples '0'"),
    ({"--seed": "-3"}, "--seed '-3'"),
    ({"--workers": "0"}, "--workers '0'"),
    ({"--scheduler": "127.0.0.1:8786"}, "--scheduler '127.0.0.1:8786'"),
    ({"--scenario": "no-such-scenario"}, "no-such-scenario"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          change: dict[str, str], needle: str) -> None:
    opts = {"--samples": "2", "--seed": "1", "--out": str(tmp_path / "o"), **change}
    args = ["campaign"] + [x for kv in opts.items() for x in kv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil campaign: error: ") and needle in err[0]
    assert not (tmp_path / "o" / "parts").exists()  # refused before any work


def test_a_bad_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "a-file"
    afile.write_text("x")
    assert main(["campaign", "--samples", "2", "--seed", "1", "--out", str(afile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "is a file" in err[0]


def test_killed_midway_and_run_again_it_resumes(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, duration=1.0)
    out = tmp_path / "camp"
    # 600 one-second runs: ~4 s of work on two warm workers even on a fast machine (0.25 s
    # runs finished before the SIGTERM landed on an idle CI box), so the stop lands mid-way
    n = 300
    args = ["campaign", "--samples", str(n), "--seed", "3", "--controller", "arc,pi",
            "--payload-1000kg", "0:6", "--delay-ms", "0:5", "--scenario", sc, "--quiet",
            "--no-maps", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", *args, "--workers", "2"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "parts").is_dir() or not any((out / "parts").glob("part-*.parquet")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)  # SIGINT behaves the same (exit 130)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "resumes" in stderr and "Traceback" not in stderr
    kept = len(read_rows(out / "results.parquet"))
    assert 0 < kept < 2 * n, (kept, stderr)  # what finished, merged; the rest not started
    assert main([*args, "--workers", "1"]) == 0
    rows = read_rows(out / "results.parquet")
    assert [(r["variant"], r["controller"]) for r in rows] == [
        (k, c) for k in range(n) for c in ("arc", "pi")]
