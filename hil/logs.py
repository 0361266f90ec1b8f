"""Structured logs for the service processes: one line per event, ``key=value`` friendly."""

from __future__ import annotations

import logging
import sys

FORMAT = "%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO), format=FORMAT,
        datefmt="%Y-%m-%dT%H:%M:%S", stream=sys.stderr, force=True,
    )
