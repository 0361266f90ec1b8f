"""Fixtures of the dashboard tests: a ``hil dashboard`` subprocess and a headless Chromium.

The browser is Debian's ``/usr/bin/chromium`` (``apt-get install chromium``; .ci/run installs
it), driven by Playwright for Python with ``executable_path`` — Playwright's own browser
download (``playwright install``) is never used. Tests that need it skip with that reason
when it is missing. Every address used is on 127.0.0.1.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
CHROMIUM = Path(os.environ.get("HIL_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
SKIP_NO_CHROMIUM = (
    f"needs Debian's chromium at {CHROMIUM} (apt-get install -y --no-install-recommends "
    "chromium; .ci/run installs it) and playwright (pip install -e '.[test]'); "
    "never 'playwright install'")


def browser_available() -> bool:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return CHROMIUM.exists()


class Dashboard:
    """A running ``hil dashboard`` subprocess (its URL, output so far)."""

    def __init__(self, proc: subprocess.Popen[str], url: str, lines: queue.Queue[str]) -> None:
        self.proc = proc
        self.url = url
        self._lines = lines

    def stop(self) -> tuple[int, str]:
        """SIGINT (Ctrl-C), then the exit code and stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return self.proc.returncode, err


@pytest.fixture()
def dashboard() -> Iterator[Callable[..., Any]]:
    """``with dashboard(args) as d:`` runs ``hil dashboard ARGS --listen 127.0.0.1:0``; on
    exit it is stopped with SIGINT and must exit 0 (a clean stop)."""
    started: list[Dashboard] = []

    @contextmanager
    def run(args: list[str]) -> Iterator[Dashboard]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "dashboard", *args, "--listen", "127.0.0.1:0"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines: queue.Queue[str] = queue.Queue()

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.put(line)

        threading.Thread(target=pump, daemon=True).start()
        try:
            line = lines.get(timeout=60)
        except queue.Empty:
            proc.kill()
            raise AssertionError(f"no URL from hil dashboard: {proc.communicate()[1]}") from None
        m = re.match(r"dashboard: (http://127\.0\.0\.1:\d+/)", line)
        if not m:
            proc.kill()
            raise AssertionError(f"unexpected first line {line!r}: {proc.communicate()[1]}")
        d = Dashboard(proc, m.group(1), lines)
        started.append(d)
        yield d
        code, err = d.stop()
        assert code == 0, f"hil dashboard exited {code}: {err}"

    yield run
    for d in started:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A headless Chromium (a fresh profile) as a Playwright persistent context."""
    if not browser_available():
        pytest.skip(SKIP_NO_CHROMIUM)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS, headless=True, viewport={"width": 1500, "height": 1150},
            accept_downloads=True)
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture()
def page(browser: Any) -> Iterator[Any]:
    """A new tab; ``page.requests`` lists every URL it asked for, ``page.errors`` its
    JavaScript errors (both checked by the tests)."""
    pg = browser.new_page()
    pg.requests = []
    pg.errors = []
    pg.on("request", lambda r: pg.requests.append(r.url))
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    try:
        yield pg
    finally:
        pg.close()
