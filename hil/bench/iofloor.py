"""The floor under one controller tick in CPython: only the tick's system calls, nothing else.

A tick of the service must at least read the input frames the bus queued for it (about
three per period: SWING_STATE, MOTOR_PRESSURES, LINK_ANGLES), find the queue empty, and send
one VALVE_CMD. :func:`io_floor` times exactly that, on a pair of Unix datagram sockets that
carry the ``swinghil`` bus's frames (:mod:`hil.can.udsbus`), with no decoding, no E2E check,
no controller, no encoding, no telemetry: ``sock.recv`` until ``BlockingIOError``, then one
``sock.sendto``. Whatever a tick costs beyond this is the work the tick does; this part no
Python code can avoid (docs/realtime.md, the floor under the one-tick goal).

Two regimes:

- ``period_s = 0``: ticks back to back, as ``hil bench``'s "controller alone" tick
  (:func:`hil.bench.suite.tick_cost`) runs them;
- ``period_s = 0.005``: one tick per control period, the thread asleep in between, as the
  service runs on the gateway (``time.sleep`` to the next point of the period's grid);
  ``spin=True`` waits by spinning instead (a diagnostic, not a way to run the service).

Timings come from :func:`time.perf_counter`; they are measurements for ``hil bench`` and
``benchmarks/bench_tick_floor.py``, never asserted in tests.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import time
from pathlib import Path

import can

from hil.can import udsbus
from hil.rt.stats import Histogram

#: input frames per control period on the demo's bus (3 per set; OPERATOR_CMD is slower)
FRAMES_PER_TICK = 3


def io_floor(period_s: float = 0.0, ticks: int = 2000, frames_per_tick: int = FRAMES_PER_TICK,
             warmup: int = 100, spin: bool = False) -> Histogram:
    """The bare system calls of ``ticks`` ticks [s per tick]: ``frames_per_tick`` datagrams
    received, the empty queue found, one datagram sent.

    Args:
        period_s: the control period [s]; 0 runs the ticks back to back.
        ticks: ticks timed (after ``warmup`` untimed ones).
        frames_per_tick: datagrams the "sensor" side queues before each tick.
        warmup: ticks run first and not timed.
        spin: wait for the next period by spinning on the clock instead of sleeping (a
            diagnostic: it shows what the sleep itself costs the tick that follows).

    Returns:
        the per-tick times [s].
    """
    if period_s < 0.0 or not period_s == period_s:
        raise ValueError(f"period_s must be >= 0, got {period_s}")
    frame = udsbus.pack(can.Message(arbitration_id=0x18FF1011, is_extended_id=True,
                                    data=bytes(8)), timestamp=time.time())
    hist = Histogram()
    with tempfile.TemporaryDirectory(prefix="swinghil-floor-") as folder:
        tick_path, sensor_path = str(Path(folder) / "tick.sock"), str(Path(folder) / "io.sock")
        tick_sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        io_sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            tick_sock.bind(tick_path)
            io_sock.bind(sensor_path)
            tick_sock.setblocking(False)
            io_sock.setblocking(False)
            recv, sendto = tick_sock.recv, tick_sock.sendto
            next_t = time.perf_counter()
            for k in range(warmup + ticks):
                for _ in range(frames_per_tick):
                    io_sock.sendto(frame, tick_path)
                if period_s > 0.0:
                    next_t += period_s
                    if spin:
                        while time.perf_counter() < next_t:
                            pass
                    else:
                        remaining = next_t - time.perf_counter()
                        if remaining > 0.0:
                            time.sleep(remaining)
                t0 = time.perf_counter()
                while True:  # the tick: drain the queue ...
                    try:
                        recv(4096)
                    except BlockingIOError:
                        break
                sendto(frame, sensor_path)  # ... and send one command
                t1 = time.perf_counter()
                if k >= warmup:
                    hist.add(t1 - t0)
                with contextlib.suppress(BlockingIOError):
                    while True:  # the "plant" reads the command (untimed)
                        io_sock.recv(4096)
        finally:
            tick_sock.close()
            io_sock.close()
            for p in (tick_path, sensor_path):
                with contextlib.suppress(OSError):
                    os.unlink(p)
    return hist
