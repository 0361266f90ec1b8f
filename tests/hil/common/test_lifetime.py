"""No process outlives its command: the real-time demo's plant process ends when the demo
is killed outright (SIGKILL: no clean-up runs in the demo)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from hil.common.lifetime import PARENT_ENV, child_env, die_with_parent_if_asked
from tests.hil.commands.test_demo_cli import short_scenario
from tests.hil.processes import process_gone


@pytest.mark.realtime
def test_the_demos_plant_process_ends_with_a_killed_demo(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "demo", "--no-telemetry",
                             "--quiet", "--scenario", str(short_scenario(tmp_path, 120.0)),
                             "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    plant = None
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and plant is None:  # the plant is running
            with contextlib.suppress(psutil.Error, OSError):
                kids = psutil.Process(proc.pid).children()
                if kids and (out / "truth.csv").stat().st_size > 10_000:
                    plant = kids[0].pid
            time.sleep(0.1)
        assert plant is not None, "the demo did not start its plant process"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert process_gone(plant, 10.0), "the plant process outlived the demo"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if plant is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(plant, signal.SIGKILL)


def test_the_request_is_for_this_process_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """The variable is taken out of the environment (a grandchild does not inherit it), and
    a pid that is not the parent's asks nothing."""
    assert child_env({})[PARENT_ENV] == str(os.getpid())
    monkeypatch.setenv(PARENT_ENV, "not-a-pid")
    assert die_with_parent_if_asked() is False
    assert PARENT_ENV not in os.environ
