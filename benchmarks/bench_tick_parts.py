"""Where the time of one controller tick goes: ``hil bench``'s "controller alone" tick
(:func:`hil.bench.suite.tick_cost`: the demo's ``swinghil`` bus, virtual time, telemetry handed
to a real Zenoh publisher) with each part of :meth:`ControllerService.tick` timed apart.

A script, not a test (timings are reported, never asserted)::

    .venv/bin/python benchmarks/bench_tick_parts.py [--ticks 4000] [--no-telemetry]
        [--params SET] [--json F]

Parts: ``drain`` (receive and decode the ~3.25 input frames of a period: E2E check, counter,
ranges, plausibility), ``checks`` (staleness and validity of the inputs, the measurement),
``controller`` (the compiled ARC step with its Python glue and the command limits), ``send``
(encode VALVE_CMD with counter and CRC, send it), ``status`` and ``health`` (CTRL_STATUS
and CTRL_HEALTH, each every tenth tick, half a status period apart), ``handoff``
(the telemetry closure queued, statistics), ``rest`` (state machine, delay monitor,
bookkeeping: the tick minus the parts). Within send, status and health: ``encode`` (the
codec's encode with the values as a dict: a DBC layout the tuple path does not take),
``encode_args`` (values positionally: VALVE_CMD, CTRL_STATUS and CTRL_HEALTH on the shipped
DBC) and ``bus_send`` (the bus's ``send``: on ``swinghil`` one
``send`` per member on its connected socket, hil/can/udsbus.py). Medians and 99th
percentiles in microseconds.

The parameter set is ``hil bench``'s, the default set (``--params`` for another; figures in
docs/realtime.md before 2026-12-24 were taken with ``swing-hil``, the paper's ARC).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.params import load_controller_params
from hil.bench import suite as bench
from hil.can.codec import Sender
from hil.can.udsbus import SwingHilBus
from hil.service import service as service_mod
from hil.service.inputs import InputStore

PARTS = {"drain": (InputStore, "drain"), "checks": (service_mod.ControllerService, "_check_inputs"),
         "controller": (service_mod.ControllerService, "_run_controller"),
         "send": (service_mod.ControllerService, "_send_valve"),
         "status": (service_mod.ControllerService, "_send_status"),
         "health": (service_mod.ControllerService, "_send_health"),
         "tick": (service_mod.ControllerService, "tick"),
         "handoff": (service_mod.ControllerService, "_finish_tick"),
         "encode": (Sender, "encode"), "encode_args": (Sender, "encode_args"),
         "bus_send": (SwingHilBus, "send")}


def _timed(samples: list[float], fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            samples.append(time.perf_counter() - t0)
    return wrapper


@contextlib.contextmanager
def _null_telemetry() -> Iterator[Any]:
    from hil.telemetry.publisher import NullPublisher
    from hil.telemetry.service import ServiceTelemetry

    yield ServiceTelemetry(NullPublisher())


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))] * 1e6


def measure(ticks: int, telemetry: bool, params: str | None = None) -> dict[str, Any]:
    samples: dict[str, list[float]] = defaultdict(list)
    originals = {name: getattr(cls, attr) for name, (cls, attr) in PARTS.items()}
    for name, (cls, attr) in PARTS.items():
        setattr(cls, attr, _timed(samples[name], originals[name]))
    saved = bench._telemetry
    if not telemetry:
        bench._telemetry = _null_telemetry
    try:
        p = load_controller_params() if params is None else load_controller_params(params)
        whole = bench.tick_cost(p, ticks=ticks)
    finally:
        bench._telemetry = saved
        for name, (cls, attr) in PARTS.items():
            setattr(cls, attr, originals[name])
    skip = 200  # the start-up, as tick_cost skips it
    out: dict[str, Any] = {}
    for name, values in samples.items():
        values = values[skip:] if name not in ("status", "health", "encode", "bus_send") \
            else values[skip // 10:]
        out[name] = {"p50_us": statistics.median(values) * 1e6, "p99_us": _pct(values, 99),
                     "count": len(values)}
    parts = ("drain", "checks", "controller", "send", "handoff")
    out["rest"] = {"p50_us": out["tick"]["p50_us"] - sum(out[p]["p50_us"] for p in parts
                                                         if p != "handoff")}
    out["whole"] = {"p50_us": whole.percentile(50) * 1e6, "p99_us": whole.percentile(99) * 1e6}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=4000)
    ap.add_argument("--no-telemetry", action="store_true", help="a NullPublisher instead")
    ap.add_argument("--params", default=None,
                    help="controller parameter set (default: the default set, as hil bench)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    res = measure(args.ticks, not args.no_telemetry, args.params)
    doc = {"load_avg_1min": [load0, os.getloadavg()[0]], "python": platform.python_version(),
           "telemetry": not args.no_telemetry, "params": args.params or "default",
           "parts": res}
    print(f"one controller tick, {args.ticks} ticks, telemetry "
          f"{'on' if doc['telemetry'] else 'off'}, params {doc['params']}, "
          f"load {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    for name in ("drain", "checks", "controller", "send", "status", "health", "encode",
                 "encode_args",
                 "bus_send", "rest", "handoff", "whole"):
        r = res[name]
        p99 = f"{r['p99_us']:8.1f}" if "p99_us" in r else "       -"
        print(f"  {name:11s} p50 {r['p50_us']:8.1f} us   p99 {p99} us")
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
