"""The work of one controller tick counted in Python bytecodes, per function: a measure of what a
change to the tick costs or saves that does not depend on the machine's load (timings on a
busy 2-core host drift by more than the change; docs/realtime.md, "Where the time of a tick
goes").

The tick is ``hil bench``'s "controller alone" tick (:func:`hil.bench.suite.tick_cost`: the
demo's ``swinghil`` bus, virtual time, telemetry handed to a real publisher), traced with
``sys.settrace`` opcode events for ``--traced`` ticks after ``--skip`` untraced ones. Two kinds:

- ``alone`` (default): the tick as ``tick_cost`` runs it, its drain decoding the ~3.25 input
  frames of a period;
- ``demo``: the frames decoded just before the tick (untraced), as the real-time loop does
  while it waits for its deadline (:meth:`hil.service.inputs.InputStore.receive_until`) and,
  locked, in its check for a late set at the deadline, which the tick starts from.

A script, not a test::

    .venv/bin/python benchmarks/bench_tick_bytecodes.py [--kind alone|demo] [--params SET]
        [--handoff] [--top 40] [--json F]

``--handoff`` counts the telemetry hand-off and statistics after the tick
(``ControllerService._finish_tick``) instead of the tick.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from types import FrameType
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.params import load_controller_params
from hil.bench import suite as bench
from hil.service import service as service_mod


def count(kind: str = "alone", params: str | None = None, skip: int = 1000, traced: int = 100,
          handoff: bool = False) -> collections.Counter[str]:
    """Bytecodes per function (``file:function``) over ``traced`` ticks, summed."""
    counts: collections.Counter[str] = collections.Counter()

    def local(frame: FrameType, event: str, _arg: Any) -> Any:
        if event == "opcode":
            code = frame.f_code
            counts[f"{Path(code.co_filename).name}:{code.co_name}"] += 1
        return local

    def tracer(frame: FrameType, _event: str, _arg: Any) -> Any:
        frame.f_trace_opcodes = True
        frame.f_trace_lines = False
        return local

    cls = service_mod.ControllerService
    name = "_finish_tick" if handoff else "tick"
    original = getattr(cls, name)
    seen = [0]

    def traced_call(self: Any, *args: Any) -> Any:
        seen[0] += 1
        if not skip <= seen[0] < skip + traced:
            return original(self, *args)
        if kind == "demo" and not handoff:
            # untraced, as before a real-time tick; the locked loop's check for a late set is
            # the drain the tick starts from (ControllerService.tick's ``drained``)
            self.inputs.drain(self.bus, args[0])
            args = (args[0], True)
        sys.settrace(tracer)
        try:
            return original(self, *args)
        finally:
            sys.settrace(None)

    setattr(cls, name, traced_call)
    try:
        p = load_controller_params() if params is None else load_controller_params(params)
        bench.tick_cost(p, ticks=skip + traced + 1)
    finally:
        setattr(cls, name, original)
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=("alone", "demo"), default="alone")
    ap.add_argument("--params", default=None, help="parameter set (default: the default set)")
    ap.add_argument("--traced", type=int, default=100, help="ticks traced")
    ap.add_argument("--handoff", action="store_true", help="the hand-off after the tick")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    counts = count(args.kind, args.params, traced=args.traced, handoff=args.handoff)
    n = args.traced
    total = sum(counts.values()) / n
    what = "hand-off" if args.handoff else f"tick ({args.kind})"
    print(f"bytecodes per {what}, {n} ticks, params {args.params or 'default'}: {total:.0f}")
    for fn, c in counts.most_common(args.top):
        print(f"  {c / n:8.1f}  {fn}")
    if args.json is not None:
        args.json.write_text(json.dumps({"kind": args.kind, "params": args.params or "default",
                                         "handoff": args.handoff, "per_tick": total,
                                         "functions": {k: v / n for k, v in counts.items()}},
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
