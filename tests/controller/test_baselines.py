"""DRC (ARC with Gamma = 0) and the PI baseline (controller.baselines, controller.factory)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.arc import ARCController
from controller.baselines import DRCController, PIController
from controller.factory import make_controller
from controller.params import load_controller_params
from controller.types import Measurement

P = load_controller_params("arc-paper")
Q0 = (math.radians(30.0), math.radians(120.0), math.radians(90.0))


def _m(k: int, omega: float = 0.0, p1: float = 30.0, p2: float = 30.0, w_in: float = 0.5):
    return Measurement(k * P.dt_s, omega, p1, p2, 255.0, Q0, w_in)


def test_drc_keeps_estimates_constant() -> None:
    ctrl = DRCController(P)
    ctrl.reset(_m(0))
    b0 = list(ctrl.beta_hat)
    for k in range(1, 100):
        ctrl.step(_m(k, omega=0.01 * k % 0.3, p1=30 + k))
    assert ctrl.beta_hat == b0


def test_drc_is_arc_with_zero_gamma() -> None:
    drc = DRCController(P)
    arc0 = ARCController(dataclasses.replace(P, Gamma=(0.0,) * 6))
    for c in (drc, arc0):
        c.reset(_m(0))
    for k in range(1, 40):
        a = drc.step(_m(k, omega=0.002 * k, p1=30 + 0.5 * k))
        b = arc0.step(_m(k, omega=0.002 * k, p1=30 + 0.5 * k))
        assert a.i_a_mA == b.i_a_mA and a.i_b_mA == b.i_b_mA
        assert a.diag.Q_Ld == b.diag.Q_Ld


def test_pi_law_unsaturated() -> None:
    ctrl = PIController(P)
    ctrl.reset(_m(0, w_in=0.0))
    # small error: e = w_d - w = -0.001 with w_d held at 0
    cmd = ctrl.step(_m(1, omega=0.001, p1=60.0, w_in=0.0))
    w_d = cmd.diag.omega_d
    e = w_d - 0.001
    assert math.isclose(cmd.diag.Q_Ld, P.D_m * w_d + P.pi_Kp * e, rel_tol=1e-12)
    assert abs(cmd.diag.u) < 1.0
    assert math.isclose(ctrl.integral, e * P.dt_s, rel_tol=1e-12)
    cmd = ctrl.step(_m(2, omega=0.001, p1=60.0, w_in=0.0))
    e2 = cmd.diag.omega_d - 0.001
    assert math.isclose(cmd.diag.Q_Ld, P.D_m * cmd.diag.omega_d + P.pi_Kp * e2
                        + P.pi_Ki * e * P.dt_s, rel_tol=1e-12)
    # PI has no ARC internals: NaN there
    assert all(math.isnan(b) for b in cmd.diag.beta_hat)
    assert math.isnan(cmd.diag.P_Ld) and math.isnan(cmd.diag.robust_gain)


def _saturate(params) -> tuple[PIController, list[float]]:
    ctrl = PIController(params)
    ctrl.reset(_m(0, omega=0.0))
    integrals = []
    for k in range(1, 400):  # motor stalled (w = 0) while w_d ramps to 0.5: spool saturates
        cmd = ctrl.step(_m(k, omega=0.0, p1=250.0, p2=1.0))
        integrals.append((ctrl.integral, cmd.diag.u))
    return ctrl, integrals


def test_pi_anti_windup_stops_integrator_while_saturated() -> None:
    _, hist = _saturate(P)
    sat = [z for z, u in hist if u >= 1.0]
    assert len(sat) > 50  # the test really saturates the spool
    # once saturated, the integrator no longer grows
    first = next(i for i, (_, u) in enumerate(hist) if u >= 1.0)
    assert max(z for z, _ in hist[first:]) <= hist[first][0] + 1e-15
    # control: without anti-windup the same run winds up
    _, hist_none = _saturate(dataclasses.replace(P, pi_anti_windup="none"))
    assert hist_none[-1][0] > 10 * max(hist[-1][0], 1e-3)


def test_pi_integrates_out_of_saturation() -> None:
    """Anti-windup must not block integration that drives the spool out of saturation."""
    ctrl = PIController(P)
    ctrl.reset(_m(0, omega=0.0, w_in=0.0))
    ctrl.integral = 10.0  # wound up positive: Q_Ld large, u saturated at +1
    cmd = ctrl.step(_m(1, omega=0.05, w_in=0.0))  # error negative: unwinding direction
    assert cmd.diag.u == 1.0
    assert ctrl.integral < 10.0


def test_factory_kinds_and_unknown() -> None:
    assert isinstance(make_controller("arc", P), ARCController)
    assert isinstance(make_controller("drc", P), DRCController)
    assert isinstance(make_controller("PI", P), PIController)
    with pytest.raises(ValueError) as exc:
        make_controller("lqr", P)
    assert getattr(type(exc.value), "user_error", False) is True
    assert "lqr" in str(exc.value) and "arc, drc, pi" in str(exc.value)
