"""The controller service's per-tick log and its join with the plant's ground truth.

Each tick the service hands a :class:`~hil.rt.service.TickRecord` to its sinks; :class:`TickLog`
keeps them as rows (cheap tuples on the 200 Hz path) and writes ``ticks.csv`` at the end — in a
``finally``, so a SIGTERM or an error never loses what was recorded. :func:`join_run` pairs
every tick with the plant's truth at the sensor sample that tick used (the newest sample sent
before the tick), which is the same pairing the batch simulation records, so a run over a bus
gives the same ``timeseries.csv`` columns and metrics as ``hil simulate``.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hil.runs.outputs import atomic_write
from hil.runs.rowstream import RowStream
from hil.rt.service import TickRecord
from hil.sim.batch import COLUMNS, RunResult, compute_metrics

NAN = float("nan")

TICK_COLUMNS: tuple[str, ...] = (
    "t", "t_mono", "state", "faults", "omega_input", "omega_meas", "omega_d", "e_w_meas",
    "P_L_meas", "P_Ld", "e_p", "Q_Ld", "u", "i_a_mA", "i_b_mA", "robust_gain",
    "beta_hat_1", "beta_hat_2", "beta_hat_3", "beta_hat_4", "beta_hat_5", "beta_hat_6",
    "lateness_s", "compute_s", "loop_delay_s", "long_delay",
)


def tick_row(rec: TickRecord) -> tuple[float, ...]:
    """One :data:`TICK_COLUMNS` row (NaN where the tick had no measurement or command)."""
    m, cmd = rec.measurement, rec.command
    d = cmd.diag if cmd is not None else None
    return (
        rec.t, rec.t_mono, float(rec.state), float(rec.faults),
        m.omega_input if m else NAN, m.omega if m else NAN,
        d.omega_d if d else NAN, d.e_w if d else NAN, (m.p1 - m.p2) if m else NAN,
        d.P_Ld if d else NAN, d.e_p if d else NAN, d.Q_Ld if d else NAN, d.u if d else 0.0,
        cmd.i_a_mA if cmd else 0.0, cmd.i_b_mA if cmd else 0.0, d.robust_gain if d else NAN,
        *(d.beta_hat if d else (NAN,) * 6), rec.lateness_s, rec.compute_s,
        rec.loop_delay_s, 1.0 if rec.long_delay else 0.0,
    )


def fanout(*sinks: Callable[[TickRecord], None] | None) -> Callable[[TickRecord], None]:
    """One ``on_tick`` sink that calls each of ``sinks`` (None entries are skipped)."""
    live = tuple(s for s in sinks if s is not None)

    def call(rec: TickRecord) -> None:
        for sink in live:
            sink(rec)

    return call


class TickLog:
    """Collects tick rows in memory; ``__call__`` is a service ``on_tick`` sink."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def __call__(self, rec: TickRecord) -> None:
        self.rows.append(tick_row(rec))


    def columns(self) -> dict[str, np.ndarray]:
        arr = np.asarray(self.rows, dtype=float).reshape(-1, len(TICK_COLUMNS))
        return {name: arr[:, k] for k, name in enumerate(TICK_COLUMNS)}

    def write_csv(self, path: Path) -> Path:
        path = Path(path)
        with atomic_write(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TICK_COLUMNS)
            w.writerows([repr(float(x)) for x in row] for row in self.rows)
        return path


class TickRecorder:
    """Streams every tick to ``ticks.csv`` as it runs (``hil controller --record``): nothing
    is held in memory, and a crash leaves the rows up to the last flush (~1 s)."""

    def __init__(self, path: Path) -> None:
        self.stream = RowStream(path, TICK_COLUMNS)

    def __call__(self, rec: TickRecord) -> None:
        self.stream.append(tick_row(rec))

    @property
    def rows_written(self) -> int:
        return self.stream.written

    def close(self) -> Path:
        return self.stream.close()


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with Path(path).open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(x) for x in r] for r in reader]
    arr = np.asarray(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, k] for k, name in enumerate(header)}


def join_run(
    ticks: dict[str, np.ndarray], truth: dict[str, np.ndarray], lockstep: bool,
    relief_open_s: float, scenario: str, controller: str, params: str,
) -> RunResult:
    """Timeseries on the tick grid: tick diagnostics + truth of the sample each tick used.

    Lockstep pairs by virtual time (tick ``t`` vs plant ``t``); real time by the common
    monotonic clock (tick ``t_mono`` vs the truth row's ``t_mono``, the time its frames went
    out). Metrics are computed over the ticks that ran the controller (``omega_d`` defined).
    """
    row_times = truth["t"] if lockstep else truth["t_mono"]
    tick_times = ticks["t"] if lockstep else ticks["t_mono"]
    j = np.searchsorted(row_times, tick_times + 1e-9, side="right") - 1
    keep = j >= 0
    j = j[keep]
    tk = {k: v[keep] for k, v in ticks.items()}
    tr = {k: v[j] for k, v in truth.items()}
    cols = {
        "t": tr["t"], "omega_input": tr["omega_input"], "omega_d": tk["omega_d"],
        "omega": tr["omega"], "e_w": tr["omega"] - tk["omega_d"], "omega_meas": tk["omega_meas"],
        "p1": tr["p1"], "p2": tr["p2"], "P_L": tr["P_L"], "P_Ld": tk["P_Ld"], "e_p": tk["e_p"],
        "Q_Ld": tk["Q_Ld"], "u": tk["u"], "x_v": tr["x_v"], "Q1": tr["Q1"], "Q2": tr["Q2"],
        "q1": tr["q1"], "q2": tr["q2"], "q3": tr["q3"], "theta": tr["theta"], "T_g": tr["T_g"],
        "i_a_mA": tk["i_a_mA"], "i_b_mA": tk["i_b_mA"], "robust_gain": tk["robust_gain"],
        **{f"beta_hat_{k}": tk[f"beta_hat_{k}"] for k in range(1, 7)},
    }
    assert set(cols) == set(COLUMNS)
    cols["state"] = tk["state"]
    cols["lateness_s"] = tk["lateness_s"]
    active = ~np.isnan(cols["omega_d"])
    metrics = compute_metrics({k: v[active] for k, v in cols.items()}, relief_open_s)
    metrics["active_fraction"] = float(np.mean(active)) if active.size else 0.0
    return RunResult(scenario, controller, params, cols, metrics)
