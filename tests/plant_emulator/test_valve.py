"""The valve: orifice law, current calibration, spool dynamics and stops, watchdog."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.links import ConstantLinks
from plant_emulator.params import load_plant_params
from plant_emulator.plant import Plant
from plant_emulator.valve import (
    ValveDriver,
    anticavitation_flow,
    currents_for_opening,
    opening_of_current,
    orifice_flows,
    relief_flow,
    signed_root,
    spool_command,
)

P = load_plant_params()
POSE = (0.5236, 2.0944, 1.5708)


def test_signed_root_is_odd_linear_near_zero_and_continuous():
    ssqrt = signed_root
    assert ssqrt(100.0, 0.5) == 10.0
    assert ssqrt(-100.0, 0.5) == -10.0
    assert ssqrt(0.25, 0.5) == pytest.approx(0.25 / math.sqrt(0.5))
    assert ssqrt(0.0, 0.5) == 0.0
    eps = 1e-12
    assert ssqrt(0.5 - eps, 0.5) == pytest.approx(ssqrt(0.5 + eps, 0.5), abs=1e-9)
    assert ssqrt(-0.5 + eps, 0.5) == pytest.approx(-math.sqrt(0.5), abs=1e-9)


def test_plant_and_controller_share_the_orifice_law_not_the_code():
    """The plant's signed root and the controller's (its valve inversion) are separate code
    (the packages never import each other) of the same docs/spec/arc.md law."""
    from controller.model import ssqrt as controller_ssqrt

    for dp in (-300.0, -0.5, -0.49, -1e-3, 0.0, 0.2, 0.5, 0.51, 7.0, 254.0):
        for band in (0.1, 0.5, 2.0):
            assert signed_root(dp, band) == pytest.approx(controller_ssqrt(dp, band), rel=1e-15,
                                                          abs=1e-15)


def test_current_calibration_deadband_saturation_and_limits():
    assert P.i_deadband == 100.0 and P.i_sat == 600.0 and P.i_max == 700.0
    assert opening_of_current(0.0, P) == 0.0
    assert opening_of_current(100.0, P) == 0.0
    assert opening_of_current(350.0, P) == pytest.approx(0.5)
    assert opening_of_current(600.0, P) == 1.0
    assert opening_of_current(5000.0, P) == 1.0
    assert opening_of_current(-300.0, P) == 0.0
    assert spool_command(350.0, 0.0, P) == pytest.approx(0.5)
    assert spool_command(0.0, 350.0, P) == pytest.approx(-0.5)
    assert spool_command(600.0, 600.0, P) == 0.0


@pytest.mark.parametrize("u", [-1.0, -0.37, -1e-3, 0.0, 0.02, 0.5, 1.0])
def test_currents_for_opening_inverts_the_calibration(u):
    i_a, i_b = currents_for_opening(u, P)
    assert spool_command(i_a, i_b, P) == pytest.approx(u, abs=1e-12)
    assert min(i_a, i_b) == 0.0  # only one solenoid at a time
    assert max(i_a, i_b) <= P.i_sat


def test_orifice_flow_directions():
    # x_v > 0: P -> port 1, port 2 -> T (Q1 into port 1, Q2 out of port 2 are positive)
    Q1, Q2 = orifice_flows(0.5, 100.0, 50.0, P)
    assert pytest.approx(P.Kq * 0.5 * math.sqrt(P.Ps - 100.0)) == Q1
    assert pytest.approx(P.Kq * 0.5 * math.sqrt(50.0 - P.p_ref)) == Q2
    # x_v < 0: port 1 -> T, P -> port 2 (both negative in eq. (3)'s sign convention)
    Q1, Q2 = orifice_flows(-0.5, 100.0, 50.0, P)
    assert pytest.approx(-P.Kq * 0.5 * math.sqrt(100.0 - P.p_ref)) == Q1
    assert pytest.approx(-P.Kq * 0.5 * math.sqrt(P.Ps - 50.0)) == Q2
    # closed valve: no flow; the opening is clipped to the stops
    assert orifice_flows(0.0, 100.0, 50.0, P) == (0.0, 0.0)
    assert orifice_flows(1.7, 100.0, 50.0, P) == orifice_flows(1.0, 100.0, 50.0, P)
    # a chamber above supply pushes back into the supply line
    assert orifice_flows(0.5, 260.0, 50.0, P)[0] < 0.0
    # full opening at a load pressure of 200 bar (each orifice drops (Ps - p_ref - P_L)/2) passes
    # a bit more than the 0.5 rad/s motor flow (docs/spec/arc.md: about 1.3x)
    ratio = P.Kq * math.sqrt((P.Ps - P.p_ref - 200.0) / 2) / (P.D_m * 0.5)
    assert 1.0 < ratio < 1.5


def test_relief_and_anticavitation_flows():
    assert relief_flow(249.0, P) == 0.0
    assert relief_flow(260.0, P) == pytest.approx(P.G_relief * 10.0)
    assert anticavitation_flow(5.0, P) == 0.0
    assert anticavitation_flow(-1.0, P) == pytest.approx(P.G_anticav * 2.0)


def test_valve_driver_watchdog():
    d = ValveDriver(P)
    assert d.currents(0.0) == (0.0, 0.0) and d.expired(0.0)  # nothing ever sent
    d.command(400.0, 0.0, 1.0)
    assert d.currents(1.0) == (400.0, 0.0)
    assert d.currents(1.0 + P.watchdog_s) == (400.0, 0.0)  # "more than" the watchdog time
    assert d.currents(1.0 + P.watchdog_s + 1e-4) == (0.0, 0.0)
    assert d.spool_command(1.0 + 0.03) == 0.0
    d.command(float("nan"), 300.0, 2.0)
    assert d.currents(2.0) == (0.0, 300.0)


def _spool_run(u: float, duration: float = 0.1, dt: float = 0.0005,
               refresh: bool = True) -> tuple[Plant, np.ndarray, np.ndarray]:
    plant = Plant(P, ConstantLinks(POSE), dt, locked_rotor=True)
    i_a, i_b = currents_for_opening(u, P)
    t, x = [0.0], [plant.state.x_v]
    per = round(0.005 / dt)
    for k in range(round(duration / dt)):
        if k == 0 or (refresh and k % per == 0):
            plant.set_valve_currents(i_a, i_b)
        plant.step()
        t.append(plant.t)
        x.append(plant.state.x_v)
    return plant, np.asarray(t), np.asarray(x)


def test_spool_step_matches_50_hz_zeta_071():
    u, dt = 0.5, 0.0005
    _, _, x = _spool_run(u, dt=dt)
    # overshoot of a 2nd-order step: exp(-zeta pi / sqrt(1 - zeta^2)) = 4.2 % for zeta 0.71
    overshoot = (x.max() - u) / u
    assert 0.039 < overshoot < 0.046
    # fit x[k+2] = a1 x[k+1] + a2 x[k] + b u (exact for a sampled linear 2nd-order system)
    X = np.column_stack([x[1:-1], x[:-2], np.full(x.size - 2, u)])
    (a1, a2, _), *_ = np.linalg.lstsq(X, x[2:], rcond=None)
    z = np.roots([1.0, -a1, -a2]).astype(complex)
    lam = np.log(z[0]) / dt
    wn, zeta = abs(lam), -lam.real / abs(lam)
    assert wn == pytest.approx(2 * math.pi * 50.0, rel=0.02)
    assert zeta == pytest.approx(0.71, abs=0.01)
    assert x[-1] == pytest.approx(u, abs=1e-6)


def test_spool_stops_at_full_opening_without_overshoot():
    plant, _, x = _spool_run(1.0, duration=0.05)
    assert x.max() == 1.0  # reached the stop and held there exactly
    assert plant.state.x_v == 1.0 and plant.state.v_v == 0.0
    assert plant.truth().spool_saturated
    assert plant.spool_saturated_time_s > 0.0
    plant, _, x = _spool_run(-1.0, duration=0.05)
    assert x.min() == -1.0 and plant.truth().spool_saturated


def test_watchdog_returns_spool_to_neutral():
    plant, t, x = _spool_run(0.5, duration=0.15, refresh=False)  # one command at t = 0 only
    assert abs(plant.state.x_v) < 1e-3 and abs(plant.state.v_v) < 0.1
    tr = plant.truth()
    assert tr.watchdog_expired and tr.x_cmd == 0.0 and (tr.i_a_mA, tr.i_b_mA) == (0.0, 0.0)
    # the spool followed the command until the watchdog time, then sprang back
    assert x[t <= P.watchdog_s].max() > 0.45
    # refreshed every 5 ms it stays open
    plant, _, _ = _spool_run(0.5, duration=0.15, refresh=True)
    assert plant.state.x_v == pytest.approx(0.5, abs=1e-6)
    assert not plant.truth().watchdog_expired


def test_watchdog_boundary_on_plant_clock():
    plant = Plant(P, ConstantLinks(POSE), 0.0005, locked_rotor=True)
    plant.set_valve_currents(350.0, 0.0)
    plant.advance(P.watchdog_s)  # exactly the watchdog time: still fresh
    assert plant.truth().x_cmd == pytest.approx(0.5)
    plant.step()
    assert plant.truth().x_cmd == 0.0
