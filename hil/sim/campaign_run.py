"""Running a campaign (:mod:`hil.sim.campaign_spec`) into an output folder: the calibration
variants in this process, the rest in this process, on a pool of spawned local processes or on
a Dask cluster (:mod:`hil.sim.campaign_dask`), each finished task's rows kept at once
(:mod:`hil.sim.campaign_store`), then the summary and maps (:mod:`hil.sim.campaign_report`).

Above the campaign's definition (spec, variants, metrics, one task), the store, the report and
Dask, so that none of them imports back (tests/test_layers.py: no import cycle).
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.common.child import spawn_children_ignore_cwd
from hil.sim.campaign_spec import CampaignError, CampaignSpec, spec_json
from hil.sim.campaign_task import run_task, run_variant
from hil.sim.campaign_variants import context

#: runs (variant x controller) one task holds, about a second of work
RUNS_PER_TASK = 12
#: variants run first in the command's own process to time them (the first pays for loading
#: or compiling the loop, so the others are the ones timed); their rows are kept
CALIBRATION_VARIANTS = 4


def _worker_init(parent: int) -> None:
    """A local worker process: SIGINT is left to the parent (which stops the workers
    cleanly), and the worker ends itself when the parent is gone (a SIGKILL of the command
    leaves no orphans running its queue)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


# -- the campaign -----------------------------------------------------------------------------

@dataclass
class CampaignResult:
    """What :func:`run_campaign` did."""

    rows: list[dict[str, Any]]  #: every finished row (earlier runs' included), sorted
    ran: int  #: runs done by this call
    skipped: int  #: runs found finished in the output folder
    complete: bool
    wall_s: float
    files: list[Path]
    notices: list[str] = field(default_factory=list)  #: what was said (estimates, repairs)


def _tasks(todo: Sequence[int], n_controllers: int, workers: int) -> list[list[int]]:
    per = max(1, RUNS_PER_TASK // n_controllers)
    per = max(1, min(per, math.ceil(len(todo) / max(1, 4 * workers))))
    return [list(todo[i:i + per]) for i in range(0, len(todo), per)]


def _size(n: float) -> str:
    """Bytes for a person: '620 kB', '1.2 GB'."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _duration(s: float) -> str:
    """Seconds for a person: '45 s', '12 min', '3.5 h'."""
    if s < 120:
        return f"{s:.2g} s" if s < 10 else f"{s:.0f} s"
    return f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def run_campaign(
    spec: CampaignSpec, out: Path, workers: int = 1, scheduler: str | None = None,
    stop: threading.Event | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    report: bool = True, scheduler_timeout_s: float = 10.0, maps: bool = True,
    fresh: bool = False, on_notice: Callable[[str], None] | None = None,
) -> CampaignResult:
    """Run (or resume) the campaign into folder ``out`` (:mod:`hil.sim.campaign_store`).

    Skips the variants whose rows are there and runs the others: in this process for
    ``workers == 1``, in ``workers`` spawned local processes (a script calling this needs the
    ``if __name__ == "__main__":`` guard, as for any spawned pool), or on the Dask cluster at
    ``scheduler`` (reached within ``scheduler_timeout_s``). Persists each finished task's rows
    at once, then merges ``results.parquet`` and writes ``summary.json`` (``report``) and the
    maps (``maps``). ``stop`` (set by SIGINT/SIGTERM) ends it cleanly: no new task starts,
    running ones finish and are kept. ``on_progress(done, total)`` counts runs.

    Before any run: the disk space the rest needs (:func:`~hil.sim.campaign_store.disk_needed`)
    is estimated and checked against the free space of ``out``'s disk (a
    :class:`CampaignError` when it cannot hold it); then :data:`CALIBRATION_VARIANTS`
    variants run here and all but the first are timed for an estimate of the rest. Both estimates,
    and any repair of the folder, go to ``on_notice`` as one line each (and into
    :attr:`CampaignResult.notices`). ``fresh`` discards an earlier campaign in ``out``."""
    import shutil

    from hil.sim.campaign_report import MAX_MAPS
    from hil.sim.campaign_store import CampaignStore, disk_needed

    notices: list[str] = []

    def notify(message: str) -> None:
        notices.append(message)
        if on_notice is not None:
            on_notice(message)

    stop = stop or threading.Event()
    t0 = time.perf_counter()
    store = CampaignStore.open(out, spec, fresh=fresh, notify=notify)
    text = spec_json(spec)
    n_c = len(spec.controllers)
    finished = store.finished_variants(n_c)
    todo = [k for k in range(spec.n_variants) if k not in finished]
    total = spec.n_variants * n_c
    done = total - len(todo) * n_c
    skipped = done
    pool_workers = workers if scheduler is None else 8
    head, rest = todo[:CALIBRATION_VARIANTS], todo[CALIBRATION_VARIANTS:]
    tasks = _tasks(rest, n_c, pool_workers)
    need = disk_needed(store.root, [n_c] * len(head) + [len(t) * n_c for t in tasks], total,
                       n_c, MAX_MAPS if report and maps else 0)
    free = shutil.disk_usage(store.root).free
    if need > free:
        raise CampaignError(
            f"--out {store.root}: the {len(todo) * n_c} runs need about {_size(need)} on disk "
            f"(parts, results.parquet, summary and maps), only {_size(free)} are free there; "
            "free some space, choose another --out or fewer --samples")
    notify(f"estimate: {len(todo) * n_c} runs to do ({skipped} finished), about "
           f"{_size(need)} more on disk in {store.root} ({_size(free)} free)")
    ctx = context(text)
    if on_progress is not None:
        on_progress(done, total)

    def keep(rows: list[dict[str, Any]]) -> None:
        nonlocal done
        if not rows:
            return
        store.write_part(rows)
        done += len(rows)
        if on_progress is not None:
            on_progress(done, total)

    timed: list[float] = []
    for k in head:  # the calibration variants (kept like any other)
        if stop.is_set():
            break
        t_variant = time.perf_counter()
        rows_of_variant = run_variant(ctx, k, spec.controllers)
        timed.append(time.perf_counter() - t_variant)
        keep(rows_of_variant)
    if rest and len(timed) == len(head) and not stop.is_set():
        per_variant = sum(timed[1:]) / len(timed[1:]) if len(timed) > 1 else timed[0]
        where = ("on the Dask cluster: divide by its number of workers" if scheduler
                 else f"on {workers} worker process(es)" + (
                     ", plus each one's start (loading or compiling the loop)"
                     if workers > 1 else ""))
        spread = per_variant * len(rest) / (1 if scheduler else max(1, workers))
        notify(f"estimate: about {_duration(spread)} for the other {len(rest) * n_c} runs "
               f"({per_variant / n_c:.3g} s per run, the mean of variants "
               f"{', '.join(map(str, head[1:] or head))} here; {where}; the pace follows the "
               "machine's load)")
    if rest and not stop.is_set():
        if scheduler is not None:
            from hil.sim.campaign_dask import run_on_dask

            run_on_dask(scheduler, text, tasks, keep, stop, scheduler_timeout_s)
        elif workers <= 1:
            for task in tasks:
                rows_of_task: list[dict[str, Any]] = []
                for k in task:
                    if stop.is_set():
                        break
                    rows_of_task += run_variant(ctx, k, spec.controllers)
                keep(rows_of_task)  # (a stop keeps the variants it finished)
                if stop.is_set():
                    break
        else:
            _run_local_pool(text, tasks, workers, keep, stop)
    rows = store.rows()
    complete = len(rows) == total
    files = store.merge(rows)
    wall = time.perf_counter() - t0
    if report:
        from hil.common.outputs import OutputPathError
        from hil.sim.campaign_report import write_report

        try:
            files += write_report(rows, spec, ctx, out, wall_s=wall, complete=complete,
                                  ran=done - skipped, skipped=skipped, maps=maps)
        except OSError as exc:
            raise OutputPathError(
                f"--out {out}: cannot write the summary or a map "
                f"({exc.filename or out}): {exc.strerror or exc}; results.parquet is "
                "written (free some space and run the same command again)") from None
    return CampaignResult(rows, done - skipped, skipped, complete, wall, files, notices)


def _run_local_pool(text: str, tasks: Iterable[list[int]], workers: int,
                    keep: Callable[[list[dict[str, Any]]], None],
                    stop: threading.Event) -> None:
    """The tasks on ``workers`` local processes (spawned: a fresh interpreter each, as a Dask
    worker is; SIGINT is left to this process).

    At most ``2 * workers`` tasks are submitted at a time, the next one only when this thread
    has kept a finished one: the workers never run ahead of what is saved, so a stop (or a
    slow disk, or a signal handler that waits for this thread) costs at most that window."""
    mp = multiprocessing.get_context("spawn")
    window = 2 * workers
    todo = iter(tasks)
    with spawn_children_ignore_cwd(), cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=mp, initializer=_worker_init,
            initargs=(os.getpid(),)) as pool:
        pending: set[cf.Future[list[dict[str, Any]]]] = set()
        try:
            while True:
                while not stop.is_set() and len(pending) < window:
                    task = next(todo, None)
                    if task is None:
                        break
                    pending.add(pool.submit(run_task, text, task))
                if not pending:
                    return
                finished, pending = cf.wait(pending, timeout=0.2,
                                            return_when=cf.FIRST_COMPLETED)
                for f in finished:
                    if not f.cancelled():
                        keep(f.result())
                if stop.is_set():
                    for f in pending:
                        f.cancel()  # not started yet: dropped; running ones finish
                    for f in cf.as_completed([f for f in pending if not f.cancelled()]):
                        keep(f.result())
                    return
        finally:
            for f in pending:
                f.cancel()
