"""The figures of a run drawn by a helper process that imports matplotlib while the run goes.

``hil simulate`` spends about as long importing matplotlib and drawing its three figures
(about a second) as on everything else (imports, numba's cached kernels, the run, the CSV).
:class:`PlotProcess` forks a helper at the command's start: it imports matplotlib on the
other core while the command runs, then draws the figures it is sent
(:func:`hil.runs.plots.plot_run`, the same function, the same files) and answers with their
paths. Where ``fork`` is not available, or the helper dies or fails, the figures are drawn in
this process as before: the helper only ever makes the command faster.

The helper ignores SIGINT from its start (the command's own handler decides what a Ctrl-C
does) and ends with the command: :meth:`PlotProcess.close` stops it, and when the command
dies without its clean-up (a SIGTERM before its handlers are installed, a SIGKILL) the kernel
kills the helper too (``PR_SET_PDEATHSIG``), and its pipe from the command reads EOF.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.lifetime import die_with_parent

log = logging.getLogger(__name__)

#: seconds close() waits for the helper to exit before terminating it
JOIN_S = 2.0
#: figures of a run drawn by a child the helper forks per request (hil.runs.plots.RUN_FIGURES;
#: the three take about as long each, so one there and two here splits them best on 2 cores)
FORKED_FIGURES = ("velocity",)
#: seconds a figure request may take the helper (a figure takes about half a second) before
#: they are drawn here
REPLY_TIMEOUT_S = 60.0


def _serve(conn: Connection, parent_end: Connection | None = None,
           parent_pid: int | None = None) -> None:
    """The helper: import matplotlib, then draw each figure request until told to stop.
    ``parent_end``: the parent's end of the pipe, inherited across the fork and closed here,
    so the parent's end going away (the parent died) ends :meth:`Connection.recv` with EOF;
    ``parent_pid``: the command's process (the helper dies with it)."""
    if parent_pid is not None:
        # SIGKILL: the helper holds nothing worth a clean-up, and may be deep in an import
        die_with_parent(parent_pid, signal.SIGKILL)
    if parent_end is not None:
        parent_end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked across the fork
    from hil.runs.plots import plot_run, warm_up

    warm_up()  # fonts, text layout and the PNG writer loaded before the run ends

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        cols, out_dir, kwargs = msg
        try:
            conn.send((True, _draw_split(plot_run, cols, out_dir, kwargs)))
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which redraws
            conn.send((False, f"{type(exc).__name__}: {exc}"))


def _draw_split(plot_run: Any, cols: Mapping[str, np.ndarray], out_dir: Path,
                kwargs: dict[str, Any]) -> list[Path]:
    """The run's figures, :data:`FORKED_FIGURES` drawn by a child forked from this warm
    helper (copy-on-write: matplotlib is loaded there too) beside the others drawn here: the
    parent waits idle meanwhile, so both cores draw. A child that fails or dies leaves its
    figures to this process."""
    from hil.runs.plots import RUN_FIGURES

    here = [n for n in RUN_FIGURES if n not in FORKED_FIGURES]
    rfd, wfd = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        pid = -1
    if pid == 0:  # the child: draw, report the paths through the pipe, never return
        code = 1
        try:
            os.close(rfd)
            paths = plot_run(cols, out_dir, only=FORKED_FIGURES, **kwargs)
            os.write(wfd, "\n".join(str(q) for q in paths).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(wfd)
    try:
        drawn = {q.stem: q for q in plot_run(cols, out_dir, only=here, **kwargs)}
    finally:  # the child is waited for even when the figures here failed
        forked = _child_paths(pid, rfd)
    if forked is None:  # no child, or it failed: draw its figures here
        forked = plot_run(cols, out_dir, only=FORKED_FIGURES, **kwargs)
    drawn.update((q.stem, q) for q in forked)
    return [drawn[n] for n in RUN_FIGURES if n in drawn]


def _child_paths(pid: int, rfd: int) -> list[Path] | None:
    """Wait for the child of :func:`_draw_split` (``pid``; <= 0: none was forked) and read the
    paths it wrote from ``rfd`` (closed here); None when there was no child or it failed."""
    try:
        if pid <= 0:
            return None
        with os.fdopen(rfd, "rb", closefd=False) as fh:
            text = fh.read().decode()
        _, status = os.waitpid(pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            return None
        return [Path(q) for q in text.splitlines() if q]
    finally:
        os.close(rfd)


class PlotProcess:
    """A helper process for :func:`hil.runs.plots.plot_run` (module doc); a context manager."""

    def __init__(self) -> None:
        self._proc: Any = None
        self._conn: Connection | None = None
        self._asked = False  #: a figure request was sent (else close() need not wait)
        if "fork" not in multiprocessing.get_all_start_methods():
            return  # pragma: no cover - not on Linux
        ctx = multiprocessing.get_context("fork")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(child, parent, os.getpid()), daemon=True,
                           name="hil-plots")
        # SIGINT blocked across the fork: the helper ignores it from its first instruction
        # on (a Ctrl-C meanwhile stays pending here and is delivered when unblocked)
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            proc.start()
        except OSError as exc:  # pragma: no cover - no processes left
            log.info("figures drawn in this process (no helper: %s)", exc)
            return
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        child.close()
        self._proc, self._conn = proc, parent

    def __enter__(self) -> PlotProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def alive(self) -> bool:
        """True while the helper can take a request."""
        return self._conn is not None and self._proc is not None and self._proc.is_alive()

    def plot_run(self, cols: Mapping[str, np.ndarray], out_dir: Path, *, title: str = "",
                 relief_bar: float | None = None,
                 faults: Sequence[tuple[float, float, str]] = (),
                 e_w_bounds: Mapping[str, float] | None = None) -> list[Path]:
        """:func:`hil.runs.plots.plot_run` with these arguments, drawn by the helper (or
        here, when it cannot)."""
        kwargs = {"title": title, "relief_bar": relief_bar, "faults": list(faults),
                  "e_w_bounds": dict(e_w_bounds) if e_w_bounds else None}
        if self.alive:
            self._asked = True
            try:
                conn = self._conn
                conn.send((dict(cols), Path(out_dir), kwargs))  # type: ignore[union-attr]
                if conn.poll(REPLY_TIMEOUT_S):  # type: ignore[union-attr]
                    ok, value = conn.recv()  # type: ignore[union-attr]
                else:  # a helper stuck (e.g. a lock held across the fork): never wait forever
                    ok, value = False, f"no answer from the helper in {REPLY_TIMEOUT_S:g} s"
            except (EOFError, OSError) as exc:
                ok, value = False, f"the helper stopped ({exc or type(exc).__name__})"
            if ok:
                return list(value)
            log.info("figures drawn in this process: %s", value)
            self.close()
        from hil.runs.plots import plot_run

        return plot_run(cols, out_dir, **kwargs)  # type: ignore[arg-type]

    def close(self) -> None:
        """Stop the helper (idempotent). One that was never sent a figure (a command that
        refused its input, or stopped before its run ended) is killed at once: the command
        does not wait the seconds of its matplotlib import to print its error."""
        conn, proc = self._conn, self._proc
        self._conn = self._proc = None
        if proc is not None and not self._asked:
            proc.kill()  # SIGKILL: it holds nothing worth a clean-up (see _serve)
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.send(None)
            conn.close()
        if proc is not None:
            proc.join(JOIN_S)
            if proc.is_alive():  # pragma: no cover - a helper stuck in matplotlib
                proc.terminate()
                proc.join(JOIN_S)
