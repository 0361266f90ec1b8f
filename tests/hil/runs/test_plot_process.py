"""The figures drawn by the helper process (hil.runs.plot_process): the same files as drawn
in the process itself, and drawn here when the helper is gone."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.runs.plot_process import PlotProcess
from tests.hil.processes import process_gone

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")


def plot_run(*args, **kwargs) -> list[Path]:
    """hil.runs.plots.plot_run, imported at the first call instead of at collection
    (matplotlib: about a second of CPU in every worker that collects this module)."""
    from hil.runs import plots

    return plots.plot_run(*args, **kwargs)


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


def test_a_helper_never_asked_for_a_figure_is_not_waited_for(tmp_path: Path) -> None:
    """A command that ends before its run does (a refused input) kills its helper at close()
    instead of waiting for its matplotlib import; one that drew figures lets it end itself."""
    pp = PlotProcess()
    proc = pp._proc
    pp.close()
    assert proc.exitcode == -signal.SIGKILL
    with PlotProcess() as pp:
        assert len(pp.plot_run(_cols(), tmp_path, title="z")) == 3
        proc = pp._proc
    assert proc.exitcode == 0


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


def test_a_helper_that_does_not_answer_is_not_waited_for(tmp_path: Path, monkeypatch) -> None:
    """A helper stuck in a request (here: its plot_run sleeps) is given up after the reply
    timeout and terminated; the figures are drawn here."""
    from hil.runs import plot_process, plots

    parent = os.getpid()
    draw = plots.plot_run

    def stuck_in_the_helper(*args, **kwargs):
        if os.getpid() != parent:
            time.sleep(30)
        return draw(*args, **kwargs)

    monkeypatch.setattr(plots, "plot_run", stuck_in_the_helper)  # the fork inherits it
    monkeypatch.setattr(plot_process, "REPLY_TIMEOUT_S", 1.0)
    t0 = time.monotonic()
    with PlotProcess() as pp:
        paths = pp.plot_run(_cols(), tmp_path)
        assert not pp.alive
    assert time.monotonic() - t0 < 25  # not the helper's 30 s: it was given up
    assert [p.name for p in paths] == ["velocity.png", "pressures.png", "tracking_error.png"]


def test_split_draws_in_a_forked_child_and_the_helper(tmp_path: Path) -> None:
    """_draw_split: the forked child's figure and the helper's in plot_run's order, the same
    bytes as drawn in one process; the child really drew its own (another pid)."""
    from hil.runs import plot_process

    me = os.getpid()
    pids: dict[str, int] = {}

    def spy(cols, out_dir, only=None, **kw):  # type: ignore[no-untyped-def]
        for name in only:
            pids[name] = os.getpid()
        paths = plot_run(cols, out_dir, only=only, **kw)
        if os.getpid() != me:  # the child: its dict is its own, so say it in a file
            (Path(out_dir) / "child.pid").write_text(str(os.getpid()))
        return paths

    here = plot_run(_cols(), tmp_path / "one", title="s")
    split = plot_process._draw_split(spy, _cols(), tmp_path / "two", {"title": "s"})
    assert [p.name for p in split] == [p.name for p in here]
    for a, b in zip(here, split, strict=True):
        assert a.read_bytes() == b.read_bytes()
    assert int((tmp_path / "two" / "child.pid").read_text()) != me
    assert set(pids) == {"pressures", "tracking_error"}  # drawn here, velocity in the child


def test_split_redraws_what_a_failed_child_did_not(tmp_path: Path) -> None:
    from hil.runs import plot_process

    me = os.getpid()

    def child_fails(cols, out_dir, only=None, **kw):  # type: ignore[no-untyped-def]
        if os.getpid() != me:
            raise RuntimeError("the forked child fails")
        return plot_run(cols, out_dir, only=only, **kw)

    split = plot_process._draw_split(child_fails, _cols(), tmp_path, {"title": "f"})
    assert [p.name for p in split] == ["velocity.png", "pressures.png", "tracking_error.png"]
    assert all(p.stat().st_size > 1000 for p in split)


def test_split_waits_for_the_child_when_the_helper_fails(tmp_path: Path) -> None:
    """An error in the helper's own figures still waits for (reaps) the child first."""
    from hil.runs import plot_process

    me = os.getpid()

    def helper_fails(cols, out_dir, only=None, **kw):  # type: ignore[no-untyped-def]
        if os.getpid() == me:
            raise RuntimeError("the helper's figures fail")
        (Path(out_dir) / "child.pid").write_text(str(os.getpid()))
        return plot_run(cols, out_dir, only=only, **kw)

    with pytest.raises(RuntimeError, match="helper's figures"):
        plot_process._draw_split(helper_fails, _cols(), tmp_path, {"title": "w"})
    child = int((tmp_path / "child.pid").read_text())
    with pytest.raises(ChildProcessError):  # already waited for: no zombie left
        os.waitpid(child, os.WNOHANG)
    assert (tmp_path / "velocity.png").stat().st_size > 1000


def _children(pid: int, timeout_s: float) -> list[int]:
    """The child pids of ``pid`` once it has one (polling; [] after ``timeout_s``)."""
    import psutil

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(psutil.NoSuchProcess):
            kids = [c.pid for c in psutil.Process(pid).children(recursive=True)]
            if kids:
                return kids
        time.sleep(0.01)
    return []


def test_a_simulate_stopped_at_its_start_leaves_no_helper(tmp_path: Path) -> None:
    """SIGTERM right after ``hil simulate`` forked its helper (before the command's own
    handlers are in place): the command ends, and so does the helper."""
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "simulate", "--out",
                             str(tmp_path / "sim")], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        kids = _children(proc.pid, 60.0)
        assert kids, "hil simulate did not start its plot helper"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        left = [pid for pid in kids if not process_gone(pid, 5.0)]
        assert not left, f"processes outlived hil simulate: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_helper_ends_when_its_parent_is_killed(tmp_path: Path) -> None:
    """A parent killed outright (no clean-up at all) takes its helper with it."""
    code = ("import os, signal, sys\n"
            "from hil.runs.plot_process import PlotProcess\n"
            "pp = PlotProcess()\n"
            "print(pp._proc.pid, flush=True)\n"
            "sys.stdin.readline()\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        helper = int(proc.stdout.readline())  # type: ignore[union-attr]
        assert not process_gone(helper, 0.2)  # it runs while its parent does
        proc.stdin.write("\n")  # type: ignore[union-attr]
        proc.stdin.flush()  # type: ignore[union-attr]
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        assert process_gone(helper, 5.0), "the helper outlived its parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
