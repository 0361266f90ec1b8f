"""Closed-loop targets and theory checks on the batch simulation (docs/spec/arc.md).

The batch simulation is deterministic (ideal sensors, fixed-step RK4), so thresholds are
exact numbers. Runs are cached per module: about 15 closed-loop runs of 10-12 s simulated
time, ~10-20 s in total on the reference machine, hence the module-wide ``slow`` marker (they
still run by default).

Measured values at the time of writing (arc-paper parameters, w_p = 1e-8, docs/tuning.md):
ARC 2.84e-4 / 3.93e-4 rad/s RMS e_w (flat / 7 deg slope), DRC 2.02e-3 / 3.77e-3,
PI (tuned: Kp 1500, Ki 1000) 3.04e-3 / 3.10e-3. (arc-paper-tight, w_p = 4e-8: ARC
2.53e-4 / 3.69e-4, but no delay margin.)
"""

from __future__ import annotations

import dataclasses
import functools
import sys

import numpy as np
import pytest

from controller.factory import make_controller
from controller.params import ControllerParams, load_controller_params
from controller.types import Diagnostics
from hil.runs.run import RunResult
from hil.sim.batch import run_batch
from hil.sim.loop import closed_loop
from plant_emulator.plant import Plant
from plant_emulator.scenario import SCENARIO_DIR, Scenario, load_scenario, scenario_from_dict
from plant_emulator.sensors import SensorModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

pytestmark = pytest.mark.slow

GROUNDS = ("paper-flat", "paper-slope")
#: docs/spec/arc.md "What the default set must achieve": RMS e_w bound per ground [rad/s]
ARC_RMS_BOUND = {"paper-flat": 3.0e-4, "paper-slope": 4.5e-4}
RELIEF_BAR = 250.0  # line relief setting (docs/spec/arc.md plant conventions) [bar]
#: ARC vs the tuned PI as measured (docs/tuning.md §3: 10.7x flat, 7.9x slope); the earlier
#: goal of 20x held only against an untuned PI (docs/spec/arc.md says why)
PI_RATIO_DEFENDED = 7.5


# ---------------------------------------------------------------- cached runs and scenarios
@functools.cache
def params(name: str) -> ControllerParams:
    return load_controller_params(name)


def _scenario_data(name: str) -> dict:
    return tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text())


@functools.cache
def scenario(name: str) -> Scenario:
    """Built-in scenarios plus the test-only ones below."""
    if name == "const-step":
        # constant parameters (links fixed, level ground): step to 0.3 rad/s held 12 s
        d = _scenario_data("const-flat")
        d.update(name="const-step", duration_s=12.0)
        d["operator"] = {"interpolation": "step", "points": [[0.0, 0.3]]}
        return scenario_from_dict(d, where="test const-step")
    if name == "moving-start":
        # start already swinging at 0.2 rad/s with P_L = 30 bar (for eq. 27 / Theorem 1c)
        d = _scenario_data("paper-flat")
        d.update(name="moving-start", duration_s=0.05)
        d["operator"] = {"interpolation": "step", "points": [[0.0, 0.2]]}
        d["initial"] = {"theta_rad": 0.0, "omega_rad_s": 0.2, "p1_bar": 60.0, "p2_bar": 30.0}
        return scenario_from_dict(d, where="test moving-start")
    return load_scenario(name)


@functools.cache
def run(scen: str, kind: str, pset: str = "arc-paper", limits: bool = True) -> RunResult:
    return run_batch(scenario(scen), kind, params(pset), limits=limits)


def rms(scen: str, kind: str, pset: str = "arc-paper") -> float:
    return float(run(scen, kind, pset).metrics["rms_e_w"])  # type: ignore[arg-type]


@functools.cache
def drive(scen: str, pset: str = "arc-paper", include_Cs4: bool | None = None
          ) -> tuple[Diagnostics, ...]:
    """The loop of :func:`hil.sim.batch.run_batch`, keeping every ARC Diagnostics record."""
    p = params(pset)
    if include_Cs4 is not None:
        p = dataclasses.replace(p, include_Cs4=include_Cs4)
    sc = scenario(scen)
    plant = Plant.from_scenario(sc, dt=0.0005)
    sensors = SensorModel(sc.sensors, seed=0)
    loop = closed_loop(sc, plant, sensors, make_controller("arc", p), p.dt_s)
    out = [step.cmd.diag for step in loop]
    return tuple(out)


def betas(r: RunResult) -> np.ndarray:
    return np.column_stack([r.columns[f"beta_hat_{i}"] for i in range(1, 7)])


# ---------------------------------------------------------------- docs/spec/arc.md targets
@pytest.mark.parametrize("ground", GROUNDS)
def test_arc_rms_error_meets_target(ground: str) -> None:
    assert rms(ground, "arc") <= ARC_RMS_BOUND[ground]


@pytest.mark.parametrize("kind", ["arc", "drc", "pi"])
@pytest.mark.parametrize("ground", GROUNDS)
def test_relief_never_opens_and_pressures_in_bounds(ground: str, kind: str) -> None:
    m = run(ground, kind).metrics
    assert m["relief_open_s"] == 0.0
    assert max(m["max_p1"], m["max_p2"]) < RELIEF_BAR  # type: ignore[type-var]
    assert min(m["min_p1"], m["min_p2"]) > 0.0  # type: ignore[type-var]
    assert m["spool_saturated_fraction"] == 0.0


@pytest.mark.parametrize("ground", GROUNDS)
def test_arc_at_least_5x_better_than_drc(ground: str) -> None:
    assert rms(ground, "drc") >= 5.0 * rms(ground, "arc")


@pytest.mark.parametrize("ground", GROUNDS)
def test_arc_at_least_7_5x_better_than_tuned_pi(ground: str) -> None:
    """What the measurements defend against the tuned PI (10.7x flat, 7.9x slope)."""
    assert rms(ground, "pi") >= PI_RATIO_DEFENDED * rms(ground, "arc")


def test_pi_gains_are_the_tuned_ones() -> None:
    """The comparisons above are against the tuned PI of docs/tuning.md, not a detuned one."""
    p = params("arc-paper")
    assert (p.pi_Kp, p.pi_Ki, p.pi_feedforward) == (1500.0, 1000.0, True)


# ---------------------------------------------------------------- paper-literal chatters
@pytest.mark.parametrize("kind", ["arc", "drc"])
@pytest.mark.parametrize("ground", GROUNDS)
def test_paper_literal_chatters_at_200_hz(ground: str, kind: str) -> None:
    """docs/spec/arc.md: Table 3 as printed saturates the spool > 99 % of samples and opens the
    relief (the control law alone: the supervisory pressure limit is off here)."""
    m = run(ground, kind, "paper-literal", limits=False).metrics
    assert m["spool_saturated_fraction"] > 0.99  # type: ignore[operator]
    assert m["relief_open_s"] > 0.0  # type: ignore[operator]
    assert m["spool_sign_changes"] > 200  # type: ignore[operator]
    assert m["rms_e_w"] > 10.0 * ARC_RMS_BOUND[ground]  # type: ignore[operator]


@pytest.mark.parametrize("ground", GROUNDS)
def test_paper_literal_estimates_slam_into_projection_bounds(ground: str) -> None:
    """b2^, b4^, b6^ start at 0 (inside); with paper-literal they sit on a bound most of the
    time, with arc-paper they never touch one."""
    free = [1, 3, 5]  # 0-based indices of b2, b4, b6
    for pset, lo_frac, hi_frac in (("paper-literal", 0.8, 1.0), ("arc-paper", 0.0, 0.0)):
        p = params(pset)
        est = betas(run(ground, "arc", pset))[:, free]
        lo, hi = np.asarray(p.beta_min)[free], np.asarray(p.beta_max)[free]
        at_bound = np.mean((est <= lo) | (est >= hi), axis=0)
        assert np.all(at_bound >= lo_frac) and np.all(at_bound <= hi_frac), (pset, at_bound)


# ---------------------------------------------------------------- theory checks
def test_asymptotic_tracking_with_constant_parameters() -> None:
    """Theorem 1b: links fixed, flat, constant command -> e_w -> 0 (below 1e-5 rad/s)."""
    r = run("const-step", "arc")
    t, e = r.columns["t"], np.abs(r.columns["e_w"])
    first, last = e[t <= 1.0].max(), e[t >= t[-1] - 1.0].max()
    assert last < 1e-5
    assert last < 1e-3 * first  # it decays, not merely starts small
    assert r.metrics["relief_open_s"] == 0.0


@pytest.mark.parametrize("scen", ["paper-flat", "paper-slope", "moving-start"])
def test_eq27_initialisation_gives_zero_initial_errors(scen: str) -> None:
    """Theorem 1c: with eq. (27), e_w(0) = 0 and e_p(0) = 0, also when starting in motion."""
    d0 = drive(scen)[0]
    assert d0.P_L != 0.0 or scen != "moving-start"  # the moving start really has P_L = 30 bar
    assert abs(d0.e_w) <= 1e-12
    assert abs(d0.e_p) <= 1e-9 * max(1.0, abs(d0.P_L))
    r = run(scen, "arc")
    assert abs(r.columns["e_w"][0]) <= 1e-12 and abs(r.columns["e_p"][0]) <= 1e-9 * 30.0


@pytest.mark.parametrize("pset", ["arc-paper", "paper-literal"])
@pytest.mark.parametrize("ground", GROUNDS)
def test_estimates_never_leave_projection_bounds(ground: str, pset: str) -> None:
    p = params(pset)
    est = betas(run(ground, "arc", pset))
    assert np.all(np.isfinite(est))
    assert np.all(est >= np.asarray(p.beta_min)) and np.all(est <= np.asarray(p.beta_max))
    assert np.ptp(est, axis=0).max() > 0.0  # the estimates do move (ARC adapts)


def test_own_loop_reproduces_run_batch() -> None:
    """The Diagnostics loop below is the same closed loop as run_batch (ideal sensors)."""
    e_own = np.array([d.e_w for d in drive("paper-flat")])
    np.testing.assert_allclose(e_own, run("paper-flat", "arc").columns["e_w"], rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("ground", GROUNDS)
def test_robust_terms_are_passive_without_Cs4(ground: str) -> None:
    """e_w P_Lds <= 0 (eq. 20) and, without the -C_s4 I_c term, e_p Q_Lds <= 0 (eq. 28)."""
    diags = drive(ground, include_Cs4=False)
    e_w = np.array([d.e_w for d in diags])
    e_p = np.array([d.e_p for d in diags])
    P_Lds = np.array([d.P_Lds for d in diags])
    Q_Lds = np.array([d.Q_Lds for d in diags])
    assert np.all(np.isfinite(P_Lds)) and np.all(np.isfinite(Q_Lds))
    assert np.all(e_w * P_Lds <= 0.0)
    assert np.all(e_p * Q_Lds <= 0.0)
    assert np.count_nonzero(e_p * Q_Lds < 0.0) > 0.9 * len(diags)  # really acting


@pytest.mark.parametrize("pset", ["arc-paper", "paper-literal"])
@pytest.mark.parametrize("ground", GROUNDS)
def test_robust_terms_passive_up_to_Cs4(ground: str, pset: str) -> None:
    """With the printed -C_s4 I_c term: e_p Q_Lds <= C_s4 I_c e_p^2 <= C_s4 I_max e_p^2."""
    p = params(pset)
    diags = drive(ground, pset)
    e_w = np.array([d.e_w for d in diags])
    e_p = np.array([d.e_p for d in diags])
    P_Lds = np.array([d.P_Lds for d in diags])
    Q_Lds = np.array([d.Q_Lds for d in diags])
    assert np.all(e_w * P_Lds <= 0.0)
    assert np.all(e_p * Q_Lds <= p.C_s4 * p.I_max * e_p**2 + 1e-12)
