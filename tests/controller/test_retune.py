"""New parameters for a running controller without a reset (controller/retune.py): the gains
change from the next step on, the state (trajectory, filters, observers, estimates) goes on,
and a field the running law cannot take is refused with nothing changed."""

from __future__ import annotations

import copy
import dataclasses
import math

import pytest

from controller.arc import ARCController
from controller.factory import make_controller
from controller.params import load_controller_params
from controller.retune import ARC_LIVE_FIELDS, RetuneError, changed_fields, check_live
from controller.types import Command, Measurement


def _meas(k: int, dt: float = 0.005) -> Measurement:
    t = k * dt
    return Measurement(t=t, omega=0.3 * math.sin(0.7 * t), p1=120.0 + 10.0 * math.sin(3.0 * t),
                       p2=80.0 - 5.0 * math.cos(2.0 * t), Ps=255.0,
                       q=(0.5 + 0.1 * t, 2.0 - 0.05 * t, 1.5), omega_input=0.5)


def _row(c: Command) -> tuple[float, ...]:
    d = c.diag
    return (c.i_a_mA, c.i_b_mA, d.omega_d, d.e_w, d.P_Ld, d.e_p, d.Q_Ld, d.u, *d.beta_hat)


def _started(kind: str, set_name: str, n: int = 200):
    ctrl = make_controller(kind, load_controller_params(set_name))
    ctrl.reset(_meas(0))
    for k in range(n):
        ctrl.step(_meas(k))
    return ctrl


@pytest.mark.parametrize("set_name", ["arc-n", "arc-paper"])
def test_the_same_set_again_changes_nothing(set_name: str) -> None:
    a = _started("arc", set_name)
    b = copy.deepcopy(a)
    b.set_params(dataclasses.replace(b.nominal))  # an equal set, a new object
    for k in range(200, 260):
        assert _row(a.step(_meas(k))) == _row(b.step(_meas(k)))


@pytest.mark.parametrize("set_name", ["arc-n", "arc-paper"])
def test_a_new_gain_acts_from_the_next_step_on_the_running_state(set_name: str) -> None:
    a = _started("arc", set_name)
    b = copy.deepcopy(a)
    new = dataclasses.replace(b.nominal, k_w=2.0 * b.nominal.k_w)
    b.set_params(new)
    ra, rb = _row(a.step(_meas(200))), _row(b.step(_meas(200)))
    # the state went on: same desired velocity and error (no reset, no re-initialisation) ...
    assert rb[2:4] == ra[2:4]
    # ... and the law used the new k_w: P_Ld of eq. (14) moved by k_w * e_w's share
    assert rb[4] != ra[4]
    assert b.params.k_w == new.k_w and b.gains.k_w == new.k_w


def test_the_compiled_step_and_the_python_step_agree_after_a_change() -> None:
    a = _started("arc", "arc-paper")
    new = dataclasses.replace(a.nominal, k_p=1.5 * a.nominal.k_p, w_p=2.0 * a.nominal.w_p,
                              Gamma=tuple(0.5 * g for g in a.nominal.Gamma))
    a.set_params(new)
    b = copy.deepcopy(a)
    for k in range(200, 230):
        ra, rb = _row(a._step_compiled(_meas(k))), _row(b._step_python(_meas(k)))
        assert rb == pytest.approx(ra, rel=1e-9, abs=1e-9)


def test_the_long_delay_scale_stays_on_a_new_set() -> None:
    a = _started("arc", "arc-n")
    a.set_feedback_scale(0.5)
    a.set_params(dataclasses.replace(a.nominal, k_w=100.0))
    assert a.nominal.k_w == 100.0 and a.params.k_w == 50.0 and a.feedback_scale == 0.5


@pytest.mark.parametrize("field,value", [("dt_s", 0.01), ("observer_f_Hz", 2.0),
                                         ("beta_max", (9.0, 1.0, 200.0, 1.0, 900.0, 1.0)),
                                         ("i_max_mA", 500.0)])
def test_a_field_the_running_law_cannot_take_is_refused_and_nothing_changes(
        field: str, value: object) -> None:
    a = _started("arc", "arc-n")
    b = copy.deepcopy(a)
    before = b.params
    with pytest.raises(RetuneError, match=field):
        b.set_params(dataclasses.replace(b.nominal, **{field: value}, k_w=1.0))
    assert b.params is before
    for k in range(200, 220):
        assert _row(a.step(_meas(k))) == _row(b.step(_meas(k)))


def test_pi_takes_new_gains_and_keeps_its_integrator() -> None:
    a = _started("pi", "arc-paper")
    integral = a.integral
    b = copy.deepcopy(a)
    b.set_params(dataclasses.replace(b.params, pi_Kp=2.0 * b.params.pi_Kp))
    assert b.integral == integral and b._Kp == 2.0 * a._Kp
    assert _row(a.step(_meas(200)))[:2] != _row(b.step(_meas(200)))[:2]
    with pytest.raises(RetuneError, match="k_w"):
        b.set_params(dataclasses.replace(b.params, k_w=1.0))


def test_changed_fields_lists_old_and_new() -> None:
    p = load_controller_params("arc-n")
    q = dataclasses.replace(p, k_w=81.0, Gamma=(1.0,) * 6)
    assert changed_fields(p, q) == {"k_w": (80.0, 81.0), "Gamma": (p.Gamma, (1.0,) * 6)}
    check_live(p, q, ARC_LIVE_FIELDS)
    assert isinstance(make_controller("arc", p), ARCController)
