"""The web server on a real socket, driven without a browser: a WebSocket client gets the
init message, the decimated window, the replay controls work over the socket, the CSV
export and the static files are served, and the page loads nothing from elsewhere."""

from __future__ import annotations

import json
import re
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from websockets.sync.client import connect

from hil.dashboard.hub import CHARTS, SERIES, Hub
from hil.dashboard.recording import ReplayPlayer, load_replay
from hil.dashboard.server import (
    STATIC_DIR,
    DashboardError,
    WebServer,
    bind_socket,
    make_app,
)
from tests.hil.dashboard import synth
from tests.hil.dashboard.test_hub import Page


@pytest.fixture()
def served(tmp_path: Path) -> Iterator[tuple[str, Hub, ReplayPlayer]]:
    rec = synth.write_jsonl(tmp_path / "r.jsonl", synth.records(600))
    hub = Hub()
    player = ReplayPlayer(hub, load_replay(rec, synth.write_jsonl(tmp_path / "e.jsonl",
                                                                  synth.events())),
                          paused=True)
    server = WebServer(make_app(hub, player, display_hz=20.0), bind_socket("127.0.0.1", 0))
    player.start()
    server.start()
    try:
        yield server.url, hub, player
    finally:
        server.stop()
        player.stop()


def _get(url: str) -> tuple[int, dict[str, str], bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def _receive_until(ws: Any, page: Page, done: Any, timeout_s: float = 20.0) -> list[dict]:
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = json.loads(ws.recv(timeout=timeout_s))
        assert isinstance(frame, list), "after init, every frame is one push: a list"
        page.apply(frame)  # a whole push, as the page does
        seen += frame
        if any(done(msg) for msg in frame):
            return seen
    raise AssertionError(f"not done after {timeout_s} s; last messages {seen[-3:]}")


def test_a_websocket_client_gets_the_window_and_drives_the_replay(served: tuple) -> None:
    url, _, player = served
    ws_url = url.replace("http://", "ws://") + "ws"
    with connect(ws_url, open_timeout=10) as ws:
        init = json.loads(ws.recv(timeout=10))
        assert init["type"] == "init" and init["window_s"] == 30.0
        assert [s["name"] for s in init["series"]] == [s.name for s in SERIES]
        assert [c["id"] for c in init["charts"]] == [c[0] for c in CHARTS]
        ws.send(json.dumps({"type": "view", "columns": 300}))  # 0.1 s per column
        ws.send(json.dumps({"type": "replay", "action": "step", "records": 1000}))
        page = Page()
        _receive_until(ws, page, lambda m: m["type"] == "source" and m["source"]["finished"])
        _receive_until(ws, page, lambda m: len(page.x) and page.x[-1] >= 599 * synth.DT - 1e-9)
        assert 30 <= len(page.x) <= 2 * 30 + 1  # 3 s in 0.1 s columns, min and max each
        assert max(v for v in page.y["e_w"] if v is not None) == synth.SPIKE_E_W
        _receive_until(ws, page, lambda m: m["type"] == "markers" and any(
            mk["kind"] == "stop" for mk in page.markers.values()))
        kinds = sorted(mk["kind"] for mk in page.markers.values())
        assert kinds == ["reject", "start", "state", "state", "stop"]
        # restart over the socket: the page is told to start over
        ws.send(json.dumps({"type": "replay", "action": "restart"}))
        _receive_until(ws, page, lambda m: m["type"] == "data" and m["reset"])
        assert page.x == []
        assert player.position == 0
        ws.send("not json")  # ignored, the connection stays
        ws.send(json.dumps({"type": "replay", "action": "step", "seconds": 1.0}))
        _receive_until(ws, page, lambda m: len(page.x) and page.x[-1] >= 1.0 - 1e-9)


def test_the_csv_export_and_the_health_summary(served: tuple) -> None:
    url, _, player = served
    player.step(records=600)
    status, headers, body = _get(url + "api/export.csv?machine=r&x0=0.5&x1=1")
    assert status == 200 and headers["content-type"].startswith("text/csv")
    assert 'filename="swing-hil-r-0.50-1.00s.csv"' in headers["content-disposition"]
    lines = body.decode().splitlines()
    assert lines[0].startswith("x_s,seq,t_mono,t_wall,state,")
    assert len(lines) == 1 + 101
    assert _get(url + "api/export.csv?machine=nobody")[0] == 404
    assert _get(url + "api/export.csv?machine=r&x0=nan")[0] == 400
    status, _, body = _get(url + "api/health")
    health = json.loads(body)
    assert health["machines"]["r"]["records"] == 600
    assert health["source"]["mode"] == "replay"


def test_the_page_and_every_file_it_loads_are_served_from_here(served: tuple) -> None:
    url, _, _ = served
    status, _, body = _get(url)
    html = body.decode()
    assert status == 200 and "<title>swing-hil dashboard</title>" in html
    refs = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert refs, "the page loads scripts and styles"
    for ref in refs:
        assert not re.match(r"^(https?:)?//", ref), f"{ref} would need the internet"
        if ref.startswith("data:"):
            continue
        assert _get(url + ref)[0] == 200, ref
    for name in ("dashboard.js", "dashboard.css"):
        text = (STATIC_DIR / name).read_text()
        assert not re.search(r"(?:url\(|import\s|fetch\()\s*['\"]?(https?:)?//", text), name


def test_a_port_in_use_and_a_bad_address_are_clear_errors() -> None:
    sock = bind_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    try:
        with pytest.raises(DashboardError, match=r"already in use.*--listen 127\.0\.0\.1:PORT"):
            bind_socket("127.0.0.1", port)
    finally:
        sock.close()
    # an address this machine does not have (TEST-NET-1: bind fails, nothing is sent)
    with pytest.raises(DashboardError, match=r"cannot serve on 192\.0\.2\.1:0"):
        bind_socket("192.0.2.1", 0)


def test_a_replay_waiting_for_its_page_starts_when_it_connects(tmp_path: Path) -> None:
    rec = synth.write_jsonl(tmp_path / "r.jsonl", synth.records(600))
    hub = Hub()
    player = ReplayPlayer(hub, load_replay(rec), speed=100.0, wait_for_page=True)
    server = WebServer(make_app(hub, player, display_hz=20.0), bind_socket("127.0.0.1", 0))
    player.start()
    server.start()
    try:
        time.sleep(0.5)  # 0.5 s at 100x would be the whole 3 s recording
        assert player.position == 0 and hub.source_info["waiting_for_page"]
        with connect(server.url.replace("http://", "ws://") + "ws", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "init"
            ws.send(json.dumps({"type": "view", "columns": 300}))
            page = Page()
            _receive_until(ws, page, lambda m: m["type"] == "source"
                           and m["source"]["finished"])
            assert player.position == 600
            assert page.x[0] == pytest.approx(0.0)  # the page saw it from the start
    finally:
        server.stop()
        player.stop()


def test_every_route_of_the_app_is_documented() -> None:
    doc = (Path(__file__).resolve().parents[3] / "docs" / "dashboard.md").read_text()
    table = doc.split("## HTTP endpoints", 1)[1].split("\n## ", 1)[0]
    paths = [r.path for r in make_app(Hub(), None).routes]
    assert {"/", "/ws", "/api/health", "/api/export.csv", "/static"} <= set(paths)
    for path in paths:
        assert f" {path}" in table, f"{path} is not in docs/dashboard.md's HTTP endpoints"
