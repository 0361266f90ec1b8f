"""The one closed-loop core: plant, sensors and a controller under sample-and-hold with a loop
delay. The batch run, the closed-loop tests and the benchmarks all iterate this generator, so
a change to sampling, hold or delay happens here and nowhere else.

Per control period ``k`` (``t_k = k dt``, plant time):

1. the sensors sample the plant (:class:`plant_emulator.sensors.SensorModel`), the operator
   command is read at the sample time;
2. the controller steps on that :class:`~controller.types.Measurement` (``reset`` first at
   ``k = 0``, eq. 27), then the command limits (if any) act on its output;
3. the command reaches the valve ``delay(k)`` seconds after the sample (rounded to whole plant
   steps): commands are held (zero-order hold) until the next one arrives; they arrive in
   the order they were sent (one sender on a FIFO bus), so a command never overtakes an
   earlier one; the first command (``k = 0``) acts at once;
4. the period's record is yielded (the plant's truth at ``t_k``), then the plant integrates one
   period with RK4, applying each command from the first plant step at or after its arrival
   (in as few :meth:`~plant_emulator.plant.Plant.advance_steps` calls as the arrivals allow:
   one per period without a delayed command landing inside it).

The delay may exceed a control period (a slow transport): then several commands are in flight.
``delay`` is a constant [s] or a function of ``k`` returning seconds (a measured trace, a
random jitter). With ``delay = 0`` the loop is the paper's ideal sample-and-hold.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from controller.types import (
    Command,
    Measurement,
    SwingController,
    new_measurement,
)
from plant_emulator.plant import Plant, PlantTruth
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorModel, SensorReading
from purekit.records import fast_constructor

Delay = float | Callable[[int], float]
Limiter = Callable[[Command, Measurement], Command]


@dataclass(frozen=True, slots=True)
class LoopStep:
    """What one control period saw and did."""

    k: int  #: period index
    t: float  #: controller time of the sample [s]
    m: Measurement  #: what the controller read
    cmd: Command  #: what it commanded (after the limits)
    truth: PlantTruth  #: the plant at the sample instant (after a due command was applied)
    step_s: float  #: wall time of the controller's reset/step and the limits [s]


def measurement_from(reading: SensorReading, t: float, omega_input: float) -> Measurement:
    """The controller's view of one sensor sample (controller time ``t`` [s])."""
    return new_measurement(t, reading.omega, reading.p1, reading.p2, reading.Ps,
                           tuple(reading.q), omega_input)


_new_step = fast_constructor(LoopStep)


def closed_loop(
    scenario: Scenario,
    plant: Plant,
    sensors: SensorModel,
    controller: SwingController,
    dt_s: float,
    delay: Delay = 0.0,
    limiter: Limiter | None = None,
    periods: int | None = None,
) -> Iterator[LoopStep]:
    """Run the loop (module doc) for ``periods`` control periods after the first
    (default: the scenario's duration), yielding one :class:`LoopStep` per period."""
    n_per = round(dt_s / plant.dt)
    if abs(n_per * plant.dt - dt_s) > 1e-9 * dt_s:
        raise ValueError(f"the control period {dt_s} s must be a whole number of plant steps "
                         f"({plant.dt} s)")
    n = round(scenario.duration_s / dt_s) if periods is None else periods
    delay_of = delay if callable(delay) else (lambda _k, d=float(delay): d)
    tell = getattr(controller, "set_loop_delay", None)
    if tell is not None and not callable(delay):
        tell(float(delay))  # a law that predicts over the loop delay (ARC-N) is told it
    # (arrival step, k, currents), in arrival order: arrivals never decrease (FIFO) and k
    # grows, so appending keeps the queue sorted
    pending: collections.deque[tuple[int, int, tuple[float, float]]] = collections.deque()
    last_arrival = -1
    perf = time.perf_counter
    read = sensors.read
    omega_input = scenario.omega_input
    plant_dt = plant.dt
    for k in range(n + 1):
        t = k * dt_s
        m = measurement_from(read(plant), t, omega_input(plant.t))
        t0 = perf()
        if k == 0:
            controller.reset(m)
        cmd = controller.step(m)
        if limiter is not None:
            cmd = limiter(cmd, m)
        step_s = perf() - t0
        d = 0.0 if k == 0 else delay_of(k)
        if not d >= 0.0:
            raise ValueError(f"loop delay at period {k} must be >= 0 s, got {d!r}")
        arrival = max(plant.steps + round(d / plant_dt), last_arrival)  # FIFO: no overtaking
        last_arrival = arrival
        pending.append((arrival, k, (cmd.i_a_mA, cmd.i_b_mA)))
        _apply_due(plant, pending)
        yield _new_step(k, t, m, cmd, plant.truth(), step_s)
        if k < n:
            # integrate the period, stopping at each arrival to apply it (a command acts from
            # the first plant step at or after its arrival)
            end = plant.steps + n_per
            while pending and pending[0][0] <= end:
                ahead = pending[0][0] - plant.steps
                if ahead > 0:
                    plant.advance_steps(ahead)
                _apply_due(plant, pending)
            if plant.steps < end:
                plant.advance_steps(end - plant.steps)


def _apply_due(plant: Plant, pending: collections.deque[tuple[int, int, tuple[float, float]]]
               ) -> None:
    """Apply the newest command that has arrived by the plant's current step (older ones that
    arrived at the same time are superseded, as a valve driver takes the newest frame)."""
    due = None
    now = plant.steps
    while pending and pending[0][0] <= now:
        due = pending.popleft()[2]
    if due is not None:
        plant.set_valve_currents(*due)
