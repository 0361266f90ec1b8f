"""``hil telemetry record``: writes EVERY received record to a JSON Lines file (one JSON
object per line).

Why JSON Lines: appending one line per record is streaming-safe (a crash or Ctrl-C leaves a
valid file up to the last complete line, nothing to finalise as with Parquet or a JSON
array), any language reads it line by line, it needs no extra dependency, and the payload
is written verbatim as published (lossless, nulls kept). The file is line-buffered, so each
record is flushed to the OS as it arrives; SIGINT/SIGTERM stop cleanly (undeclare, flush,
close, exit 0). Gaps in ``seq`` are reported live and in the summary.

When the recording ends: on the controller's ``stop`` event (it says the ``seq`` of its last
record, ``last_seq``; the recorder stops once it has written that record, or
:data:`STOP_GRACE_S` after the event when some never come; a stop event without it ends the
recording once no record came for :data:`STOP_QUIET_S`), unless told to keep recording;
else on ``duration_s``, ``count`` or a signal. The events go to a file of their own (by
default the recording's name with ``.events.jsonl``, :func:`default_events_path`).

Who published what: each sample's Zenoh source info names the publishing session (its zid);
the controller's session is the one that answers its status queryable. :class:`Recorder`
writes only the controller's records and refuses (counts, reports, optionally keeps apart)
everybody else's. In the ``open`` profile this is detection, not protection (a session that
can publish can also claim a source); the ``secure`` profile keeps other sessions from
publishing at all (docs/telemetry.md).
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import stat
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.record import check_machine_id
from hil.telemetry.status import StatusReply, query_status_replies
from hil.telemetry.tool_session import open_tool_session
from hil.telemetry.wire import SeqTracker, parse_payload, payload_text, sample_source, short_zid
from hil.telemetry.zenoh_config import ZenohOptions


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
    stopped_by_controller: bool = False  #: the recording ended on the controller's stop
    controller_last_seq: int | None = None  #: the last record's seq its stop event named

    def as_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), **self.seq.summary(), "invalid_payloads": self.invalid,
                "events": self.events, "wall_s": round(self.wall_s, 3),
                "controller_session": self.controller, "sources": dict(self.sources),
                "refused_foreign": sum(self.refused.values()),
                "refused_by_source": dict(self.refused),
                "status_ambiguous": list(self.ambiguous),
                "pinned_without_status": self.pinned_without_status,
                "held_dropped": self.held_dropped,
                "stopped_by_controller": self.stopped_by_controller,
                "controller_last_seq": self.controller_last_seq}


#: records held per unknown source until the controller's session is known (30 s at 200 Hz;
#: a full-speed burst of a few thousand while a busy machine answers the status late); only
#: the text and ``seq`` are kept, ~1 kB a record
PENDING_RECORDS = 6000
#: how long one "who is the controller" status query waits [s]
IDENTIFY_TIMEOUT_S = 1.0
#: after the controller's stop event, how long the recorder waits for the records up to its
#: ``last_seq`` (they travel on another key and may arrive after the event) [s]
STOP_GRACE_S = 3.0
#: a stop event that names no last record: the recording ends once no record came for this
#: long after it [s]
STOP_QUIET_S = 1.0
#: the name of the events file beside a recording ``run.jsonl`` -> ``run.events.jsonl``
EVENTS_SUFFIX = ".events.jsonl"


def default_events_path(out: Path) -> Path:
    """The events file of the recording ``out`` (``run.jsonl`` -> ``run.events.jsonl``)."""
    out = Path(out)
    stem = out.name[:-len(".jsonl")] if out.name.endswith(".jsonl") else out.name
    return out.with_name(stem + EVENTS_SUFFIX)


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
    thread) for each gap; ``on_done`` when ``count`` records have been written, and (with
    ``stop_on_controller_stop``) when the controller's ``stop`` event came and every record
    up to its ``last_seq`` is written (:meth:`poll_controller_stop` ends a wait for records
    that never come). The files are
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
                 identify: Callable[[], list[StatusReply]] | None = None,
                 stop_on_controller_stop: bool = False) -> None:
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
        self.stop_on_controller_stop = stop_on_controller_stop
        #: the controller's stop event came (monotonic time of its arrival), and the seq of
        #: its last record it named (None: it named none)
        self.controller_stop_at: float | None = None
        self.controller_last_seq: int | None = None
        self.stopped_by_controller = False
        self._last_record_at = 0.0  #: monotonic time of the newest record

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
        if self._efh is not None or self.stop_on_controller_stop:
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
        text = payload_text(sample)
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
            self._last_record_at = time.monotonic()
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
            done = ((self.count is not None and self.seq.count >= self.count)
                    or self._stop_complete())
        if wake:
            self._wake.set()
        if done and self.on_done is not None:
            self.on_done()

    def _on_event(self, sample: Any) -> None:
        src = sample_source(sample)
        text = payload_text(sample)
        done = False
        with self._lock:
            if self._fh is None:
                return  # stopped
            if (not self.any_source and self.controller is not None
                    and src != self.controller):
                self.refused[src or "unknown"] += 1
                return
            if self._efh is not None:
                self._efh.write(text + "\n")
                self.events += 1
            if self.stop_on_controller_stop and self.controller_stop_at is None:
                self._note_stop(text)
                done = self._stop_complete()
        if done and self.on_done is not None:
            self.on_done()

    def _note_stop(self, text: str) -> None:
        """(lock held) an event of the controller: if it is its ``stop``, remember it."""
        try:
            events = parse_payload(text)
        except ValueError:
            return
        for ev in events:
            if ev.get("kind") == "stop":
                self.controller_stop_at = time.monotonic()
                last = ev.get("last_seq")
                self.controller_last_seq = (last if isinstance(last, int)
                                            and not isinstance(last, bool) else None)
                return

    def _stop_complete(self) -> bool:
        """(lock held) the controller stopped and its last record is written (a stop that
        names none: no record came for :data:`STOP_QUIET_S` since, and none is held)."""
        if self.controller_stop_at is None:
            return False
        if self.controller_last_seq is None:
            quiet = time.monotonic() - max(self.controller_stop_at, self._last_record_at)
            self.stopped_by_controller = not self._pending and quiet >= STOP_QUIET_S
        else:
            self.stopped_by_controller = (self.seq.last is not None
                                          and self.seq.last >= self.controller_last_seq)
        return self.stopped_by_controller

    def poll_controller_stop(self, grace_s: float | None = None) -> bool:
        """True when the recording should end on the controller's stop: every record up to
        its ``last_seq`` is written, or ``grace_s`` (default :data:`STOP_GRACE_S`) passed
        since the stop event (the records still missing are reported as a gap)."""
        with self._lock:
            if self.controller_stop_at is None:
                return False
            if self._stop_complete():
                return True
            grace = STOP_GRACE_S if grace_s is None else grace_s
            if time.monotonic() - self.controller_stop_at >= grace:
                self.stopped_by_controller = True
                return True
            return False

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
                             list(self.ambiguous), self.pinned_without_status, self.overflow,
                             self.stopped_by_controller, self.controller_last_seq)


def record(opts: ZenohOptions, machine_id: str, out: Path, *, duration_s: float | None = None,
           count: int | None = None, events_out: Path | None = None,
           console: Any | None = None, ready: Callable[[], None] | None = None,
           stop: threading.Event | None = None, source: str | None = None,
           any_source: bool = False, foreign_out: Path | None = None,
           stop_on_controller_stop: bool = True) -> RecordSummary:
    """Record until ``stop`` is set (the command sets it on SIGINT/SIGTERM), ``duration_s``,
    ``count`` records or (``stop_on_controller_stop``) the controller's stop event and its
    last record; return the summary (see :class:`Recorder` for ``source``, ``any_source``
    and ``foreign_out``)."""
    from rich.console import Console

    con = console or Console(stderr=True)
    stop = stop or threading.Event()
    check_machine_id(machine_id, "--machine-id")  # before the session and any file
    session = open_tool_session(opts)
    try:
        rec = Recorder(session, machine_id, out, events_out=events_out, count=count,
                       on_gap=lambda a, b: con.print(
                           f"[yellow]gap: seq {a}..{b} missing ({b - a + 1})[/yellow]"),
                       on_done=stop.set, source=source, any_source=any_source,
                       foreign_out=foreign_out,
                       on_foreign=lambda z, _n: con.print(
                           f"[bold red]refused: records from session {short_zid(z)}, not the "
                           f"controller's[/bold red] (counted; see the summary)"),
                       on_warning=lambda text: con.print(f"[bold red]{text}[/bold red]"),
                       stop_on_controller_stop=stop_on_controller_stop)
        rec.start()
        until = " until the controller stops" if stop_on_controller_stop else ""
        con.print(f"recording {key_for(machine_id, TelemetryPublisher.TELEMETRY)} "
                  f"to {out}{until} (Ctrl-C to stop)")
        if events_out is not None:
            con.print(f"events to {events_out}")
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
            if rec.poll_controller_stop():
                break
        summary = rec.stop()
        if summary.stopped_by_controller:
            con.print("the controller stopped: recording ended")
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
