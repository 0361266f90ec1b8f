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
  count) and ``{"type": "replay", "action": ...}``;
- ``GET /api/export.csv?machine=ID&x0=S&x1=S``: the raw rows of that window as CSV;
- ``GET /api/health``: a JSON summary (machines, record counts, source).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from hil import version
from hil.dashboard.hub import CHARTS, SERIES, Hub

log = logging.getLogger("hil.dashboard")

#: the page's files (vendored, shipped as package data)
STATIC_DIR = Path(__file__).resolve().parent / "static"
#: default display (push) rate [1/s]
DEFAULT_DISPLAY_HZ = 10.0
#: how long the server waits for a new page's first ``view`` message [s]
FIRST_VIEW_WAIT_S = 1.0


class DashboardError(RuntimeError):
    """The dashboard cannot start (port in use, bad address, ...); the message says what to do."""

    user_error = True


class Source(Protocol):
    """A data source (live Zenoh or a replay) as the server sees it."""

    def control(self, msg: dict[str, Any]) -> None: ...


def parse_listen(text: str) -> tuple[str, int]:
    """``"127.0.0.1:8050"`` / ``"[::1]:8050"`` / ``"localhost:0"`` -> (host, port)."""
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        ok = bool(sep) and rest.startswith(":")
        port_s = rest[1:]
    else:
        host, sep, port_s = text.rpartition(":")
        ok = bool(sep)
    if not ok or not host:
        raise ValueError(f"expected HOST:PORT, e.g. 127.0.0.1:8050, got {text!r}")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"port {port_s!r} is not a number (in {text!r})") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} is outside 0..65535")
    return host, port


def is_loopback_host(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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
    """Strict JSON (no NaN/inf); odd values are mapped to null by hil.jsonsafe."""
    try:
        return json.dumps(msg, allow_nan=False, separators=(",", ":"))
    except (ValueError, TypeError):
        from hil.jsonsafe import json_safe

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
    """uvicorn serving the app on an already bound socket, in a thread of its own."""

    def __init__(self, app: Any, sock: socket.socket) -> None:
        import uvicorn

        self.sock = sock
        self.url = url_of(sock)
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
) -> None:
    """Serve ``hub`` on ``sock`` with ``source`` (a started LiveSource or ReplayPlayer is
    stopped here) until ``stop`` is set or ``duration_s`` [s] has passed."""
    server = WebServer(make_app(hub, source, display_hz), sock)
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
