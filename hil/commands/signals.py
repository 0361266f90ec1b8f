"""The one way ``hil`` commands react to SIGINT and SIGTERM: stop cleanly, keep what was done.

:class:`StopSignals` installs handlers (main thread only) that set a :class:`threading.Event`
and remember the signal; the run loops watch the event and end at their next step, the
command writes what it has (``"complete": false``) and exits with ``128 + signal``
(130 for SIGINT, 143 for SIGTERM), the shell convention. A second signal while results are
being written is remembered too but does not interrupt the writing.
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType, TracebackType

log = logging.getLogger("hil")

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: while active, SIGINT/SIGTERM set :attr:`event` (see module doc)."""

    def __init__(self, *events: threading.Event) -> None:
        self.event = threading.Event()
        self._also = events
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def add(self, event: threading.Event) -> None:
        """Also set ``event`` on a signal (for loops created after the handlers)."""
        self._also = (*self._also, event)
        if self.event.is_set():
            event.set()

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
            log.info("signal %s: stopping", signal.Signals(signum).name)
        self.event.set()
        for e in self._also:
            e.set()

    @property
    def stopped(self) -> bool:
        return self.event.is_set()

    @property
    def exit_code(self) -> int:
        """``128 + signal`` after a signal, else 0."""
        return 128 + self.signum if self.signum is not None else 0

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in SIGNALS}
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)  # type: ignore[arg-type]
        self._old = {}
