"""``hil telemetry plot``: a JSON Lines recording back into numeric columns and the same
figures as ``hil simulate`` (via :mod:`hil.runs.plots`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.telemetry.wire import RECORD_KEYS, TelemetryToolError, is_record, read_jsonl


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def records_to_columns(records: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Numeric columns of the records (null -> NaN); ``beta_hat`` -> beta_hat_1..6,
    ``q`` -> q1..q3, ``rejects`` -> rejects_<reason>; ``t`` is controller time when every
    record has it, otherwise ``t_mono`` relative to the first record [s]."""
    if not records:
        return {}
    names: dict[str, None] = {}
    for rec in records:
        for k, v in rec.items():
            if (isinstance(v, (int, float)) and not isinstance(v, bool)) or v is None:
                names[k] = None
    cols = {k: np.array([_num(r.get(k)) for r in records]) for k in names}
    for vec, fmt, n in (("beta_hat", "beta_hat_{}", 6), ("q", "q{}", 3)):
        if any(isinstance(r.get(vec), list) for r in records):
            for i in range(n):
                cols[fmt.format(i + 1)] = np.array([
                    _num(r[vec][i]) if isinstance(r.get(vec), list) and len(r[vec]) > i
                    else math.nan for r in records])
    reasons: dict[str, None] = {}
    for r in records:
        if isinstance(r.get("rejects"), dict):
            reasons.update(dict.fromkeys(r["rejects"]))
    for reason in reasons:
        cols[f"rejects_{reason}"] = np.array([
            _num(r["rejects"].get(reason)) if isinstance(r.get("rejects"), dict) else math.nan
            for r in records])
    t = cols.get("t")
    if t is None or not np.all(np.isfinite(t)):
        tm = cols.get("t_mono")
        if tm is not None and np.isfinite(tm[0]):
            cols["t"] = tm - tm[0]
        else:
            cols["t"] = np.arange(len(records), dtype=float)
    return cols


def load_recording(path: Path) -> dict[str, np.ndarray]:
    """A JSON Lines recording as columns (see :func:`records_to_columns`)."""
    objects = read_jsonl(path)
    if not objects:
        raise TelemetryToolError(f"{path}: no records in the file")
    records = [r for r in objects if is_record(r)]
    if not records:
        raise TelemetryToolError(
            f"{path}: {len(objects)} JSON object(s) but no telemetry record (a record has "
            f"the fields {', '.join(RECORD_KEYS)}); is this a file written by "
            "hil telemetry record --out?")
    return records_to_columns(records)


def default_plot_dir(path: Path) -> Path:
    """``run.jsonl`` -> ``run-plots/`` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}-plots")


def plot_recording(path: Path, out_dir: Path | None = None, title: str = "") -> list[Path]:
    """The same figures as ``hil simulate`` from a recording; returns the PNG paths."""
    from hil.runs.plots import plot_run

    cols = load_recording(path)
    figures = plot_run(cols, out_dir or default_plot_dir(path), title=title or Path(path).name)
    if not figures:
        raise TelemetryToolError(
            f"{path}: the records carry none of the plotted signals (omega, omega_d, e_w, "
            "p1, p2, P_L); nothing to plot")
    return figures
