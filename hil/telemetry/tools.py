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
- :func:`query_status`: one query of ``.../controller/status``, with a timeout; every answer
  is reported with the session that sent it, and two answers for one machine are an error.

Who published what: each sample's Zenoh source info names the publishing session (its zid);
the controller's session is the one that answers its status queryable. :class:`Recorder`
writes only the controller's records and refuses (counts, reports, optionally keeps apart)
everybody else's; :func:`watch` shows the sources it sees. In the ``open`` profile this is
detection, not protection (a session that can publish can also claim a source); the
``secure`` profile keeps other sessions from publishing at all (docs/telemetry.md).
- :func:`run_router`: a Zenoh router (a session in mode ``router``) for many machines.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import stat
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.record import check_machine_id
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
    """A sample's JSON payload as a list of records (an object, or an array of objects); a
    ValueError for anything else, also for one nested too deeply to parse (a payload comes
    from any session on the network, a line from any file)."""
    try:
        data = json.loads(text)
    except RecursionError:
        raise ValueError("arrays or objects nested too deeply") from None
    if isinstance(data, dict):
        return [data]
    if isinstance(data, list) and all(isinstance(x, dict) for x in data):
        return data
    raise ValueError("payload is neither a JSON object nor an array of objects")


def _payload_text(sample: Any) -> str:
    return sample.payload.to_string()


def sample_source(sample: Any) -> str | None:
    """The zid (hex) of the session that published ``sample``, from its source info (None
    when the publisher sent none: not a swing-hil publisher)."""
    info = getattr(sample, "source_info", None)
    if info is None:
        return None
    try:
        return str(info.source_id.zid)
    except Exception:  # noqa: BLE001 - unstable API
        return None


def short_zid(zid: str | None) -> str:
    """A zid for people (the first 8 hex digits), or ``unknown``."""
    return zid[:8] if zid else "unknown"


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
    controller: str | None = None  #: the controller's session (zid) the records came from
    sources: dict[str, int] = field(default_factory=dict)  #: zid -> records received
    refused: dict[str, int] = field(default_factory=dict)  #: zid -> records not written
    ambiguous: list[str] = field(default_factory=list)  #: sessions that all answered status
    pinned_without_status: bool = False  #: nobody answered: the first publisher was taken
    held_dropped: int = 0  #: records dropped while held (a held queue was full)

    def as_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), **self.seq.summary(), "invalid_payloads": self.invalid,
                "events": self.events, "wall_s": round(self.wall_s, 3),
                "controller_session": self.controller, "sources": dict(self.sources),
                "refused_foreign": sum(self.refused.values()),
                "refused_by_source": dict(self.refused),
                "status_ambiguous": list(self.ambiguous),
                "pinned_without_status": self.pinned_without_status,
                "held_dropped": self.held_dropped}


#: records held per unknown source until the controller's session is known (30 s at 200 Hz;
#: a full-speed burst of a few thousand while a busy machine answers the status late); only
#: the text and ``seq`` are kept, ~1 kB a record
PENDING_RECORDS = 6000
#: how long one "who is the controller" status query waits [s]
IDENTIFY_TIMEOUT_S = 1.0


class RecordOutput:
    """One output file of a recording, written line by line as records arrive.

    A new file is written under its own name (it can be followed while it grows, and a
    recorder that is killed leaves everything it wrote). An existing regular file is never
    touched before the new recording is complete: the lines go into ``partial``
    (``FILE.<random>.part`` beside it), which replaces the file when the recorder stops, and
    only if something was recorded (else the old file stays and ``kept_old`` says so). A
    recorder killed meanwhile leaves the old file and its data in ``partial``. Anything that
    is not a regular file (a FIFO, ``/dev/stdout``) is opened and written directly.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.partial: Path | None = None
        self.created = False  #: this recorder made ``path`` (removed again on a failed start)
        self.kept_old = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            self.created = True
        except FileExistsError:
            st = os.stat(self.path)
            if stat.S_ISREG(st.st_mode):
                fd, name = tempfile.mkstemp(prefix=f"{self.path.name}.", suffix=".part",
                                            dir=self.path.parent)
                self.partial = Path(name)
                with contextlib.suppress(OSError):  # the replacement keeps the old mode
                    os.chmod(fd, stat.S_IMODE(st.st_mode))
            else:
                fd = os.open(self.path, os.O_WRONLY)
        self.fh: TextIO = os.fdopen(fd, "w", buffering=1, encoding="utf-8")  # line-buffered

    def finish(self) -> None:
        """Close; a partial file replaces the old one if it holds at least one line."""
        if self.fh.closed:
            return
        self.fh.flush()
        with contextlib.suppress(OSError):
            os.fsync(self.fh.fileno())
        self.fh.close()
        if self.partial is not None:
            if self.partial.stat().st_size > 0:
                os.replace(self.partial, self.path)
            else:
                self.partial.unlink()
                self.kept_old = True

    def discard(self) -> None:
        """Close after a failed start: remove what this recorder created (nothing was
        recorded), leave an existing file as it was."""
        with contextlib.suppress(OSError):
            self.fh.close()
        with contextlib.suppress(OSError):
            if self.partial is not None:
                self.partial.unlink()
            elif self.created:
                self.path.unlink()


class Recorder:
    """Writes every telemetry record of the controller's session to a JSON Lines file.

    The controller's session is ``source`` (a zid) if given, else the one session that
    answers the machine's status queryable (asked on a thread of its own when records from an
    unknown session arrive; until then up to :data:`PENDING_RECORDS` records per session are
    held and written once it is known, in order; the status is asked as soon as the recorder
    starts, so a controller already running is usually known before its first record; a held
    record that does not fit is counted in ``held_dropped`` and reported). Records from any
    other session are refused:
    counted per source, reported through ``on_foreign`` (once per source) and, with
    ``foreign_out``, kept in a file of their own; ``any_source`` writes everything (the old
    behaviour; sources are still counted). A controller that restarts comes back with a new
    session: its records are held, the status is asked again and the recording follows it.
    When nobody answers the status and a held queue fills up, its session is taken (flagged
    ``pinned_without_status``); when two sessions answer, the status is ambiguous (flagged,
    reported through ``on_warning``) and the same rule applies.

    Use :meth:`start`, then :meth:`stop` (idempotent). ``on_gap`` is called (on a Zenoh
    thread) for each gap; ``on_done`` when ``count`` records have been written. The files are
    written as :class:`RecordOutput` says: an existing file is replaced only when the
    recorder stops, by a recording that holds something.
    """

    def __init__(self, session: Any, machine_id: str, out: Path, *,
                 events_out: Path | None = None, count: int | None = None,
                 on_gap: Callable[[int, int], None] | None = None,
                 on_done: Callable[[], None] | None = None,
                 source: str | None = None, any_source: bool = False,
                 foreign_out: Path | None = None,
                 on_foreign: Callable[[str, int], None] | None = None,
                 on_warning: Callable[[str], None] | None = None,
                 identify: Callable[[], list[StatusReply]] | None = None) -> None:
        self.session = session
        self.machine_id = machine_id
        self.out = Path(out)
        self.events_out = Path(events_out) if events_out is not None else None
        self.foreign_out = Path(foreign_out) if foreign_out is not None else None
        self.count = count
        self.on_gap = on_gap
        self.on_done = on_done
        self.on_foreign = on_foreign
        self.on_warning = on_warning
        self.any_source = any_source
        self.controller: str | None = source
        self._fixed = source is not None
        self._identify = identify or (lambda: query_status_replies(
            self.session, self.machine_id, IDENTIFY_TIMEOUT_S, wait_for_match=False))
        self.seq = SeqTracker()
        self.invalid = 0
        self.events = 0
        self.sources: collections.Counter[str] = collections.Counter()
        self.refused: collections.Counter[str] = collections.Counter()
        self.ambiguous: list[str] = []
        self.pinned_without_status = False
        self._pending: dict[str, collections.deque[tuple[str, dict[str, Any]]]] = {}
        self._first_source: str | None = None
        self._asked = 0  #: status questions asked by the identifier thread
        self._unanswered = 0  #: ... that nobody answered
        self.overflow = 0  #: held records dropped (a held queue was full): held_dropped
        self._lock = threading.Lock()
        self._fh: TextIO | None = None
        self._efh: TextIO | None = None
        self._ffh: TextIO | None = None
        self.outputs: list[RecordOutput] = []  #: out, then events and foreign if given
        self._subs: list[Any] = []
        self._t0 = 0.0
        self._t1: float | None = None
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        check_machine_id(self.machine_id, "--machine-id")  # before any file is opened
        try:
            self._start()
        except BaseException:
            for sub in self._subs:
                with contextlib.suppress(Exception):
                    sub.undeclare()
            self._subs.clear()
            self._stopping.set()
            self._wake.set()
            with self._lock:
                for o in self.outputs:
                    o.discard()
                self._fh = self._efh = self._ffh = None
            raise

    def _start(self) -> None:
        self.outputs.append(RecordOutput(self.out))
        self._fh = self.outputs[-1].fh
        if self.events_out is not None:
            self.outputs.append(RecordOutput(self.events_out))
            self._efh = self.outputs[-1].fh
        if self.foreign_out is not None:
            self.outputs.append(RecordOutput(self.foreign_out))
            self._ffh = self.outputs[-1].fh
        self._t0 = time.monotonic()
        if not self.any_source and not self._fixed:
            self._thread = threading.Thread(target=self._identifier, name="record-identify",
                                            daemon=True)
            self._thread.start()
            self._wake.set()  # ask at once: no record need wait for the answer
        self._subs.append(self.session.declare_subscriber(
            key_for(self.machine_id, TelemetryPublisher.TELEMETRY), self._on_record))
        if self._efh is not None:
            self._subs.append(self.session.declare_subscriber(
                key_for(self.machine_id, TelemetryPublisher.EVENTS), self._on_event))

    # -- who is the controller -------------------------------------------------------------

    def _identifier(self) -> None:
        """Ask the status who the controller's session is, whenever a record from a session
        that is not (yet) the controller's arrives (at most once a second)."""
        while not self._stopping.is_set():
            if not self._wake.wait(0.5):
                continue
            self._wake.clear()
            try:
                replies = [r for r in self._identify() if r.doc is not None]
            except Exception:  # noqa: BLE001 - the session may be closing
                replies = []
            zids = sorted({r.source or "unknown" for r in replies})
            with self._lock:
                self._asked += 1
                if not zids and self._pending:  # a record waited and nobody answered
                    self._unanswered += 1
                if len(zids) == 1:
                    self._adopt(zids[0])
                elif len(zids) > 1 and zids != self.ambiguous:
                    self.ambiguous = zids
                    if self.on_warning is not None:
                        self.on_warning(
                            f"{len(zids)} sessions answer the status of {self.machine_id}: "
                            + ", ".join(short_zid(z) for z in zids)
                            + "; someone else claims to be this controller")
            self._stopping.wait(1.0)

    def _adopt(self, zid: str) -> None:
        """(lock held) ``zid`` is the controller's session: write what it had pending,
        refuse what the others had."""
        self.controller = zid
        for src, queue in list(self._pending.items()):
            for text, rec in queue:
                if src == zid:
                    self._write(text, rec)
                else:
                    self._refuse(src, text)
        self._pending.clear()

    # -- writing ---------------------------------------------------------------------------

    def _write(self, text: str, rec: dict[str, Any]) -> None:
        """(lock held) one record into the file."""
        if self._fh is None or (self.count is not None and self.seq.count >= self.count):
            return
        self._fh.write(text + "\n")
        seq = rec.get("seq")
        gap = self.seq.update(int(seq)) if isinstance(seq, int) else None
        if gap is not None and self.on_gap is not None:
            self.on_gap(*gap)

    def _refuse(self, src: str, text: str) -> None:
        """(lock held) a record of another session: counted, reported, kept apart."""
        self.refused[src] += 1
        if self.refused[src] == 1 and self.on_foreign is not None:
            self.on_foreign(src, 1)
        if self._ffh is not None:
            self._ffh.write(text + "\n")

    def _on_record(self, sample: Any) -> None:
        text = _payload_text(sample)
        src = sample_source(sample) or "unknown"
        try:
            records = parse_payload(text)
        except ValueError:
            with self._lock:
                self.invalid += 1
            return
        done = False
        wake = False
        with self._lock:
            if self._fh is None:
                return  # stopped
            self.sources[src] += len(records)
            if self._first_source is None:
                self._first_source = src
            for rec in records:
                line = text if len(records) == 1 else json.dumps(rec)
                if self.any_source or src == self.controller:
                    self._write(line, rec)
                elif self.controller is not None and (self._fixed or src in self.refused):
                    self._refuse(src, line)
                else:  # not known yet (or a restarted controller?): hold it, ask the status
                    queue = self._pending.setdefault(src, collections.deque())
                    queue.append((line, {"seq": rec.get("seq")}))  # all _write needs later
                    wake = True
                    if len(queue) > PENDING_RECORDS:
                        if self.controller is None and self._unanswered:
                            # nobody answers the status: take the publisher (flagged)
                            self.pinned_without_status = True
                            self._adopt(src)
                        elif self.controller is not None:
                            self._refuse(src, queue.popleft()[0])
                        else:
                            queue.popleft()
                            self.overflow += 1
            done = self.count is not None and self.seq.count >= self.count
        if wake:
            self._wake.set()
        if done and self.on_done is not None:
            self.on_done()

    def _on_event(self, sample: Any) -> None:
        src = sample_source(sample)
        with self._lock:
            if self._efh is None:
                return
            if (not self.any_source and self.controller is not None
                    and src != self.controller):
                self.refused[src or "unknown"] += 1
                return
            self._efh.write(_payload_text(sample) + "\n")
            self.events += 1

    def stop(self) -> RecordSummary:
        self._stopping.set()
        self._wake.set()
        for sub in self._subs:
            with contextlib.suppress(Exception):  # the session may be closing
                sub.undeclare()
        self._subs.clear()
        if self._thread is not None:
            self._thread.join(timeout=IDENTIFY_TIMEOUT_S + 2.0)
        with self._lock:
            if self._pending and self.controller is None and self._first_source is not None:
                # nobody ever answered the status: keep what the first publisher sent
                self.pinned_without_status = True
                self._adopt(self._first_source)
            for src, queue in self._pending.items():  # sessions that never became the one
                for text, _ in queue:
                    self._refuse(src, text)
            self._pending.clear()
            for o in self.outputs:
                o.finish()
            self._fh = self._efh = self._ffh = None
            if self._t1 is None:
                self._t1 = time.monotonic()
        return RecordSummary(self.out, self.seq, self.invalid, self.events, self._t1 - self._t0,
                             self.controller, dict(self.sources), dict(self.refused),
                             list(self.ambiguous), self.pinned_without_status, self.overflow)


def record(opts: ZenohOptions, machine_id: str, out: Path, *, duration_s: float | None = None,
           count: int | None = None, events_out: Path | None = None,
           console: Any | None = None, ready: Callable[[], None] | None = None,
           stop: threading.Event | None = None, source: str | None = None,
           any_source: bool = False, foreign_out: Path | None = None) -> RecordSummary:
    """Record until ``stop`` is set (the command sets it on SIGINT/SIGTERM), ``duration_s``
    or ``count`` records; return the summary (see :class:`Recorder` for ``source``,
    ``any_source`` and ``foreign_out``)."""
    from rich.console import Console

    con = console or Console(stderr=True)
    stop = stop or threading.Event()
    check_machine_id(machine_id, "--machine-id")  # before the session and any file
    session = _open_tool_session(opts)
    try:
        rec = Recorder(session, machine_id, out, events_out=events_out, count=count,
                       on_gap=lambda a, b: con.print(
                           f"[yellow]gap: seq {a}..{b} missing ({b - a + 1})[/yellow]"),
                       on_done=stop.set, source=source, any_source=any_source,
                       foreign_out=foreign_out,
                       on_foreign=lambda z, _n: con.print(
                           f"[bold red]refused: records from session {short_zid(z)}, not the "
                           f"controller's[/bold red] (counted; see the summary)"),
                       on_warning=lambda text: con.print(f"[bold red]{text}[/bold red]"))
        rec.start()
        con.print(f"recording {key_for(machine_id, TelemetryPublisher.TELEMETRY)} "
                  f"to {out} (Ctrl-C to stop)")
        for o in rec.outputs:
            if o.partial is not None:
                con.print(f"{o.path} exists: it stays until the recording stops; until then "
                          f"the new one is {o.partial}")
        if ready is not None:
            ready()
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set():
            wait = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
            if wait <= 0:
                break
            stop.wait(wait)
        summary = rec.stop()
        for o in rec.outputs:
            if o.kept_old:
                con.print(f"[yellow]nothing recorded for {o.path}: the file there was left "
                          "as it was[/yellow]")
    finally:
        session.close()
    return summary


def print_record_summary(summary: RecordSummary, console: Any) -> None:
    from rich.table import Table

    tab = Table(title="telemetry recording", show_header=False)
    for k, v in summary.as_dict().items():
        if isinstance(v, dict):
            v = ", ".join(f"{short_zid(z)}: {n}" for z, n in v.items()) or "none"
        tab.add_row(k, str(v))
    console.print(tab)
    if summary.refused:
        console.print(f"[bold red]refused {sum(summary.refused.values())} record(s) from "
                      f"{len(summary.refused)} session(s) other than the controller's "
                      f"({short_zid(summary.controller)})[/bold red]")
    if summary.ambiguous:
        console.print("[bold red]the status was answered by "
                      f"{len(summary.ambiguous)} sessions: someone else claims to be this "
                      "controller (run it with the secure profile)[/bold red]")
    if summary.held_dropped:
        console.print(f"[bold red]{summary.held_dropped} record(s) dropped by the recorder "
                      "while it waited to learn the controller's session (its status answer "
                      "came late); the file starts after them[/bold red]")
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

@dataclass
class StatusReply:
    """One answer to a status query and the session that sent it."""

    source: str | None  #: the replying session's zid (Zenoh's replier id), None if unknown
    doc: dict[str, Any] | None  #: the status document (None for an error or bad answer)
    error: str | None = None  #: what was wrong with the answer

    def describe(self) -> str:
        if self.doc is None:
            return f"session {short_zid(self.source)}: {self.error}"
        claimed = (self.doc.get("session") or {}).get("zid")
        note = "" if not claimed or claimed == self.source else (
            f", claims session {short_zid(claimed)}")
        return (f"session {short_zid(self.source)} (state {self.doc.get('state', '?')}, "
                f"machine {self.doc.get('machine_id', '?')}{note})")


def _replier(reply: Any) -> str | None:
    try:
        rid = reply.replier_id
        return str(rid.zid) if rid is not None else None
    except Exception:  # noqa: BLE001 - unstable API
        return None


#: after the first queryable matches, give the session this long to learn of others [s]
STATUS_SETTLE_S = 1.0


def query_status_replies(session: Any, machine_id: str, timeout_s: float, *,
                         wait_for_match: bool = True,
                         settle_s: float = STATUS_SETTLE_S) -> list[StatusReply]:
    """Every answer to one query of ``swing-hil/<id>/controller/status`` (all queryables,
    no consolidation: nobody's answer hides another's), each with its source. With
    ``wait_for_match`` (a fresh session) it waits for a matching queryable and then
    ``settle_s`` more, so that the routes to every other one are known too."""
    import zenoh

    key = key_for(machine_id, TelemetryPublisher.STATUS)
    deadline = time.monotonic() + timeout_s
    querier = session.declare_querier(key, timeout=timeout_s,
                                      target=zenoh.QueryTarget.ALL,
                                      consolidation=zenoh.ConsolidationMode.NONE)
    out: list[StatusReply] = []
    try:
        while wait_for_match and not querier.matching_status.matching and \
                time.monotonic() < deadline:
            time.sleep(0.01)
        if not querier.matching_status.matching:
            return out
        if wait_for_match and settle_s > 0:
            time.sleep(min(settle_s, max(0.0, deadline - time.monotonic())))
        for reply in querier.get():
            src = _replier(reply)
            if reply.ok is not None:
                try:
                    doc = json.loads(reply.ok.payload.to_string())
                except ValueError as exc:
                    out.append(StatusReply(src, None, f"the answer is not JSON: {exc}"))
                    continue
                if not isinstance(doc, dict):
                    out.append(StatusReply(src, None, "the answer is not a JSON object"))
                    continue
                out.append(StatusReply(src, doc))
            elif reply.err is not None:
                out.append(StatusReply(src, None, "answered with an error: "
                                       + reply.err.payload.to_string()))
    finally:
        querier.undeclare()
    return out


def query_status_on(session: Any, machine_id: str, timeout_s: float) -> dict[str, Any]:
    """The status document of ``machine_id`` on an open session (waits for a match).

    Raises :class:`TelemetryToolError` when nobody answers, when the one answer is an error,
    and when more than one session answers (naming each): two answers for one machine mean
    someone else claims to be its controller."""
    key = key_for(machine_id, TelemetryPublisher.STATUS)
    replies = query_status_replies(session, machine_id, timeout_s)
    if not replies:
        raise TelemetryToolError(
            f"no answer on {key} within {timeout_s:g} s: is the controller running with "
            "telemetry on, reachable through the endpoint given, with this --machine-id?")
    if len(replies) > 1:
        raise TelemetryToolError(
            f"{len(replies)} answers on {key}: " + "; ".join(r.describe() for r in replies)
            + ": more than one session answers for this machine (someone else claims to be "
            "its controller); run the controller with the secure profile (docs/telemetry.md)")
    reply = replies[0]
    if reply.doc is None:
        raise TelemetryToolError(f"{key}: {reply.describe()}")
    doc = dict(reply.doc)
    doc.setdefault("session", {})
    if isinstance(doc["session"], dict):
        doc["session"] = {**doc["session"], "replier_zid": reply.source}
    return doc


def query_status(opts: ZenohOptions, machine_id: str, timeout_s: float = 3.0) -> dict[str, Any]:
    """Open a session, query the status once, close; raises TelemetryToolError if no answer
    or more than one (see :func:`query_status_on`)."""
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
                for rec in parse_payload(_payload_text(sample)):
                    fn(rec)
            except ValueError:
                state.invalid += 1
        return on_sample

    def on_record_sample(sample: Any) -> None:
        src = sample_source(sample)
        try:
            for rec in parse_payload(_payload_text(sample)):
                state.on_record(rec, src)
        except ValueError:
            state.invalid += 1

    session = _open_tool_session(opts)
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
