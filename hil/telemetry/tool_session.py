"""The Zenoh session a telemetry tool (watch, record, status) opens: peer mode, and an
endpoint is required (multicast discovery is off; docs/telemetry.md: Zenoh configuration)."""

from __future__ import annotations

from typing import Any

from hil.telemetry.zenoh_config import ZenohConfigError, ZenohOptions, open_session


def open_tool_session(opts: ZenohOptions) -> Any:
    """A peer session to where ``opts`` says; a ZenohConfigError when it says nowhere."""
    if opts.config_file is None and not opts.connect and not opts.listen:
        raise ZenohConfigError(
            "say where the controller is: --connect tcp/127.0.0.1:PORT (or --listen ENDPOINT "
            "for the controller to connect to, or --zenoh-config FILE); multicast discovery "
            "is off")
    return open_session(opts, default_mode="peer")
