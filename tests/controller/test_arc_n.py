"""ARC-N (controller/arc_n.py): today's sets still build today's ARC; with the conditioning
off ARC-N is ARC to the bit; the [noise] table is checked like every other key."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from pathlib import Path

import pytest

from controller.arc import ARCController, loss_hat_values
from controller.arc_n import ARCNController
from controller.baselines import DRCController
from controller.factory import make_controller
from controller.params import PARAM_SETS, ControllerParamsError, load_controller_params
from controller.types import Measurement


def _meas(k: int, dt: float = 0.005) -> Measurement:
    t = k * dt
    return Measurement(t=t, omega=0.3 * math.sin(0.7 * t) + 1e-3 * math.sin(37.0 * t),
                       p1=120.0 + 10.0 * math.sin(3.0 * t), p2=80.0 - 5.0 * math.cos(2.0 * t),
                       Ps=255.0, q=(0.5 + 0.1 * t, 2.0 - 0.05 * t, 1.5), omega_input=0.5)


def _run(ctrl: ARCController, n: int = 300) -> list[tuple[float, ...]]:
    out = []
    ctrl.reset(_meas(0))
    for k in range(n):
        c = ctrl.step(_meas(k))
        out.append((c.i_a_mA, c.i_b_mA, c.diag.u, c.diag.e_w, c.diag.Q_Ld, *c.diag.beta_hat))
    return out


@pytest.mark.parametrize("name", ["arc-paper", "arc-paper-tight", "paper-literal"])
def test_existing_sets_build_todays_controllers(name: str) -> None:
    p = load_controller_params(name)
    assert not p.conditioned
    assert type(make_controller("arc", p)) is ARCController
    assert type(make_controller("drc", p)) is DRCController


def test_machine_set_builds_arc_n() -> None:
    p = load_controller_params("arc-n")
    assert p.conditioned and "arc-n" in PARAM_SETS
    arc = make_controller("arc", p)
    drc = make_controller("drc", p)
    assert isinstance(arc, ARCNController) and arc.adapt
    assert isinstance(drc, ARCNController) and not drc.adapt


def test_conditioning_off_is_arc_to_the_bit() -> None:
    p = load_controller_params("arc-paper")
    assert _run(ARCNController(p)) == _run(ARCController(p))


def test_conditioning_on_changes_the_command_and_stays_finite() -> None:
    p = load_controller_params("arc-n")
    rows = _run(make_controller("arc", p))  # type: ignore[arg-type]
    base = _run(ARCController(load_controller_params("arc-paper")))
    assert rows != base
    assert all(math.isfinite(x) for r in rows for x in r)


def test_reset_sample_is_evaluated_without_advancing() -> None:
    p = load_controller_params("arc-n")
    a, b = make_controller("arc", p), make_controller("arc", p)
    a.reset(_meas(0))
    b.reset(_meas(0))
    assert a.step(_meas(0)) == b.step(_meas(0))
    assert a.observer is not None and a.observer.w_hat == _meas(0).omega  # type: ignore[attr-defined]


def test_copy_and_pickle_continue_identically() -> None:
    p = load_controller_params("arc-n")
    c = make_controller("arc", p)
    c.reset(_meas(0))
    for k in range(50):
        c.step(_meas(k))
    twins = [copy.deepcopy(c), pickle.loads(pickle.dumps(c))]
    ref = [c.step(_meas(k)) for k in range(50, 80)]
    for t in twins:
        assert [t.step(_meas(k)) for k in range(50, 80)] == ref


def test_reversal_band_holds_small_reversals_at_zero() -> None:
    def meas(k: int) -> Measurement:  # the operator reverses every second
        return dataclasses.replace(_meas(k), omega_input=0.5 if (k // 200) % 2 == 0 else -0.5)

    def reversals(c: ARCController) -> list[float]:
        """|u| of every command that reversed the valve."""
        c.reset(meas(0))
        out, last = [], 0.0
        for k in range(800):
            u = c.step(meas(k)).diag.u
            if u != 0.0:
                if last and (u > 0) != (last > 0):
                    out.append(abs(u))
                last = u
        return out

    p = load_controller_params("arc-paper")
    plain = reversals(ARCController(p))
    assert any(a < 0.5 for a in plain)
    c = ARCNController(dataclasses.replace(p, u_reversal_band=0.5))
    held = reversals(c)
    assert all(a >= 0.5 for a in held) and len(held) <= len(plain)
    assert c.reversals_held > 0


def test_a_small_first_command_gives_the_valve_no_direction() -> None:
    """After reset the valve has no direction: commands below the band are held at 0 until
    one reaches it (a first command from the noise would make the real one a reversal)."""
    p = load_controller_params("arc-paper")
    plain = ARCController(p)
    plain.reset(_meas(0))
    first = [abs(plain.step(_meas(k)).diag.u) for k in range(1, 60)]
    band = 0.5 * max(first)
    assert 0.0 < min(u for u in first if u > 0.0) < band  # the law starts below the band
    c = ARCNController(dataclasses.replace(p, u_reversal_band=band))
    c.reset(_meas(0))
    us = [c.step(_meas(k)).diag.u for k in range(1, 60)]
    k0 = next(i for i, u in enumerate(us) if u != 0.0)
    assert abs(us[k0]) >= band  # the first command that moves the valve reaches the band
    assert all(u == 0.0 for u in us[:k0]) and c.reversals_held == k0 > 0

def _at_rest(k: int, omega_input: float = 0.0) -> Measurement:
    """Standstill on unloaded ground: omega is gyro-like noise, p1 ~ p2."""
    t = k * 0.005
    return Measurement(t=t, omega=1e-3 * math.sin(37.0 * t), p1=30.0 + 0.5 * math.sin(5.0 * t),
                       p2=30.0 - 0.5 * math.cos(3.0 * t), Ps=255.0, q=(0.5, 2.0, 1.5),
                       omega_input=omega_input)


def _rest_run(p, n: int = 400, omega_input: float = 0.0) -> tuple[ARCNController, list]:
    c = ARCNController(p)
    c.reset(_at_rest(0, omega_input))
    return c, [c.step(_at_rest(k, omega_input)) for k in range(1, n)]


def test_rest_park_holds_the_valve_and_the_estimates_at_standstill() -> None:
    base = load_controller_params("arc-paper")
    _, free = _rest_run(base)
    assert any(cmd.diag.u != 0.0 for cmd in free[100:])  # the law dithers on the noise
    c, parked = _rest_run(dataclasses.replace(base, u_rest_band=0.5))
    assert c.rest_held > 300 and c.parked
    tail = parked[100:]
    assert all(cmd.i_a_mA == 0.0 and cmd.i_b_mA == 0.0 and cmd.diag.u == 0.0 for cmd in tail)
    frozen = [cmd.diag.beta_hat for cmd in tail]  # the estimates each step used
    assert all(b == frozen[0] for b in frozen)  # no adaptation while parked


@pytest.mark.parametrize("change", [
    {"rest_load_max_bar": 0.0},  # every |P_Ld| counts as a load to hold (as on a slope)
    {"u_rest_band": 1e-9},  # a band no command is below
])
def test_rest_park_needs_no_load_and_a_small_command(change: dict) -> None:
    p = dataclasses.replace(load_controller_params("arc-paper"), **{"u_rest_band": 0.5, **change})
    c, cmds = _rest_run(p)
    assert c.rest_held == 0 and not c.parked
    assert any(cmd.diag.u != 0.0 for cmd in cmds[100:])


def test_rest_park_only_with_the_operator_neutral() -> None:
    p = dataclasses.replace(load_controller_params("arc-paper"), u_rest_band=0.5)
    c, _ = _rest_run(p, omega_input=0.3)  # a swing commanded: omega_d leaves 0
    assert c.rest_held < 5 and not c.parked


def test_robust_gain_bound() -> None:
    p = dataclasses.replace(load_controller_params("arc-paper"), robust_gain_max=1e-6)
    c = ARCNController(p)
    c.reset(_meas(0))
    for k in range(100):
        d = c.step(_meas(k)).diag
        assert d.robust_gain <= 1e-6
        assert d.Q_Lds == pytest.approx(-d.robust_gain * d.e_p, abs=1e-12)


def _write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "p.toml"
    path.write_text('base = "arc-paper"\nname = "x"\n' + body)
    return path


@pytest.mark.parametrize(("body", "words"), [
    ("[noise]\nobserver_f_Hz = 150.0\n", "Nyquist"),
    ("[noise]\nobserver_order = 5\n", "noise.observer_order"),
    ("[noise]\nwhatever = 1\n", "unknown key 'noise.whatever'"),
    ("[noise]\nu_reversal_band = -0.1\n", "noise.u_reversal_band"),
    ("[noise]\nu_rest_band = nan\n", "noise.u_rest_band"),
    ("[noise]\nrest_load_max_bar = -1\n", "noise.rest_load_max_bar"),
    ("[noise]\ndisturbance_feedforward = true\n", "noise.disturbance_feedforward"),
    ("[noise]\nfriction_feedforward = 1\n", "noise.friction_feedforward"),
    ("[noise]\ndelay_prediction_max_ms = 5.0\n", "noise.delay_prediction_max_ms.*5 ms"),
    ("[noise]\ndelay_prediction_max_ms = -1.0\n", "noise.delay_prediction_max_ms"),
])
def test_bad_noise_keys_are_refused(tmp_path: Path, body: str, words: str) -> None:
    with pytest.raises(ControllerParamsError, match=words):
        load_controller_params(_write(tmp_path, body))


def test_a_set_may_leave_the_noise_table_out(tmp_path: Path) -> None:
    p = load_controller_params(_write(tmp_path, ""))
    assert not p.conditioned and p.observer_f_Hz == 0.0


@pytest.mark.parametrize("omega0, start", [(0.0015, 0.0), (-0.0019, 0.0), (0.0025, 0.0025),
                                            (-0.3, -0.3)])
def test_reset_inside_the_rest_band_starts_from_standstill(omega0: float, start: float) -> None:
    """With the rest park on, a first |omega| below rest_omega_d (gyro noise at standstill)
    starts the trajectory and the observer at 0; above it eq. (27) as the paper: w_d(0) = w(0)."""
    p = load_controller_params("arc-n")
    assert p.rest_omega_d_rad_s == 0.002
    m0 = dataclasses.replace(_at_rest(0, 0.5), omega=omega0)
    c = ARCNController(p)
    c.reset(m0)
    assert c.traj.w == start and c.observer.w_hat == start
    assert c.step(m0).diag.omega_d == pytest.approx(start, abs=1e-3)
    off = ARCNController(dataclasses.replace(p, u_rest_band=0.0))  # park off: eq. (27) always
    off.reset(m0)
    assert off.traj.w == omega0


TERMS = (220.0, 9.0, 3.0, -0.4, 1.5, 0.2)  #: I_c, I_cb and their rates [1000 kg*m^2 ...]


def test_loss_hat_all_zero_is_table_3() -> None:
    """Friction and disturbance off: T_loss^ = 0 and its rate 0, exactly (the paper's sets
    compute the numbers they computed before)."""
    assert loss_hat_values(0.37, -0.2, TERMS, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0) == (0.0, 0.0)


def test_loss_hat_is_table_2_friction_on_w_d_minus_the_observed_torque() -> None:
    b_c, F_c, w_s, d, r, m = 28.4, 8.652, 1e-3, 0.031, -0.4, 1.7
    w_d, wd1 = 0.0004, 0.2
    T, T_dot = loss_hat_values(w_d, wd1, TERMS, b_c, F_c, w_s, d, r, m)
    want = b_c * w_d + F_c * math.tanh(w_d / w_s) - (TERMS[0] + TERMS[1] * m) * d
    assert abs(T - want) <= 1e-12 * abs(want)

    def T_at(h: float) -> float:  # along w_d' = wd1, d' = r, the inertia at its rate
        terms = (TERMS[0] + h * TERMS[2], TERMS[1] + h * TERMS[3], *TERMS[2:])
        return loss_hat_values(w_d + h * wd1, wd1, terms, b_c, F_c, w_s, d + h * r, r, m)[0]

    h = 1e-7
    assert T_dot == pytest.approx((T_at(h) - T_at(-h)) / (2 * h), rel=1e-5)


def test_friction_feedforward_raises_P_Ld_by_the_friction_on_w_d() -> None:
    """One step from the same state: the friction feedforward adds T_f(w_d) / D_mp to P_Ld
    (eq. 14 with T_loss^), nothing else changes before it."""
    p = load_controller_params("arc-n")
    off = ARCNController(dataclasses.replace(p, friction_feedforward=False,
                                             disturbance_feedforward=False))
    on = ARCNController(dataclasses.replace(p, disturbance_feedforward=False))
    for c in (off, on):
        c.reset(_meas(0))
        for k in range(1, 40):
            c.step(_meas(k))
    on.__setstate__(copy.deepcopy(off.__getstate__()) | {"params": on.params,
                                                          "gains": on.gains})
    d_off, d_on = off.step(_meas(40)).diag, on.step(_meas(40)).diag
    assert d_on.omega_d == d_off.omega_d
    w_d = d_on.omega_d
    T_f = p.observer_b_c * w_d + p.observer_F_c * math.tanh(w_d / p.observer_w_s)
    assert T_f > 1.0
    assert d_on.P_Ld - d_off.P_Ld == pytest.approx(T_f / p.D_mp, rel=1e-9)


def test_disturbance_feedforward_uses_the_observer_state() -> None:
    p = load_controller_params("arc-n")
    c = ARCNController(p)
    c.reset(_meas(0))
    for k in range(1, 60):
        c.step(_meas(k))
    _w, d, r, m = c.observer.x
    assert c.disturbance == (float(d), float(r), float(m))
    assert d != 0.0 and r != 0.0
    off = ARCNController(dataclasses.replace(p, disturbance_feedforward=False))
    off.reset(_meas(0))
    off.step(_meas(1))
    assert off.disturbance == (0.0, 0.0, 0.0)  # off: Table 3's T_loss^ part stays 0


def test_the_law_predicts_over_the_delay_it_is_told_up_to_its_maximum() -> None:
    """set_loop_delay (controller.arc_n, item 8): the horizon is the delay told, at most
    delay_prediction_max_ms; none for a non-finite or negative delay or with the maximum 0;
    a reset keeps it; told nothing (the service today), the law is the one without it."""
    n = load_controller_params("arc-n")
    c = ARCNController(n)
    assert c.delay_prediction_s == 0.0
    c.set_loop_delay(0.0015)
    assert c.delay_prediction_s == pytest.approx(0.0015, abs=1e-15)
    c.reset(_meas(0))
    assert c.delay_prediction_s == pytest.approx(0.0015, abs=1e-15)
    # whole 0.5 ms sub-steps of the pressure observer: an estimate's jitter or a rounding
    # error (the lockstep service's estimate is ~1e-13 s) does not move the horizon
    for told, horizon in ((0.0012, 0.001), (0.0014, 0.0015), (3e-13, 0.0), (0.0002, 0.0)):
        c.set_loop_delay(told)
        assert c.delay_prediction_s == pytest.approx(horizon, abs=1e-15), told
    c.set_loop_delay(0.02)
    assert c.delay_prediction_s == n.delay_prediction_max_ms * 1e-3
    for bad in (math.nan, math.inf, -0.001):
        c.set_loop_delay(bad)
        assert c.delay_prediction_s == 0.0
    off = ARCNController(dataclasses.replace(n, delay_prediction_max_ms=0.0))
    off.set_loop_delay(0.0015)
    assert off.delay_prediction_s == 0.0
    assert _run(off) == _run(ARCNController(n))
    told = ARCNController(n)
    told.set_loop_delay(0.0015)
    ran = _run(told)
    assert ran != _run(ARCNController(n)) and all(math.isfinite(v) for r in ran for v in r)
    # omega_d stays the trajectory's at the sample, the law's error is the one tau ahead
    ahead, plain = ARCNController(n), ARCNController(n)
    ahead.set_loop_delay(0.0015)
    for c in (ahead, plain):
        c.reset(_meas(0))
    for k in range(40):
        ca, cp = ahead.step(_meas(k)), plain.step(_meas(k))
    assert ca.diag.omega_d == cp.diag.omega_d and ca.diag.e_w != cp.diag.e_w
