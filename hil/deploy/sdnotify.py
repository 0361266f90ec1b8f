"""systemd's service notification protocol, without a dependency: ``READY=1`` once the service
ticks, ``WATCHDOG=1`` only while the tick counter advances, ``STOPPING=1`` at the end.

The protocol (``man sd_notify``): one Unix datagram of newline-separated ``KEY=VALUE`` lines
to the socket named in ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract namespace).
Under a unit with ``WatchdogSec=``, systemd sets ``$WATCHDOG_USEC`` (and ``$WATCHDOG_PID``)
and kills the service (then restarts it, ``Restart=on-failure``) when no ``WATCHDOG=1``
arrives within that time.

:class:`ServiceNotifier` runs one small daemon thread: every ``WATCHDOG_USEC / 4`` (at most
:data:`MAX_PERIOD_S`) it reads the service's tick counter; if it moved since the last look it
sends ``WATCHDOG=1`` (plus a ``STATUS=`` line with state and ticks), otherwise it sends
nothing, so a hung tick loop starves the watchdog and systemd restarts the service (a thread
that pinged on a timer would keep a dead loop alive). The tick thread itself never does any of
this. Outside systemd (no ``$NOTIFY_SOCKET``) everything is a no-op. The thread also calls the
``hooks`` (e.g. the start-up monitor's check) on each round.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any

log = logging.getLogger("hil.deploy.sdnotify")

#: longest time between two looks at the tick counter [s]
MAX_PERIOD_S = 0.5


def notify(*lines: str, env: Mapping[str, str] | None = None) -> bool:
    """Send ``lines`` (``"READY=1"``, ...) to ``$NOTIFY_SOCKET``; False when not under
    systemd or the send failed (never raises)."""
    env = os.environ if env is None else env
    addr = env.get("NOTIFY_SOCKET", "")
    if not addr or not lines:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]  # abstract namespace
    elif not addr.startswith("/"):
        return False  # vsock and other families are not supported
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.sendto("\n".join(lines).encode(), addr)
        return True
    except OSError as exc:
        log.debug("sd_notify to %s failed: %s", addr, exc)
        return False


def watchdog_period_s(env: Mapping[str, str] | None = None) -> float | None:
    """systemd's watchdog timeout [s] for this process (``$WATCHDOG_USEC``, when
    ``$WATCHDOG_PID`` is unset or ours), or None."""
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value * 1e-6 if value > 0 else None


class ServiceNotifier:
    """The notification thread of one service (module docstring). ``state`` returns a short
    text for ``STATUS=`` (e.g. the state name)."""

    def __init__(self, service: Any, *, env: Mapping[str, str] | None = None,
                 state: Callable[[], str] | None = None,
                 hooks: Iterable[Callable[[], None]] = (),
                 period_s: float | None = None, idle_ok: bool = False) -> None:
        self.service = service
        self.env = dict(os.environ if env is None else env)
        self.enabled = bool(self.env.get("NOTIFY_SOCKET"))
        self.watchdog_s = watchdog_period_s(self.env)
        if period_s is None:
            period_s = MAX_PERIOD_S if self.watchdog_s is None else min(
                MAX_PERIOD_S, self.watchdog_s / 4)
        self.period_s = period_s
        self.state = state
        self.idle_ok = idle_ok  #: lockstep: no ticks without frames is waiting, not a hang
        self.hooks = list(hooks)
        self.ready_sent = False
        self.watchdog_sent = 0  #: WATCHDOG=1 datagrams sent
        self.starved = 0  #: rounds in which the tick counter did not move
        self._last_ticks: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _send(self, *lines: str) -> bool:
        return self.enabled and notify(*lines, env=self.env)

    def round(self) -> None:
        """One look at the service (the thread calls it every ``period_s``)."""
        for hook in self.hooks:
            try:
                hook()
            except Exception:
                log.exception("notifier hook failed")
        ticks = self.service.stats.ticks
        moved = self._last_ticks is None or ticks != self._last_ticks
        if ticks > 0 and not self.ready_sent:
            self.ready_sent = True
            self._send("READY=1", f"STATUS={self._status(ticks)}", f"MAINPID={os.getpid()}")
            log.info("ticking: READY=1%s", " sent to systemd" if self.enabled else "")
        if ticks > 0 and moved and self._last_ticks is not None:
            if self.watchdog_s is not None and self._send(
                    "WATCHDOG=1", f"STATUS={self._status(ticks)}"):
                self.watchdog_sent += 1
            if self.starved and not self.idle_ok:
                log.warning("tick loop moving again after %d stalled look(s)", self.starved)
                self.starved = 0
        elif ticks > 0 and not moved:
            self.starved += 1
            if self.starved == 1 and self.idle_ok:
                log.info("no tick in %.2f s (lockstep: waiting for sensor frames)",
                         self.period_s)
            elif self.starved == 1:
                log.error("tick loop stalled (%d ticks, no progress in %.2f s): the watchdog "
                          "is not fed", ticks, self.period_s)
        self._last_ticks = ticks

    def _status(self, ticks: int) -> str:
        text = self.state() if self.state is not None else ""
        return f"{text} ticks={ticks}".strip()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.round()

    def start(self) -> ServiceNotifier:
        """Start the thread (it runs even outside systemd: the hooks need it)."""
        self._thread = threading.Thread(target=self._run, name="sd-notify", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and tell systemd the service is stopping."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._send("STOPPING=1")
