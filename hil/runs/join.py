"""Reading a run's CSV logs back and joining the controller's ticks with the plant's truth.

:func:`join` pairs every tick (``ticks.csv``, :mod:`hil.service.ticklog`) with the plant's
truth (``truth.csv``, :mod:`hil.emulator.node`) at the sensor sample that tick used (the newest
sample sent before that sample's SWING_STATE arrived), streaming, which is the same pairing the
batch simulation records, so a run over a bus gives the same ``timeseries.csv`` columns and
metrics as ``hil simulate``.
"""

from __future__ import annotations

import csv
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hil.can.frames import State
from hil.runs.collector import DEFAULT_MAX_ROWS, RunCollector
from hil.runs.run import COLUMNS, RunResult

NAN = float("nan")
#: the tick log's state column value of INIT
INIT_STATE = float(State.INIT)
#: truth rows kept for ticks whose sample is older than the newest row already reached
RECENT_TRUTH_ROWS = 64
#: a sample belongs to the newest truth row sent at most this long after it arrived [s]
#: (the two processes' clocks map to each other to microseconds; a frame leaves tens of
#: microseconds after its row's stamp; the next row is a period later)
SAMPLE_TOLERANCE_S = 1e-4


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A numeric CSV (a tick log, a truth file) as columns; empty cells are NaN."""
    with Path(path).open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(x) if x else NAN for x in r] for r in reader]
    arr = np.asarray(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, k] for k, name in enumerate(header)}


def iter_csv(path: Path) -> tuple[list[str], Iterator[list[float]]]:
    """The header and a row iterator of a numeric CSV (one row in memory at a time)."""
    fh = Path(path).open()  # noqa: SIM115 - closed by the row iterator (or its collection)
    reader = csv.reader(fh)
    header = next(reader)

    def rows() -> Iterator[list[float]]:
        with fh:
            for r in reader:
                if len(r) == len(header):  # a line cut by a crash is not a row
                    yield [float(x) if x else NAN for x in r]

    return header, rows()


def _iter_columns(cols: dict[str, np.ndarray]) -> tuple[list[str], Iterator[list[float]]]:
    names = list(cols)
    arr = np.column_stack([cols[n] for n in names]) if names else np.empty((0, 0))
    return names, (list(map(float, r)) for r in arr)


#: the joined run's columns: the timeseries plus the tick's state and lateness
JOINED = (*COLUMNS, "state", "lateness_s")
STATE_INDEX = JOINED.index("state")
#: INIT rows at the start that are start-up, not a failure to be ACTIVE (1 s at 200 Hz)
START_UP_ROWS = 200


def _joined_rows(ticks: tuple[list[str], Iterator[list[float]]],
                 truth: tuple[list[str], Iterator[list[float]]],
                 lockstep: bool) -> Iterator[tuple[float, ...]]:
    """:func:`_paired_rows` without the start-up: the ticks still in INIT before the service
    first left it, if it did within :data:`START_UP_ROWS` rows (a real-time tick can start
    after the plant's first stamp but before that set is complete; lockstep's first tick
    never does). A run that stays in INIT longer keeps all its rows."""
    pending: list[tuple[float, ...]] | None = []
    for row in _paired_rows(ticks, truth, lockstep):
        if pending is not None:
            if row[STATE_INDEX] == INIT_STATE and len(pending) < START_UP_ROWS:
                pending.append(row)
                continue
            if row[STATE_INDEX] == INIT_STATE:  # not a start-up race: keep the INIT rows
                yield from pending
            pending = None
        yield row
    if pending:  # the run ended in INIT
        yield from pending


def _paired_rows(ticks: tuple[list[str], Iterator[list[float]]],
                 truth: tuple[list[str], Iterator[list[float]]],
                 lockstep: bool) -> Iterator[tuple[float, ...]]:
    """Pair every tick with the plant's truth at the sensor sample that tick used (streaming
    merge of two time-ordered inputs; ticks before the first truth row, and after the
    plant's last period, are not part of the run).

    Lockstep: the truth row at the tick's virtual time. Real time: the newest truth row sent
    at or before the arrival of the tick's SWING_STATE (``sample_t_mono``; a tick log without
    that column, or a tick without a measurement: the tick's start). Pairing by the tick's
    start instead pairs a tick that starts while the plant is sending its next set with that
    set's truth, though the tick used the one before (docs/realtime.md, the RMS figure's
    pairing)."""
    th, trows = truth
    kh, krows = ticks
    ti = {n: i for i, n in enumerate(th)}
    ki = {n: i for i, n in enumerate(kh)}
    t_of = ti["t"] if lockstep else ti["t_mono"]
    k_of = ki["t"] if lockstep else ki["t_mono"]
    s_of = None if lockstep else ki.get("sample_t_mono")
    cur: list[float] | None = None
    recent: deque[list[float]] = deque(maxlen=RECENT_TRUTH_ROWS)  # cur and the rows before
    nxt = next(trows, None)
    tr_get = [ti[n] for n in ("t", "omega_input")]
    period = None
    for tk in krows:
        start = tk[k_of] + 1e-9
        sample = tk[s_of] if s_of is not None else NAN
        when = sample + SAMPLE_TOLERANCE_S if sample == sample else start
        while nxt is not None and nxt[t_of] <= when:
            prev, cur, nxt = cur, nxt, next(trows, None)
            recent.append(cur)
            if prev is not None and period is None:
                period = cur[t_of] - prev[t_of]
        if cur is None:
            continue
        if nxt is None and period is not None and start > cur[t_of] + 1.5 * period:
            break  # the plant has stopped: ticks after its last period are not part of the run
        tr = cur
        if tr[t_of] > when:  # an earlier sample than a tick before used: look back
            tr = next((r for r in reversed(recent) if r[t_of] <= when), recent[0])
        w_d = tk[ki["omega_d"]]
        yield (
            tr[tr_get[0]], tr[tr_get[1]], w_d, tr[ti["omega"]], tr[ti["omega"]] - w_d,
            tk[ki["omega_meas"]], tr[ti["p1"]], tr[ti["p2"]], tr[ti["P_L"]], tk[ki["P_Ld"]],
            tk[ki["e_p"]], tk[ki["Q_Ld"]], tk[ki["u"]], tr[ti["x_v"]], tr[ti["Q1"]],
            tr[ti["Q2"]], tr[ti["q1"]], tr[ti["q2"]], tr[ti["q3"]], tr[ti["theta"]],
            tr[ti["T_g"]], tk[ki["i_a_mA"]], tk[ki["i_b_mA"]], tk[ki["robust_gain"]],
            *(tk[ki[f"beta_hat_{k}"]] for k in range(1, 7)),
            tk[ki["state"]], tk[ki["lateness_s"]],
        )


def join(ticks: tuple[list[str], Iterator[list[float]]],
         truth: tuple[list[str], Iterator[list[float]]], lockstep: bool, relief_open_s: float,
         scenario: str, controller: str, params: str, timeseries: Path | None = None,
         max_rows: int = DEFAULT_MAX_ROWS) -> RunResult:
    """Timeseries on the tick grid: tick diagnostics + truth of the sample each tick used,
    streamed (bounded memory for any run length; ``timeseries``: write every row there).

    Lockstep pairs by virtual time (tick ``t`` vs plant ``t``); real time by the common
    monotonic clock (the arrival of the tick's sample, ``sample_t_mono``, vs the truth row's
    ``t_mono``, the time its frames went out; see :func:`_joined_rows`). Metrics are
    computed over the ticks that ran the controller (``omega_d`` defined).
    """
    out = RunCollector(JOINED, timeseries, max_rows=max_rows, active_only=True)
    try:
        for row in _joined_rows(ticks, truth, lockstep):
            out.add(row)
    except BaseException:
        out.abort()
        raise
    path = out.close()
    metrics = out.metrics.as_dict(relief_open_s)
    metrics["active_fraction"] = out.metrics.active / out.rows if out.rows else 0.0
    metrics["safe_episodes"] = out.safe_episodes
    if out.error is not None:  # timeseries.csv holds the whole rows written before it
        metrics["write_error"] = out.error
    return RunResult(scenario, controller, params, out.columns(), metrics, timeseries=path,
                     stride=out.stride)


def join_files(ticks_csv: Path, truth_csv: Path, lockstep: bool, relief_open_s: float,
               scenario: str, controller: str, params: str, timeseries: Path | None = None
               ) -> RunResult:
    """:func:`join` of a tick log and a truth file on disk."""
    return join(iter_csv(ticks_csv), iter_csv(truth_csv), lockstep, relief_open_s, scenario,
                controller, params, timeseries)


def join_run(
    ticks: dict[str, np.ndarray], truth: dict[str, np.ndarray], lockstep: bool,
    relief_open_s: float, scenario: str, controller: str, params: str,
) -> RunResult:
    """:func:`join` of columns in memory (tests, short runs)."""
    return join(_iter_columns(ticks), _iter_columns(truth), lockstep, relief_open_s, scenario,
                controller, params)
