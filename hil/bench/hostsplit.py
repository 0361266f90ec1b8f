"""Split a real-time run's ticks by whether the host was taking CPU time from this machine.

On a virtual machine the hypervisor runs other guests on this guest's CPUs in bursts
("steal", the 8th field of each ``cpuN`` line of ``/proc/stat``; docs/realtime.md, the host's
CPU steal).
A tick that is late while its CPU was stolen was held back by the host, not by this process.
``hil bench`` samples the steal of every CPU while a demo runs (a few times a second) and
then, with the demo's tick log (``ticks.csv``: ``t_mono``, ``lateness_s``),
asks of each tick whether it ran in a *quiet* interval: less than :data:`STOLEN_MS` of steal
on every CPU in its sampling interval and in the ``guard`` intervals either side (a stall's
after-effects, e.g. a late sensor set, reach into the next interval, and the kernel accounts
steal at its own timer tick). The figures of the quiet ticks are the loop's own; the rest are
the host's.

Pure functions over numbers (no clock, no file): :func:`quiet_mask`, :func:`split_ticks`,
:func:`spearman`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: an interval in which the busiest CPU lost at least this much to the host is *stolen* [ms]
#: (the kernel counts steal in timer ticks: 10 ms at the usual USER_HZ of 100)
STOLEN_MS = 10.0

#: intervals either side of a stolen one that count as stolen too
GUARD_INTERVALS = 1

#: CTRL_STATUS state codes in the tick log (hil.service.state.State; not imported: pure numbers)
STATE_ACTIVE, STATE_SAFE = 1, 2

#: one steal reading: (time.monotonic() [s], steal per CPU since boot [ms])
Sample = tuple[float, Sequence[float]]


def quiet_mask(t_mono: np.ndarray, samples: Sequence[Sample], stolen_ms: float = STOLEN_MS,
               guard: int = GUARD_INTERVALS) -> np.ndarray:
    """True for each tick (start times ``t_mono`` [s], ``time.monotonic()``) that ran in a
    quiet interval of ``samples`` (see the module docstring). Ticks before the first or
    after the last reading, or with readings that name no CPU, are not quiet (not known)."""
    t_mono = np.asarray(t_mono, dtype=float)
    usable = [(t, list(s)) for t, s in samples if s]
    if len(usable) < 2 or len({len(s) for _, s in usable}) != 1:
        return np.zeros(t_mono.shape, dtype=bool)
    t = np.array([u[0] for u in usable])
    steal = np.array([u[1] for u in usable])  # (readings, cpus), cumulative
    stolen = np.diff(steal, axis=0).max(axis=1) >= stolen_ms  # per interval, busiest CPU
    wide = stolen.copy()
    for g in range(1, guard + 1):
        wide[g:] |= stolen[:-g]
        wide[:-g] |= stolen[g:]
    idx = np.searchsorted(t, t_mono, side="right") - 1  # the interval each tick started in
    inside = (idx >= 0) & (idx < len(stolen)) & np.isfinite(t_mono)
    quiet = np.zeros(t_mono.shape, dtype=bool)
    quiet[inside] = ~wide[idx[inside]]
    return quiet


def split_ticks(ticks: dict[str, np.ndarray], samples: Sequence[Sample], dt_s: float,
                stolen_ms: float = STOLEN_MS, guard: int = GUARD_INTERVALS,
                t_end: float | None = None) -> dict[str, float]:
    """The tick figures of a run split into quiet and stolen intervals.

    ``ticks``: the tick log's columns ``t_mono`` [s] and ``lateness_s``. A tick is *late*
    when it woke more than a period after its deadline (most of the service's overruns; the
    service also counts a tick that ended after two deadlines, which the log does not show).
    With a ``state`` column (CTRL_STATUS codes) it also counts the ticks that went from
    ACTIVE to SAFE (a SAFE episode begins) on each side: ``quiet_safe_entries``,
    ``stolen_safe_entries``. ``t_end`` [s]: only the ticks up to then (the plant's last
    frame: after it the inputs go stale by design, and the run's own metrics stop there).
    Returns ``quiet_fraction`` (of the ticks), ``quiet_late_ticks``, ``stolen_late_ticks``,
    ``quiet_lateness_p99_ms`` and ``quiet_lateness_max_ms`` (NaN when no tick was quiet)."""
    t = np.asarray(ticks["t_mono"], dtype=float)
    lateness = np.asarray(ticks["lateness_s"], dtype=float)
    timed = np.isfinite(lateness) & np.isfinite(t)
    if t_end is not None:
        timed &= t <= t_end
    quiet = quiet_mask(t, samples, stolen_ms, guard) & timed
    late = timed & (lateness > dt_s)
    n = int(timed.sum())
    q_late = lateness[quiet]
    out: dict[str, float] = {}
    if "state" in ticks:
        state = np.asarray(ticks["state"], dtype=float)
        entry = np.zeros(state.shape, dtype=bool)
        entry[1:] = (state[1:] == STATE_SAFE) & (state[:-1] == STATE_ACTIVE)
        entry &= timed
        out["quiet_safe_entries"] = int((entry & quiet).sum())
        out["stolen_safe_entries"] = int((entry & ~quiet).sum())
    return out | {
        "quiet_fraction": float(quiet.sum() / n) if n else math.nan,
        "quiet_late_ticks": int((late & quiet).sum()),
        "stolen_late_ticks": int((late & ~quiet).sum()),
        "quiet_lateness_p99_ms": float(np.percentile(q_late, 99) * 1e3) if q_late.size
        else math.nan,
        "quiet_lateness_max_ms": float(q_late.max() * 1e3) if q_late.size else math.nan,
    }


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their mean rank."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=float)
    sx = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sx[j + 1] == sx[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation of the finite pairs (NaN with fewer than 3, or when
    either side is constant)."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 3:
        return math.nan
    ra, rb = _ranks(a), _ranks(b)
    if ra.std() == 0.0 or rb.std() == 0.0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])
