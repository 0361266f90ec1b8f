"""hil.sim.loop: the one closed-loop core (sample-and-hold, delays beyond one period, FIFO)."""

from __future__ import annotations

from controller.types import Command, Diagnostics, Measurement
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorModel

NAN = float("nan")
DIAG = Diagnostics(*([NAN] * 13))


class Stamp:
    """A controller whose command k carries i_a = 100 + k mA (so the plant shows which one
    it is applying)."""

    def __init__(self) -> None:
        self.k = 0

    def reset(self, m: Measurement) -> None:
        self.k = 0

    def step(self, m: Measurement) -> Command:
        cmd = Command(100.0 + self.k, 0.0, DIAG)
        self.k += 1
        return cmd


def applied(delay: object, periods: int = 12) -> list[float]:
    sc = load_scenario("const-flat")
    plant = Plant.from_scenario(sc, dt=0.0005)
    loop = closed_loop(sc, plant, SensorModel(sc.sensors), Stamp(), 0.005, delay=delay,
                       periods=periods)
    return [step.truth.i_a_mA for step in loop]


def test_no_delay_applies_each_command_at_its_sample() -> None:
    assert applied(0.0) == [100.0 + k for k in range(13)]


def test_a_delay_within_the_period_shows_at_the_next_sample() -> None:
    assert applied(0.002) == [100.0, 100.0] + [100.0 + k for k in range(1, 12)]


def test_a_delay_beyond_one_period_keeps_several_commands_in_flight() -> None:
    # 7.5 ms = 1.5 periods: command k acts from plant step 10 k + 15, seen at sample k + 2
    got = applied(0.0075)
    assert got[:3] == [100.0, 100.0, 100.0]
    assert got[3:] == [100.0 + k for k in range(1, 11)]


def test_commands_never_overtake_each_other() -> None:
    # period 1 is held back 20 ms, period 2 only 1 ms: on a FIFO bus 2 cannot arrive first
    delays = {1: 0.020, 2: 0.001}
    got = applied(lambda k: delays.get(k, 0.0), periods=8)
    assert got[1:5] == [100.0] * 4  # command 0 holds until command 1 arrives (20 ms)
    # at 25 ms commands 1..4 arrive together with 5 (sent then, no delay): the newest acts
    assert got[5:] == [105.0, 106.0, 107.0, 108.0]
