"""The compiled ARC-N step (controller.kernels_arc_n, compiled by controller.jit) against the
plain-Python ARC-N step of the same class: every command, diagnostic and piece of state equal
to the bit, for every conditioning option (velocity observers of order 2 and 3, the payload
EKF, ripple notches, pair averages, the pressure observer, the gain bound, leakage, the
reversal band, the rest park, the loss feedforward), ARC and DRC."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from controller import jit, kernels_arc_n
from controller.arc_n import ARCNController
from controller.params import load_controller_params
from controller.types import Measurement

N = load_controller_params("arc-n")
PAPER = load_controller_params("arc-paper")

pytestmark = pytest.mark.skipif(jit.kernels() is None, reason="numba switched off or missing")

VARIANTS = {
    "arc-n": N,
    "velocity-2": dataclasses.replace(N, observer_order=2),
    "velocity-3": dataclasses.replace(N, observer_order=3),
    "velocity-3-kalman": dataclasses.replace(N, observer_order=3, observer_kalman=True),
    "notch-pairs": dataclasses.replace(N, ripple_notch_f_Hz=300.0, pressure_pair_average=True),
    "gain-bound": dataclasses.replace(N, robust_gain_max=0.05),
    "no-observer": dataclasses.replace(N, observer_f_Hz=0.0, pressure_observer_f_Hz=0.0),
    "no-feedforward": dataclasses.replace(N, disturbance_feedforward=False,
                                          friction_feedforward=False),
}


def twins(params: object, adapt: bool) -> tuple[ARCNController, ARCNController]:
    a, b = ARCNController(params, adapt=adapt), ARCNController(params, adapt=adapt)
    b._jit = None  # the plain-Python path of the same class
    return a, b


def same(x: object, y: object) -> bool:
    """Bit for bit (NaN equal to NaN)."""
    fx = np.asarray(x, dtype=float).ravel()
    fy = np.asarray(y, dtype=float).ravel()
    return fx.shape == fy.shape and bool(np.all((fx == fy) | (np.isnan(fx) & np.isnan(fy))))


def command_numbers(cmd: object) -> list[float]:
    d = cmd.diag  # type: ignore[attr-defined]
    return [cmd.i_a_mA, cmd.i_b_mA, *(float(v) for v in dataclasses.astuple(d)[:-1]),  # type: ignore[attr-defined]
            *d.beta_hat]


def assert_same_state(a: ARCNController, b: ARCNController) -> None:
    assert same(a._ns, b._ns)
    assert same(a.beta_hat, b.beta_hat)
    assert same(a.traj.output, b.traj.output)
    assert same(a.inertia.svf.x + a.inertia.svf.v, b.inertia.svf.x + b.inertia.svf.v)
    assert same(a._terms, b._terms)
    assert (a.parked, a.rest_held, a.reversals_held) == (b.parked, b.rest_held,
                                                          b.reversals_held)


def swing(k: int, rng: np.random.Generator) -> Measurement:
    """A swing with noisy sensors and a 300 Hz ripple sampled at 200 Hz."""
    t = k * 0.005
    ripple = 2.0 * (-1.0) ** k
    w = 0.4 * math.sin(1.3 * t) + 0.004 * rng.standard_normal()
    return Measurement(t, w, 90.0 + 40.0 * math.sin(1.3 * t) + ripple + rng.normal(0, 0.8),
                       40.0 - ripple + rng.normal(0, 0.8), 250.0 + ripple,
                       (0.5 + 0.1 * math.sin(0.7 * t), 2.0, 1.5), 0.4 if t < 3.0 else 0.0)


def at_rest(k: int) -> Measurement:
    """Standstill on unloaded ground (gyro-like noise), the operator neutral."""
    t = k * 0.005
    return Measurement(t, 1e-3 * math.sin(37.0 * t), 30.0 + 0.5 * math.sin(5.0 * t),
                       30.0 - 0.5 * math.cos(3.0 * t), 255.0, (0.5, 2.0, 1.5), 0.0)


@pytest.mark.parametrize("adapt", [True, False], ids=["arc", "drc"])
@pytest.mark.parametrize("name", list(VARIANTS))
def test_compiled_step_equals_the_python_step(name: str, adapt: bool) -> None:
    params = VARIANTS[name]
    a, b = twins(params, adapt)
    rng = np.random.default_rng(7)
    m0 = swing(0, rng)
    a.reset(m0)
    b.reset(m0)
    rng = np.random.default_rng(8)
    meas = [swing(k, rng) for k in range(900)]  # the reset sample, a swing, its stop
    for m in meas:
        ca, cb = a.step(m), b.step(m)
        assert same(command_numbers(ca), command_numbers(cb)), (m.t, ca, cb)
    assert_same_state(a, b)
    assert a.reversals_held > 0 or name == "no-observer"


@pytest.mark.parametrize("adapt", [True, False], ids=["arc", "drc"])
def test_compiled_rest_park_equals_the_python_park(adapt: bool) -> None:
    p = dataclasses.replace(PAPER, u_rest_band=0.5, Q_loss_C_im=0.05)
    a, b = twins(p, adapt)
    a.reset(at_rest(0))
    b.reset(at_rest(0))
    for k in range(1, 400):
        ca, cb = a.step(at_rest(k)), b.step(at_rest(k))
        assert same(command_numbers(ca), command_numbers(cb)), k
    assert a.rest_held > 300 and a.parked
    assert_same_state(a, b)


def test_compiled_step_on_random_states() -> None:
    """Random estimates, trajectory, observer and filter states, and measurements (the reset
    sample included) through both paths."""
    rng = np.random.default_rng(12)
    p = VARIANTS["notch-pairs"]
    lo, hi = np.array(p.beta_min), np.array(p.beta_max)
    for trial in range(30):
        a, b = twins(p, bool(trial % 2))
        m0 = swing(0, rng)
        a.reset(m0)
        b.reset(m0)
        seed = int(rng.integers(2**31))
        for c in (a, b):
            r = np.random.default_rng(seed)
            c.beta_hat[:] = (lo + r.random(6) * (hi - lo)).tolist()
            c.traj.reset(r.uniform(-0.6, 0.6), r.uniform(-0.2, 0.2))
            c._ns[kernels_arc_n.S_OBS:kernels_arc_n.S_OBS + 3] = r.uniform(-0.5, 0.5, 3)
            c._ns[kernels_arc_n.S_NOTCH:kernels_arc_n.S_NOTCH + 9] = r.uniform(-2, 2, 9)
            c._ns[kernels_arc_n.S_POBS:kernels_arc_n.S_POBS + 4] = r.uniform(-1, 1, 4)
            c._ns[kernels_arc_n.S_SIGN] = float(r.integers(-1, 2))
        for k in range(0 if trial % 3 else 1, 8):  # k = 0: the reset sample itself
            m = swing(int(rng.integers(0, 2000)), rng)
            m = dataclasses.replace(m, t=k * p.dt_s)
            assert same(command_numbers(a.step(m)), command_numbers(b.step(m)))
        assert_same_state(a, b)


def test_the_filters_keep_their_state_in_the_controllers_array() -> None:
    c = ARCNController(VARIANTS["notch-pairs"])
    filters = [c.observer, *c._notch, *c._avg, c.p_observer]  # type: ignore[misc]
    assert all(f.s.base is c._ns for f in filters)  # type: ignore[union-attr]


@pytest.mark.parametrize("clone", [copy.deepcopy, lambda c: pickle.loads(pickle.dumps(c))],
                         ids=["deepcopy", "pickle"])
def test_a_copy_has_one_state_of_its_own(clone) -> None:
    """A copied controller's filters point into the copy's own array again (a pickle holds
    each slice as an array of its own), and it continues as the original does."""
    rng = np.random.default_rng(2)
    a = ARCNController(VARIANTS["notch-pairs"])
    a.reset(swing(0, rng))
    for k in range(1, 50):
        a.step(swing(k, rng))
    b = clone(a)
    filters = [b.observer, *b._notch, *b._avg, b.p_observer]
    assert all(f.s.base is b._ns for f in filters)
    rng = np.random.default_rng(3)
    meas = [swing(k, rng) for k in range(50, 120)]
    got = [command_numbers(b.step(m)) for m in meas]
    assert same(got, [command_numbers(a.step(m)) for m in meas])
    assert not np.shares_memory(a._ns, b._ns)
    # the constants stay read-only: the compiled batch loop's one signature takes them so
    assert not b._nconst.flags.writeable and np.array_equal(b._nconst, a._nconst)


def test_one_compiled_signature() -> None:
    k = jit.kernels()
    assert k is not None
    d = k.dispatchers["arc_n"]
    assert len(d.signatures) == 1 and not d._can_compile
    assert d.py_func is kernels_arc_n.arc_n_kernel


@pytest.mark.parametrize("name", ["arc-n", "notch-pairs", "velocity-3"])
def test_compiled_step_equals_the_python_step_through_non_finite_samples(name: str) -> None:
    """A NaN or infinite sensor value now and then (a dropout): every filter's own rule for
    a non-finite sample, the same in both paths."""
    a, b = twins(VARIANTS[name], True)
    rng = np.random.default_rng(21)
    m0 = swing(0, rng)
    a.reset(m0)
    b.reset(m0)
    fields = ("omega", "p1", "p2", "Ps")
    for k in range(1, 500):
        m = swing(k, rng)
        if k % 37 == 0:
            bad = math.nan if k % 2 else math.inf
            m = dataclasses.replace(m, **{fields[(k // 37) % 4]: bad})
        ca, cb = a.step(m), b.step(m)
        assert same(command_numbers(ca), command_numbers(cb)), (k, ca, cb)
    assert_same_state(a, b)


@pytest.mark.parametrize("delay_ms", [0.5, 1.5, 4.5])
@pytest.mark.parametrize("name", ["arc-n", "velocity-2", "velocity-3", "no-observer",
                                  "notch-pairs"])
def test_compiled_step_equals_the_python_step_with_delay_prediction(name: str,
                                                                     delay_ms: float) -> None:
    """The law on the states predicted over the loop delay (controller.arc_n, item 8), and the
    pressure observer's valve behind the commands: the same in both paths, through a NaN or
    infinite sample now and then."""
    a, b = twins(VARIANTS[name], True)
    for c in (a, b):
        c.set_loop_delay(delay_ms * 1e-3)
        assert c.delay_prediction_s == pytest.approx(delay_ms * 1e-3, abs=1e-15)
    rng = np.random.default_rng(31)
    m0 = swing(0, rng)
    a.reset(m0)
    b.reset(m0)
    fields = ("omega", "p1", "p2", "Ps")
    for k in range(900):
        m = swing(k, rng)
        if k % 97 == 50:
            m = dataclasses.replace(m, **{fields[(k // 97) % 4]: math.nan if k % 2 else math.inf})
        ca, cb = a.step(m), b.step(m)
        assert same(command_numbers(ca), command_numbers(cb)), (k, ca, cb)
    assert_same_state(a, b)
