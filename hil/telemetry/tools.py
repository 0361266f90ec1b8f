"""``hil telemetry watch|record|plot|status|router``: the logic behind the subcommands.

- :func:`watch`: a live rich view of the newest record, the record rate, state, the
  publisher's drop count and the gaps this subscriber saw (from ``seq``), plus recent events.
- :func:`record`: writes EVERY received record to a JSON Lines file (one JSON object per line).
  Why JSON Lines: appending one line per record is streaming-safe (a crash or Ctrl-C leaves a
  valid file up to the last complete line, nothing to finalise as with Parquet or a JSON
  array), any language reads it line by line, it needs no extra dependency, and the payload
  is written verbatim as published (lossless, nulls kept). The file is line-buffered, so each
  record is flushed to the OS as it arrives; SIGINT/SIGTERM stop cleanly (undeclare, flush,
  close, exit 0). Gaps in ``seq`` are reported live and in the summary.
- :func:`load_recording` / :func:`plot_recording`: a recording back into columns and the same
  figures as ``hil simulate`` (via :mod:`hil.runs.plots`).
- :func:`query_status`: one query of ``.../controller/status``, with a timeout.
- :func:`run_router`: a Zenoh router (a session in mode ``router``) for many machines.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.zenoh_config import ZenohConfigError, ZenohOptions, open_session

#: how long the live view keeps receive times for the rate [s]
RATE_WINDOW_S = 2.0
#: live view refresh rate [1/s]
WATCH_REFRESH_HZ = 4.0
#: how many events the live view shows
WATCH_EVENTS = 6
#: the live view says "not connected" / "no telemetry" after this long without a record [s]
NOT_CONNECTED_AFTER_S = 2.0


class TelemetryToolError(RuntimeError):
    """A telemetry tool cannot do what was asked (bad file, nobody answering, ...)."""

    user_error = True


# -- sequence tracking ---------------------------------------------------------------------

@dataclass
class SeqTracker:
    """Counts records and finds gaps in ``seq`` (which increases by exactly 1 per tick).

    A ``seq`` lower than or equal to the last one is a restart of the publisher (or a
    duplicate): counted in ``restarts`` and tracking continues from it.
    """

    count: int = 0
    first: int | None = None
    last: int | None = None
    missing: int = 0
    restarts: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  #: (first, last) missing seq

    def update(self, seq: int) -> tuple[int, int] | None:
        """Account one received ``seq``; returns the (first, last) missing seq of a new gap."""
        self.count += 1
        gap = None
        if self.last is None:
            self.first = seq
        elif seq == self.last + 1:
            pass
        elif seq > self.last + 1:
            gap = (self.last + 1, seq - 1)
            self.gaps.append(gap)
            self.missing += seq - 1 - self.last
        else:
            self.restarts += 1
        self.last = seq
        return gap

    def summary(self) -> dict[str, Any]:
        return {"records": self.count, "first_seq": self.first, "last_seq": self.last,
                "gaps": len(self.gaps), "missing": self.missing, "restarts": self.restarts}


def parse_payload(text: str) -> list[dict[str, Any]]:
    """A sample's JSON payload as a list of records (an object, or an array of objects)."""
    data = json.loads(text)
    if isinstance(data, dict):
        return [data]
    if isinstance(data, list) and all(isinstance(x, dict) for x in data):
        return data
    raise ValueError("payload is neither a JSON object nor an array of objects")


def _payload_text(sample: Any) -> str:
    return sample.payload.to_string()


def _open_tool_session(opts: ZenohOptions) -> Any:
    if opts.config_file is None and not opts.connect and not opts.listen:
        raise ZenohConfigError(
            "say where the controller is: --connect tcp/127.0.0.1:PORT (or --listen ENDPOINT "
            "for the controller to connect to, or --zenoh-config FILE); multicast discovery "
            "is off")
    return open_session(opts, default_mode="peer")


# -- record ----------------------------------------------------------------------------------

@dataclass
class RecordSummary:
    """What :func:`record` did."""

    out: Path
    seq: SeqTracker
    invalid: int
    events: int
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), **self.seq.summary(), "invalid_payloads": self.invalid,
                "events": self.events, "wall_s": round(self.wall_s, 3)}


class Recorder:
    """Writes every telemetry record received on a session to a JSON Lines file.

    Use :meth:`start`, then :meth:`stop` (idempotent). ``on_gap`` is called (on a Zenoh
    thread) for each gap; ``on_done`` when ``count`` records have been written.
    """

    def __init__(self, session: Any, machine_id: str, out: Path, *,
                 events_out: Path | None = None, count: int | None = None,
                 on_gap: Callable[[int, int], None] | None = None,
                 on_done: Callable[[], None] | None = None) -> None:
        self.session = session
        self.machine_id = machine_id
        self.out = Path(out)
        self.events_out = Path(events_out) if events_out is not None else None
        self.count = count
        self.on_gap = on_gap
        self.on_done = on_done
        self.seq = SeqTracker()
        self.invalid = 0
        self.events = 0
        self._lock = threading.Lock()
        self._fh: TextIO | None = None
        self._efh: TextIO | None = None
        self._subs: list[Any] = []
        self._t0 = 0.0
        self._t1: float | None = None

    def start(self) -> None:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.out.open("w", buffering=1, encoding="utf-8")  # line-buffered
        if self.events_out is not None:
            self.events_out.parent.mkdir(parents=True, exist_ok=True)
            self._efh = self.events_out.open("w", buffering=1, encoding="utf-8")
        self._t0 = time.monotonic()
        self._subs.append(self.session.declare_subscriber(
            key_for(self.machine_id, TelemetryPublisher.TELEMETRY), self._on_record))
        if self._efh is not None:
            self._subs.append(self.session.declare_subscriber(
                key_for(self.machine_id, TelemetryPublisher.EVENTS), self._on_event))

    def _on_record(self, sample: Any) -> None:
        text = _payload_text(sample)
        try:
            records = parse_payload(text)
        except ValueError:
            with self._lock:
                self.invalid += 1
            return
        done = False
        with self._lock:
            if self._fh is None:
                return  # stopped
            for rec in records:
                if self.count is not None and self.seq.count >= self.count:
                    break
                self._fh.write((text if len(records) == 1 else json.dumps(rec)) + "\n")
                seq = rec.get("seq")
                gap = self.seq.update(int(seq)) if isinstance(seq, int) else None
                if gap is not None and self.on_gap is not None:
                    self.on_gap(*gap)
            done = self.count is not None and self.seq.count >= self.count
        if done and self.on_done is not None:
            self.on_done()

    def _on_event(self, sample: Any) -> None:
        with self._lock:
            if self._efh is None:
                return
            self._efh.write(_payload_text(sample) + "\n")
            self.events += 1

    def stop(self) -> RecordSummary:
        for sub in self._subs:
            with contextlib.suppress(Exception):  # the session may be closing
                sub.undeclare()
        self._subs.clear()
        with self._lock:
            for fh in (self._fh, self._efh):
                if fh is not None:
                    fh.flush()
                    fh.close()
            self._fh = self._efh = None
            if self._t1 is None:
                self._t1 = time.monotonic()
        return RecordSummary(self.out, self.seq, self.invalid, self.events, self._t1 - self._t0)


def record(opts: ZenohOptions, machine_id: str, out: Path, *, duration_s: float | None = None,
           count: int | None = None, events_out: Path | None = None,
           console: Any | None = None, ready: Callable[[], None] | None = None,
           stop: threading.Event | None = None) -> RecordSummary:
    """Record until ``stop`` is set (the command sets it on SIGINT/SIGTERM), ``duration_s``
    or ``count`` records; return the summary."""
    from rich.console import Console

    con = console or Console(stderr=True)
    stop = stop or threading.Event()
    session = _open_tool_session(opts)
    try:
        rec = Recorder(session, machine_id, out, events_out=events_out, count=count,
                       on_gap=lambda a, b: con.print(
                           f"[yellow]gap: seq {a}..{b} missing ({b - a + 1})[/yellow]"),
                       on_done=stop.set)
        rec.start()
        con.print(f"recording {key_for(machine_id, TelemetryPublisher.TELEMETRY)} "
                  f"to {out} (Ctrl-C to stop)")
        if ready is not None:
            ready()
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set():
            wait = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
            if wait <= 0:
                break
            stop.wait(wait)
        summary = rec.stop()
    finally:
        session.close()
    return summary


def print_record_summary(summary: RecordSummary, console: Any) -> None:
    from rich.table import Table

    tab = Table(title="telemetry recording", show_header=False)
    for k, v in summary.as_dict().items():
        tab.add_row(k, str(v))
    console.print(tab)
    if summary.seq.gaps:
        shown = ", ".join(f"{a}..{b}" for a, b in summary.seq.gaps[:10])
        more = f" (+{len(summary.seq.gaps) - 10} more)" if len(summary.seq.gaps) > 10 else ""
        console.print(f"[yellow]gaps (missing seq): {shown}{more}[/yellow]")


# -- load and plot ---------------------------------------------------------------------------

def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every record of a JSON Lines recording (blank lines skipped; errors name file:line)."""
    path = Path(path)
    try:
        fh = path.open(encoding="utf-8")
    except OSError as exc:
        raise TelemetryToolError(f"{path}: cannot read: {exc.strerror or exc}") from None
    records: list[dict[str, Any]] = []
    lineno = 0
    try:
        with fh:
            for lineno, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                try:
                    records.extend(parse_payload(line))
                except ValueError as exc:
                    raise TelemetryToolError(
                        f"{path}:{lineno}: not a JSON telemetry record ({exc}); a recording "
                        "has one JSON object per line") from None
    except UnicodeDecodeError:
        raise TelemetryToolError(
            f"{path}:{lineno + 1}: not a text file (expected JSON Lines written by "
            "hil telemetry record)") from None
    return records


#: the fields that make a JSON object a telemetry record (docs/telemetry.schema.json)
RECORD_KEYS = ("schema", "seq", "t_mono", "state")


def is_record(obj: dict[str, Any]) -> bool:
    """True for a controller telemetry record (not an event, a status or foreign JSON)."""
    return all(k in obj for k in RECORD_KEYS) and "kind" not in obj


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


# -- status ----------------------------------------------------------------------------------

def query_status_on(session: Any, machine_id: str, timeout_s: float) -> dict[str, Any]:
    """Query ``swing-hil/<id>/controller/status`` on an open session (waits for a match)."""
    key = key_for(machine_id, TelemetryPublisher.STATUS)
    deadline = time.monotonic() + timeout_s
    querier = session.declare_querier(key, timeout=timeout_s)
    try:
        while not querier.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        if not querier.matching_status.matching:
            raise TelemetryToolError(
                f"no answer on {key} within {timeout_s:g} s: is the controller running with "
                "telemetry on, reachable through the endpoint given, with this --machine-id?")
        for reply in querier.get():
            if reply.ok is not None:
                try:
                    doc = json.loads(reply.ok.payload.to_string())
                except ValueError as exc:
                    raise TelemetryToolError(f"{key}: the answer is not JSON: {exc}") from None
                if not isinstance(doc, dict):
                    raise TelemetryToolError(f"{key}: the answer is not a JSON object")
                return doc
            if reply.err is not None:
                raise TelemetryToolError(f"{key}: the controller answered with an error: "
                                         f"{reply.err.payload.to_string()}")
    finally:
        querier.undeclare()
    raise TelemetryToolError(f"no answer on {key} within {timeout_s:g} s")


def query_status(opts: ZenohOptions, machine_id: str, timeout_s: float = 3.0) -> dict[str, Any]:
    """Open a session, query the status once, close; raises TelemetryToolError if no answer."""
    session = _open_tool_session(opts)
    try:
        return query_status_on(session, machine_id, timeout_s)
    finally:
        session.close()


def render_status(doc: dict[str, Any]) -> Any:
    """A rich renderable (a tree) of a status document."""
    from rich.tree import Tree

    tree = Tree(f"[bold]swing-hil {doc.get('machine_id', '?')}[/bold]  "
                f"state: [bold]{doc.get('state', '?')}[/bold]")

    def add(node: Any, value: Any) -> None:
        for k, v in value.items():
            if isinstance(v, dict):
                add(node.add(f"[cyan]{k}[/cyan]"), v)
            else:
                node.add(f"[cyan]{k}[/cyan]: {v}")

    add(tree, {k: v for k, v in doc.items() if k not in ("machine_id", "state")})
    return tree


# -- watch -----------------------------------------------------------------------------------

#: (field, label, unit, format) of the live view, in order
WATCH_FIELDS: tuple[tuple[str, str, str, str], ...] = (
    ("omega_input", "ω_input", "rad/s", "{:+.4f}"), ("omega_d", "ω_d", "rad/s", "{:+.4f}"),
    ("omega", "ω", "rad/s", "{:+.4f}"), ("e_w", "e_ω", "rad/s", "{:+.2e}"),
    ("p1", "p1", "bar", "{:.2f}"), ("p2", "p2", "bar", "{:.2f}"),
    ("P_L", "P_L", "bar", "{:+.2f}"), ("P_Ld", "P_Ld", "bar", "{:+.2f}"),
    ("e_p", "e_p", "bar", "{:+.3f}"), ("Q_Ld", "Q_Ld", "L/min", "{:+.2f}"),
    ("i_a_mA", "i_A", "mA", "{:.1f}"), ("i_b_mA", "i_B", "mA", "{:.1f}"),
    ("robust_gain", "robust gain", "(L/min)/bar", "{:.3g}"),
    ("lateness_s", "lateness", "s", "{:.2e}"), ("compute_s", "compute", "s", "{:.2e}"),
)


class WatchState:
    """What the live view shows, updated from Zenoh threads (thread-safe)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self.latest: dict[str, Any] | None = None
        self.truth: dict[str, Any] | None = None
        self.seq = SeqTracker()
        self.invalid = 0
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=WATCH_EVENTS)
        self._times: collections.deque[float] = collections.deque()

    def on_record(self, rec: dict[str, Any]) -> None:
        now = self._clock()
        with self._lock:
            self.latest = rec
            if isinstance(rec.get("seq"), int):
                self.seq.update(rec["seq"])
            self._times.append(now)
            while self._times and self._times[0] < now - RATE_WINDOW_S:
                self._times.popleft()

    def on_event(self, ev: dict[str, Any]) -> None:
        with self._lock:
            self.events.append(ev)

    def on_truth(self, rec: dict[str, Any]) -> None:
        with self._lock:
            self.truth = rec

    def rate_hz(self) -> float:
        """Records per second received over the last :data:`RATE_WINDOW_S`."""
        now = self._clock()
        with self._lock:
            n = sum(1 for t in self._times if t >= now - RATE_WINDOW_S)
        return n / RATE_WINDOW_S

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"latest": dict(self.latest) if self.latest else None,
                    "truth": dict(self.truth) if self.truth else None,
                    "seq": self.seq.summary(), "invalid": self.invalid,
                    "events": list(self.events)}


def _fmt(value: Any, fmt: str) -> str:
    if value is None:
        return "—"
    try:
        return fmt.format(value)
    except (TypeError, ValueError):
        return str(value)


def render_watch(state: WatchState, key: str, peers: int | None = None,
                 waited_s: float = 0.0, where: str = "") -> Any:
    """A rich renderable of the live view; ``peers`` (Zenoh peers and routers connected)
    and ``waited_s`` say plainly when nothing arrives and why that may be."""
    from rich.console import Group
    from rich.table import Table

    snap = state.snapshot()
    rec = snap["latest"] or {}
    seq = snap["seq"]
    notice = None
    if not snap["latest"] and waited_s >= NOT_CONNECTED_AFTER_S:
        if peers == 0:
            notice = (f"[bold red]not connected[/bold red]: no Zenoh peer reachable at {where} "
                      f"after {waited_s:.0f} s; is the controller (or hil demo) running with "
                      "telemetry on, and is the endpoint right?")
        else:
            notice = (f"[yellow]connected ({peers} peer(s)) but no telemetry on {key} for "
                      f"{waited_s:.0f} s[/yellow]; check --machine-id")
    head = Table.grid(padding=(0, 2))
    head.add_row(f"[bold]{key}[/bold]",
                 f"state: [bold]{rec.get('state', '—')}[/bold]",
                 f"rate: {state.rate_hz():.1f} rec/s",
                 f"seq: {rec.get('seq', '—')}")
    head.add_row(f"received: {seq['records']}",
                 f"gaps: {seq['gaps']} (missing {seq['missing']})",
                 f"publisher dropped: {rec.get('dropped', '—')}",
                 f"restarts: {seq['restarts']}")
    vals = Table(show_header=True, header_style="bold", box=None)
    vals.add_column("signal")
    vals.add_column("value", justify="right")
    vals.add_column("unit")
    for name, label, unit, fmt in WATCH_FIELDS:
        vals.add_row(label, _fmt(rec.get(name), fmt), unit)
    bh = rec.get("beta_hat")
    if isinstance(bh, list):
        vals.add_row("β̂", " ".join(_fmt(b, "{:.3g}") for b in bh), "")
    rej = rec.get("rejects")
    if isinstance(rej, dict):
        vals.add_row("rejects", " ".join(f"{k}={v}" for k, v in rej.items() if v) or "none", "")
    parts: list[Any] = [notice, head, vals] if notice else [head, vals]
    truth = snap["truth"]
    if truth:
        tt = Table(title="plant truth", show_header=False, box=None)
        for k, v in truth.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                tt.add_row(k, _fmt(v, "{:.4g}"))
        parts.append(tt)
    if snap["events"]:
        ev = Table(title="events", show_header=False, box=None)
        for e in snap["events"]:
            extra = {k: v for k, v in e.items()
                     if k not in ("schema", "seq", "t_mono", "t_wall", "kind")}
            ev.add_row(time.strftime("%H:%M:%S", time.localtime(e.get("t_wall", 0))),
                       str(e.get("kind")), json.dumps(extra))
        parts.append(ev)
    return Group(*parts)


def watch(opts: ZenohOptions, machine_id: str, *, duration_s: float | None = None,
          console: Any | None = None, stop: threading.Event | None = None) -> WatchState:
    """Show the live view until ``stop`` is set (Ctrl-C/SIGTERM in the command) or
    ``duration_s``; returns the final state."""
    from rich.console import Console
    from rich.live import Live

    con = console or Console()
    state = WatchState()
    stop = stop or threading.Event()
    key = key_for(machine_id, TelemetryPublisher.TELEMETRY)

    def handler(fn: Callable[[dict[str, Any]], None]) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                for rec in parse_payload(_payload_text(sample)):
                    fn(rec)
            except ValueError:
                state.invalid += 1
        return on_sample

    session = _open_tool_session(opts)
    subs = []
    try:
        subs.append(session.declare_subscriber(key, handler(state.on_record)))
        subs.append(session.declare_subscriber(
            key_for(machine_id, TelemetryPublisher.EVENTS), handler(state.on_event)))
        subs.append(session.declare_subscriber(key_for(machine_id, "plant/truth"),
                                               handler(state.on_truth)))
        t0 = time.monotonic()
        deadline = None if duration_s is None else t0 + duration_s
        where = ", ".join([*opts.connect, *opts.listen]) or str(opts.config_file)

        def view() -> Any:
            info = session.info
            peers = len(info.peers_zid()) + len(info.routers_zid())
            return render_watch(state, key, peers, time.monotonic() - t0, where)

        with Live(view(), console=con, refresh_per_second=WATCH_REFRESH_HZ) as live:
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                stop.wait(1.0 / WATCH_REFRESH_HZ)
                live.update(view())
    finally:
        for sub in subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        session.close()
    return state


# -- router ----------------------------------------------------------------------------------

def run_router(opts: ZenohOptions, *, duration_s: float | None = None,
               console: Any | None = None, stop: threading.Event | None = None) -> int:
    """Run a Zenoh router (a session opened in mode ``router``) until ``stop`` is set."""
    from rich.console import Console

    from hil.telemetry.zenoh_config import build_config_dict, describe, iter_endpoints

    con = console or Console(stderr=True)
    cfg = build_config_dict(opts, default_mode="router")
    if not list(iter_endpoints(cfg, "listen")):
        raise ZenohConfigError("a router needs a listen endpoint, e.g. --listen "
                               "tcp/127.0.0.1:7447 or --zenoh-config "
                               "hil/configs/zenoh-router-loopback.json5")
    stop = stop or threading.Event()
    session = open_session(opts, default_mode="router")
    try:
        con.print(f"zenoh router running ({describe(cfg)}); Ctrl-C to stop")
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.2)
    finally:
        session.close()
    return 0
