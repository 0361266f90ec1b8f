"""The dashboard in a real browser (headless Chromium driven by Playwright).

- live: during a lockstep ``hil demo`` with telemetry, the page connects, the charts receive
  data, the state shows ACTIVE, the status queryable's configuration is shown, a SAFE event
  injected by the test appears on the timeline; a screenshot is saved (and written to
  ``$HIL_DASHBOARD_SCREENSHOT`` when set: tools/dashboard-screenshot makes docs/img/ with it);
- several machines: two publishers, two tabs, each with its own charts and status;
- no peer: the page says that nothing is reachable at the endpoint and what to check;
- replay: from a recording alone (no Zenoh peer anywhere), the single-tick spike survives the
  decimation into the chart, the state band and markers are right, pause freezes the charts,
  stepping and restarting work, and "export" downloads the raw CSV and a PNG.

Every request the page makes must go to the dashboard itself (the page works offline).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.record import make_event
from hil.telemetry.service import free_loopback_port
from hil.telemetry.zenoh_config import ZenohOptions, build_config, open_session
from tests.hil.dashboard import synth
from tests.hil.dashboard.conftest import REPO, SKIP_NO_CHROMIUM, browser_available

pytestmark = [pytest.mark.skipif(not browser_available(), reason=SKIP_NO_CHROMIUM),
              pytest.mark.slow]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
WAIT_MS = 60_000  # generous: CI machines are shared; no timing is asserted


def js(page: Any, expr: str) -> Any:
    return page.evaluate(f"() => {expr}")


def wait(page: Any, expr: str, timeout_ms: int = WAIT_MS) -> None:
    """Until the JavaScript ``expr`` is true (a TypeError while things load counts as no)."""
    page.wait_for_function(
        f"() => {{ try {{ return !!({expr}); }} catch (e) {{ return false; }} }}",
        timeout=timeout_ms)


def wait_while_running(page: Any, expr: str, proc: subprocess.Popen[str]) -> None:
    """:func:`wait`, failing at once (with its stderr) if ``proc`` exits with an error."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    deadline = time.monotonic() + WAIT_MS / 1e3
    while True:
        try:
            wait(page, expr, timeout_ms=1000)
            return
        except PlaywrightTimeout:
            if proc.poll() not in (None, 0):
                raise AssertionError(f"exited {proc.returncode}: {proc.communicate()[1]}"
                                     ) from None
            if time.monotonic() > deadline:
                raise


def chart_len(page: Any, mid: str, chart: int = 0) -> int:
    return js(page, f"dash.machines[{json.dumps(mid)}].charts[{chart}].u.data[0].length")


def assert_local_only(page: Any, url: str) -> None:
    base = url.rstrip("/")
    foreign = [u for u in page.requests
               if not (u.startswith(base) or u.startswith(("data:", "blob:")))]
    assert not foreign, f"the page asked for something elsewhere: {foreign}"
    assert not page.errors, page.errors


def test_live_demo_with_an_injected_safe_event(dashboard: Any, page: Any,
                                               tmp_path: Path) -> None:
    zport, inject_port = free_loopback_port(), free_loopback_port()
    demo = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "demo", "--lockstep", "--quiet",
         "--zenoh-listen", f"tcp/127.0.0.1:{zport}", "--out", str(tmp_path / "run"),
         "--wait-for-subscriber", "60"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    try:
        time.sleep(0.5)  # the demo's session listens before the dashboard connects
        with dashboard(["--connect", f"tcp/127.0.0.1:{zport}",
                        "--zenoh-listen", f"tcp/127.0.0.1:{inject_port}"]) as d:
            page.goto(d.url)
            mid = "excavator-1"
            wait_while_running(page, f"dash.machines['{mid}'].charts[0].u.data[0].length > 10",
                               demo)
            wait(page, f"dash.machines['{mid}'].counters.state === 'ACTIVE'")
            badge = page.locator(f"section[data-machine='{mid}'] .state-badge")
            assert badge.inner_text() == "ACTIVE"
            assert "ACTIVE" in js(page, f"dash.machines['{mid}'].states.map(s => s[1])")
            wait(page, f"dash.machines['{mid}'].status.config.controller === 'arc'")

            # the test injects a SAFE event: a second publisher on the same key
            session = open_session(ZenohOptions(connect=(f"tcp/127.0.0.1:{inject_port}",)))
            pub = session.declare_publisher(key_for(mid, TelemetryPublisher.EVENTS))
            deadline = time.monotonic() + 20
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.02)
            assert pub.matching_status.matching, "the dashboard's event subscriber"
            pub.put(json.dumps(make_event(99, time.monotonic(), time.time(), "state", {
                "old": "ACTIVE", "new": "SAFE", "reason": "injected by the test",
                "faults": 0})))
            wait(page, f"[...dash.machines['{mid}'].markers.values()].some("
                       "m => m.new === 'SAFE' && m.detail.reason === 'injected by the test')")
            events = page.locator(f"section[data-machine='{mid}'] .events li")
            assert any("ACTIVE→SAFE: injected by the test" in t for t in events.all_inner_texts())

            assert demo.wait(timeout=120) == 0, demo.communicate()[1]
            # every record arrived, or the publisher counted it as dropped (on a loaded machine
            # its bounded queue drops rather than slow the loop): the last one, seq 2000, is in
            # and the dashboard saw exactly the publisher's drops as gaps
            c = f"dash.machines['{mid}'].counters"
            wait(page, f"{c}.seq === 2000 && {c}.records + {c}.missing === 2001 && "
                       f"{c}.missing === ({c}.dropped || 0)")
            wait(page, f"[...dash.machines['{mid}'].markers.values()].some(m => m.kind === 'stop')")
            time.sleep(0.3)  # one more frame
            lengths = js(page, f"dash.machines['{mid}'].charts.map(c => c.u.data[0].length)")
            assert len(lengths) == 6 and len(set(lengths)) == 1  # every chart, timing too
            assert 100 < lengths[0] < 2001  # a 10 s swing, decimated to the plot's width
            ys = js(page, f"dash.machines['{mid}'].charts[0].u.data[1]")
            assert max(v for v in ys if v is not None) > 0.4  # ω of the paper's swing
            shot = tmp_path / "dashboard-live.png"
            page.screenshot(path=str(shot), full_page=True)
            assert shot.read_bytes()[:8] == PNG_SIGNATURE
            target = os.environ.get("HIL_DASHBOARD_SCREENSHOT")
            if target:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(shot, target)
            assert_local_only(page, d.url)
    finally:
        if session is not None:
            session.close()
        if demo.poll() is None:
            demo.kill()
            demo.communicate()


def test_no_peer_says_so_on_the_page(dashboard: Any, page: Any) -> None:
    port = free_loopback_port()  # nobody listens there
    with dashboard(["--connect", f"tcp/127.0.0.1:{port}"]) as d:
        page.goto(d.url)
        wait(page, "dash.connected && dash.source.mode === 'live' && dash.source.peers === 0")
        notice = page.locator("#notice")
        wait(page, "!document.querySelector('#notice').hidden")
        text = notice.inner_text()
        assert f"not connected: no Zenoh peer reachable at connect tcp/127.0.0.1:{port}" in text
        assert "hil demo" in text
        assert_local_only(page, d.url)


def test_two_machines_get_two_tabs(dashboard: Any, page: Any) -> None:
    pubs = []
    try:
        endpoints = []
        for mid in ("exc-a", "exc-b"):
            ep = f"tcp/127.0.0.1:{free_loopback_port()}"
            endpoints += ["--connect", ep]
            status = {"state": "ACTIVE", "config": {"controller": f"test-{mid}"},
                      "counters": {"overruns": 7}}
            pubs.append(TelemetryPublisher.open(build_config(ZenohOptions(listen=(ep,))), mid,
                                                lambda s=status: s, queue_size=1000))
        with dashboard(endpoints) as d:
            for pub in pubs:
                assert pub.wait_for_subscriber(timeout_s=30)
            for scale, pub in enumerate(pubs, start=1):
                pub.publish_event("start", state="INIT")
                for rec in synth.records(400):
                    rec["omega"] *= scale
                    pub.publish(rec)
                assert pub.flush(10)
            page.goto(d.url)
            wait(page, "document.querySelectorAll('#tabs button').length === 2")
            assert sorted(page.locator("#tabs button").all_inner_texts()) == ["exc-a", "exc-b"]
            wait(page, "dash.machines['exc-a'].charts[0].u.data[0].length > 0")
            page.locator("#tabs button", has_text="exc-b").click()
            wait(page, "dash.active === 'exc-b' && dash.machines['exc-b'].charts.length === 6"
                       " && dash.machines['exc-b'].charts[0].u.data[0].length > 0")
            assert page.locator("section[data-machine='exc-a']").is_hidden()
            assert page.locator("section[data-machine='exc-b']").is_visible()
            wait(page, "dash.machines['exc-b'].status.config.controller === 'test-exc-b'")
            panel = page.locator("section[data-machine='exc-b'] .panel").inner_text()
            assert "test-exc-b" in panel
            ya = js(page, "dash.machines['exc-a'].y.omega.filter(v => v !== null)")
            yb = js(page, "dash.machines['exc-b'].y.omega.filter(v => v !== null)")
            assert max(yb) == pytest.approx(2 * max(ya), rel=0.05)
            assert_local_only(page, d.url)
    finally:
        for pub in pubs:
            pub.close()


def test_replay_alone_charts_pause_step_and_export(dashboard: Any, page: Any,
                                                   tmp_path: Path) -> None:
    rec = synth.write_jsonl(tmp_path / "swing.jsonl", synth.records(600))
    ev = synth.write_jsonl(tmp_path / "swing-events.jsonl", synth.events())
    mid = "swing"
    m = f"dash.machines['{mid}']"
    with dashboard(["--replay", str(rec), "--events", str(ev), "--speed", "10"]) as d:
        page.goto(d.url)
        wait(page, f"dash.source.finished && {m}.charts[0].u.data[0].length > 0 && "
                   f"Math.abs({m}.charts[0].u.data[0].at(-1) - {599 * synth.DT}) < 1e-9")
        n = chart_len(page, mid)
        assert 50 <= n < 600  # 600 ticks in far fewer pixel columns
        e_w = js(page, f"{m}.charts[1].u.data[1]")
        assert max(v for v in e_w if v is not None) == synth.SPIKE_E_W  # the one-tick spike
        wait(page, f"{m}.states.map(s => s[1]).join() === 'ACTIVE,SAFE,ACTIVE'")
        wait(page, f"{m}.markers.size === 5")
        markers = js(page, f"[...{m}.markers.values()].map(k => [k.kind, k.new, k.source])")
        assert sorted(map(tuple, markers)) == sorted([
            ("start", None, "controller"), ("reject", None, "records"),
            ("state", "SAFE", "both"), ("state", "ACTIVE", "both"),
            ("stop", None, "controller")])
        assert page.locator(".state-badge").inner_text() == "ACTIVE"
        assert "replay: a recording has no status queryable" in page.locator(".status").inner_text()
        page.screenshot(path=str(tmp_path / "dashboard-replay.png"), full_page=True)

        # export this window: the raw rows as CSV, the charts as PNG
        with page.expect_download() as dl:
            page.click("#export-csv")
        with open(dl.value.path(), encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 600  # every tick of the window, not the decimated points
        assert max(float(r["e_w"]) for r in rows) == synth.SPIKE_E_W
        with page.expect_download() as dl:
            page.click("#export-png")
        png = Path(dl.value.path()).read_bytes()
        assert png[:8] == PNG_SIGNATURE and len(png) > 20_000
        assert dl.value.suggested_filename == "swing-hil-swing-0.00-30.00s.png"

        # pause freezes the charts while data goes on arriving (here: the replay restarted)
        page.click("#pause")
        assert page.locator("#pause").inner_text() == "Resume view"
        n = chart_len(page, mid)
        page.click("#rp-restart")
        wait(page, f"dash.source.position === 0 && {m}.x.length === 0")
        page.click("#rp-step")
        wait(page, f"dash.source.position === 1 && {m}.x.length === 1")
        page.click("#rp-step-s")
        wait(page, f"dash.source.position === 201 && {m}.x.at(-1) >= 1.0 - 1e-9")
        assert chart_len(page, mid) == n  # still the frozen window
        page.click("#pause")  # resume: the charts show what is there now
        wait(page, f"{m}.charts[0].u.data[0].length === {m}.x.length && "
                   f"{m}.charts[0].u.data[0].at(-1) >= 1.0 - 1e-9")
        assert "paused" in page.locator("#rp-pos").inner_text()

        # and play at 10x to the end again
        page.click(".rp-speed[data-speed='10']")
        page.click("#rp-play")
        wait(page, f"dash.source.finished && dash.source.speed === 10 && "
                   f"Math.abs({m}.charts[0].u.data[0].at(-1) - {599 * synth.DT}) < 1e-9")
        assert_local_only(page, d.url)
