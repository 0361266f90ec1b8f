"""One closed-loop run's data: the per-period columns (``timeseries.csv``) and
:class:`RunResult`, shared by the batch simulation, the CAN harnesses and the writers."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: timeseries.csv columns, in order (units: docs/spec/arc.md); the compiled loop's row layout
COLUMNS: tuple[str, ...] = (
    "t", "omega_input", "omega_d", "omega", "e_w", "omega_meas", "p1", "p2", "P_L", "P_Ld",
    "e_p", "Q_Ld", "u", "x_v", "Q1", "Q2", "q1", "q2", "q3", "theta", "T_g", "i_a_mA", "i_b_mA",
    "robust_gain",
    "beta_hat_1", "beta_hat_2", "beta_hat_3", "beta_hat_4", "beta_hat_5", "beta_hat_6",
)


@dataclass
class RunResult:
    """One closed-loop run: per-period columns plus its summary metrics.

    ``columns`` holds every row of a short run; a long one is thinned to every
    ``stride``-th row (bounded memory, :mod:`hil.runs.collector`); the metrics and the
    ``timeseries`` CSV (when one was streamed) cover every row.
    """

    scenario: str
    controller: str
    params: str
    columns: dict[str, np.ndarray]
    metrics: dict[str, object] = field(default_factory=dict)
    timeseries: Path | None = None  #: the full-resolution timeseries.csv, if streamed
    stride: int = 1
