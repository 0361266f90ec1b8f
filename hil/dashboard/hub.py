"""The dashboard's data: per machine, the recent records, the state timeline and the events.

A :class:`Hub` is fed from any thread (Zenoh callbacks, the replay thread) with
:meth:`Hub.add_record` and :meth:`Hub.add_event`, and read by the web server: every browser
connection owns a :class:`Client` (its pixel-column width and, per machine, how far it has
been sent), and :meth:`Hub.poll` returns the JSON-able messages that bring that browser up to
date. Charted data goes out min/max-decimated per pixel column (:mod:`hil.dashboard.decimate`);
the raw 200 Hz rows stay here for ``history_s`` seconds for the CSV export.

Time axis: ``x = t_mono - t_mono of the first record`` of the machine [s]. ``t_mono`` is the
controller's tick clock (the lockstep clock in lockstep runs), so the charts show the loop's
own time whatever the playback or network speed. Events are stamped by the publisher with
another clock, so they are placed by their wall time ``t_wall``: between the two records
whose ``t_wall`` bracket it (interpolated), which is exact in real time and in lockstep alike.

Markers on the timeline: the controller's events and what the records themselves show
(state changes, rejected CAN frames, lost records), derived and merged by
:mod:`hil.dashboard.markers`. A change of ``seq`` or ``t_mono`` backwards is a restart of the
publisher: the machine's buffers start again (a ``restart`` marker says so). The CSV export's
format is :mod:`hil.dashboard.export`'s.
"""

from __future__ import annotations

import bisect
import datetime as dt
import itertools
import math
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.dashboard.decimate import bucket_of, minmax_decimate
from hil.dashboard.export import export_rows, row_range, to_csv
from hil.dashboard.markers import Timeline, place_event, rejects_delta
from hil.telemetry.record import NUMERIC_FIELDS, STARTING_STATE, STATES
from hil.telemetry.wire import SeqTracker

#: default length of the charts' window [s]
DEFAULT_WINDOW_S = 30.0
#: default time the raw rows are kept for the CSV export [s of the records' clock]
DEFAULT_HISTORY_S = 120.0
#: default number of pixel columns until a browser says how wide its charts are
DEFAULT_COLUMNS = 1000
#: the column count a browser may ask for is clamped to this range
COLUMNS_RANGE = (50, 4000)
#: an event with no later record after this long [s of wall time] is placed at the last record
PENDING_EVENT_S = 1.0
#: the record rate is measured over this window [s of wall time]
RATE_WINDOW_S = 2.0

#: state -> small integer stored per row (-1: a state this version does not know)
STATE_CODE: dict[str, int] = {s: i for i, s in enumerate(STATES)}
#: small integer -> state (the CSV export's state column)
STATE_NAME: dict[int, str] = {i: s for s, i in STATE_CODE.items()}


@dataclass(frozen=True)
class Series:
    """One charted signal: its name on the wire, label, unit, record field and scale."""

    name: str  #: key in the data messages and the CSV
    label: str  #: legend text
    unit: str  #: display unit
    source: str  #: stored column it is drawn from
    scale: float = 1.0  #: display value = stored value * scale


def _beta(i: int) -> Series:
    return Series(f"beta_hat_{i}", f"β̂{i}", "", f"beta_hat_{i}")


#: every charted series, in the order of the data messages
SERIES: tuple[Series, ...] = (
    Series("omega", "ω", "rad/s", "omega"),
    Series("omega_d", "ω_d", "rad/s", "omega_d"),
    Series("e_w", "e_ω", "rad/s", "e_w"),
    Series("p1", "p1", "bar", "p1"),
    Series("p2", "p2", "bar", "p2"),
    Series("P_L", "P_L", "bar", "P_L"),
    Series("P_Ld", "P_Ld", "bar", "P_Ld"),
    Series("i_a_mA", "i_a", "mA", "i_a_mA"),
    Series("i_b_mA", "i_b", "mA", "i_b_mA"),
    Series("u", "u", "–", "u"),
    *(_beta(i) for i in range(1, 7)),
    Series("lateness_ms", "lateness", "ms", "lateness_s", 1e3),
    Series("compute_ms", "compute", "ms", "compute_s", 1e3),
)

#: the strip charts: (id, title, y-axis label, series on the left axis, series on the right)
CHARTS: tuple[tuple[str, str, str, tuple[str, ...], tuple[str, ...]], ...] = (
    ("velocity", "swing velocity", "rad/s", ("omega", "omega_d"), ()),
    ("error", "velocity tracking error e_ω", "rad/s", ("e_w",), ()),
    ("pressure", "pressures", "bar", ("p1", "p2", "P_L", "P_Ld"), ()),
    ("valve", "valve currents and spool command", "mA", ("i_a_mA", "i_b_mA"), ("u",)),
    ("beta", "parameter estimates β̂", "", tuple(f"beta_hat_{i}" for i in range(1, 7)), ()),
    ("timing", "tick lateness and compute", "ms", ("lateness_ms", "compute_ms"), ()),
)

#: stored per row besides x: every numeric record field, the six β̂, the cumulative counters
STORED: tuple[str, ...] = (
    *NUMERIC_FIELDS, *(f"beta_hat_{i}" for i in range(1, 7)), "rejects_total", "dropped",
    "clipped",
)


def _num(v: Any) -> float:
    """A JSON value as a float (NaN for null, bool, text or anything non-finite)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        f = float(v)
        return f if math.isfinite(f) else math.nan
    return math.nan


def wall_time_text(t_wall: Any) -> str | None:
    """A Unix time [s] as people read it: ISO 8601 in UTC to the millisecond
    (``1798000000.25`` -> ``"2026-12-23T04:26:40.250Z"``); None for no time or a bad one."""
    if isinstance(t_wall, bool) or not isinstance(t_wall, (int, float)):
        return None
    try:
        when = dt.datetime.fromtimestamp(float(t_wall), tz=dt.timezone.utc)
    except (OverflowError, OSError, ValueError):
        return None
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def with_wall_times_as_text(doc: Any) -> Any:
    """A copy of a JSON-able document where every ``t_wall`` (at any depth) is
    :func:`wall_time_text` of it: the page shows the status document as it comes, and a Unix
    time as ``1.798e+9`` tells nobody anything."""
    if isinstance(doc, Mapping):
        return {k: (wall_time_text(v) if k == "t_wall" and not isinstance(v, (Mapping, list))
                    else with_wall_times_as_text(v)) for k, v in doc.items()}
    if isinstance(doc, list):
        return [with_wall_times_as_text(v) for v in doc]
    return doc


def _rejects(rec: Mapping[str, Any]) -> dict[str, int]:
    rej = rec.get("rejects")
    if not isinstance(rej, Mapping):
        return {}
    return {str(k): int(v) for k, v in rej.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


def ctrl_status_rejects(rejects: Mapping[str, int]) -> dict[str, int]:
    """The CTRL_STATUS reject counters (``rej_crc``, ``rej_counter``, ``rej_range``,
    ``rej_length``) from a record's cumulative ``rejects`` (not saturated at 127)."""
    return {
        "rej_crc": rejects.get("crc", 0),
        "rej_counter": rejects.get("counter_repeat", 0) + rejects.get("counter_jump", 0),
        "rej_range": rejects.get("out_of_range", 0),
        "rej_length": rejects.get("length", 0),
    }


class Machine:
    """Everything the dashboard knows about one ``machine_id`` (guarded by the hub's lock);
    ``next_marker_id`` hands out the ids of its timeline's markers."""

    def __init__(self, machine_id: str, history_s: float,
                 next_marker_id: Callable[[], int]) -> None:
        self.id = machine_id
        self.history_s = history_s
        self.epoch = 0  #: +1 at every restart (clients then start over)
        self.received = 0  #: records received (all epochs)
        self.invalid = 0  #: payloads on the telemetry key that were no record
        self.events_received = 0
        self.status: dict[str, Any] | None = None  #: last answer of the status queryable
        self.status_error: str | None = None
        self.status_t: float | None = None  #: wall time of that answer [s]
        self.status_rev = 0
        self.timeline = Timeline(next_marker_id)
        self.restart_why: str | None = None  #: why the buffers started over (for a marker)
        self._reset_buffers()

    def _reset_buffers(self) -> None:
        self.t0: float | None = None
        self.x = array("d")
        self.t_mono = array("d")
        self.t_wall = array("d")
        self.seq = array("q")
        self.state = array("b")
        self.cols: dict[str, array] = {name: array("d") for name in STORED}
        self.offset = 0  #: rows trimmed from the front since the last reset
        self.states: list[tuple[float, str]] = []  #: (x, state) at every change
        self.states_offset = 0
        self.seq_tracker = SeqTracker()
        self.last_rejects: dict[str, int] | None = None
        self.last: dict[str, Any] | None = None  #: the newest record as received
        self.last_recv: float | None = None  #: receive time of the newest record [wall s]
        self.recv_times: deque[float] = deque()
        self.pending: list[tuple[float, dict[str, Any]]] = []  #: (receive time, event)

    @property
    def total(self) -> int:
        """Rows appended since the last reset (trimmed ones included)."""
        return self.offset + len(self.x)

    @property
    def states_total(self) -> int:
        return self.states_offset + len(self.states)


@dataclass
class Cursor:
    """How far one browser has been sent one machine's data."""

    epoch: int = -1
    bucket_s: float = 0.0
    seen_total: int = 0  #: Machine.total at the last send
    next_k: int | None = None  #: the (still filling) bucket sent last, re-sent next time
    final_k: int | None = None  #: the last bucket sent for good
    tail_points: int = 0  #: points of bucket ``next_k`` the browser must drop first
    states_seen: int = 0
    marker_rev: int = 0
    status_rev: int = 0
    counters_t: float = 0.0


@dataclass
class Client:
    """One browser connection: its chart width and a cursor per machine."""

    id: int
    columns: int = DEFAULT_COLUMNS
    cursors: dict[str, Cursor] = field(default_factory=dict)
    known: set[str] = field(default_factory=set)  #: machines announced to it


class Hub:
    """Thread-safe store of every machine's recent telemetry (see the module doc).

    ``window_s``: length of the charts' window [s]; ``history_s``: how long raw rows are kept
    for the CSV export [s] (>= window_s); ``clock``: wall clock for receive times [s].
    """

    def __init__(self, window_s: float = DEFAULT_WINDOW_S,
                 history_s: float = DEFAULT_HISTORY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not window_s > 0 or not history_s >= window_s:
            raise ValueError("need 0 < window_s <= history_s")
        self.window_s = float(window_s)
        self.history_s = float(history_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._machines: dict[str, Machine] = {}
        self._marker_ids = itertools.count(1)  #: marker ids, unique across machines
        self._next_client = 1
        self.source_info: dict[str, Any] = {}  #: what the source says about itself (live/replay)
        self.source_rev = 0

    # -- feeding (any thread) ---------------------------------------------------------------

    def machine_ids(self) -> list[str]:
        with self._lock:
            return list(self._machines)

    def has_status(self, machine_id: str) -> bool:
        """True once the machine's status queryable has answered with a running service's
        status (an answer of ``{"state": "STARTING"}``, given while the controller waits for
        a subscriber before its service exists, does not count: it has no configuration)."""
        with self._lock:
            m = self._machines.get(machine_id)
            return (m is not None and m.status is not None
                    and m.status.get("state") != STARTING_STATE)

    def _machine(self, machine_id: str) -> Machine:
        m = self._machines.get(machine_id)
        if m is None:
            m = self._machines[machine_id] = Machine(machine_id, self.history_s,
                                                     self._marker_ids.__next__)
        return m

    def add_invalid(self, machine_id: str) -> None:
        """Count a payload on a telemetry key that was not a record."""
        with self._lock:
            self._machine(machine_id).invalid += 1

    def add_record(self, machine_id: str, rec: Mapping[str, Any]) -> bool:
        """Store one telemetry record; False if it was ignored (no usable ``t_mono``/``seq``,
        or a duplicate)."""
        t_mono = _num(rec.get("t_mono"))
        seq = rec.get("seq")
        if not math.isfinite(t_mono) or not isinstance(seq, int) or isinstance(seq, bool):
            with self._lock:
                self._machine(machine_id).invalid += 1
            return False
        now = self._clock()
        with self._lock:
            m = self._machine(machine_id)
            m.received += 1
            if m.t0 is not None and m.last is not None:
                last_seq = int(m.seq[-1]) if len(m.seq) else -1
                if seq == last_seq and t_mono == m.t_mono[-1]:
                    return False  # the same record twice
                if seq <= last_seq or t_mono < m.t_mono[-1]:
                    self._restart(m, f"seq {last_seq} -> {seq}")
            if m.t0 is None:
                m.t0 = t_mono
            x = t_mono - m.t0
            state = str(rec.get("state", "?"))
            m.x.append(x)
            m.t_mono.append(t_mono)
            m.t_wall.append(_num(rec.get("t_wall")))
            m.seq.append(seq)
            m.state.append(STATE_CODE.get(state, -1))
            beta = rec.get("beta_hat")
            rejects = _rejects(rec)
            for name, col in m.cols.items():
                if name.startswith("beta_hat_"):
                    i = int(name[-1]) - 1
                    v = _num(beta[i]) if isinstance(beta, list) and len(beta) > i else math.nan
                elif name == "rejects_total":
                    v = float(sum(rejects.values())) if rejects else math.nan
                else:
                    v = _num(rec.get(name))
                col.append(v)
            self._derive_markers(m, x, seq, state, rejects, rec)
            m.last = dict(rec)
            m.last_recv = now
            m.recv_times.append(now)
            while m.recv_times and m.recv_times[0] < now - RATE_WINDOW_S:
                m.recv_times.popleft()
            self._resolve_pending(m, now)
            self._trim(m)
        return True

    def add_event(self, machine_id: str, ev: Mapping[str, Any]) -> None:
        """Queue one controller event; it is placed on the timeline by its ``t_wall``."""
        now = self._clock()
        with self._lock:
            m = self._machine(machine_id)
            m.events_received += 1
            m.pending.append((now, dict(ev)))
            self._resolve_pending(m, now)

    def set_status(self, machine_id: str, doc: dict[str, Any] | None,
                   error: str | None = None) -> None:
        """The newest answer of the machine's status queryable (or why there is none)."""
        with self._lock:
            m = self._machine(machine_id)
            if doc is not None:
                m.status = doc
                m.status_t = time.time()
            m.status_error = error
            m.status_rev += 1

    def set_source_info(self, info: Mapping[str, Any]) -> None:
        """What the source (live Zenoh or replay) reports: shown in the page's header."""
        with self._lock:
            self.source_info = dict(info)
            self.source_rev += 1

    def reset_machine(self, machine_id: str) -> None:
        """Forget a machine's rows and markers (a replay starting again)."""
        with self._lock:
            m = self._machine(machine_id)
            m.epoch += 1
            m._reset_buffers()
            m.timeline.clear()

    def flush_pending(self) -> None:
        """Place events that waited more than :data:`PENDING_EVENT_S` for a later record."""
        now = self._clock()
        with self._lock:
            for m in self._machines.values():
                if m.pending:
                    self._resolve_pending(m, now)

    # -- markers (lock held) -----------------------------------------------------------------

    def _restart(self, m: Machine, why: str) -> None:
        pending = m.pending  # events of the new run may have come before its first record
        m.epoch += 1
        m._reset_buffers()
        m.pending = pending
        m.timeline.clear()
        m.restart_why = why

    def _derive_markers(self, m: Machine, x: float, seq: int, state: str,
                        rejects: dict[str, int], rec: Mapping[str, Any]) -> None:
        restart_why = None
        if m.restart_why is not None and len(m.x) == 1:
            restart_why, m.restart_why = m.restart_why, None
        gap = m.seq_tracker.update(seq)
        prev = m.states[-1][1] if m.states else None
        if state != prev:
            m.states.append((x, state))
        rejected = rejects_delta(m.last_rejects, rejects)
        if rejects:
            m.last_rejects = rejects
        m.timeline.from_record(x, restart_why=restart_why, gap=gap, old_state=prev,
                               state=state, rejected=rejected)

    def _resolve_pending(self, m: Machine, now: float) -> None:
        keep: list[tuple[float, dict[str, Any]]] = []
        for recv, ev in m.pending:
            x = place_event(m.x, m.t_wall, _num(ev.get("t_wall")),
                            force=now - recv >= PENDING_EVENT_S)
            if x is None:
                keep.append((recv, ev))
            else:
                m.timeline.from_event(x, ev)
        m.pending = keep

    # -- trimming (lock held) ----------------------------------------------------------------

    def _trim(self, m: Machine) -> None:
        if not m.x or m.x[-1] - m.x[0] <= m.history_s * 1.25:
            return
        cut = bisect.bisect_left(m.x, m.x[-1] - m.history_s)
        for a in (m.x, m.t_mono, m.t_wall, m.seq, m.state, *m.cols.values()):
            del a[:cut]
        m.offset += cut
        first = m.x[0]
        keep_from = 0
        while keep_from + 1 < len(m.states) and m.states[keep_from + 1][0] <= first:
            keep_from += 1
        if keep_from:
            del m.states[:keep_from]
            m.states_offset += keep_from
        m.timeline.forget_before(first - 1.0)

    # -- reading (the web server) ------------------------------------------------------------

    def new_client(self) -> Client:
        with self._lock:
            c = Client(self._next_client)
            self._next_client += 1
            return c

    def set_columns(self, client: Client, columns: int) -> None:
        """The browser's charts are ``columns`` pixels wide: start its data over at that
        resolution."""
        lo, hi = COLUMNS_RANGE
        client.columns = int(min(max(columns, lo), hi))
        client.cursors.clear()

    def bucket_s(self, client: Client) -> float:
        """Width of one pixel column of that client's charts [s]."""
        return self.window_s / client.columns

    def poll(self, client: Client, counters_every_s: float = 0.5) -> list[dict[str, Any]]:
        """The messages that bring ``client`` up to date (possibly none)."""
        out: list[dict[str, Any]] = []
        now = self._clock()
        bucket_s = self.bucket_s(client)
        with self._lock:
            machines = list(self._machines.values())
        for m in machines:
            if m.id not in client.known:
                client.known.add(m.id)
                out.append({"type": "machine", "machine": m.id})
            cur = client.cursors.setdefault(m.id, Cursor())
            data = self._data_message(m, cur, bucket_s)
            if data is not None:
                out.append(data)
            with self._lock:
                states = self._states_since(m, cur)
                markers = m.timeline.changed_since(cur.marker_rev)
                cur.marker_rev = m.timeline.rev
                status = None
                if m.status_rev != cur.status_rev:
                    cur.status_rev = m.status_rev
                    status = {"type": "status", "machine": m.id,
                              "status": with_wall_times_as_text(m.status),
                              "error": m.status_error, "t_wall": m.status_t}
                counters = None
                if now - cur.counters_t >= counters_every_s:
                    cur.counters_t = now
                    # a fresh reading under the lock: ``now`` was read before records that
                    # other threads added since (their receive time is later)
                    counters = {"type": "counters", "machine": m.id,
                                "counters": self._counters(m, self._clock())}
            if states is not None:
                out.append(states)
            if markers:
                out.append({"type": "markers", "machine": m.id, "markers": markers})
            if status is not None:
                out.append(status)
            if counters is not None:
                out.append(counters)
        return out

    def _states_since(self, m: Machine, cur: Cursor) -> dict[str, Any] | None:
        total = m.states_total
        if cur.states_seen == total:
            return None
        start = max(cur.states_seen - m.states_offset, 0)
        cur.states_seen = total
        return {"type": "states", "machine": m.id,
                "states": [[x, s] for x, s in m.states[start:]]}

    def _data_message(self, m: Machine, cur: Cursor, bucket_s: float) -> dict[str, Any] | None:
        with self._lock:
            reset = cur.epoch != m.epoch or cur.bucket_s != bucket_s
            if reset:
                cur.epoch, cur.bucket_s = m.epoch, bucket_s
                cur.next_k = cur.final_k = None
                cur.tail_points = 0
                cur.states_seen = 0
                cur.marker_rev = 0
            if not reset and m.total == cur.seen_total:
                return None
            n = len(m.x)
            if n == 0:
                cur.seen_total = m.total
                return {"type": "data", "machine": m.id, "reset": True, "drop": 0,
                        "x": [], "y": {s.name: [] for s in SERIES}} if reset else None
            if cur.next_k is None:
                k_start = bucket_of(max(m.x[0], m.x[-1] - self.window_s), bucket_s)
            else:
                k_start = cur.next_k
            i = bisect.bisect_left(m.x, k_start * bucket_s)
            while i > 0 and bucket_of(m.x[i - 1], bucket_s) >= k_start:
                i -= 1
            while i < n and bucket_of(m.x[i], bucket_s) < k_start:
                i += 1
            # slices of array('d') are copies: no buffer of the growing arrays stays exported
            x = np.frombuffer(m.x[i:], dtype=float)
            cols = {s.name: np.frombuffer(m.cols[s.source][i:], dtype=float) * s.scale
                    for s in SERIES}
            cur.seen_total = m.total
        dec = minmax_decimate(x, cols, bucket_s, prev_k=cur.final_k)
        msg = {"type": "data", "machine": m.id, "reset": reset,
               "drop": 0 if reset else cur.tail_points, "x": dec.x, "y": dec.y}
        if dec.last_k is not None:
            cur.next_k = dec.last_k
            cur.final_k = dec.final_k
            cur.tail_points = dec.tail_points
        return msg

    def _counters(self, m: Machine, now: float) -> dict[str, Any]:
        """The panel's counters, from the records (the status document comes separately)."""
        rec = m.last or {}
        rejects = _rejects(rec)
        seq = m.seq_tracker.summary()
        return {
            "state": rec.get("state"),
            "seq": rec.get("seq"),
            "records": m.received,
            "rate_hz": sum(1 for t in m.recv_times if t >= now - RATE_WINDOW_S) / RATE_WINDOW_S,
            # >= 0: a clock read before the record's arrival must not make it look early
            "last_record_age_s": None if m.last_recv is None else max(0.0, now - m.last_recv),
            "t_wall": wall_time_text(rec.get("t_wall")),
            "gaps": seq["gaps"],
            "missing": seq["missing"],
            "restarts": m.epoch,
            "invalid": m.invalid,
            "events": m.events_received,
            "dropped": rec.get("dropped"),
            "clipped": rec.get("clipped"),
            **ctrl_status_rejects(rejects),
            "rejects": rejects,
            "lateness_ms": None if rec.get("lateness_s") is None
            else _num(rec.get("lateness_s")) * 1e3,
            "compute_ms": None if rec.get("compute_s") is None
            else _num(rec.get("compute_s")) * 1e3,
        }

    def source_message(self) -> dict[str, Any]:
        with self._lock:
            return {"type": "source", "source": dict(self.source_info), "rev": self.source_rev}

    def health(self) -> dict[str, Any]:
        """A summary for ``/api/health`` (tests, benchmarks, scripts)."""
        with self._lock:
            return {"source": dict(self.source_info), "machines": {
                m.id: {"records": m.received, "rows": len(m.x), "epoch": m.epoch,
                       "markers": len(m.timeline.markers), "state": (m.last or {}).get("state"),
                       "invalid": m.invalid, "events": m.events_received}
                for m in self._machines.values()}}

    # -- export ------------------------------------------------------------------------------

    def export_csv(self, machine_id: str, x0: float | None = None,
                   x1: float | None = None) -> str:
        """The raw rows of ``x0 <= x <= x1`` [s] (all kept rows by default) as CSV text
        (:mod:`hil.dashboard.export`)."""
        with self._lock:
            m = self._machines.get(machine_id)
            if m is None:
                raise KeyError(machine_id)
            i0, i1 = row_range(m.x, x0, x1)
            rows = export_rows(m.x, m.seq, m.t_mono, m.t_wall, m.state, STATE_NAME,
                               [m.cols[name] for name in STORED], i0, i1)
        return to_csv(STORED, rows)
