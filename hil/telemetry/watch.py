"""``hil telemetry watch``: a live rich view of the newest record, the record rate, state,
the publisher's drop count and the gaps this subscriber saw (from ``seq``), the sessions
that publish on the key (only one is the controller), plus recent events and plant truth.
"""

from __future__ import annotations

import collections
import contextlib
import json
import threading
import time
from collections.abc import Callable
from typing import Any

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.tool_session import open_tool_session
from hil.telemetry.wire import SeqTracker, parse_payload, payload_text, sample_source, short_zid
from hil.telemetry.zenoh_config import ZenohOptions

#: how long the live view keeps receive times for the rate [s]
RATE_WINDOW_S = 2.0
#: live view refresh rate [1/s]
WATCH_REFRESH_HZ = 4.0
#: how many events the live view shows
WATCH_EVENTS = 6
#: the live view says "not connected" / "no telemetry" after this long without a record [s]
NOT_CONNECTED_AFTER_S = 2.0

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
        self.sources: collections.Counter[str] = collections.Counter()  #: zid -> records
        self.latest_source: str | None = None

    def on_record(self, rec: dict[str, Any], source: str | None = None) -> None:
        now = self._clock()
        with self._lock:
            self.sources[source or "unknown"] += 1
            self.latest_source = source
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
                    "events": list(self.events), "sources": dict(self.sources),
                    "latest_source": self.latest_source}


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
    sources = snap.get("sources") or {}
    head.add_row(f"source: session {short_zid(snap.get('latest_source'))}", "", "", "")
    if len(sources) > 1:
        who = ", ".join(f"{short_zid(z)} ({n})" for z, n in sources.items())
        head.add_row(f"[bold red]{len(sources)} sessions publish on this key: {who}; only "
                     "one is the controller[/bold red]", "", "", "")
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
                for rec in parse_payload(payload_text(sample)):
                    fn(rec)
            except ValueError:
                state.invalid += 1
        return on_sample

    def on_record_sample(sample: Any) -> None:
        src = sample_source(sample)
        try:
            for rec in parse_payload(payload_text(sample)):
                state.on_record(rec, src)
        except ValueError:
            state.invalid += 1

    session = open_tool_session(opts)
    subs = []
    try:
        subs.append(session.declare_subscriber(key, on_record_sample))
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
