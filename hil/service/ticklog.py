"""The controller service's per-tick log.

Each tick the service hands a :class:`~hil.service.service.TickRecord` to its sinks;
:class:`TickRecorder` streams them as rows to ``ticks.csv`` (a background writer, so the
200 Hz path only appends a tuple, and a crash leaves the rows up to the last flush).
:mod:`hil.runs.join` reads the log back and joins it with the plant's truth.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hil.runs.rowstream import RowStream
from hil.service.service import TickRecord
from hil.service.state import State

NAN = float("nan")
#: the tick log's state column value of INIT (hil.service.state.State.INIT)
INIT_STATE = float(State.INIT)
#: truth rows kept for ticks whose sample is older than the newest row already reached
RECENT_TRUTH_ROWS = 64
#: a sample belongs to the newest truth row sent at most this long after it arrived [s]
#: (the two processes' clocks map to each other to microseconds; a frame leaves tens of
#: microseconds after its row's stamp; the next row is a period later)
SAMPLE_TOLERANCE_S = 1e-4

TICK_COLUMNS: tuple[str, ...] = (
    "t", "t_mono", "state", "faults", "omega_input", "omega_meas", "omega_d", "e_w_meas",
    "P_L_meas", "P_Ld", "e_p", "Q_Ld", "u", "i_a_mA", "i_b_mA", "robust_gain",
    "beta_hat_1", "beta_hat_2", "beta_hat_3", "beta_hat_4", "beta_hat_5", "beta_hat_6",
    "lateness_s", "compute_s", "loop_delay_s", "long_delay", "sample_t_mono",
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
        rec.loop_delay_s, 1.0 if rec.long_delay else 0.0, rec.sample_t_mono,
    )


def fanout(*sinks: Callable[[TickRecord], None] | None) -> Callable[[TickRecord], None]:
    """One ``on_tick`` sink that calls each of ``sinks`` (None entries are skipped)."""
    live = tuple(s for s in sinks if s is not None)

    def call(rec: TickRecord) -> None:
        for sink in live:
            sink(rec)

    return call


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
