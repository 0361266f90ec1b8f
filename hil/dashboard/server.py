"""The web server of ``hil dashboard``: one static page, a WebSocket, a CSV export.

Starlette (ASGI routing, static files, WebSocket) served by uvicorn, in a thread of the
dashboard process (never in the controller's). Routes:

- ``GET /``: the page (``static/index.html``); ``GET /static/...``: its scripts and styles,
  uPlot included (vendored: the page loads nothing from the internet);
- ``WS /ws``: the data. The server sends ``{"type": "init", ...}`` (window, series, charts),
  then, at the display rate, one frame holding a JSON array of messages: those of
  :meth:`hil.dashboard.hub.Hub.poll` (``machine``, ``data``, ``states``, ``markers``,
  ``status``, ``counters``) and ``source`` (live connection or replay position), so the page
  never sees half of an update (a reset's data without its states). The page sends
  ``{"type": "view", "columns": N}`` (its plot width in pixels: the decimation's column
  count) and ``{"type": "replay", "action": ...}``; once its view is known (or after
  ``FIRST_VIEW_WAIT_S``), a replay that waits for its first page starts playing;
- ``GET /api/export.csv?machine=ID&x0=S&x1=S``: the raw rows of that window as CSV;
- ``GET /api/health``: a JSON summary (machines, record counts, source).

Who may ask (:class:`HostGuard`, in front of every route): the page has no login, so the
server answers only requests addressed to it by a name it listens on. The ``Host`` header
must be ``NAME:PORT`` with this server's port and a name from: the listen address (and the
name given to ``--listen``), ``localhost``, ``127.0.0.1``, ``[::1]``; when listening on every
interface (``0.0.0.0`` / ``::``) also this machine's host name and any IP literal (a page
cannot rebind an IP literal through DNS). Anything else (``Host: evil.example.com``, the DNS
rebinding attack that would let a foreign page read ``/api/export.csv``) gets 403. A request
or WebSocket that carries an ``Origin`` must come from this same origin (``http://`` or
``https://`` plus the very ``Host`` it was sent to); a foreign page's WebSocket (which would
get all the data and could drive the replay) is refused with 403. A WebSocket without
``Origin`` is allowed: browsers always send one on a WebSocket handshake, so its absence
means a non-browser client (a script, the tests), which could read the same data over HTTP.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit

from hil import version
from hil.dashboard.hub import CHARTS, SERIES, Hub

log = logging.getLogger("hil.dashboard")

#: the page's files (vendored, shipped as package data)
STATIC_DIR = Path(__file__).resolve().parent / "static"
#: default display (push) rate [1/s]
DEFAULT_DISPLAY_HZ = 10.0
#: how long the server waits for a new page's first ``view`` message [s]
FIRST_VIEW_WAIT_S = 1.0
#: names every server answers to (with its port), whatever address it listens on
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")
#: the listen addresses that mean "every interface"
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
#: the port a browser leaves out of ``Host`` for ``http://``
HTTP_DEFAULT_PORT = 80
#: WebSocket close code of a refused handshake (the server answers it with HTTP 403)
WS_POLICY_VIOLATION = 1008
#: refusals logged as warnings (the rest at debug level: a flood must not flood the log)
REFUSALS_LOGGED = 10


class DashboardError(RuntimeError):
    """The dashboard cannot start (port in use, bad address, ...); the message says what to do."""

    user_error = True


class Source(Protocol):
    """A data source (live Zenoh or a replay) as the server sees it."""

    def control(self, msg: dict[str, Any]) -> None: ...


def _split_host(value: str) -> tuple[str, int | None] | None:
    """``Host`` header ``"name:port"`` / ``"[v6]:port"`` / ``"name"`` -> (lower-case name,
    port or None); None if malformed. IPv6 names keep their brackets."""
    value = value.strip().lower()
    if value.startswith("["):
        name, sep, rest = value.partition("]")
        if not sep:
            return None
        name += "]"
    else:
        name, sep, rest = value.partition(":")
        rest = sep + rest
    if not name:
        return None
    if not rest:
        return name.rstrip("."), None
    if not rest.startswith(":") or not rest[1:].isdigit():
        return None
    return name.rstrip("."), int(rest[1:])


def _is_ip_literal(name: str) -> bool:
    try:
        ipaddress.ip_address(name[1:-1] if name.startswith("[") else name)
    except ValueError:
        return False
    return True


class HostGuard:
    """ASGI middleware: 403 unless ``Host`` names this server and any ``Origin`` is this same
    origin (the rules are in the module docstring).

    ``listen_host``: the address the socket is bound to; ``port``: its port; ``names``: more
    host names the server was asked to listen on (e.g. the ``--listen`` name).
    """

    def __init__(self, app: Any, listen_host: str, port: int, names: tuple[str, ...] = ()
                 ) -> None:
        self.app = app
        self.port = port
        self.any_ip = listen_host in WILDCARD_HOSTS
        allowed = {*LOOPBACK_NAMES, *(n.lower().rstrip(".") for n in names if n)}
        if not self.any_ip:
            allowed.add(f"[{listen_host.lower()}]" if ":" in listen_host else listen_host.lower())
        else:
            with contextlib.suppress(OSError):
                allowed.add(socket.gethostname().lower())
        self.allowed = frozenset(allowed)
        self.refused = 0  #: requests and WebSockets answered with 403

    def host_ok(self, host: str | None) -> bool:
        """True if a ``Host`` header value addresses this server."""
        parsed = _split_host(host or "")
        if parsed is None:
            return False
        name, port = parsed
        if (port if port is not None else HTTP_DEFAULT_PORT) != self.port:
            return False
        return name in self.allowed or (self.any_ip and _is_ip_literal(name))

    @staticmethod
    def origin_ok(origin: str | None, host: str | None) -> bool:
        """True if there is no ``Origin`` or it is the origin of ``host`` itself."""
        if origin is None:
            return True
        try:
            parts = urlsplit(origin.strip())
        except ValueError:
            return False
        return (parts.scheme in ("http", "https") and bool(parts.netloc) and host is not None
                and parts.netloc.lower() == host.strip().lower())

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers: dict[str, str] = {}
        for k, v in scope.get("headers", ()):
            headers.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
        host, origin = headers.get("host"), headers.get("origin")
        if self.host_ok(host) and self.origin_ok(origin, host):
            await self.app(scope, receive, send)
            return
        self.refused += 1
        log.log(logging.WARNING if self.refused <= REFUSALS_LOGGED else logging.DEBUG,
                "dashboard: refused %s %s (Host %r, Origin %r; %d refused so far)",
                scope["type"], scope.get("path"), host, origin, self.refused)
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": WS_POLICY_VIOLATION})
            return
        body = (b"403 forbidden: this dashboard answers only requests addressed to the host "
                b"and port it listens on, from its own page\n")
        await send({"type": "http.response.start", "status": 403,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: a free one); clear errors."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise DashboardError(f"cannot serve on {host}:{port}: unknown address ({exc}); use "
                             "--listen 127.0.0.1:8050") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        if exc.errno in (98, 48):  # EADDRINUSE (Linux, macOS)
            raise DashboardError(
                f"cannot serve on {host}:{port}: the port is already in use; choose another "
                f"with --listen {host}:PORT (port 0 picks a free one) or stop the program "
                "that uses it") from None
        raise DashboardError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None
    sock.setblocking(False)
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def _finite_query(value: str | None) -> float | None:
    if value is None or value == "":
        return None
    v = float(value)
    if not math.isfinite(v):
        raise ValueError("not finite")
    return v


def dumps(msg: Any) -> str:
    """Strict JSON (no NaN/inf); odd values are mapped to null by hil.common.jsonsafe."""
    try:
        return json.dumps(msg, allow_nan=False, separators=(",", ":"))
    except (ValueError, TypeError):
        from hil.common.jsonsafe import json_safe

        return json.dumps(json_safe(msg), allow_nan=False, separators=(",", ":"))


def init_message(hub: Hub, display_hz: float) -> dict[str, Any]:
    """The first message of every connection: what the page must build."""
    return {
        "type": "init", "version": version(), "window_s": hub.window_s,
        "history_s": hub.history_s, "display_hz": display_hz,
        "series": [{"name": s.name, "label": s.label, "unit": s.unit} for s in SERIES],
        "charts": [{"id": cid, "title": title, "unit": unit, "left": list(left),
                    "right": list(right)} for cid, title, unit, left, right in CHARTS],
    }


def make_app(hub: Hub, source: Source | None, display_hz: float = DEFAULT_DISPLAY_HZ) -> Any:
    """The Starlette application serving ``hub`` (``source`` gets the page's replay controls)."""
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    period = 1.0 / display_hz

    async def index(request: Any) -> Response:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def health(request: Any) -> Response:
        return JSONResponse(hub.health())

    async def export_csv(request: Any) -> Response:
        q = request.query_params
        machine = q.get("machine", "")
        try:
            x0, x1 = _finite_query(q.get("x0")), _finite_query(q.get("x1"))
        except ValueError:
            return PlainTextResponse("x0 and x1 must be finite numbers [s]", status_code=400)
        try:
            text = hub.export_csv(machine, x0, x1)
        except KeyError:
            return PlainTextResponse(f"no machine {machine!r}", status_code=404)
        lo = "start" if x0 is None else f"{x0:.2f}"
        hi = "end" if x1 is None else f"{x1:.2f}"
        name = f"swing-hil-{machine}-{lo}-{hi}s.csv".replace("/", "_")
        return Response(text, media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})

    async def ws_endpoint(websocket: WebSocket) -> None:
        await websocket.accept()
        client = hub.new_client()
        view = asyncio.Event()

        async def receive() -> None:
            while True:
                text = await websocket.receive_text()
                try:
                    msg = json.loads(text)
                except ValueError:
                    continue
                if not isinstance(msg, dict):
                    continue
                if msg.get("type") == "view" and isinstance(msg.get("columns"), (int, float)):
                    hub.set_columns(client, int(msg["columns"]))
                    view.set()
                elif msg.get("type") == "replay" and source is not None:
                    await asyncio.to_thread(source.control, msg)

        reader = asyncio.create_task(receive())
        try:
            await websocket.send_text(dumps(init_message(hub, display_hz)))
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(view.wait(), FIRST_VIEW_WAIT_S)
            connected = getattr(source, "page_connected", None)
            if connected is not None:  # a replay waiting for its first page starts now
                await asyncio.to_thread(connected)
            source_rev = -1
            while not reader.done():
                t0 = time.monotonic()
                hub.flush_pending()
                batch = []
                src = hub.source_message()
                if src["rev"] != source_rev:
                    source_rev = src["rev"]
                    batch.append(src)
                batch += hub.poll(client)
                if batch:  # one frame per push: the page applies it as a whole
                    await websocket.send_text(dumps(batch))
                await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))
        except (WebSocketDisconnect, RuntimeError):
            pass  # the page went away (RuntimeError: sent after close)
        finally:
            reader.cancel()
            with contextlib.suppress(BaseException):
                await reader

    routes = [
        Route("/", index),
        Route("/api/health", health),
        Route("/api/export.csv", export_csv),
        WebSocketRoute("/ws", ws_endpoint),
        Mount("/static", app=StaticFiles(directory=STATIC_DIR), name="static"),
    ]
    return Starlette(routes=routes)


class WebServer:
    """uvicorn serving the app on an already bound socket, in a thread of its own, behind a
    :class:`HostGuard` for the socket's address (plus ``host_names``)."""

    def __init__(self, app: Any, sock: socket.socket, host_names: tuple[str, ...] = ()) -> None:
        import uvicorn

        self.sock = sock
        self.url = url_of(sock)
        host, port = sock.getsockname()[:2]
        app = HostGuard(app, host, port, host_names)
        config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio",
                                lifespan="off", access_log=False)
        self.server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._run, name="dashboard-http", daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        try:
            self.server.run(sockets=[self.sock])  # not the main thread: no signal handlers
        except BaseException as exc:  # noqa: BLE001 - reported by start()/alive
            self.error = exc

    def start(self, timeout_s: float = 10.0) -> None:
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise DashboardError(f"the web server did not start: {self.error or 'timeout'}")
            time.sleep(0.02)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        self.server.should_exit = True
        if self._thread.ident is not None:  # started
            self._thread.join(timeout=timeout_s)
        with contextlib.suppress(OSError):
            self.sock.close()


def run_dashboard(
    sock: socket.socket,
    hub: Hub,
    source: Any,
    stop: threading.Event,
    *,
    display_hz: float = DEFAULT_DISPLAY_HZ,
    duration_s: float | None = None,
    on_ready: Callable[[str], None] | None = None,
    host_names: tuple[str, ...] = (),
) -> None:
    """Serve ``hub`` on ``sock`` with ``source`` (a started LiveSource or ReplayPlayer is
    stopped here) until ``stop`` is set or ``duration_s`` [s] has passed; ``host_names``: the
    names it was asked to listen on (accepted in ``Host`` besides the socket's address)."""
    server = WebServer(make_app(hub, source, display_hz), sock, host_names)
    try:
        source.start()
        server.start()
        if on_ready is not None:
            on_ready(server.url)
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set() and server.alive:
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.2)
        if not server.alive and server.error is not None:
            raise DashboardError(f"the web server stopped: {server.error}")
    finally:
        server.stop()
        source.stop()
