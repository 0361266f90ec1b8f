"""The compiled plant (plant_emulator.jit.compiled_kernels) against its plain-Python path:
RK4 with the valve, relief, stops and watchdog, the precomputed link terms and the truth, on
random states and valve commands (to 1e-12; in fact bit for bit). Kept beside the compiled
controller's test (tests/controller/test_compiled.py): the same promise for the other pure
package."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator import physics
from plant_emulator.jit import compiled_kernels
from plant_emulator.machine import along_grid, factor_rows, grid_from_rows
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.valve import currents_for_opening

pytestmark = pytest.mark.skipif(compiled_kernels() is None,
                                reason="numba switched off or missing")


def close(a: float, b: float) -> bool:
    return a == b or math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-300)


@pytest.mark.parametrize("scenario", ["paper-flat", "paper-slope"])
def test_compiled_plant_equals_plain_python_on_random_states(scenario: str) -> None:
    sc = load_scenario(scenario)
    rng = np.random.default_rng(4)
    for _ in range(6):
        init = {"p1": rng.uniform(1.0, 250.0), "p2": rng.uniform(1.0, 250.0),
                "omega": rng.uniform(-0.6, 0.6), "x_v": rng.uniform(-1.0, 1.0),
                "theta": rng.uniform(-3.0, 3.0)}
        from dataclasses import replace

        s = replace(sc, initial=init)
        a, b = Plant.from_scenario(s), Plant.from_scenario(s)
        b._jit = None  # the plain-Python path
        for k in range(300):  # 1.5 s: crosses a chunk of precomputed terms
            if k % 23:  # every 23rd period no command: the watchdog expires sometimes
                u = float(np.clip(rng.normal(0.0, 0.7), -1.0, 1.0))
                for p in (a, b):
                    p.set_valve_currents(*currents_for_opening(u, p.params))
            n = int(rng.integers(1, 12))
            a.advance_steps(n)
            for _ in range(n):
                b.step()
            ta, tb = a.truth(), b.truth()
            for f in ("theta", "omega", "p1", "p2", "x_v", "x_cmd", "Q1", "Q2", "T_g", "I",
                      "I_dot"):
                assert close(getattr(ta, f), getattr(tb, f)), (f, getattr(ta, f), getattr(tb, f))
            assert ta.relief_open == tb.relief_open and ta.watchdog_expired == tb.watchdog_expired
        assert close(a.relief_open_time_s, b.relief_open_time_s)
        assert close(a.spool_saturated_time_s, b.spool_saturated_time_s)


def test_compiled_link_terms_equal_numpy() -> None:
    k = compiled_kernels()
    assert k is not None
    sc = load_scenario("paper-slope")
    p = Plant.from_scenario(sc)
    t = np.linspace(0.0, 10.0, 2001)
    q, qd, _ = sc.links.sample(t)
    for m_L, gsa in ((3.0, p._g_sin_alpha), (0.0, 0.0), (7.5, -1.3)):
        want = along_grid(p.machine, q, qd, m_L, gsa)
        fT, fdT = factor_rows(q, qd, k.rows)
        got = grid_from_rows(p.machine, fT, fdT, m_L, gsa, k.grid)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0.0)


def test_plant_kernels_never_compile_after_construction() -> None:
    k = compiled_kernels()
    assert k is not None
    for d in k.dispatchers.values():
        assert len(d.signatures) == 1 and not d._can_compile
    assert k.dispatchers["advance"].py_func is physics.advance_kernel
