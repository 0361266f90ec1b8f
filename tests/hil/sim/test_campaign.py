"""hil.sim.campaign: sampling, variants, the rows against the batch run, resuming, the files.

The runs use a 1 s version of paper-flat (``short_scenario``) so the whole file stays fast.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from controller.params import load_controller_params
from hil.sim.batch import run_batch
from hil.sim.campaign import (
    COLUMNS,
    DEFAULT_BOX,
    DIMENSIONS,
    CampaignError,
    context,
    large_reversals,
    latin_hypercube,
    make_spec,
    parse_controllers,
    parse_range,
    run_metrics,
    run_one,
    spec_json,
    variant_scenario,
    variant_seed,
)
from hil.sim.campaign_run import run_campaign
from hil.sim.campaign_store import read_rows
from plant_emulator.scenario import SCENARIO_DIR

SHORT = """
name = "short-flat"
duration_s = {duration}
slope_deg = 0.0
m_L_1000kg = 3.0
[operator]
interpolation = "step"
points = [[0.0, 0.5], [0.5, 0.0]]
[links]
kind = "cosine"
q0_deg = [30.0, 120.0, 90.0]
amplitude_deg = [15.0, -30.0, -45.0]
period_s = 8.0
[initial]
p1_bar = 30.0
p2_bar = 30.0
"""


def short_scenario(folder: Path, duration: float = 1.0) -> str:
    """A paper-flat-like scenario of ``duration`` s in ``folder``; returns its path."""
    path = folder / "short-flat.toml"
    path.write_text(SHORT.format(duration=duration))
    return str(path)


def comparable(rows: list[dict]) -> list[dict]:
    """Rows without the wall time (the only column that differs between equal runs)."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


# -- the request ------------------------------------------------------------------------------

@pytest.mark.parametrize(("dim", "text", "want"), [
    ("payload_1000kg", "5:1", "LO must be <= HI"),
    ("payload_1000kg", "-1:2", "outside [0, 100]"),
    ("beta_e_scale", "nan:1", "outside (0, 100]"),
    ("beta_e_scale", "0:1", "outside (0, 100]"),
    ("slope_deg", "-90:10", "outside (-90, 90)"),
    ("delay_ms", "0:inf", "outside [0, 1000]"),
    ("sigma_omega", "a:b", "expected LO:HI"),
    ("sigma_p_bar", "1:2:3", "expected LO:HI"),
])
def test_bad_ranges_name_the_option(dim: str, text: str, want: str) -> None:
    with pytest.raises(CampaignError) as exc:
        parse_range(dim, text)
    assert DIMENSIONS[dim].option in str(exc.value) and want in str(exc.value)
    assert exc.value.user_error


def test_ranges_and_controllers_parse() -> None:
    assert parse_range("slope_deg", "-10:10") == (-10.0, 10.0)
    assert parse_range("delay_ms", "4.5") == (4.5, 4.5)
    assert parse_controllers("ARC, pi") == ("arc", "pi")
    for bad in ("arc,foo", "", "arc,arc"):
        with pytest.raises(CampaignError, match="--controller"):
            parse_controllers(bad)


def test_spec_checks_grid_and_samples() -> None:
    with pytest.raises(CampaignError, match="--grid"):
        make_spec(3, 0, {"payload_1000kg": (0.0, 1.0)}, grid=("payload_1000kg", "delay_ms"))
    with pytest.raises(CampaignError, match="--samples"):
        make_spec(0, 0, {})
    spec = make_spec(4, 0, {"payload_1000kg": (0.0, 1.0), "delay_ms": (0.0, 2.0)},
                     grid=("payload_1000kg", "delay_ms"))
    assert spec.n_variants == 16


# -- sampling -----------------------------------------------------------------------------

def test_latin_hypercube_has_one_point_per_stratum_and_is_seeded() -> None:
    u = latin_hypercube(50, 3, np.random.default_rng(7))
    assert u.shape == (50, 3) and np.all((u >= 0.0) & (u < 1.0))
    for j in range(3):
        assert sorted(np.floor(u[:, j] * 50).astype(int).tolist()) == list(range(50))
    assert np.array_equal(u, latin_hypercube(50, 3, np.random.default_rng(7)))
    assert not np.array_equal(u, latin_hypercube(50, 3, np.random.default_rng(8)))


def test_variants_keep_the_nominal_values_and_round_the_delay(tmp_path: Path) -> None:
    spec = make_spec(20, 3, {"payload_1000kg": (1.0, 2.0), "delay_ms": (0.0, 7.0)},
                     scenario=short_scenario(tmp_path))
    ctx = context(spec_json(spec))
    assert len(ctx.variants) == 20
    for v in ctx.variants:
        assert 1.0 <= v["payload_1000kg"] <= 2.0
        assert v["delay_ms"] / 0.5 == round(v["delay_ms"] / 0.5)  # whole plant steps
        assert v["beta_e_scale"] == 1.0 and v["inertia_scale"] == 1.0
        assert v["slope_deg"] == 0.0 and v["sigma_omega"] == 0.0 and v["sigma_p_bar"] == 0.0
    assert set(ctx.variants[0]) == set(DIMENSIONS)


def test_default_box_when_no_range_is_given() -> None:
    assert make_spec(2, 0, {}).ranges == DEFAULT_BOX


def test_grid_is_the_full_grid_with_the_others_at_their_middle(tmp_path: Path) -> None:
    spec = make_spec(3, 0, {"payload_1000kg": (0.0, 6.0), "slope_deg": (-4.0, 4.0),
                            "inertia_scale": (0.8, 1.0)}, grid=("slope_deg", "payload_1000kg"),
                     scenario=short_scenario(tmp_path))
    vs = context(spec_json(spec)).variants
    assert sorted({(v["slope_deg"], v["payload_1000kg"]) for v in vs}) == sorted(
        (s, m) for s in (-4.0, 0.0, 4.0) for m in (0.0, 3.0, 6.0))
    assert all(v["inertia_scale"] == pytest.approx(0.9) for v in vs)


def test_variant_truth_reaches_the_plant(tmp_path: Path) -> None:
    from plant_emulator.plant import Plant

    spec = make_spec(1, 0, {"payload_1000kg": (1.5, 1.5), "beta_e_scale": (0.5, 0.5),
                            "slope_deg": (5.0, 5.0), "inertia_scale": (2.0, 2.0),
                            "sigma_omega": (1e-3, 1e-3), "sigma_p_bar": (0.3, 0.3)},
                     scenario=short_scenario(tmp_path))
    ctx = context(spec_json(spec))
    sc = variant_scenario(ctx, 0, ctx.variants[0])
    plant = Plant.from_scenario(sc)
    nominal = Plant.from_scenario(ctx.scenario)
    assert plant.params.m_L == 1.5 and plant.params.beta_e == 0.5 * nominal.params.beta_e
    assert plant.params.alpha == pytest.approx(math.radians(5.0))
    assert sc.sensors.sigma_omega == 1e-3 and sc.sensors.sigma_p == 0.3
    assert [c for c, _, _ in plant.machine.I_c] == [2.0 * c for c, _, _ in
                                                     nominal.machine.I_c]
    assert plant.machine.A == nominal.machine.A  # gravity moments unchanged


# -- one run against hil simulate's -------------------------------------------------------

@pytest.mark.parametrize("ranges", [
    {},  # nominal
    {"delay_ms": (2.5, 2.5), "payload_1000kg": (1.0, 1.0)},
    {"sigma_omega": (2e-4, 2e-4), "sigma_p_bar": (0.2, 0.2), "inertia_scale": (1.1, 1.1)},
])
def test_a_row_is_the_batch_run_of_that_truth(tmp_path: Path, ranges: dict) -> None:
    """The campaign's loop and metrics are run_batch's (hil simulate): the same numbers."""
    spec = make_spec(1, 5, ranges or {"delay_ms": (0.0, 0.0)}, controllers=("arc",),
                     scenario=short_scenario(tmp_path))
    ctx = context(spec_json(spec))
    v = ctx.variants[0]
    row = run_one(ctx, 0, "arc")
    assert spec.params == "arc-n"  # the default set
    run = run_batch(variant_scenario(ctx, 0, v), "arc", load_controller_params(spec.params),
                    delay_s=v["delay_ms"] * 1e-3, seed=variant_seed(5, 0))
    m = run.metrics
    for key in ("rms_e_w", "max_abs_e_w", "max_p1", "max_p2", "relief_open_s",
                "spool_saturated_fraction", "spool_sign_changes"):
        assert row[key] == m[key], key


def test_flags_follow_their_definitions() -> None:
    n = 201
    calm = run_metrics(np.full(n, 1e-4), np.full(n, 100.0), np.full(n, 50.0),
                       np.full(n, 0.1), 0.0, 1.0)
    assert not calm["chatter"] and not calm["unstable"] and calm["spool_sign_changes"] == 0
    bang = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # full reversal every period
    ch = run_metrics(np.full(n, 1e-3), np.full(n, 100.0), np.full(n, 50.0), bang, 0.0, 1.0)
    assert ch["chatter"] and ch["spool_sign_changes"] == n - 1
    assert ch["spool_saturated_fraction"] == 1.0
    dither = np.where(np.arange(n) % 2 == 0, 0.01, -0.01)  # small noise-driven dither
    assert not run_metrics(np.zeros(n), np.ones(n), np.ones(n), dither, 0.0, 1.0)["chatter"]
    # a rate-limited limit cycle (the command limits allow only a small step per period):
    # 5 Hz, peak 0.6, so 10 large reversals in 1 s
    slow = 0.6 * np.sin(2 * np.pi * 5.0 * np.arange(n) * 0.005)
    assert large_reversals(slow) == 9
    assert run_metrics(np.zeros(n), np.ones(n), np.ones(n), slow, 0.0, 1.0)["chatter"]
    assert not run_metrics(np.zeros(n), np.ones(n), np.ones(n), 0.2 * np.sign(slow), 0.0,
                           1.0)["chatter"]  # reversals, but below the peak of a large one
    e = np.full(n, 1e-3)
    e[50] = 0.3
    assert run_metrics(e, np.ones(n), np.ones(n), np.zeros(n), 0.0, 1.0)["unstable"]
    assert run_metrics(np.zeros(n), np.ones(n), np.ones(n), np.zeros(n), 0.1, 1.0)["unstable"]
    p = np.ones(n)
    p[3] = math.nan
    assert run_metrics(np.zeros(n), p, np.ones(n), np.zeros(n), 0.0, 1.0)["unstable"]


# -- a campaign in a folder ---------------------------------------------------------------

def test_campaign_files_resume_and_refusal(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    spec = make_spec(4, 2, {"payload_1000kg": (0.0, 6.0), "delay_ms": (0.0, 6.0)},
                     controllers=("arc", "pi"), scenario=sc)
    out = tmp_path / "c"
    res = run_campaign(spec, out, workers=1)
    assert res.complete and res.ran == 8 and res.skipped == 0
    rows = read_rows(out / "results.parquet")
    assert len(rows) == 8 and tuple(rows[0]) == COLUMNS
    assert [(r["variant"], r["controller"]) for r in rows] == [
        (k, c) for k in range(4) for c in ("arc", "pi")]
    assert all(isinstance(r["chatter"], bool) and isinstance(r["unstable"], bool) for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["counts"]["rows"] == 8
    assert set(summary["pass_fraction"]) == {"arc", "pi"}
    assert summary["bound_rms_e_w"] == 5e-4 and "chatter" in summary["definitions"]
    maps = list(out.glob("map_*.png"))
    assert len(maps) == 1 and maps[0].stat().st_size > 1000  # two dimensions: one pair
    again = run_campaign(spec, out, workers=1)
    assert again.ran == 0 and again.skipped == 8
    assert comparable(again.rows) == comparable(rows)
    other = make_spec(5, 2, {"payload_1000kg": (0.0, 6.0)}, controllers=("arc", "pi"),
                      scenario=sc)
    with pytest.raises(CampaignError, match=r"--out .* other arguments"):
        run_campaign(other, out, workers=1)
    looser = dataclasses.replace(spec, bound=1e-2)  # only the summary changes
    assert run_campaign(looser, out, workers=1).ran == 0
    assert json.loads((out / "summary.json").read_text())["bound_rms_e_w"] == 1e-2


def test_a_stopped_campaign_keeps_what_finished_and_resumes_to_the_same_rows(
        tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    spec = make_spec(6, 4, {"inertia_scale": (0.7, 1.3), "sigma_omega": (0.0, 5e-4)},
                     controllers=("arc", "drc"), scenario=sc)
    stop = threading.Event()

    def progress(done: int, total: int) -> None:
        if done >= 4:  # two variants done
            stop.set()

    part = run_campaign(spec, tmp_path / "a", workers=1, stop=stop, on_progress=progress,
                        report=False)
    assert not part.complete and len(part.rows) == 4
    rest = run_campaign(spec, tmp_path / "a", workers=1, report=False)
    assert rest.complete and rest.skipped == 4 and rest.ran == 8
    whole = run_campaign(spec, tmp_path / "b", workers=1, report=False)
    assert comparable(rest.rows) == comparable(whole.rows)


def test_builtin_scenario_name_is_accepted() -> None:
    assert (SCENARIO_DIR / "paper-flat.toml").is_file()
    spec = make_spec(1, 0, {"payload_1000kg": (3.0, 3.0)}, scenario="paper-flat")
    assert spec.scenario_digest and context(spec_json(spec)).scenario.duration_s == 10.0
