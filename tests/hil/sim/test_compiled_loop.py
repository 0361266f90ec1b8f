"""The compiled batch loop (hil.sim.compiled_loop) against the reference closed_loop: every
column of every row to the bit, the objects left as the reference leaves them, and the runs it
does not cover going through the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.factory import make_controller
from controller.limits import CommandLimiter
from controller.params import load_controller_params
from hil.runs.collector import RunCollector
from hil.runs.run import COLUMNS
from hil.sim import compiled_loop as cl
from hil.sim.batch import run_batch
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorConfig, SensorModel

PARAMS = load_controller_params("arc-paper")
ARC_N = load_controller_params("arc-n")
pytestmark = pytest.mark.skipif(cl.compiled() is None, reason="numba switched off")


def _setup(kind: str, scenario: str, preset: str | None, seed: int, m_L: float | None = None,
           params=PARAMS):
    sc = load_scenario(scenario)
    if preset is not None:
        sc = dataclasses.replace(sc, sensors=SensorConfig.preset(preset))
    if m_L is not None:
        sc = dataclasses.replace(sc, m_L=m_L)
    return (sc, Plant.from_scenario(sc, dt=0.0005), SensorModel(sc.sensors, seed=seed),
            make_controller(kind, params), CommandLimiter(params))


def _reference(kind, scenario, preset, seed, delay, periods=None, m_L=None, limits=True,
               params=PARAMS):
    sc, plant, sensors, ctrl, lim = _setup(kind, scenario, preset, seed, m_L, params)
    rows = np.array([cl.row_of(s) for s in closed_loop(
        sc, plant, sensors, ctrl, PARAMS.dt_s, delay=delay, limiter=lim if limits else None,
        periods=periods)])
    return rows, plant, ctrl, lim


def _compiled(kind, scenario, preset, seed, delay, periods=None, m_L=None, limits=True,
              block=cl.BLOCK_PERIODS, params=PARAMS):
    sc, plant, sensors, ctrl, lim = _setup(kind, scenario, preset, seed, m_L, params)
    assert cl.unsupported(plant, sensors, ctrl, PARAMS.dt_s, delay, lim) is None
    rows = np.concatenate(list(cl.loop_rows(
        sc, plant, sensors, ctrl, PARAMS.dt_s, delay=delay, limiter=lim if limits else None,
        periods=periods, max_periods=block)))
    return rows, plant, ctrl, lim


def _same(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape
    diff = ~((a == b) | (np.isnan(a) & np.isnan(b)))
    if diff.any():
        r, c = np.argwhere(diff)[0]
        pytest.fail(f"row {r} column {COLUMNS[c]}: {a[r, c]!r} != {b[r, c]!r}")


def test_columns_are_the_batch_columns() -> None:
    assert cl.COLUMNS == COLUMNS
    assert len(cl.COLUMNS) == cl.N_COLS


@pytest.mark.parametrize("kind", ["arc", "drc", "pi"])
@pytest.mark.parametrize(("scenario", "preset", "delay"), [
    ("paper-flat", None, 0.0),
    ("paper-slope", "realistic", 0.0073),  # a delay longer than a period: two in flight
    ("paper-flat", "machine", 0.002),  # noise, ripple and quantisation
])
def test_rows_equal_the_reference_to_the_bit(kind, scenario, preset, delay) -> None:
    ref, p_ref, c_ref, l_ref = _reference(kind, scenario, preset, 5, delay, periods=450)
    got, p_got, c_got, l_got = _compiled(kind, scenario, preset, 5, delay, periods=450)
    _same(ref, got)
    assert ref.shape == (451, len(COLUMNS))
    # the objects as the reference leaves them
    assert p_got.relief_open_time_s == p_ref.relief_open_time_s
    assert p_got.spool_saturated_time_s == p_ref.spool_saturated_time_s
    assert p_got.truth() == p_ref.truth()
    assert (l_got.active, l_got.current_limited, l_got._last) == (
        l_ref.active, l_ref.current_limited, l_ref._last)
    assert c_got.traj.output == c_ref.traj.output
    if kind == "arc":
        assert c_got.beta_hat == c_ref.beta_hat
    if kind == "pi":
        assert c_got.integral == c_ref.integral


@pytest.mark.parametrize("kind", ["arc", "drc"])
@pytest.mark.parametrize(("scenario", "preset", "delay"), [
    ("paper-flat", None, 0.0),
    ("paper-slope", "realistic", 0.0073),
    ("paper-flat", "machine", 0.002),
])
def test_arc_n_rows_equal_the_reference_to_the_bit(kind, scenario, preset, delay) -> None:
    """ARC-N (and DRC on its conditioning) in the compiled loop, blocks of 333 periods: the
    rows, the estimates and every filter state as the reference leaves them."""
    ref, p_ref, c_ref, l_ref = _reference(kind, scenario, preset, 5, delay, periods=900,
                                          params=ARC_N)
    got, p_got, c_got, l_got = _compiled(kind, scenario, preset, 5, delay, periods=900,
                                         block=333, params=ARC_N)
    assert type(c_got).__name__ == "ARCNController"
    _same(ref, got)
    assert p_got.truth() == p_ref.truth()
    assert (l_got.active, l_got.current_limited) == (l_ref.active, l_ref.current_limited)
    assert c_got.traj.output == c_ref.traj.output
    assert c_got.beta_hat == c_ref.beta_hat
    assert np.array_equal(c_got._ns, c_ref._ns, equal_nan=True)
    assert c_got.reversals_held == c_ref.reversals_held > 0


def test_limits_and_relief_with_a_long_delay_and_small_blocks() -> None:
    """10.3 ms of delay chatters into the relief: both limits act, three commands in flight;
    blocks of 37 periods carry every piece of state across block ends."""
    ref, p_ref, _, l_ref = _reference("arc", "paper-slope", "realistic", 2, 0.0103, m_L=2.5)
    got, p_got, _, l_got = _compiled("arc", "paper-slope", "realistic", 2, 0.0103, m_L=2.5,
                                     block=37)
    _same(ref, got)
    assert l_ref.active > 0 and l_ref.current_limited > 0 and p_ref.relief_open_time_s > 0
    assert (l_got.active, l_got.current_limited) == (l_ref.active, l_ref.current_limited)
    assert p_got.relief_open_time_s == p_ref.relief_open_time_s


def test_without_limits() -> None:
    ref, *_ = _reference("drc", "paper-flat", "realistic", 1, 0.0103, periods=300, limits=False)
    got, *_ = _compiled("drc", "paper-flat", "realistic", 1, 0.0103, periods=300, limits=False)
    _same(ref, got)


def test_runs_it_does_not_cover_go_through_the_reference() -> None:
    sc, plant, sensors, ctrl, lim = _setup("arc", "paper-flat", "realistic", 3)

    def jitter(k: int) -> float:
        return 0.001 * (k % 3)

    assert "varies" in cl.unsupported(plant, sensors, ctrl, PARAMS.dt_s, jitter, lim)
    got = np.concatenate(list(cl.loop_rows(sc, plant, sensors, ctrl, PARAMS.dt_s, jitter,
                                           lim, periods=250)))
    ref, *_ = _reference("arc", "paper-flat", "realistic", 3, jitter, periods=250)
    _same(ref, got)
    slow = SensorModel(SensorConfig(rate_hz=100.0), seed=0)
    assert "slower" in cl.unsupported(plant, slow, ctrl, PARAMS.dt_s, 0.0, lim)
    assert cl.unsupported(plant, sensors, make_controller("arc", ARC_N), PARAMS.dt_s, 0.0,
                          lim) is None

    class Other(type(make_controller("arc", ARC_N))):  # a subclass the loop does not know
        pass

    other = Other(ARC_N)
    assert "no compiled loop" in cl.unsupported(plant, sensors, other, PARAMS.dt_s, 0.0, lim)


def test_numba_switched_off_is_a_reason(monkeypatch) -> None:
    _sc, plant, sensors, ctrl, lim = _setup("pi", "paper-flat", None, 0)
    monkeypatch.setattr(cl, "compiled", lambda: None)
    assert cl.unsupported(plant, sensors, ctrl, PARAMS.dt_s, 0.0, lim) == "numba is switched off"


def test_run_batch_uses_it_with_the_same_metrics() -> None:
    sc = dataclasses.replace(load_scenario("paper-flat"), duration_s=3.0)
    a = run_batch(sc, "arc", PARAMS, seed=4, delay_s=0.002)
    rows = np.array([cl.row_of(s) for s in closed_loop(
        sc, Plant.from_scenario(sc), SensorModel(sc.sensors, seed=4),
        make_controller("arc", PARAMS), PARAMS.dt_s, delay=0.002,
        limiter=CommandLimiter(PARAMS))])
    assert a.metrics["complete"] is True
    _same(np.column_stack([a.columns[c] for c in COLUMNS]), rows)
    ref = RunCollector(COLUMNS)
    for r in rows.tolist():  # the reference rows one by one, as run_batch added them before
        ref.add(r)
    expected = ref.metrics.as_dict(a.metrics["relief_open_s"])
    assert {k: a.metrics[k] for k in expected} == expected


def test_normals_ahead_continues_the_stream() -> None:
    cfg = SensorConfig.preset("realistic")
    plant = Plant.from_scenario(load_scenario("paper-flat"))
    a, b = SensorModel(cfg, seed=9), SensorModel(cfg, seed=9)
    a.read(plant)
    b.read(plant)
    ahead = b.normals_ahead(700)  # across a NOISE_BLOCK boundary
    drawn = np.array([a._normals() for _ in range(700)])
    assert np.array_equal(ahead, drawn)
    assert a._normals() == b._normals()


def test_memory_per_block_not_per_run() -> None:
    """A 24-hour run holds the link grid and the inputs of one block at a time, never the
    whole run's (8 GB of grid for 24 h)."""
    sc = dataclasses.replace(load_scenario("paper-flat"), duration_s=86400.0)
    plant = Plant.from_scenario(sc)
    sensors = SensorModel(sc.sensors, seed=0)
    ctrl = make_controller("arc", PARAMS)
    rows = cl.loop_rows(sc, plant, sensors, ctrl, PARAMS.dt_s, 0.0, CommandLimiter(PARAMS),
                        max_periods=500)
    first = next(rows)  # period 0 and the first block only
    assert first.shape == (501, len(COLUMNS))
    loop = cl._Compiled(sc, plant, sensors, ctrl, PARAMS.dt_s, 0.0, None, None)
    assert loop.n == 86400 * 200
    _ch0, grids = loop._grids(10_000_001, 4000)
    assert grids.shape[0] <= 4000 * 10 // 1000 + 1
    rows.close()


def test_run_batch_reports_the_loop_alone_beside_the_whole_run(tmp_path) -> None:
    """The realtime factor of the whole run includes recording and streaming every row;
    the loop's own wall time is reported beside it (a part of the whole)."""
    from hil.sim import batch

    sc = dataclasses.replace(load_scenario("paper-flat"), duration_s=1.0)
    batch._LOADED.clear()  # as in a fresh process
    m = run_batch(sc, "arc", ARC_N, timeseries=tmp_path / "timeseries.csv").metrics
    assert 0.0 < m["loop_wall_seconds"] <= m["wall_seconds"]
    assert m["loop_realtime_factor"] == m["sim_seconds"] / m["loop_wall_seconds"]
    assert m["loop_realtime_factor"] >= m["realtime_factor"]
    # the compiled loop is loaded once, before the first run's clock starts
    assert m["loop_load_seconds"] > 0.0
    again = run_batch(sc, "arc", ARC_N).metrics
    assert again["loop_load_seconds"] == 0.0
    assert {k: again[k] for k in ("rms_e_w", "max_abs_e_w")} == {
        k: m[k] for k in ("rms_e_w", "max_abs_e_w")}
