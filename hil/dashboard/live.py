"""The live source: Zenoh subscribers on every machine's telemetry and events, plus a status
poller, feeding a :class:`~hil.dashboard.hub.Hub`.

It subscribes to ``swing-hil/<id>/controller/telemetry`` and ``.../events`` with ``<id>``
``*`` (every machine; or the one ``--machine-id`` given) and takes the machine id from each
sample's key. It is a subscriber like any other: the callbacks only parse JSON and append to
the hub under a short lock, so the controller's publisher never waits for the dashboard (and if
the dashboard ever fell behind, the publisher's bounded queue would drop and count records, it
would never block the control loop: see hil/telemetry/publisher.py). Every
:data:`STATUS_EVERY_S` the ``.../controller/status`` queryable of each machine seen is asked
once (timeout :data:`STATUS_TIMEOUT_S`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from typing import Any

from hil.dashboard.hub import Hub
from hil.telemetry.publisher import KEY_ROOT, TelemetryPublisher, key_for
from hil.telemetry.record import is_machine_id
from hil.telemetry.wire import is_record, parse_payload
from hil.telemetry.zenoh_config import (
    ZenohConfigError,
    ZenohOptions,
    build_config_dict,
    iter_endpoints,
    open_session,
)

log = logging.getLogger("hil.dashboard")

#: how often each machine's status queryable is asked [s]
STATUS_EVERY_S = 2.0
#: how soon a machine that has not answered yet is asked again [s] (a short lockstep run, or
#: an answer shed by the controller's rate limit, would otherwise show no status at all)
STATUS_RETRY_S = 0.3
#: how long one status query waits for its answer [s]
STATUS_TIMEOUT_S = 1.0


def machine_of(key: str) -> str | None:
    """``swing-hil/<id>/controller/...`` -> ``<id>`` (None for another key, or an id that
    breaks the machine id rule: no swing-hil publisher sends one)."""
    parts = key.split("/")
    ok = len(parts) >= 3 and parts[0] == KEY_ROOT and is_machine_id(parts[1])
    return parts[1] if ok else None


def describe_endpoints(opts: ZenohOptions) -> str:
    """``connect tcp/..., listen tcp/...`` (or the config file) for the page and the logs."""
    cfg = build_config_dict(opts)
    parts = [*(f"connect {e}" for e in iter_endpoints(cfg, "connect")),
             *(f"listen {e}" for e in iter_endpoints(cfg, "listen"))]
    return ", ".join(parts) or (str(opts.config_file) if opts.config_file else "no endpoint")


def check_live_options(opts: ZenohOptions) -> None:
    """Refuse options that cannot reach any controller (multicast discovery is off)."""
    if opts.config_file is None and not opts.connect and not opts.listen:
        raise ZenohConfigError(
            "say where the telemetry comes from: --connect tcp/127.0.0.1:7447 (the endpoint "
            "hil demo or hil controller prints), --zenoh-listen ENDPOINT for the controller "
            "to connect to, --zenoh-config FILE, or --replay run.jsonl to play a recording; "
            "multicast discovery is off")
    cfg = build_config_dict(opts)
    if not list(iter_endpoints(cfg, "connect")) and not list(iter_endpoints(cfg, "listen")):
        raise ZenohConfigError(
            f"zenoh config {opts.config_file}: neither connect/endpoints nor "
            "listen/endpoints is set, so nothing can be reached (multicast discovery is off); "
            "add --connect tcp/127.0.0.1:7447")


class LiveSource:
    """Subscribes on a Zenoh session and keeps the hub fed (see the module doc)."""

    def __init__(self, hub: Hub, opts: ZenohOptions, machine_id: str | None = None) -> None:
        check_live_options(opts)
        if machine_id is not None:
            try:
                key_for(machine_id, "x")
            except ValueError as exc:
                raise ZenohConfigError(f"--machine-id: {exc}") from None
        self.hub = hub
        self.opts = opts
        self.machine_id = machine_id
        self.where = describe_endpoints(opts)
        self.session: Any = None
        self._subs: list[Any] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.session = open_session(self.opts, default_mode="peer")
        try:
            mid = self.machine_id or "*"  # one chunk: swing-hil/*/controller/telemetry
            self._subs.append(self.session.declare_subscriber(
                f"{KEY_ROOT}/{mid}/{TelemetryPublisher.TELEMETRY}", self._on_record))
            self._subs.append(self.session.declare_subscriber(
                f"{KEY_ROOT}/{mid}/{TelemetryPublisher.EVENTS}", self._on_event))
        except BaseException:
            self.session.close()
            raise
        self._publish_info()
        self._thread = threading.Thread(target=self._poll_loop, name="dashboard-status",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=STATUS_TIMEOUT_S + 1.0)
        for sub in self._subs:
            with contextlib.suppress(Exception):  # the session may be closing
                sub.undeclare()
        self._subs.clear()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None

    def control(self, msg: dict[str, Any]) -> None:
        """A live source has no playback controls (messages are ignored)."""

    # -- Zenoh callbacks (Zenoh threads) ------------------------------------------------------

    def _on_record(self, sample: Any) -> None:
        mid = machine_of(str(sample.key_expr))
        if mid is None:
            return
        try:
            objects = parse_payload(sample.payload.to_string())
        except ValueError:
            self.hub.add_invalid(mid)
            return
        for obj in objects:
            if is_record(obj):
                self.hub.add_record(mid, obj)
            else:
                self.hub.add_invalid(mid)

    def _on_event(self, sample: Any) -> None:
        mid = machine_of(str(sample.key_expr))
        if mid is None:
            return
        try:
            objects = parse_payload(sample.payload.to_string())
        except ValueError:
            return
        for obj in objects:
            self.hub.add_event(mid, obj)

    # -- status and connection (own thread) ---------------------------------------------------

    def _peers(self) -> int | None:
        try:
            info = self.session.info
            return len(info.peers_zid()) + len(info.routers_zid())
        except Exception:  # noqa: BLE001 - a closing session
            return None

    def _publish_info(self) -> None:
        self.hub.set_source_info({"mode": "live", "where": self.where, "peers": self._peers(),
                                  "machine_filter": self.machine_id})

    def _query_status(self, mid: str) -> None:
        key = key_for(mid, TelemetryPublisher.STATUS)
        try:
            for reply in self.session.get(key, timeout=STATUS_TIMEOUT_S):
                if reply.ok is not None:
                    doc = json.loads(reply.ok.payload.to_string())
                    if isinstance(doc, dict):
                        self.hub.set_status(mid, doc)
                        return
                elif reply.err is not None:
                    self.hub.set_status(mid, None, "the controller answered with an error: "
                                        + reply.err.payload.to_string())
                    return
        except Exception as exc:  # noqa: BLE001 - never kill the poller
            self.hub.set_status(mid, None, f"status query failed: {exc}")
            return
        self.hub.set_status(mid, None, f"no answer on {key} within {STATUS_TIMEOUT_S:g} s")

    def _poll_loop(self) -> None:
        due: dict[str, float] = {}
        last_info = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            for mid in self.hub.machine_ids():
                if now >= due.get(mid, 0.0):
                    self._query_status(mid)
                    due[mid] = time.monotonic() + (
                        STATUS_EVERY_S if self.hub.has_status(mid) else STATUS_RETRY_S)
            if now - last_info >= 1.0:
                last_info = now
                self._publish_info()
            self.hub.flush_pending()
            self._stop.wait(0.1)
