"""Real-time set-up of a loop thread: CPU pinning, SCHED_FIFO, locked memory, the GIL switch
interval and a frozen start-up heap, each applied where permitted and *reported* (what was
applied, what was refused and why), never silently assumed.

- ``sched_setaffinity`` / ``sched_setscheduler(SCHED_FIFO)`` act on the calling thread (Linux
  applies them per thread when given pid 0 from that thread); they need CAP_SYS_NICE (root,
  or the systemd unit's ``AmbientCapabilities``);
- ``mlockall(MCL_CURRENT | MCL_FUTURE)`` keeps the process's pages in RAM (no page fault on
  the 200 Hz path); it needs CAP_IPC_LOCK or a large enough ``RLIMIT_MEMLOCK``;
- ``sys.setswitchinterval``: CPython hands the GIL to a waiting thread only every switch
  interval (5 ms by default), so any CPU-bound thread can hold a waking tick thread back by
  up to that; a short interval bounds it;
- ``gc.freeze()`` after a collection moves the start-up objects out of the collector's sight,
  so later collections are short;
- the process's *other* threads (the tick log writer, the telemetry thread, the main thread,
  and the threads they start later, which inherit it) get SCHED_FIFO priority
  :data:`HELPER_PRIORITY`, below the loop's: otherwise a thread holding the GIL can be
  pre-empted by any busy process on the machine while the real-time thread waits for that
  GIL (a priority inversion; measured: tick lateness p99 3.7 ms with two busy processes);
- with a CPU given, those other threads are instead pinned to it and stay at normal
  priority: the process keeps to its core, its helpers run while the loop sleeps (none of
  them takes the GIL while the loop is between two system calls of a tick: no GIL convoy),
  and no helper at SCHED_FIFO can starve the processes on the other cores (seen under qemu's
  software emulation: the tick log writer and the main thread, unpinned at SCHED_FIFO 5, held
  the plant emulator on the other CPU back for up to 1.6 s). They do not get SCHED_FIFO 5
  there: SCHED_FIFO threads of one priority on one CPU do not share it (no time slice), and a
  demo hung that way (its main thread running, the tick log writer and the telemetry thread
  waiting behind it for minutes).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
import logging
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

log = logging.getLogger("hil.rt.realtime")

MCL_CURRENT = 1
MCL_FUTURE = 2
#: SCHED_FIFO priority of a real-time process's other threads (below every loop's)
HELPER_PRIORITY = 5


class RealtimeSettings(Protocol):
    """What :func:`realtime_setup` reads (ServiceConfig, the emulator's settings)."""

    @property
    def realtime_priority(self) -> int: ...
    @property
    def cpu(self) -> int: ...
    @property
    def lock_memory(self) -> bool: ...
    @property
    def switch_interval_s(self) -> float: ...


@dataclass
class RealtimeReport:
    """What :func:`realtime_setup` applied and what it could not; :meth:`restore` undoes it."""

    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    #: how to undo each change, newest last (restore() runs them in reverse)
    _undo: list[Callable[[], None]] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, list[str]]:
        return {"applied": list(self.applied), "refused": list(self.refused)}

    def restore(self) -> None:
        """Put every thread's scheduling and CPUs, the switch interval and the memory lock
        back as they were before :func:`realtime_setup` (when the loop ends: a process that
        runs a loop in a thread, such as ``hil demo`` in-process or a test, must not go on
        with its other threads at SCHED_FIFO on one CPU, and neither must the processes it
        starts later, which would inherit both). Threads that have ended are skipped."""
        while self._undo:
            with contextlib.suppress(OSError):
                self._undo.pop()()

    def __str__(self) -> str:
        parts = [", ".join(self.applied) or "nothing"]
        if self.refused:
            parts.append("refused: " + "; ".join(self.refused))
        return " | ".join(parts)


def _mlockall() -> str | None:
    """None on success, else the reason."""
    name = ctypes.util.find_library("c")
    if name is None:
        return "no C library found"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return os.strerror(ctypes.get_errno())
    return None


def _munlockall() -> None:
    name = ctypes.util.find_library("c")
    if name is not None:
        ctypes.CDLL(name, use_errno=True).munlockall()


def _scheduler_undo(tid: int) -> Callable[[], None]:
    """A function that puts thread ``tid``'s scheduling policy and priority back."""
    policy, param = os.sched_getscheduler(tid), os.sched_getparam(tid)
    return functools.partial(os.sched_setscheduler, tid, policy, param)


def _other_threads() -> list[int]:
    """Native ids of this process's threads other than the calling one."""
    me = threading.get_native_id()
    try:
        return [int(t) for t in os.listdir(f"/proc/{os.getpid()}/task") if int(t) != me]
    except OSError:  # pragma: no cover - not Linux
        return []


def realtime_setup(s: RealtimeSettings, what: str = "tick thread") -> RealtimeReport:
    """Apply the settings to the calling thread/process; log and return what happened."""
    rep = RealtimeReport()
    pinned = False
    if s.cpu >= 0:
        if hasattr(os, "sched_setaffinity"):
            try:
                me, cpus = threading.get_native_id(), os.sched_getaffinity(0)
                os.sched_setaffinity(0, {s.cpu})
                rep._undo.append(functools.partial(os.sched_setaffinity, me, cpus))
                rep.applied.append(f"pinned to CPU {s.cpu}")
                pinned = True
            except OSError as exc:
                rep.refused.append(f"CPU {s.cpu}: {exc.strerror or exc}")
        else:  # pragma: no cover - not Linux
            rep.refused.append("CPU pinning: not available on this OS")
    if pinned:
        helpers = _other_threads()
        done = 0
        for tid in helpers:
            try:
                cpus = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {s.cpu})
                rep._undo.append(functools.partial(os.sched_setaffinity, tid, cpus))
                done += 1
            except OSError:
                pass
        if helpers:
            rep.applied.append(f"{done} of {len(helpers)} other threads pinned to CPU {s.cpu} "
                               "too, at normal priority (they run while the loop sleeps)")
    if s.realtime_priority > 0:
        if hasattr(os, "sched_setscheduler"):
            try:
                me = threading.get_native_id()
                undo = _scheduler_undo(me)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.realtime_priority))
                rep._undo.append(undo)
                rep.applied.append(f"SCHED_FIFO priority {s.realtime_priority}")
            except OSError as exc:
                rep.refused.append(f"SCHED_FIFO {s.realtime_priority}: {exc.strerror or exc} "
                                   "(needs CAP_SYS_NICE)")
        else:  # pragma: no cover - not Linux
            rep.refused.append("SCHED_FIFO: not available on this OS")
    if s.realtime_priority > 0 and not pinned and hasattr(os, "sched_setscheduler"):
        # unpinned helpers at SCHED_FIFO 5 (else the GIL inverts priorities); pinned ones stay
        # SCHED_OTHER: several SCHED_FIFO threads of one priority on one CPU never share it
        # (no time slice), and a demo hung with its main thread running and the others
        # waiting behind it
        helpers = _other_threads()
        done = 0
        for tid in helpers:
            try:
                undo = _scheduler_undo(tid)
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(HELPER_PRIORITY))
                rep._undo.append(undo)
                done += 1
            except OSError:
                pass
        if helpers:
            rep.applied.append(f"{done} of {len(helpers)} other threads SCHED_FIFO "
                               f"{HELPER_PRIORITY} (no GIL holder is pre-empted by load)")
    if s.lock_memory:
        why = _mlockall()
        if why is None:
            rep._undo.append(_munlockall)
            rep.applied.append("memory locked (mlockall)")
        else:
            rep.refused.append(f"mlockall: {why} (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK)")
    if s.switch_interval_s > 0.0:
        old_interval = sys.getswitchinterval()
        sys.setswitchinterval(s.switch_interval_s)
        rep._undo.append(functools.partial(sys.setswitchinterval, old_interval))
        rep.applied.append(f"GIL switch interval {s.switch_interval_s * 1e6:g} us")
    gc.collect()
    gc.freeze()
    rep.applied.append("gc frozen after start-up")
    for line in rep.applied:
        log.info("%s: %s", what, line)
    for line in rep.refused:
        log.warning("%s: not applied: %s", what, line)
    return rep
