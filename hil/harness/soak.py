"""The soak: a long co-simulated run (hil/harness/cosim.py, lockstep, as fast as it goes) with a
random, seeded fault schedule; it must not crash, not grow in memory beyond a stated bound,
lose no record, and go SAFE only because of a fault, always recovering afterwards.

The scenario repeats a 20 s work cycle (swing left 0.5 rad/s for 5 s, lever neutral 5 s,
swing right 5 s, neutral 5 s) with the paper's link motion and realistic sensor noise. Each
cycle gets one fault (kinds drawn from :data:`SOAK_FAULTS`), starting 1-4 s into a swing and
lasting 20-400 ms, so every SAFE episode has a neutral lever to recover in.

Memory: tracemalloc's traced size is sampled every ``sample_every_s`` of simulated time while
the loop runs; the growth is the last sample minus the one at 60 s (start-up, imports,
compiled kernels and the first buffers are behind by then). The join of the streamed files
at the end (bounded: at most ``DEFAULT_MAX_ROWS`` rows in memory) counts in the peak only.
The bound (:data:`GROWTH_BOUND_MB`) is far below what an unbounded per-tick list would give
(a 1-hour run has 720 000 ticks: 8 bytes each is 5.8 MB).
"""

from __future__ import annotations

import math
import random
import tempfile
import threading
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.params import ControllerParams, load_controller_params
from hil.faults.inject import Fault
from hil.harness.cosim import CosimResult, SensorFault, run_cosim
from plant_emulator.scenario import Scenario, scenario_from_dict

CYCLE_S = 20.0  #: one work cycle [s]
#: the traced-memory growth a soak may show after its first minute [MB]
GROWTH_BOUND_MB = 2.0
#: fault kind -> (message or signal, param) choices; frame faults on the plant's frames
SOAK_FAULTS: dict[str, tuple[tuple[str | None, float], ...]] = {
    "drop": (("SWING_STATE", math.nan), ("MOTOR_PRESSURES", math.nan), ("LINK_ANGLES", math.nan),
             ("OPERATOR_CMD", math.nan)),
    "delay": (("SWING_STATE", 30.0), ("MOTOR_PRESSURES", 3.0)),
    "duplicate": (("MOTOR_PRESSURES", math.nan),),
    "corrupt": (("LINK_ANGLES", 5.0), ("SWING_STATE", 3.0)),
    "freeze_counter": (("SWING_STATE", math.nan),),
    "jump_counter": (("MOTOR_PRESSURES", math.nan),),
    "out_of_range": (("MOTOR_PRESSURES", math.nan),),
    "wrong_length": (("SWING_STATE", math.nan),),
    "silent": ((None, math.nan),),
    "flood": ((None, 0.5),),
    "stuck": (("omega", 0.0), ("p1", 0.0)),
    "bias": (("p2", 5.0),),
    "noise": (("omega", 2e-3),),
    "spike": (("omega", 2.5), ("p1", 400.0)),
}
SENSOR_KINDS = ("stuck", "bias", "noise", "spike")


def soak_scenario(duration_s: float) -> Scenario:
    """The repeated work cycle for ``duration_s`` [s] (module docstring)."""
    n = math.ceil(duration_s / CYCLE_S)
    pts = [[CYCLE_S * i + off, w] for i in range(n)
           for off, w in ((0.0, 0.5), (5.0, 0.0), (10.0, -0.5), (15.0, 0.0))]
    return scenario_from_dict({
        "name": f"soak-{duration_s:g}s", "duration_s": duration_s, "m_L_1000kg": 3.0,
        "operator": {"interpolation": "step", "points": pts},
        "links": {"kind": "cosine", "q0_deg": [30.0, 120.0, 90.0],
                  "amplitude_deg": [15.0, -30.0, -45.0], "period_s": 8.0},
        "initial": {"p1_bar": 30.0, "p2_bar": 30.0},
        "sensors": {"preset": "realistic"},
    }, where="soak scenario")


def random_schedule(duration_s: float, seed: int
                    ) -> tuple[list[Fault], list[SensorFault]]:
    """One fault per work cycle, kinds and times drawn with ``seed`` (module docstring)."""
    rng = random.Random(seed)
    frame: list[Fault] = []
    sensor: list[SensorFault] = []
    kinds = sorted(SOAK_FAULTS)
    for i in range(int(duration_s // CYCLE_S)):
        kind = rng.choice(kinds)
        target, param = rng.choice(SOAK_FAULTS[kind])
        start = CYCLE_S * i + rng.choice((0.0, 10.0)) + rng.uniform(1.0, 4.0)
        dur = rng.uniform(0.02, 0.4)
        if kind in SENSOR_KINDS:
            assert target is not None
            sensor.append(SensorFault(kind, target, start, dur, 0.0 if math.isnan(param)
                                      else param))
        else:
            frame.append(Fault(kind, start, dur, target, param))
    return frame, sensor


@dataclass
class SoakReport:
    """What a soak measured (soak.json)."""

    simulated_s: float
    seed: int
    periods: int
    ticks_written: int
    truth_written: int
    lost_records: int
    faults: int
    safe_episodes: int
    unexplained_safe: list[float]  #: SAFE entries with no fault active (or just ended) [s]
    final_state: str
    complete: bool  #: ran the whole time (not stopped by a signal)
    traced_mb: list[tuple[float, float]] = field(default_factory=list)  #: (t [s], MB)
    peak_mb: float = 0.0
    growth_mb: float = math.nan  #: last sample in the loop minus the one at 60 s
    growth_bound_mb: float = GROWTH_BOUND_MB
    rms_e_w: float = math.nan
    ok: bool = False
    why: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def run_soak(duration_s: float, seed: int = 1, out_dir: Path | None = None,
             params: ControllerParams | None = None, sample_every_s: float = 30.0,
             progress: Callable[[float], None] | None = None,
             stop: threading.Event | None = None) -> SoakReport:
    """Run the soak for ``duration_s`` simulated seconds and judge it."""
    p = params or load_controller_params()
    scenario = soak_scenario(duration_s)
    frame, sensor = random_schedule(duration_s, seed)
    samples: list[tuple[float, float]] = []
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    next_sample = [0.0]

    def every(t: float) -> None:
        if t + 1e-9 >= next_sample[0]:
            samples.append((t, tracemalloc.get_traced_memory()[0] / 1e6))
            next_sample[0] += sample_every_s
        if progress is not None:
            progress(t / duration_s)

    folder = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hil-soak-"))
    try:
        res = run_cosim(scenario, p, seed=seed, plant_faults=frame, sensor_faults=sensor,
                        out_dir=folder, on_period=every, timeseries=False, stop=stop)
        peak = tracemalloc.get_traced_memory()[1] / 1e6  # the final join included
    finally:
        if started:
            tracemalloc.stop()
    return judge_soak(res, seed, duration_s, len(frame) + len(sensor), samples, peak,
                      [(f.start_s, f.duration_s) for f in frame]
                      + [(f.start_s, f.duration_s) for f in sensor])


def judge_soak(res: CosimResult, seed: int, duration_s: float, n_faults: int,
               samples: list[tuple[float, float]], peak_mb: float,
               windows: list[tuple[float, float]], explain_s: float = 0.1) -> SoakReport:
    """The report of a soak run: every SAFE entry must fall in a fault's window (or within
    ``explain_s`` after it: a stale timeout runs past the fault's end)."""
    safe_at = [t for t, kind, f in res.events if kind == "state" and f.get("new") == "SAFE"]
    unexplained = [t for t in safe_at
                   if not any(s - 1e-9 <= t <= s + d + explain_s for s, d in windows)]
    base = next((mb for t, mb in samples if t >= 60.0 - 1e-9), math.nan)
    growth = samples[-1][1] - base if samples else math.nan
    rep = SoakReport(duration_s, seed, res.periods, res.ticks_written, res.truth_written,
                     res.lost_records, n_faults, res.service.safe_episodes, unexplained,
                     res.service.state.name, res.complete, samples, peak_mb, growth,
                     rms_e_w=float(res.run.metrics.get("rms_e_w", math.nan)))
    if res.lost_records:
        rep.why.append(f"{res.lost_records} records lost")
    if unexplained:
        rep.why.append(f"SAFE without a fault at {', '.join(f'{t:.2f}' for t in unexplained)} s")
    write_error = res.run.metrics.get("write_error")
    if write_error:  # a full disk: the run stopped there, the file is named
        rep.why.append(str(write_error))
    elif not res.complete:
        rep.why.append("stopped before the end")
    if rep.final_state != "ACTIVE":
        rep.why.append(f"ended {rep.final_state}, not ACTIVE")
    if growth == growth and growth > GROWTH_BOUND_MB:
        rep.why.append(f"traced memory grew {growth:.2f} MB > {GROWTH_BOUND_MB:g} MB")
    rep.ok = not rep.why
    return rep
