"""Sensor model: ideal pass-through, noise statistics, quantisation, sampling, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.links import ConstantLinks
from plant_emulator.params import load_plant_params
from plant_emulator.plant import Plant
from plant_emulator.sensors import (
    SensorConfig,
    SensorConfigError,
    SensorModel,
    quantise,
    sensor_preset,
)

Q = (0.5236, 2.0944, 1.5708)


def _plant() -> Plant:
    plant = Plant(load_plant_params(overrides={"initial": {"p1": 120.3, "p2": 60.7,
                                                           "omega": 0.123456}}),
                  ConstantLinks(Q), 0.0005)
    plant.set_valve_currents(300.0, 0.0)
    return plant


def test_ideal_reads_the_truth():
    plant = _plant()
    plant.advance(0.1)
    r = SensorModel(SensorConfig(rate_hz=0.0)).read(plant)
    s = plant.state
    assert (r.t, r.omega, r.theta, r.p1, r.p2, r.Ps) == (plant.t, s.omega, s.theta, s.p1, s.p2,
                                                        plant.params.Ps)
    assert r.q == pytest.approx(Q)


def test_realistic_noise_statistics():
    cfg = sensor_preset("realistic")
    assert (cfg.sigma_omega, cfg.sigma_p, cfg.sigma_q) == (2e-4, 0.2, 0.5e-3)
    cfg = SensorConfig.preset("realistic", quant_omega=0.0, quant_p=0.0, quant_q=0.0)
    sm = SensorModel(cfg, seed=3)
    n = 4000
    rows = np.array([[r.omega, r.p1, r.p2, r.Ps, *r.q] for r in
                     (sm.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q) for _ in range(n))])
    err = rows - np.array([0.1, 100.0, 50.0, 255.0, *Q])
    sig = np.array([2e-4, 0.2, 0.2, 0.2, 5e-4, 5e-4, 5e-4])
    np.testing.assert_allclose(err.std(axis=0), sig, rtol=0.06)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sig / math.sqrt(n))
    corr = np.corrcoef(err.T)
    assert np.max(np.abs(corr - np.eye(7))) < 0.08  # independent channels


def test_quantisation_steps():
    assert quantise(0.123456, 1e-4) == pytest.approx(0.1235)
    assert quantise(0.031, 0.02) == pytest.approx(0.04)
    assert quantise(-0.029, 0.02) == pytest.approx(-0.02)
    assert quantise(1.2345, 0.0) == 1.2345
    cfg = SensorConfig(rate_hz=0.0, quant_omega=1e-4, quant_p=0.02, quant_q=1e-4)
    r = SensorModel(cfg).read(_plant())
    assert r.omega == pytest.approx(0.1235) and abs(r.omega - 0.123456) <= 0.5e-4
    for v, step in ((r.p1, 0.02), (r.p2, 0.02), (r.Ps, 0.02), *((q, 1e-4) for q in r.q)):
        assert abs(v / step - round(v / step)) < 1e-6
    assert abs(r.p1 - 120.3) <= 0.01 + 1e-12


def test_sampling_holds_between_samples():
    plant = _plant()
    sm = SensorModel(SensorConfig(rate_hz=100.0))
    first = sm.read(plant)
    plant.advance(0.005)
    assert sm.read(plant) is first  # 5 ms < 10 ms: held
    plant.advance(0.005)
    second = sm.read(plant)
    assert second is not first and second.t == pytest.approx(0.01)
    assert second.omega != first.omega


def test_seeded_noise_is_deterministic():
    cfg = sensor_preset("realistic")

    def seq(seed):
        sm = SensorModel(cfg, seed=seed)
        return [sm.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q).p1 for _ in range(20)]

    assert seq(7) == seq(7)
    assert seq(7) != seq(8)


def test_prepare_draws_the_next_block_early_and_keeps_the_stream(monkeypatch):
    """SensorModel.prepare (the real-time loop's idle time) draws the next noise block when
    the next sample would have to: the samples are the same, and none of them draws."""
    from plant_emulator.sensors import NOISE_BLOCK

    cfg = sensor_preset("realistic")
    plain, early = SensorModel(cfg, seed=3), SensorModel(cfg, seed=3)
    draws: list[str] = []
    real = early._refill

    def counting() -> None:
        import inspect

        draws.append(inspect.stack()[1].function)
        real()

    monkeypatch.setattr(early, "_refill", counting)
    early.prepare()  # the first block, before the first sample
    a, b = [], []
    for _ in range(2 * NOISE_BLOCK + 5):
        a.append(plain.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q))
        b.append(early.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q))
        early.prepare()
    assert a == b
    assert draws == ["prepare"] * 3  # blocks 1, 2 and 3, each before a sample needed it
    ideal = SensorModel(sensor_preset("ideal"))
    ideal.prepare()  # no noise: nothing to draw
    assert ideal._noise == []


def test_bad_configs():
    with pytest.raises(SensorConfigError, match="allowed: ideal, realistic"):
        sensor_preset("noisy")
    with pytest.raises(SensorConfigError, match="sigma_p"):
        SensorConfig(sigma_p=-1.0)
    assert SensorConfigError.user_error is True


@pytest.mark.parametrize("blocks, rows", [(0, 0), (0, 5), (3, 17)])
def test_normals_ahead_draws_its_blocks_at_once_on_the_same_stream(blocks: int, rows: int,
                                                                   monkeypatch) -> None:
    """normals_ahead (the compiled batch loop's noise) draws every block it needs in one call
    and keeps them as arrays, never block by block through the samples' lists: the rows are
    those the samples would have drawn, and the samples after them go on with the stream."""
    from plant_emulator.sensors import NOISE_BLOCK

    count = blocks * NOISE_BLOCK + rows  # (3, 17): across three block boundaries
    cfg = sensor_preset("realistic")
    a, b = SensorModel(cfg, seed=11), SensorModel(cfg, seed=11)
    a.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q)  # the first block, one row used
    b.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q)
    refills: list[int] = []
    real = b._refill

    def counting() -> None:
        refills.append(b._noise_at)
        real()

    monkeypatch.setattr(b, "_refill", counting)
    ahead = b.normals_ahead(count)
    assert ahead.shape == (count, 8)
    assert np.array_equal(ahead, np.array([a._normals() for _ in range(count)]).reshape(-1, 8))
    assert refills == []
    for _ in range(NOISE_BLOCK + 3):  # the samples after them, into the next block
        ra = a.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q)
        assert b.measure(0.0, 0.1, 0.0, 100.0, 50.0, 255.0, Q) == ra
