"""The compiled controller step (controller.jit, controller.kernels) against the plain-Python
path, on random states: the same numbers (asserted to 1e-12 relative; in fact bit for bit).
Also: compiled once at construction, never in a step; numba's on-disk cache; the switch off;
importing controller/ does not import numba."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import jit, kernels
from controller.arc import ARCController
from controller.baselines import DRCController, PIController
from controller.params import load_controller_params
from controller.types import Measurement
from purekit.jit import package_stamp

REPO = Path(__file__).resolve().parents[2]
P = load_controller_params("arc-paper")
LIT = load_controller_params("paper-literal")
REL = 1e-12

pytestmark = pytest.mark.skipif(jit.kernels() is None, reason="numba switched off or missing")


def close(a: float, b: float) -> bool:
    return (a == b or (math.isnan(a) and math.isnan(b))
            or math.isclose(a, b, rel_tol=REL, abs_tol=1e-300))


def flat(x: object) -> list[float]:
    if isinstance(x, (tuple, list)):
        return [y for e in x for y in flat(e)]
    return [float(x)]  # type: ignore[arg-type]


def random_measurement(rng: np.random.Generator, t: float) -> Measurement:
    q = (0.5 + rng.uniform(-0.6, 0.6), 2.1 + rng.uniform(-0.8, 0.8),
         1.6 + rng.uniform(-0.8, 0.8))
    return Measurement(t, rng.uniform(-0.8, 0.8), rng.uniform(-5.0, 260.0),
                       rng.uniform(-5.0, 260.0), rng.uniform(240.0, 260.0), q,
                       rng.uniform(-0.7, 0.7))


def randomise(ctrl: ARCController | PIController, rng: np.random.Generator,
              params: object) -> None:
    """Random SVF, trajectory and estimates / integral (inside their bounds)."""
    svf = ctrl.inertia.svf
    svf.x[:] = rng.uniform(-1.0, 2.5, 3).tolist()
    svf.v[:] = rng.uniform(-0.5, 0.5, 3).tolist()
    ctrl.traj.reset(rng.uniform(-0.6, 0.6), rng.uniform(-0.2, 0.2))
    ctrl.traj.j = rng.uniform(-5.0, 5.0)
    if isinstance(ctrl, ARCController):
        lo, hi = np.array(params.beta_min), np.array(params.beta_max)  # type: ignore[attr-defined]
        ctrl.beta_hat[:] = (lo + rng.random(6) * (hi - lo)).tolist()
    else:
        ctrl.integral = rng.uniform(-0.5, 0.5)


def twins(cls: type, params: object) -> tuple:
    a, b = cls(params), cls(params)
    b._jit = None  # the plain-Python path of the same class
    return a, b


@pytest.mark.parametrize("cls", [ARCController, DRCController, PIController])
@pytest.mark.parametrize("params", [P, LIT, dataclasses.replace(P, use_raw_q_for_inertia=True)],
                         ids=["arc-paper", "paper-literal", "raw-q"])
def test_compiled_step_equals_plain_python_on_random_states(cls: type, params: object) -> None:
    rng = np.random.default_rng(12)
    for trial in range(25):
        a, b = twins(cls, params)
        m0 = random_measurement(rng, 0.0)
        a.reset(m0)
        b.reset(m0)
        seed = int(rng.integers(2**31))
        randomise(a, np.random.default_rng(seed), params)
        randomise(b, np.random.default_rng(seed), params)
        for k in range(0 if trial % 2 else 1, 6):  # k = 0: the reset sample itself
            if k == 3 and trial % 3 == 0:
                a.set_feedback_scale(0.5)
                b.set_feedback_scale(0.5)
            m = random_measurement(rng, k * params.dt_s)  # type: ignore[attr-defined]
            ca, cb = a.step(m), b.step(m)
            got = [ca.i_a_mA, ca.i_b_mA, *flat(dataclasses.astuple(ca.diag))]
            want = [cb.i_a_mA, cb.i_b_mA, *flat(dataclasses.astuple(cb.diag))]
            assert all(close(x, y) for x, y in zip(got, want, strict=True)), (got, want)
        assert all(close(x, y) for x, y in zip(a.traj.output, b.traj.output, strict=True))
        assert all(close(x, y) for x, y in zip(a.inertia.svf.x + a.inertia.svf.v,
                                               b.inertia.svf.x + b.inertia.svf.v, strict=True))
        assert all(close(x, y) for x, y in zip(a._terms, b._terms, strict=True))
        if isinstance(a, ARCController):
            assert all(close(x, y) for x, y in zip(a.beta_hat, b.beta_hat, strict=True))
        else:
            assert close(a.integral, b.integral)


def test_compiled_kernel_equals_its_own_python_source() -> None:
    """The kernel's source run as plain Python (``py_func``) against the compiled code, with
    the loss feedforward's friction constants and a random observer disturbance in."""
    k = jit.kernels()
    assert k is not None
    ctrl = ARCController(dataclasses.replace(P, friction_feedforward=True, observer_b_c=28.4,
                                             observer_F_c=8.652))
    rng = np.random.default_rng(3)
    m = random_measurement(rng, 0.0)
    ctrl.reset(m)
    c = ctrl._constants()
    tables, n_c = ctrl._consts[6], ctrl._consts[7]
    py = k.dispatchers["arc"].py_func
    assert py is kernels.arc_kernel
    for _ in range(50):
        state = rng.uniform(-1.0, 1.0, 9).tolist()
        terms = tuple((rng.uniform(150, 300), rng.uniform(5, 15), *rng.uniform(-5, 5, 4)))
        lo, hi = np.array(P.beta_min), np.array(P.beta_max)
        beta = tuple((lo + rng.random(6) * (hi - lo)).tolist())
        meas = random_measurement(rng, 0.0)
        args = (bool(rng.integers(2)), True, *state, terms, beta, meas.omega, meas.p1, meas.p2,
                meas.Ps, *meas.q, meas.omega_input, c, 5, False, tables, n_c,
                *rng.uniform(-0.5, 0.5, 2), rng.uniform(0.0, 3.4))
        got, want = flat(k.arc(*args)), flat(py(*args))
        assert all(close(x, y) for x, y in zip(got, want, strict=True))


def test_nothing_compiles_after_construction() -> None:
    """Eager signatures, then disable_compile(): other argument types raise instead of
    compiling inside the 200 Hz loop."""
    k = jit.kernels()
    assert k is not None
    for d in k.dispatchers.values():
        assert len(d.signatures) == 1 and not d._can_compile
    with pytest.raises(TypeError):
        k.dispatchers["pi"]("not", "the", "signature")


def test_a_fresh_process_imports_without_numba_then_loads_the_kernels_from_the_cache(
) -> None:
    """Importing every controller module does not import numba (numba loads threading and
    socket; tests/test_layers.py checks the imports); constructing a controller loads the
    kernels from numba's on-disk cache (compiled once per checkout, e.g. by this test run)."""
    modules = sorted(".".join(p.relative_to(REPO).with_suffix("").parts)
                     for p in (REPO / "controller").glob("*.py") if p.name != "__init__.py")
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print('numba' in sys.modules)\n"
            "from controller.arc import ARCController\n"
            "from controller.params import load_controller_params\n"
            "from controller import jit\n"
            "ARCController(load_controller_params('arc-paper'))\n"
            "s = jit.kernels().dispatchers['arc'].stats\n"
            "print(sum(s.cache_hits.values()), sum(s.cache_misses.values()), s.cache_path)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] == "False"
    hits, misses, path = int(out[1]), int(out[2]), out[3]
    assert hits == 1 and misses == 0, out
    assert Path(path).is_dir()


def test_the_cache_key_covers_every_file_of_the_package(tmp_path: Path) -> None:
    for f in sorted((REPO / "controller").glob("*.py")):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    base = package_stamp(tmp_path)
    assert base == package_stamp(REPO / "controller")
    (tmp_path / "trajectory.py").write_text((tmp_path / "trajectory.py").read_text() + "\n# x\n")
    assert package_stamp(tmp_path) != base  # an edit of a called function recompiles


def test_switched_off_runs_the_plain_path_with_the_same_numbers() -> None:
    code = ("from controller import jit\n"
            "from controller.arc import ARCController\n"
            "from controller.params import load_controller_params\n"
            "from controller.types import Measurement\n"
            "c = ARCController(load_controller_params('arc-paper'))\n"
            "m = Measurement(0.0, 0.1, 80.0, 30.0, 255.0, (0.5, 2.1, 1.6), 0.5)\n"
            "c.reset(m)\n"
            "for k in range(1, 20):\n"
            "    d = c.step(Measurement(k * 0.005, 0.1, 80.0, 30.0, 255.0, (0.5, 2.1, 1.6),"
            " 0.5))\n"
            "print(jit.kernels() is None, repr(d.i_a_mA), repr(d.diag.Q_Ld))")
    env = {**os.environ, "SWING_HIL_JIT": "0"}
    off = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True, env=env).stdout.split()
    on = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                        text=True, check=True).stdout.split()
    assert off[0] == "True" and on[0] == "False"
    assert off[1:] == on[1:]


def test_controllers_and_plants_still_pickle_and_copy() -> None:
    import copy
    import pickle

    from plant_emulator.plant import Plant
    from plant_emulator.scenario import load_scenario

    rng = np.random.default_rng(5)
    for cls in (ARCController, PIController):
        a = cls(P)
        a.reset(random_measurement(rng, 0.0))
        a.step(random_measurement(rng, P.dt_s))
        m = random_measurement(rng, 2 * P.dt_s)
        twins = (pickle.loads(pickle.dumps(a)), copy.deepcopy(a))
        want = a.step(m)
        for b in twins:
            assert b._jit is not None and b.step(m) == want
    plant = Plant.from_scenario(load_scenario("paper-slope"))
    plant.advance_steps(30)
    other = pickle.loads(pickle.dumps(plant))
    plant.advance_steps(1500)
    other.advance_steps(1500)
    assert other.truth() == plant.truth()
