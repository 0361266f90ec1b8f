"""A campaign's rows against the batch run, a campaign in a folder, resuming, the files.

The runs use a 1 s version of paper-flat (``short_scenario``, also used by the other campaign
tests) so the whole file stays fast.
"""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import pytest

from controller.params import load_controller_params
from hil.sim.batch import run_batch
from hil.sim.campaign_metrics import COLUMNS
from hil.sim.campaign_run import run_campaign
from hil.sim.campaign_spec import CampaignError, make_spec, spec_json
from hil.sim.campaign_store import read_rows
from hil.sim.campaign_task import run_one
from hil.sim.campaign_variants import context, variant_scenario, variant_seed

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
