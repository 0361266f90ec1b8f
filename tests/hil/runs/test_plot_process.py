"""The figures drawn by the helper process (hil.runs.plot_process): the same files as drawn
in the process itself, and drawn here when the helper is gone."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from hil.runs.plot_process import PlotProcess
from hil.runs.plots import plot_run

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")


def _cols() -> dict[str, np.ndarray]:
    t = np.arange(0.0, 2.0, 0.005)
    w_d = np.sin(t)
    return {"t": t, "omega_input": np.sign(w_d), "omega_d": w_d, "omega": w_d + 1e-3 * t,
            "p1": 100 + 10 * t, "p2": 80 - 5 * t}


def test_helper_draws_the_same_files(tmp_path: Path) -> None:
    here = plot_run(_cols(), tmp_path / "here", title="x", faults=[(0.5, 0.7, "f")])
    with PlotProcess() as pp:
        assert pp.alive
        there = pp.plot_run(_cols(), tmp_path / "there", title="x", faults=[(0.5, 0.7, "f")])
        pid = pp._proc.pid
    assert [p.name for p in there] == [p.name for p in here] == [
        "velocity.png", "pressures.png", "tracking_error.png"]
    for a, b in zip(here, there, strict=True):
        assert a.read_bytes() == b.read_bytes()
    with pytest.raises(ProcessLookupError):  # the helper ended with close()
        for _ in range(50):
            os.kill(pid, 0)
            time.sleep(0.05)


def test_dead_helper_means_drawn_here(tmp_path: Path) -> None:
    pp = PlotProcess()
    pp._proc.kill()
    pp._proc.join(5)
    paths = pp.plot_run(_cols(), tmp_path, title="y")
    assert [p.name for p in paths] == ["velocity.png", "pressures.png", "tracking_error.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert not pp.alive
    pp.close()
    pp.close()  # idempotent


def test_a_failing_request_is_redrawn_here(tmp_path: Path) -> None:
    """A figure the helper cannot draw is drawn here, so the error (if any) is this
    process's own: here the folder is a file, and the error names it."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    with PlotProcess() as pp, pytest.raises(OSError):
        pp.plot_run(_cols(), blocker / "sub")
    assert not pp.alive


def test_helper_ignores_ctrl_c(tmp_path: Path) -> None:
    with PlotProcess() as pp:
        os.kill(pp._proc.pid, signal.SIGINT)
        time.sleep(0.3)
        assert pp.alive
        assert len(pp.plot_run(_cols(), tmp_path)) == 3
