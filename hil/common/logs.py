"""Logging for the service processes: structured lines, and warnings that cannot flood.

:func:`setup_logging` gives one line per event, ``key=value`` friendly. :class:`RateLimited`
logs a repeating problem at most once per period per key, with the count of what it held
back (a dead bus would otherwise write 200 warnings a second).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable

FORMAT = "%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s"


class _StderrHandler(logging.StreamHandler):
    """A stream handler that writes to whatever ``sys.stderr`` is when a record is emitted.

    ``logging.basicConfig(stream=sys.stderr)`` binds the stream object of the moment: a
    command run in-process (tests, an embedding program) that later swaps or closes that
    object would then log into a closed file ("--- Logging error ---" tracebacks)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:  # StreamHandler.__init__ assigns it
        pass


def setup_logging(level: str = "INFO") -> None:
    """Root logger: one line per record on the current ``sys.stderr`` at ``level``."""
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(FORMAT, datefmt="%Y-%m-%dT%H:%M:%S"))
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        handlers=[handler], force=True)


class RateLimited:
    """``warning(key, msg, *args)``: at most one line per ``period_s`` per key; the next line
    says how many were suppressed. ``clock`` is injectable for tests."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.period_s = period_s
        self.clock = clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def log(self, level: int, key: str, msg: str, *args: object) -> bool:
        """Log (True) or count it as suppressed (False)."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        held = self._held.pop(key, 0)
        self._last[key] = now
        if held:
            msg = f"{msg} ({held} more like it in the last {now - last:.1f} s)"  # type: ignore[operator]
        self.logger.log(level, msg, *args)
        return True

    def warning(self, key: str, msg: str, *args: object) -> bool:
        return self.log(logging.WARNING, key, msg, *args)

    def error(self, key: str, msg: str, *args: object) -> bool:
        return self.log(logging.ERROR, key, msg, *args)
