"""Writing a run to disk: ``metrics.json``, ``timeseries.csv`` and the paper's figures."""

from __future__ import annotations

import csv
import json
import math
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil import version
from hil.common.jsonsafe import json_safe
from hil.common.outputs import OutputWriteError, atomic_text, atomic_write, write_failure
from hil.runs.run import COLUMNS, RunResult
from hil.runs.verdict import Bounds, bounds_document, judge, load_bounds

if TYPE_CHECKING:  # pragma: no cover - the helper is only handed in
    from hil.runs.plot_process import PlotProcess


def default_run_dir(kind: str, root: Path | str = "runs") -> Path:
    """A fresh timestamped folder ``runs/<kind>-YYYYmmdd-HHMMSS[-n]``."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{kind}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    return path


def metrics_document(run: RunResult, extra: dict[str, object] | None = None) -> dict[str, object]:
    doc: dict[str, object] = {
        "scenario": run.scenario,
        "controller": run.controller,
        "params": run.params,
        "version": version(),
    }
    doc.update(run.metrics)
    if extra:
        doc.update(extra)
    return json_safe(doc)  # type: ignore[no-any-return]


def write_timeseries(cols: dict[str, np.ndarray], path: Path) -> None:
    """``timeseries.csv`` (written to a temporary name and renamed: never truncated)."""
    names = [c for c in COLUMNS if c in cols] + [c for c in cols if c not in COLUMNS]
    data = np.column_stack([cols[c] for c in names])
    with atomic_write(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        for row in data:
            writer.writerow(["" if math.isnan(x) else repr(float(x)) for x in row])


def read_timeseries(path: Path) -> dict[str, np.ndarray]:
    with Path(path).open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(x) if x else math.nan for x in r] for r in reader]
    arr = np.asarray(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, k] for k, name in enumerate(header)}


def error_bounds(bounds: Bounds) -> dict[str, float]:
    """The bounds on e_ω [rad/s] the tracking-error figures draw (:func:`plot_run`)."""
    return {"max_abs": bounds.max_abs_e_w_max_rad_s, "rms": bounds.rms_e_w_max_rad_s}


def write_run(run: RunResult, out_dir: Path, extra: dict[str, object] | None = None,
              complete: bool = True, plotter: PlotProcess | None = None,
              bounds: Bounds | None = None) -> list[Path]:
    """Write timeseries.csv, the PNG figures and metrics.json into ``out_dir``; return the
    paths. Every file is written atomically; metrics.json goes last and says
    ``"complete": false`` for a run that was stopped early (SIGINT/SIGTERM, a fault), so a
    reader never mistakes a partial run for a whole one. A result that could not be written
    (a full disk: ``run.metrics["write_error"]`` from the run's streaming writers, or a file
    here) skips the figures, still tries metrics.json (``"complete": false`` and the
    ``write_error``) and raises :class:`OutputWriteError`, one line naming the file.
    ``plotter``: a helper process that draws the figures (:mod:`hil.runs.plot_process`; the
    same files). ``bounds`` (default: the shipped bounds of the run's scenario,
    :mod:`hil.runs.verdict`) judge the run: ``bounds`` and ``verdict`` go into metrics.json
    and into ``run.metrics`` (so a caller prints the verdict and a table shows it), and the
    bounds on e_ω are drawn on tracking_error.png."""
    bounds = bounds if bounds is not None else load_bounds(run.scenario)
    if plotter is not None:
        plot_run = plotter.plot_run
    else:
        from hil.runs.plots import plot_run  # matplotlib only when figures are written

    out_dir.mkdir(parents=True, exist_ok=True)
    ts_path = out_dir / "timeseries.csv"
    #: a result that could not be written, during the run (``metrics["write_error"]``, from
    #: the streaming writers) or here; then only metrics.json is still tried, saying so
    failed = run.metrics.get("write_error") or None
    extra_paths: list[Path] = []
    figures: list[Path] = []
    try:
        if not failed and (run.timeseries is None
                           or Path(run.timeseries).resolve() != ts_path.resolve()):
            write_timeseries(run.columns, ts_path)  # not streamed there during the run
        title = f"{run.controller.upper()} on {run.scenario} ({run.params})"
        faults = list(run.metrics.get("faults") or [])  # type: ignore[call-overload]
        if faults:
            extra_paths.append(write_fault_csv(faults, out_dir / "faults.csv"))
        if not failed and len(run.columns.get("t", ())):
            figures = plot_run(run.columns, out_dir, title=title, faults=_windows(faults),
                               e_w_bounds=error_bounds(bounds))
    except OSError as exc:
        failed = write_failure(None, exc)
    metrics_path = out_dir / "metrics.json"
    more: dict[str, object] = {"complete": complete and not failed}
    if failed:
        more["write_error"] = failed
    run.metrics["bounds"] = bounds_document(bounds)
    run.metrics["verdict"] = judge({**run.metrics, **(extra or {}), **more}, bounds)
    doc = metrics_document(run, {**(extra or {}), **more, "plotted_every_nth_row": run.stride})
    try:
        atomic_text(metrics_path, json.dumps(doc, indent=2) + "\n")
    except OSError as exc:
        raise OutputWriteError(f"{failed}; {metrics_path} could not be written either" if failed
                               else write_failure(metrics_path, exc)) from None
    if failed:
        raise OutputWriteError(f"{failed}; {metrics_path} says complete: false")
    return [metrics_path, ts_path, *extra_paths, *figures]


def write_fault_csv(faults: list[dict], path: Path) -> Path:
    """``faults.csv``: ``t,kind,target,edge`` of every fault edge (begin/end) [s]."""
    lines = ["t,kind,target,edge"] + [
        f"{float(f['t_s']):.6f},{f['kind']},{f.get('target', '')},{f['edge']}" for f in faults]
    return atomic_text(path, "\n".join(lines) + "\n")


def _windows(faults: list[dict]) -> list[tuple[float, float, str]]:
    if not faults:
        return []
    from hil.faults.plan import windows_from_records

    return windows_from_records(faults)
