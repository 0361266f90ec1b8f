"""Non-blocking Zenoh publishers for telemetry, events, plant truth and the status queryable.

Key expressions (``<id>`` is the machine id, see docs/telemetry.md):

- ``swing-hil/<id>/controller/telemetry``: one JSON record per tick (:func:`make_record`);
- ``swing-hil/<id>/controller/events``: JSON events (start, stop, state_change, fault, ...);
- ``swing-hil/<id>/controller/status``: a queryable answering a JSON status document;
- ``swing-hil/<id>/plant/truth``: the emulator's ground truth (:class:`PlantTruthPublisher`).

The caller (the 200 Hz control loop) never blocks on Zenoh: :meth:`publish` only appends to a
bounded in-memory queue under a short lock (no I/O, no serialisation) and returns at once; a
daemon thread serialises (``json.dumps``) and puts. If the queue is full the record is dropped
and counted; the cumulative count is written into the ``dropped`` field of every record the
thread sends afterwards, exposed as :attr:`JsonPublisher.dropped` and in the status reply.
The thread puts with ``CongestionControl.BLOCK``, so a slow network or subscriber makes the
*thread* wait and the queue fill (drops counted here, in one place) instead of Zenoh dropping
silently. Events have their own queue, so a burst of records never pushes out a fault event.

Who published what: every put carries Zenoh's source info (the publisher's entity id, whose
``zid`` is the session's, and a sequence number), the status names the session (``session.zid``)
and the service declares a liveliness token on ``swing-hil/<id>/controller/alive``, so the
tools can tell the controller's records from anybody else's (``hil telemetry record`` refuses
the others). None of this is authentication: a session that may publish on the key can claim
anything; the ``secure`` profile (hil/configs/zenoh-secure-gateway.json5) is what keeps other
sessions from publishing at all.

Status queries never reach the control loop, and no Python code runs on a Zenoh thread: the
queryable delivers into a small ring buffer inside Zenoh (:data:`STATUS_QUEUE` queries; when it
is full Zenoh itself drops the oldest, which ends that query without an answer), and the drain
thread takes them out every :data:`STATUS_POLL_S` and answers with a JSON snapshot it refreshes
every :data:`STATUS_REFRESH_S`, at most :data:`STATUS_MAX_RATE_HZ` answers per second (a burst
of as many); the rest are finalised without an answer and counted (``status_shed``). So a flood
of queries never builds a status, never holds the GIL on a network thread, and costs the
process a bounded amount of Python work per poll.

Zenoh's own runtime threads (named ``acc-*``, ``app-*``, ``net-*``, ``rx-*``, ``tx-*``) are put
back to the normal scheduler where a real-time set-up (``hil.rt.realtime``) had made every
thread of the process SCHED_FIFO (:func:`demote_zenoh_threads`, from the drain thread): they run
no Python code here, and at real-time priority a network flood would keep them busy long
enough for the kernel's real-time throttling (95 % of each second) to stop the tick thread as
well, for up to 50 ms (measured: benchmarks/bench_query_flood.py).

Batching: not done. Each record is one Zenoh sample with encoding ``application/json``, which
keeps every consumer trivial (one sample = one JSON object). Measured on the (shared, 2-core)
build machine one drain thread sustains ~7500 full records/s between two processes (JSON
serialisation dominates), ~37x the 200 Hz tick rate; at 200 Hz pub->sub latency is ~0.4 ms
median, ~3 ms p99, and publish() costs the caller ~20 µs median (mostly the thread wake-up).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from hil.telemetry.record import SCHEMA_VERSION, check_machine_id, json_safe, make_event

log = logging.getLogger(__name__)

#: root of every key expression
KEY_ROOT = "swing-hil"
#: default capacity of the record queue (2 s of ticks at 200 Hz)
DEFAULT_QUEUE_SIZE = 400
#: default capacity of the event queue
DEFAULT_EVENT_QUEUE_SIZE = 256
#: default time close() waits for the queues to drain [s]
DEFAULT_CLOSE_TIMEOUT_S = 2.0
#: after a telemetry subscriber matched, how long to wait for one on the events key [s]
EVENTS_GRACE_S = 1.0
#: how often the drain thread rebuilds the status snapshot [s]
STATUS_REFRESH_S = 0.2
#: status answers per second at most (and the burst allowed) [1/s]
STATUS_MAX_RATE_HZ = 20.0
#: status queries held inside Zenoh until the drain thread takes them (then the oldest drop)
STATUS_QUEUE = 16
#: how often the drain thread looks for status queries [s]
STATUS_POLL_S = 0.02
#: how often the drain thread demotes Zenoh's runtime threads (new ones appear with links) [s]
DEMOTE_PERIOD_S = 1.0
#: name prefixes of Zenoh's runtime threads (tokio workers, acceptor, link rx/tx)
ZENOH_THREAD_PREFIXES = ("acc-", "app-", "net-", "rx-", "tx-")


def demote_zenoh_threads() -> int:
    """Set this process's Zenoh runtime threads that run SCHED_FIFO/SCHED_RR back to
    SCHED_OTHER (Linux; see the module docstring); returns how many were changed."""
    import os

    if not hasattr(os, "sched_setscheduler"):
        return 0
    changed = 0
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return 0
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as fh:
                comm = fh.read().strip()
            if not comm.startswith(ZENOH_THREAD_PREFIXES):
                continue
            if os.sched_getscheduler(int(tid)) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
                changed += 1
        except (OSError, ValueError):
            continue
    return changed


class TokenBucket:
    """``rate`` events per second with bursts of ``burst`` (times from ``take(now)`` [s])."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self._tokens = burst
        self._t: float | None = None
        self._lock = threading.Lock()

    def take(self, now: float) -> bool:
        """True (and one token used) if an event is allowed at ``now``."""
        with self._lock:
            if self._t is not None:
                self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate)
            self._t = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            return False


def key_for(machine_id: str, suffix: str) -> str:
    """``swing-hil/<machine_id>/<suffix>``; the machine id must pass
    :func:`~hil.telemetry.record.check_machine_id` (:class:`MachineIdError` otherwise)."""
    return f"{KEY_ROOT}/{check_machine_id(machine_id)}/{suffix}"


def to_json(record: Mapping[str, Any]) -> str:
    """Serialise strictly (no NaN/inf); non-finite or odd values are mapped by json_safe."""
    try:
        return json.dumps(record, allow_nan=False, separators=(",", ":"))
    except (ValueError, TypeError):
        return json.dumps(json_safe(record), allow_nan=False, separators=(",", ":"))


class JsonPublisher:
    """A bounded queue of (key suffix, JSON dict) drained by a daemon thread into Zenoh.

    ``session`` is an open :class:`zenoh.Session`; with ``owns_session`` close() closes it.
    Thread safety: every public method may be called from any thread.
    """

    def __init__(
        self,
        session: Any,
        machine_id: str,
        *,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        event_queue_size: int = DEFAULT_EVENT_QUEUE_SIZE,
        owns_session: bool = False,
        name: str = "telemetry",
    ) -> None:
        import zenoh

        if queue_size < 1 or event_queue_size < 1:
            raise ValueError("queue sizes must be >= 1")
        self._zenoh = zenoh
        self.session = session
        self.machine_id = machine_id
        key_for(machine_id, "x")  # validate the id once
        self.queue_size = queue_size
        self.event_queue_size = event_queue_size
        self._owns_session = owns_session
        self._cond = threading.Condition(threading.Lock())
        self._records: collections.deque[tuple[str, dict[str, Any]]] = collections.deque()
        self._events: collections.deque[tuple[str, dict[str, Any]]] = collections.deque()
        self._publishers: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._dropped = 0
        self._dropped_events = 0
        self._sent = 0
        self._sent_events = 0
        self._errors = 0
        self._busy = False
        self._closing = False
        self._closed = False
        self._source_sn: dict[str, int] = {}
        #: this session's Zenoh id (hex), as subscribers see it in each sample's source info
        self.zid = _zid_of(session)
        self.periodic_s: float | None = None  #: call _periodic() this often (subclasses)
        self.poll_s: float | None = None  #: call _poll() at least this often (subclasses)
        self._next_periodic = 0.0
        self._kick = False  #: wake the drain thread to look at periodic_s again
        self._thread = threading.Thread(target=self._drain, name=f"{name}-drain", daemon=True)
        self._thread.start()

    # -- caller side (never blocks on I/O) ------------------------------------------------

    def publish_to(self, key_suffix: str, record: dict[str, Any]) -> bool:
        """Queue ``record`` for ``swing-hil/<id>/<key_suffix>``; False if dropped (queue full).

        The dict is handed over (do not modify it afterwards); its ``dropped`` field is set
        to the cumulative drop count when it is sent.
        """
        with self._cond:
            if self._closing or len(self._records) >= self.queue_size:
                self._dropped += 1
                return False
            self._records.append((key_suffix, record))
            self._cond.notify()
            return True

    def publish_lazy(self, key_suffix: str, build: Callable[[], dict[str, Any]]) -> bool:
        """Like :meth:`publish_to`, but the record is built by ``build()`` on the drain
        thread: the caller (the 200 Hz tick) only queues a closure."""
        with self._cond:
            if self._closing or len(self._records) >= self.queue_size:
                self._dropped += 1
                return False
            self._records.append((key_suffix, build))  # type: ignore[arg-type]
            self._cond.notify()
            return True

    def _queue_event(self, key_suffix: str, event: dict[str, Any]) -> bool:
        with self._cond:
            if self._closing or len(self._events) >= self.event_queue_size:
                self._dropped_events += 1
                return False
            self._events.append((key_suffix, event))
            self._cond.notify()
            return True

    @property
    def dropped(self) -> int:
        """Records dropped so far because the queue was full (or after close)."""
        return self._dropped

    @property
    def dropped_events(self) -> int:
        """Events dropped so far because the event queue was full (or after close)."""
        return self._dropped_events

    def counters(self) -> dict[str, int]:
        """Queue and publishing counters (for status and logs)."""
        with self._cond:
            return {
                "sent": self._sent, "dropped": self._dropped, "queued": len(self._records),
                "queue_size": self.queue_size, "sent_events": self._sent_events,
                "dropped_events": self._dropped_events, "errors": self._errors,
            }

    def wait_for_subscriber(self, key_suffix: str, timeout_s: float) -> bool:
        """Wait until some subscriber matches ``key_suffix`` (e.g. a recorder); True if one does.

        For lockstep runs and tests that must not publish before the other side is ready.
        """
        pub = self._publisher(key_suffix)
        deadline = time.monotonic() + timeout_s
        while True:
            if pub.matching_status.matching:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def flush(self, timeout_s: float = DEFAULT_CLOSE_TIMEOUT_S) -> bool:
        """Wait until both queues are empty and the thread idle; True if so within timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: not self._records and not self._events and not self._busy, timeout_s)

    def close(self, timeout_s: float = DEFAULT_CLOSE_TIMEOUT_S) -> bool:
        """Stop accepting, drain what is queued (up to ``timeout_s``), undeclare, close.

        Returns True if everything queued was sent; what was not is counted in
        :attr:`dropped` / :attr:`dropped_events`. Idempotent.
        """
        if self._closed:
            return True
        drained = self.flush(timeout_s)
        with self._cond:
            self._closing = True
            left = len(self._records) + len(self._events)
            self._cond.notify_all()
        self._thread.join(timeout=max(0.1, timeout_s))
        with self._cond:  # what the thread did not send in time is dropped: count it
            lost, lost_events = len(self._records), len(self._events)
            self._dropped += lost
            self._dropped_events += lost_events
            self._records.clear()
            self._events.clear()
        if left:
            log.warning("telemetry: %d queued item(s) at close; %d record(s) and %d event(s) "
                        "not sent (counted as dropped)", left, lost, lost_events)
        self._close_entities()
        self._closed = True
        if self._owns_session:
            try:
                self.session.close()
            except Exception as exc:  # noqa: BLE001
                log.warning("telemetry: closing the Zenoh session failed: %s", exc)
        return drained and left == 0

    def __enter__(self) -> JsonPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- drain thread ------------------------------------------------------------------------

    def _publisher(self, key_suffix: str) -> Any:
        with self._pub_lock:
            pub = self._publishers.get(key_suffix)
            if pub is None:
                z = self._zenoh
                pub = self.session.declare_publisher(
                    key_for(self.machine_id, key_suffix),
                    encoding=z.Encoding.APPLICATION_JSON,
                    congestion_control=z.CongestionControl.BLOCK,
                )
                self._publishers[key_suffix] = pub
            return pub

    def _periodic(self) -> None:
        """Work the drain thread does every :attr:`periodic_s` (none here)."""

    def _poll(self) -> None:
        """Work the drain thread does on every wake-up, at least every :attr:`poll_s`."""

    def _maybe_periodic(self) -> None:
        if self.periodic_s is None:
            return
        now = time.monotonic()
        if now >= self._next_periodic:
            self._next_periodic = now + self.periodic_s
            try:
                self._periodic()
            except Exception as exc:  # noqa: BLE001 - never kill the thread
                log.warning("telemetry: periodic work failed: %s", exc)

    def _put(self, key_suffix: str, text: str) -> None:
        pub = self._publisher(key_suffix)
        sn = self._source_sn.get(key_suffix, 0) + 1
        self._source_sn[key_suffix] = sn
        info = _source_info(self._zenoh, pub, sn)
        if info is None:
            pub.put(text)
        else:
            pub.put(text, source_info=info)

    def _drain(self) -> None:
        while True:
            self._maybe_periodic()
            if self.poll_s is not None:
                try:
                    self._poll()
                except Exception as exc:  # noqa: BLE001 - never kill the thread
                    log.warning("telemetry: polling failed: %s", exc)
            with self._cond:
                self._busy = False
                self._cond.notify_all()
                wait = None
                if self.periodic_s is not None:
                    wait = max(0.0, self._next_periodic - time.monotonic())
                if self.poll_s is not None:
                    wait = self.poll_s if wait is None else min(wait, self.poll_s)
                self._cond.wait_for(lambda: self._records or self._events or self._closing
                                    or self._kick, wait)
                self._kick = False
                if self._events:
                    item, is_event = self._events.popleft(), True
                elif self._records:
                    item, is_event = self._records.popleft(), False
                elif self._closing:
                    return  # closing and empty
                else:
                    continue  # time for the periodic work
                self._busy = True
                dropped = self._dropped
            key_suffix, payload = item
            try:
                if callable(payload):  # built here, off the caller's thread (publish_lazy)
                    payload = payload()
                if not is_event:
                    payload["dropped"] = dropped
                self._put(key_suffix, to_json(payload))
                with self._cond:
                    if is_event:
                        self._sent_events += 1
                    else:
                        self._sent += 1
            except Exception as exc:  # noqa: BLE001 - never kill the thread; count and log
                with self._cond:
                    self._errors += 1
                if self._errors <= 3:
                    log.warning("telemetry: put on %s failed: %s", key_suffix, exc)

    def _close_entities(self) -> None:
        with self._pub_lock:
            pubs = list(self._publishers.values())
            self._publishers.clear()
        for pub in pubs:
            with contextlib.suppress(Exception):  # already gone with the session
                pub.undeclare()


def _zid_of(session: Any) -> str:
    try:
        return str(session.zid())
    except Exception:  # noqa: BLE001 - a stand-in session in tests
        return ""


def _source_info(z: Any, pub: Any, sn: int) -> Any:
    """Zenoh's SourceInfo for a put by ``pub`` (None where this zenoh lacks the API)."""
    try:
        return z.SourceInfo(pub.id, sn)
    except Exception:  # noqa: BLE001 - unstable API in zenoh 1.x
        return None


class TelemetryPublisher(JsonPublisher):
    """The controller's telemetry: records, events, the status queryable and a liveliness
    token.

    ``status_provider`` is called on the drain thread every :data:`STATUS_REFRESH_S` (never on
    the control loop's thread, never per query) and must return a JSON-able dict. The
    snapshot adds ``schema``, ``machine_id``, ``t_wall`` (when the snapshot was made),
    ``session`` (this session's zid) and ``telemetry`` (the counters of :meth:`counters`).
    """

    TELEMETRY = "controller/telemetry"
    EVENTS = "controller/events"
    STATUS = "controller/status"
    ALIVE = "controller/alive"

    def __init__(
        self,
        session: Any,
        machine_id: str,
        status_provider: Callable[[], Mapping[str, Any]] | None = None,
        *,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        event_queue_size: int = DEFAULT_EVENT_QUEUE_SIZE,
        owns_session: bool = False,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        status_refresh_s: float = STATUS_REFRESH_S,
        status_max_rate_hz: float = STATUS_MAX_RATE_HZ,
    ) -> None:
        # before the drain thread starts (in super().__init__), which polls the queryable
        self._queryable: Any = None
        self._token: Any = None
        #: held while the drain thread takes queries and while close() undeclares: a Zenoh
        #: queryable used from two threads at once raises 'Already mutably borrowed'
        self._entities_lock = threading.Lock()
        super().__init__(session, machine_id, queue_size=queue_size,
                         event_queue_size=event_queue_size, owns_session=owns_session)
        self.status_provider = status_provider
        self._clock = clock
        self._wall_clock = wall_clock
        self._event_seq = 0
        self.status_refresh_s = status_refresh_s
        self._bucket = TokenBucket(status_max_rate_hz, max(1.0, status_max_rate_hz))
        self.status_queries = 0  #: status queries received
        self.status_shed = 0  #: ... finalised without an answer (over the rate)
        self.status_refreshes = 0  #: snapshots built
        self._status_key = key_for(machine_id, self.STATUS)
        self._status_json = ""
        self._status_error: str | None = None
        self.refresh_status()  # the first snapshot, before anyone can ask
        try:
            self._queryable = session.declare_queryable(
                self._status_key, self._zenoh.handlers.RingChannel(STATUS_QUEUE))
            # declare the two publishers now so subscribers match before the first put
            self._publisher(self.TELEMETRY)
            self._publisher(self.EVENTS)
            self._token = session.liveliness().declare_token(key_for(machine_id, self.ALIVE))
        except BaseException:
            self._undeclare()
            super().close(timeout_s=0.1)
            raise
        self.demoted = 0  #: Zenoh threads put back to SCHED_OTHER
        self._next_demote = 0.0
        with self._cond:
            self.periodic_s = status_refresh_s
            self.poll_s = STATUS_POLL_S
            self._next_periodic = time.monotonic() + status_refresh_s
            self._kick = True
            self._cond.notify_all()  # the drain thread starts refreshing

    @classmethod
    def open(cls, config: Any, machine_id: str,
             status_provider: Callable[[], Mapping[str, Any]] | None = None,
             **kwargs: Any) -> TelemetryPublisher:
        """Open a session from a :class:`zenoh.Config` (hil.telemetry.zenoh_config); own it."""
        import zenoh

        session = zenoh.open(config)
        try:
            return cls(session, machine_id, status_provider, owns_session=True, **kwargs)
        except BaseException:
            session.close()
            raise

    def publish(self, record: dict[str, Any]) -> bool:
        """Queue one telemetry record (non-blocking); False if it was dropped."""
        return self.publish_to(self.TELEMETRY, record)

    def publish_event(self, kind: str, **fields: Any) -> bool:
        """Queue one event ``{schema, seq, t_mono, t_wall, kind, **fields}`` (non-blocking)."""
        with self._cond:
            self._event_seq += 1
            seq = self._event_seq
        return self._queue_event(self.EVENTS,
                                 make_event(seq, self._clock(), self._wall_clock(), kind, fields))

    def wait_for_subscriber(self, key_suffix: str = TELEMETRY, timeout_s: float = 5.0) -> bool:
        """Wait until a subscriber matches the telemetry key (or ``key_suffix``).

        For the telemetry key, then up to :data:`EVENTS_GRACE_S` more for one on the events
        key: a recorder declares both at once, and its telemetry subscriber matching first
        must not make it miss the ``start`` event (a watcher without an events subscriber
        costs that grace once)."""
        t0 = time.monotonic()
        matched = super().wait_for_subscriber(key_suffix, timeout_s)
        if matched and key_suffix == self.TELEMETRY:
            left = max(0.0, timeout_s - (time.monotonic() - t0))
            super().wait_for_subscriber(self.EVENTS, min(EVENTS_GRACE_S, left))
        return matched

    def counters(self) -> dict[str, int]:
        """Queue, publishing and status-query counters (for status and logs)."""
        out = super().counters()
        out.update(status_queries=self.status_queries, status_shed=self.status_shed)
        return out

    def _decorate(self, doc: dict[str, Any]) -> dict[str, Any]:
        doc.update(schema=SCHEMA_VERSION, machine_id=self.machine_id,
                   t_wall=self._wall_clock(), session={"zid": self.zid},
                   telemetry=self.counters())
        return doc

    def status(self) -> dict[str, Any]:
        """A fresh status document (provider's dict plus publisher fields); what the
        snapshot holds after the next refresh."""
        doc: dict[str, Any] = dict(self.status_provider()) if self.status_provider else {}
        return self._decorate(doc)

    def refresh_status(self) -> None:
        """Rebuild the snapshot the status queryable answers with (the drain thread calls
        it every :attr:`status_refresh_s`; a failing provider leaves an error document)."""
        try:
            self._status_json, self._status_error = to_json(self.status()), None
        except Exception as exc:  # noqa: BLE001 - answer with the failure, never crash
            if self._status_error is None:
                log.warning("telemetry: status provider failed: %s", exc)
            self._status_error = json.dumps({"error": f"status provider failed: {exc}"})
        self.status_refreshes += 1

    def _periodic(self) -> None:
        self.refresh_status()
        now = time.monotonic()
        if now >= self._next_demote:
            self._next_demote = now + DEMOTE_PERIOD_S
            self.demoted += demote_zenoh_threads()

    def _poll(self) -> None:
        """On the drain thread: answer the status queries Zenoh holds (never blocks)."""
        with self._entities_lock:
            queryable = self._queryable
            if queryable is None:
                return
            for _ in range(STATUS_QUEUE):
                query = queryable.try_recv()
                if query is None:
                    return
                self._on_status_query(query)

    def _on_status_query(self, query: Any) -> None:
        """Send the cached snapshot (no build), within the rate; finalise the query."""
        try:
            self.status_queries += 1
            if not self._bucket.take(time.monotonic()):
                self.status_shed += 1
                return  # finalised below without an answer: over the rate
            encoding = self._zenoh.Encoding.APPLICATION_JSON
            error = self._status_error
            if error is not None:
                query.reply_err(error, encoding=encoding)
            else:
                query.reply(self._status_key, self._status_json, encoding=encoding)
        finally:
            # finalise now: the querier's get() ends here, not when Python frees the object
            query.drop()

    def _undeclare(self) -> None:
        with self._entities_lock:  # never while the drain thread is inside try_recv()
            for name in ("_token", "_queryable"):
                entity = getattr(self, name)
                if entity is not None:
                    setattr(self, name, None)
                    with contextlib.suppress(Exception):
                        entity.undeclare()

    def close(self, timeout_s: float = DEFAULT_CLOSE_TIMEOUT_S) -> bool:
        if not self._closed:
            self._undeclare()
        return super().close(timeout_s)


class PlantTruthPublisher(JsonPublisher):
    """The emulator's ground truth on ``swing-hil/<id>/plant/truth`` (non-blocking)."""

    TRUTH = "plant/truth"

    def __init__(self, session: Any, machine_id: str, **kwargs: Any) -> None:
        super().__init__(session, machine_id, name="plant-truth", **kwargs)
        self._publisher(self.TRUTH)

    def publish(self, record: dict[str, Any]) -> bool:
        """Queue one truth record (JSON-able dict; ``dropped`` is set on send)."""
        return self.publish_to(self.TRUTH, record)


class NullPublisher:
    """Telemetry switched off: the same interface as :class:`TelemetryPublisher`, no Zenoh."""

    ALIVE = TelemetryPublisher.ALIVE
    machine_id = ""
    zid = ""
    status_provider: Callable[[], Mapping[str, Any]] | None = None
    periodic_s: float | None = None
    queue_size = 0
    event_queue_size = 0
    status_refresh_s = 0.0
    status_queries = 0
    status_shed = 0
    status_refreshes = 0

    def publish(self, record: dict[str, Any]) -> bool:
        return True

    def publish_to(self, key_suffix: str, record: dict[str, Any]) -> bool:
        return True

    def publish_lazy(self, key_suffix: str, build: Callable[[], dict[str, Any]]) -> bool:
        return True

    def refresh_status(self) -> None:
        return None

    def publish_event(self, kind: str, **fields: Any) -> bool:
        return True

    @property
    def dropped(self) -> int:
        return 0

    @property
    def dropped_events(self) -> int:
        return 0

    def counters(self) -> dict[str, int]:
        return {"sent": 0, "dropped": 0, "queued": 0, "queue_size": 0, "sent_events": 0,
                "dropped_events": 0, "errors": 0}

    def wait_for_subscriber(self, key_suffix: str = "", timeout_s: float = 0.0) -> bool:
        return False

    def flush(self, timeout_s: float = 0.0) -> bool:
        return True

    def close(self, timeout_s: float = 0.0) -> bool:
        return True

    def __enter__(self) -> NullPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        return None
