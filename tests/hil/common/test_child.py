"""Python children never import from the current directory: a user's ``dbc/`` or ``hil/``
folder where they run ``hil`` must not shadow the package in the plant process or any other
child (hil/common/child.py)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.common.child import code_command, hil_command, module_command
from hil.sim.campaign_run import CALIBRATION_VARIANTS
from plant_emulator.scenario import SCENARIO_DIR

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def decoy_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory with a ``dbc/`` folder and a ``hil/`` package that fails loudly."""
    folder = tmp_path / "work"
    (folder / "dbc").mkdir(parents=True)
    (folder / "dbc" / "my-truck.dbc").write_text("VERSION \"\"\n")
    (folder / "hil").mkdir()
    (folder / "hil" / "__init__.py").write_text("raise SystemExit('decoy hil imported')\n")
    monkeypatch.chdir(folder)
    return folder


def test_a_hil_child_ignores_the_packages_in_its_cwd(decoy_cwd: Path) -> None:
    done = subprocess.run(hil_command("dbc", "show"), cwd=decoy_cwd, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "VALVE_CMD" in done.stdout


def test_module_and_code_children_ignore_the_cwd(decoy_cwd: Path) -> None:
    code = "import hil, sys; print(hil.__file__, sys.argv[1:])"
    done = subprocess.run(code_command(code, "a", "b"), cwd=decoy_cwd, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert str(decoy_cwd) not in done.stdout and "['a', 'b']" in done.stdout
    done = subprocess.run(module_command("json.tool", "--compact"), cwd=decoy_cwd,
                          input='{"a": [1, 2]}', capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and json.loads(done.stdout) == {"a": [1, 2]}


@pytest.mark.realtime
def test_demo_real_time_runs_with_a_dbc_and_hil_folder_in_the_cwd(decoy_cwd: Path) -> None:
    text = (SCENARIO_DIR / "paper-flat.toml").read_text()
    sc = decoy_cwd / "short.toml"
    sc.write_text(re.sub(r"(?m)^duration_s = .*$", "duration_s = 1.0", text))
    # relative paths keep their meaning for the plant child (it runs in the same folder)
    assert main(["demo", "--scenario", "short.toml", "--out", "run", "--no-telemetry",
                 "--quiet"]) == 0
    doc = json.loads((decoy_cwd / "run" / "metrics.json").read_text())
    assert doc["mode"] == "real time" and doc.get("complete", True) is not False
    assert "decoy" not in (decoy_cwd / "run" / "emulator.log").read_text()


@pytest.mark.skipif(sys.version_info < (3, 11), reason="PYTHONSAFEPATH is Python 3.11+")
def test_campaign_workers_ignore_a_standard_module_name_in_the_cwd(decoy_cwd: Path) -> None:
    # a spawned worker starts as python -c 'from multiprocessing.spawn import ...'; the first
    # CALIBRATION_VARIANTS run in this process, the rest on the workers
    (decoy_cwd / "multiprocessing").mkdir()
    (decoy_cwd / "multiprocessing" / "__init__.py").write_text(
        "raise SystemExit('decoy multiprocessing imported')\n")
    samples = CALIBRATION_VARIANTS + 2
    assert main(["campaign", "--samples", str(samples), "--seed", "1", "--workers", "2",
                 "--controller", "arc", "--no-maps", "--quiet", "--out", "camp"]) == 0
    assert json.loads((decoy_cwd / "camp" / "summary.json").read_text())
    assert "PYTHONSAFEPATH" not in os.environ  # put back as it was


def test_no_python_child_is_started_with_the_cwd_on_its_path() -> None:
    """Every Python child of the package and the benchmarks goes through hil/common/child.py.
    bench_sim.py is the exception: it runs older checkouts on purpose (their folder as the
    child's working directory and PYTHONPATH, where hil/common/child.py may not exist)."""
    pattern = re.compile(r"(sys\.executable|\bPY)\s*,\s*(\"-m\"|\"-c\"|'-m'|'-c')")
    bad = [f"{p.relative_to(REPO)}:{n}"
           for folder in ("hil", "benchmarks") for p in sorted((REPO / folder).rglob("*.py"))
           if p.name not in ("child.py", "bench_sim.py")
           for n, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert bad == []
