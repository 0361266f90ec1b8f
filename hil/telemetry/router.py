"""``hil telemetry router``: a Zenoh router (a session in mode ``router``) for many
machines (docs/telemetry.md: many machines, a router)."""

from __future__ import annotations

import threading
import time
from typing import Any

from hil.telemetry.zenoh_config import ZenohConfigError, ZenohOptions, open_session


def run_router(opts: ZenohOptions, *, duration_s: float | None = None,
               console: Any | None = None, stop: threading.Event | None = None) -> int:
    """Run a Zenoh router (a session opened in mode ``router``) until ``stop`` is set."""
    from rich.console import Console

    from hil.telemetry.zenoh_config import build_config_dict, describe, iter_endpoints

    con = console or Console(stderr=True)
    cfg = build_config_dict(opts, default_mode="router")
    if not list(iter_endpoints(cfg, "listen")):
        raise ZenohConfigError("a router needs a listen endpoint, e.g. --listen "
                               "tcp/127.0.0.1:7447 or --zenoh-config "
                               "hil/configs/zenoh-router-loopback.json5")
    stop = stop or threading.Event()
    session = open_session(opts, default_mode="router")
    try:
        con.print(f"zenoh router running ({describe(cfg)}); Ctrl-C to stop")
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.2)
    finally:
        session.close()
    return 0
