"""Feeding the fault memory from the running service, off the tick thread.

:class:`FaultFeed` is a tick sink and a thread. On the tick thread it only compares the
tick's fault bits and state with the last tick's (two int compares) and, on a change,
appends the record (with the last record that had a measurement, for the freeze frame) to a
bounded queue and sets an event: O(1), nothing allocated on a tick without a change. Its own
thread takes the changes, adds the faults the service counts rather than flags (input
rejects by class, overruns, the bus and J1939 health of :class:`~hil.service.health.Health`)
by polling the counters every ``poll_s``, updates the :class:`~hil.diag.memory.FaultMemory`
and runs the DM1 schedule (:class:`~hil.diag.dm.DiagnosticMessages`). Which condition sets
which DTC: docs/spec/diagnostics.md ("Feeding the memory").
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.can import frames
from hil.diag.dtc import DTC_TABLE_PATH, DtcTableError, condition_keys
from hil.diag.memory import FaultMemory
from hil.service.service import ControllerService, TickRecord
from purekit.schema import Key
from purekit.tomlfile import read_toml

__all__ = ["FEED_SETTINGS_PATH", "REJECT_KEYS", "FaultFeed", "FeedSettings",
           "fault_bit_keys", "load_feed_settings", "snapshot"]

log = logging.getLogger("hil.diag.feed")

FEED_SETTINGS_PATH = DTC_TABLE_PATH  #: the ``[feed]`` table of the DTC table file

#: receiver reject reasons (hil.can.codec.RejectReason values) -> the DTC they set
REJECT_KEYS: dict[tuple[str, ...], str] = {
    ("crc",): "crc_reject",
    ("counter_repeat", "counter_jump"): "counter_reject",
    ("out_of_range",): "range_reject",
    ("length",): "length_reject",
}
#: Health flags (hil/service/health.py) -> the DTC they set while true
HEALTH_FLAGS: dict[str, str] = {
    "bus_off": "bus_off", "error_passive": "error_passive",
    "tx_queue_full": "tx_queue_full", "tx_stalled": "tx_stalled", "addr_lost": "addr_lost",
}
#: Health counters -> the DTC they set while they grow
HEALTH_COUNTERS: dict[str, str] = {"rej_source": "source_reject"}

_FEED: dict[str, Key] = {
    "poll_s": Key("poll_s", float, 0.01, 1.0, default=0.1),
    "queue_ticks": Key("queue_ticks", int, 8, 100000, default=256),
    "startup_s": Key("startup_s", float, 0.0, 600.0, default=10.0),
}


@dataclass(frozen=True)
class FeedSettings:
    """How the feeder works: it polls the counters and runs DM1 every ``poll_s`` [s]; at
    most ``queue_ticks`` changed ticks wait for its thread (more are dropped, counted); an
    input never received since the start is no stale DTC for ``startup_s`` [s] (the plant
    may start after the controller: the monitor is enabled by the first frame, or then)."""

    poll_s: float = 0.1
    queue_ticks: int = 256
    startup_s: float = 10.0


@functools.cache
def load_feed_settings(path: Path = FEED_SETTINGS_PATH) -> FeedSettings:
    """The ``[feed]`` table of the DTC table file (read and checked once per path)."""
    table = read_toml(path, DtcTableError, "the DTC table").get("feed", {})
    if not isinstance(table, dict):
        raise DtcTableError(f"{path}: feed must be a table")
    for name in table:
        if name not in _FEED:
            raise DtcTableError(f"{path}: feed.{name}: unknown key")
    return FeedSettings(**{name: k.pick(table, name, f"{path}: feed.{name}", DtcTableError)
                           for name, k in _FEED.items()})


#: fault bit -> its DTC key, for the bits that are DTCs (conditions have none)
_BIT_KEYS: tuple[tuple[int, str], ...] = tuple(
    (1 << k, name.removeprefix("flt_")) for k, name in enumerate(frames.FAULT_NAMES)
    if name.removeprefix("flt_") not in condition_keys())


#: input message -> the DTC of its staleness (masked while the input was never received)
_STALE_KEYS: dict[str, str] = {n: f"{n.lower()}_stale" for n in frames.INPUTS}


def fault_bit_keys(bits: int) -> set[str]:
    """The DTC keys of CTRL_STATUS fault bits ``bits``."""
    return {key for bit, key in _BIT_KEYS if bits & bit}


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def snapshot(rec: TickRecord, good: TickRecord | None, reason: str,
             wall_s: float) -> dict[str, float | str]:
    """The freeze frame of a change at ``rec``: its time and state, the reason, and the last
    inputs the service held before it (``good``: the last tick with a measurement, usually
    the one before the fault) with that tick's desired velocity ω_d. Non-finite values are
    left out."""
    out: dict[str, float | str] = {"t_s": rec.t, "wall_s": wall_s, "state": rec.state.name,
                                   "reason": reason}
    src = good if good is not None else rec
    m = src.measurement
    if m is not None:
        out.update(omega=m.omega, p1=m.p1, p2=m.p2, inputs_t_s=src.t)
    if src.command is not None:
        out["omega_d"] = src.command.diag.omega_d
    return {k: v for k, v in out.items() if isinstance(v, str) or _finite(v)}


class FaultFeed:
    """The service's faults into ``memory`` (module doc). ``on_tick`` goes to the service's
    tick sinks; :meth:`start` runs the thread, :meth:`close` stops it and writes the memory.
    ``dm``: the DM1 schedule to poll (None: the memory only). ``clock``: wall seconds
    (the memory's times, persisted across restarts); ``monotonic``: DM1's schedule."""

    def __init__(self, service: ControllerService, memory: FaultMemory, *,
                 settings: FeedSettings | None = None, dm: Any = None,
                 clock: Callable[[], float] = time.time,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.service = service
        self.memory = memory
        self.settings = s = settings or load_feed_settings()
        self.dm = dm
        self.clock = clock
        self.monotonic = monotonic
        self._changes: deque[tuple[TickRecord, TickRecord | None, str]] = deque(
            maxlen=s.queue_ticks)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # tick-thread state: the last tick's bits and state, the last tick with inputs
        self._last_bits = -1
        self._last_state: object = None
        self._good: TickRecord | None = None
        self.handed = 0  #: changed ticks handed to the thread
        self.dropped = 0  #: changed ticks the full queue dropped
        # thread state
        self._bits = 0
        self._counters: dict[str, int] | None = None
        self._t_start: float | None = None  #: the first pass [s] (``clock``)
        self.errors = 0  #: passes of the thread that raised (logged, the thread goes on)
        self._step_lock = threading.Lock()

    # ------------------------------------------------------------------ tick thread
    def on_tick(self, rec: TickRecord) -> None:
        """The tick sink: O(1), a change of fault bits or state handed over."""
        if rec.faults != self._last_bits or rec.state is not self._last_state:
            self._last_bits, self._last_state = rec.faults, rec.state
            changes = self._changes
            if len(changes) == changes.maxlen:
                self.dropped += 1
            changes.append((rec, self._good, self.service.machine.reason))
            self.handed += 1
            self._wake.set()
        if rec.measurement is not None:
            self._good = rec

    # ------------------------------------------------------------------ the thread
    def start(self) -> None:
        """A new operation cycle of the memory, then the thread."""
        if self._thread is not None:
            return
        self.memory.new_operation_cycle()
        self._thread = threading.Thread(target=self._run, name="diag-feed", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread (after a last pass) and write the memory."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.memory.flush()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.settings.poll_s)
            self._wake.clear()
            try:
                self.step()
            except Exception:  # diagnostics never end the service
                self.errors += 1
                log.exception("fault memory feed failed")
        try:
            self.step()
        except Exception:
            log.exception("fault memory feed failed")

    def step(self) -> bool:
        """One pass (the thread's, or a test's): the queued changes, the counters, DM1.
        True if the memory changed. One pass at a time (the changes in their order)."""
        with self._step_lock:
            return self._step()

    def _step(self) -> bool:
        changed = False
        counted = self._counted_keys()
        masked = self._never_received()
        while self._changes:
            rec, good, reason = self._changes.popleft()
            self._bits = rec.faults
            frame = snapshot(rec, good, reason, self.clock())
            changed |= self.memory.update(
                frozenset((fault_bit_keys(rec.faults) | counted) - masked), self.clock(), frame)
        if not changed:
            frame = self._frame_now()
            changed = self.memory.update(
                frozenset((fault_bit_keys(self._bits) | counted) - masked), self.clock(), frame)
        if self.dm is not None:
            self.dm.poll(self.monotonic())
        return changed

    def _never_received(self) -> set[str]:
        """Stale DTCs not (yet) reported: inputs never received, within ``startup_s``."""
        now = self.clock()
        if self._t_start is None:
            self._t_start = now
        if now - self._t_start >= self.settings.startup_s:
            return set()
        latest = self.service.inputs.latest
        return {key for name, key in _STALE_KEYS.items() if name not in latest}

    def _frame_now(self) -> dict[str, float | str]:
        """A freeze frame for a counted fault (no tick handed over): the last tick with
        inputs."""
        good = self._good
        svc = self.service
        if good is None:
            return {"wall_s": self.clock(), "state": svc.state.name, "reason": svc.reason}
        return snapshot(good, good, svc.reason, self.clock()) | {"state": svc.state.name}

    def _counters_now(self) -> dict[str, int]:
        svc = self.service
        totals: Mapping[str, int] = svc.codec.reject_totals()
        out = {key: sum(totals.get(r, 0) for r in reasons)
               for reasons, key in REJECT_KEYS.items()}
        out["overrun"] = svc.stats.overruns
        health = getattr(svc, "health", None)
        for attr, key in HEALTH_COUNTERS.items():
            out[key] = int(getattr(health, attr, 0) or 0)
        return out

    def _counted_keys(self) -> set[str]:
        """DTCs of counters that grew since the last pass, and of the health flags set."""
        now = self._counters_now()
        before, self._counters = self._counters, now
        keys = set()
        if before is not None:
            keys = {k for k, n in now.items() if n > before.get(k, 0)}
        health = getattr(self.service, "health", None)
        if health is not None:
            keys |= {key for attr, key in HEALTH_FLAGS.items() if getattr(health, attr, False)}
        return keys
