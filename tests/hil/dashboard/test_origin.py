"""The dashboard answers only requests addressed to it, from its own page: a foreign ``Host``
(DNS rebinding) gets 403 on every route, a foreign page's WebSocket is refused, the same
origin works. A real server on 127.0.0.1, raw HTTP so every header is the test's choice."""

from __future__ import annotations

import http.client
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from hil.dashboard.hub import Hub
from hil.dashboard.recording import ReplayPlayer, load_replay
from hil.dashboard.server import HostGuard, WebServer, bind_socket, make_app
from tests.hil.dashboard import synth

ROUTES = ("/", "/api/health", "/api/export.csv?machine=r", "/static/dashboard.js", "/ws",
          "/nothing-here")


class Controls(ReplayPlayer):
    """A replay that also remembers every control message it got."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.got: list[dict[str, Any]] = []

    def control(self, msg: dict[str, Any]) -> None:
        self.got.append(msg)
        super().control(msg)


@pytest.fixture()
def server(tmp_path: Path) -> Iterator[tuple[int, Controls]]:
    rec = synth.write_jsonl(tmp_path / "r.jsonl", synth.records(100))
    hub = Hub()
    player = Controls(hub, load_replay(rec, None), paused=True)
    web = WebServer(make_app(hub, player, display_hz=20.0), bind_socket("127.0.0.1", 0))
    player.start()
    web.start()
    try:
        yield web.sock.getsockname()[1], player
    finally:
        web.stop()
        player.stop()


def _get(port: int, path: str, headers: dict[str, str]) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", path, skip_host=True)
        for k, v in headers.items():
            conn.putheader(k, v)
        conn.endheaders()
        resp = conn.getresponse()
        resp.read()
        return resp.status
    finally:
        conn.close()


def _ws_handshake(port: int, host: str, origin: str | None) -> int:
    """The HTTP status a WebSocket handshake on /ws gets (101: accepted)."""
    lines = ["GET /ws HTTP/1.1", f"Host: {host}", "Upgrade: websocket", "Connection: Upgrade",
             "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        status_line = s.makefile("rb").readline().decode()
    return int(status_line.split()[1])


@pytest.mark.parametrize("path", ROUTES)
def test_a_foreign_host_gets_403_on_every_route(server: tuple, path: str) -> None:
    port, _ = server
    for host in ("evil.example.com", f"evil.example.com:{port}", f"127.0.0.1:{port + 1}",
                 "127.0.0.1", f"localhost.evil.example.com:{port}", "", f"[::2]:{port}"):
        assert _get(port, path, {"Host": host}) == 403, host
    assert _get(port, path, {}) in (400, 403)  # no Host at all (the HTTP parser: 400)


@pytest.mark.parametrize("name", ["127.0.0.1", "localhost", "LOCALHOST", "[::1]"])
def test_the_names_it_listens_on_are_served(server: tuple, name: str) -> None:
    port, _ = server
    assert _get(port, "/api/health", {"Host": f"{name}:{port}"}) == 200
    assert _get(port, "/", {"Host": f"{name}:{port}",
                            "Origin": f"http://{name}:{port}"}) == 200


def test_a_foreign_origin_gets_403_even_with_the_right_host(server: tuple) -> None:
    port, _ = server
    host = f"127.0.0.1:{port}"
    for origin in ("http://evil.example.com", f"http://localhost:{port}", "null",
                   f"http://127.0.0.1:{port + 1}", f"file://{host}"):
        assert _get(port, "/api/export.csv?machine=r", {"Host": host, "Origin": origin}) == 403
        assert _ws_handshake(port, host, origin) == 403, origin
    assert _ws_handshake(port, f"evil.example.com:{port}", f"http://evil.example.com:{port}") \
        == 403


def test_a_cross_origin_websocket_cannot_drive_the_replay(server: tuple) -> None:
    port, player = server
    with pytest.raises(InvalidStatus) as exc, connect(
            f"ws://127.0.0.1:{port}/ws", origin="http://evil.example.com",
            open_timeout=10) as ws:
        ws.send(json.dumps({"type": "replay", "action": "step", "records": 10}))
    assert exc.value.response.status_code == 403
    assert player.got == []


@pytest.mark.parametrize("origin", ["same", None])
def test_a_same_origin_or_non_browser_websocket_works(server: tuple, origin: str | None
                                                      ) -> None:
    port, player = server
    url = f"ws://127.0.0.1:{port}/ws"
    kwargs = {"origin": f"http://127.0.0.1:{port}"} if origin == "same" else {}
    with connect(url, open_timeout=10, **kwargs) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "init"
        ws.send(json.dumps({"type": "replay", "action": "step", "records": 10}))
        ws.recv(timeout=10)
    assert any(m.get("action") == "step" for m in player.got)


def test_every_interface_accepts_ip_literals_and_the_host_name_only() -> None:
    guard = HostGuard(None, "0.0.0.0", 8050)
    assert guard.host_ok("192.168.1.20:8050") and guard.host_ok("[fe80::1]:8050")
    assert guard.host_ok(f"{socket.gethostname()}:8050")
    assert not guard.host_ok("evil.example.com:8050")
    assert not guard.host_ok("192.168.1.20:8051")
    named = HostGuard(None, "10.0.0.5", 80, ("bench-pc.lan",))
    assert named.host_ok("bench-pc.lan") and named.host_ok("10.0.0.5:80")
    assert not named.host_ok("10.0.0.6") and not named.host_ok("bench-pc.lan:8080")
