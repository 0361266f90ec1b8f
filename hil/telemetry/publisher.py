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

from hil.telemetry.record import SCHEMA_VERSION, json_safe, make_event

log = logging.getLogger(__name__)

#: root of every key expression
KEY_ROOT = "swing-hil"
#: default capacity of the record queue (2 s of ticks at 200 Hz)
DEFAULT_QUEUE_SIZE = 400
#: default capacity of the event queue
DEFAULT_EVENT_QUEUE_SIZE = 256
#: default time close() waits for the queues to drain [s]
DEFAULT_CLOSE_TIMEOUT_S = 2.0


def key_for(machine_id: str, suffix: str) -> str:
    """``swing-hil/<machine_id>/<suffix>``; the machine id must be one key chunk."""
    if not machine_id or any(c in machine_id for c in "/*$?#"):
        raise ValueError(f"machine id {machine_id!r} must be non-empty, without / * $ ? #")
    return f"{KEY_ROOT}/{machine_id}/{suffix}"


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

        Returns True if everything queued was sent. Idempotent.
        """
        if self._closed:
            return True
        drained = self.flush(timeout_s)
        with self._cond:
            self._closing = True
            left = len(self._records) + len(self._events)
            self._cond.notify_all()
        self._thread.join(timeout=max(0.1, timeout_s))
        if left:
            log.warning("telemetry: %d queued item(s) not sent at close", left)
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

    def _drain(self) -> None:
        while True:
            with self._cond:
                self._busy = False
                self._cond.notify_all()
                self._cond.wait_for(lambda: self._records or self._events or self._closing)
                if self._events:
                    item, is_event = self._events.popleft(), True
                elif self._records:
                    item, is_event = self._records.popleft(), False
                else:
                    return  # closing and empty
                self._busy = True
                dropped = self._dropped
            key_suffix, payload = item
            try:
                if callable(payload):  # built here, off the caller's thread (publish_lazy)
                    payload = payload()
                if not is_event:
                    payload["dropped"] = dropped
                self._publisher(key_suffix).put(to_json(payload))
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


class TelemetryPublisher(JsonPublisher):
    """The controller's telemetry: records, events and the status queryable.

    ``status_provider`` is called on a Zenoh thread for every status query and must return a
    JSON-able dict quickly (a snapshot; no locks held for long). The reply adds ``schema``,
    ``machine_id``, ``t_wall`` and ``telemetry`` (the counters of :meth:`counters`).
    """

    TELEMETRY = "controller/telemetry"
    EVENTS = "controller/events"
    STATUS = "controller/status"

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
    ) -> None:
        super().__init__(session, machine_id, queue_size=queue_size,
                         event_queue_size=event_queue_size, owns_session=owns_session)
        self.status_provider = status_provider
        self._clock = clock
        self._wall_clock = wall_clock
        self._event_seq = 0
        self._queryable = None
        try:
            self._queryable = session.declare_queryable(
                key_for(machine_id, self.STATUS), self._on_status_query)
            # declare the two publishers now so subscribers match before the first put
            self._publisher(self.TELEMETRY)
            self._publisher(self.EVENTS)
        except BaseException:
            super().close(timeout_s=0.1)
            raise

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
        """Wait until a subscriber matches the telemetry key (or ``key_suffix``)."""
        return super().wait_for_subscriber(key_suffix, timeout_s)

    def status(self) -> dict[str, Any]:
        """The status document a query gets (provider's dict plus publisher fields)."""
        doc: dict[str, Any] = dict(self.status_provider()) if self.status_provider else {}
        doc.update(schema=SCHEMA_VERSION, machine_id=self.machine_id,
                   t_wall=self._wall_clock(), telemetry=self.counters())
        return doc

    def _on_status_query(self, query: Any) -> None:
        z = self._zenoh
        try:
            try:
                payload = to_json(self.status())
            except Exception as exc:  # noqa: BLE001 - answer with an error, never crash Zenoh
                log.warning("telemetry: status provider failed: %s", exc)
                query.reply_err(json.dumps({"error": f"status provider failed: {exc}"}),
                                encoding=z.Encoding.APPLICATION_JSON)
                return
            query.reply(key_for(self.machine_id, self.STATUS), payload,
                        encoding=z.Encoding.APPLICATION_JSON)
        finally:
            # finalise now: the querier's get() ends here, not when Python frees the object
            query.drop()

    def close(self, timeout_s: float = DEFAULT_CLOSE_TIMEOUT_S) -> bool:
        if self._queryable is not None and not self._closed:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()
            self._queryable = None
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

    machine_id = ""
    status_provider: Callable[[], Mapping[str, Any]] | None = None

    def publish(self, record: dict[str, Any]) -> bool:
        return True

    def publish_to(self, key_suffix: str, record: dict[str, Any]) -> bool:
        return True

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
