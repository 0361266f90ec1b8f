"""A campaign's report explains itself: one outcome per run behind every count (summary,
printed table and the maps' legends agree), a sensitivity ranking and the failure regions per
controller, maps that show the RMS where a controller fails everywhere, sign conventions.

Synthetic rows (no runs): ARC chatters from 3 ms of delay and goes unstable from 4 ms (the
unstable runs chatter too: the case whose counts disagreed), PI misses the bound everywhere,
its error growing with the slope.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from hil.sim import campaign_report
from hil.sim.campaign_report import (
    CONVENTIONS,
    failure_regions,
    outcome,
    ranking_lines,
    sensitivity,
    spearman,
    summarize,
    table_rows,
)
from hil.sim.campaign_spec import make_spec

BOUND = 5e-4
N = 60


def _rows() -> list[dict[str, Any]]:
    rng = np.random.default_rng(3)
    delay = rng.uniform(0.0, 6.0, N)
    slope = rng.uniform(-10.0, 10.0, N)
    payload = rng.uniform(0.0, 6.0, N)
    rows = []
    for k in range(N):
        truth = {"variant": k, "delay_ms": float(delay[k]), "slope_deg": float(slope[k]),
                 "payload_1000kg": float(payload[k]), "beta_e_scale": 1.0,
                 "inertia_scale": 1.0, "sigma_omega": 0.0, "sigma_p_bar": 0.0}
        arc_rms = 2e-4 * (1.0 + delay[k]) if delay[k] < 4.0 else float("nan")
        rows.append({**truth, "controller": "arc", "rms_e_w": arc_rms, "max_abs_e_w": 0.1,
                     "chatter": bool(delay[k] >= 3.0), "unstable": bool(delay[k] >= 4.0)})
        rows.append({**truth, "controller": "pi", "rms_e_w": 3e-3 * (1.2 + slope[k] / 10.0),
                     "max_abs_e_w": 0.05, "chatter": False, "unstable": False})
    return rows


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> tuple[list[dict[str, Any]], Any, dict[str, Any]]:
    from tests.hil.sim.test_campaign import short_scenario

    spec = make_spec(N, 3, {"delay_ms": (0.0, 6.0), "slope_deg": (-10.0, 10.0),
                            "payload_1000kg": (0.0, 6.0)}, controllers=("arc", "pi"),
                     scenario=short_scenario(tmp_path_factory.mktemp("s")), bound=BOUND)
    ctx = SimpleNamespace(variants=[{}] * N, nominal={"delay_ms": 0.0})
    rows = _rows()
    return rows, spec, summarize(rows, spec, ctx, 1.0, True, 2 * N, 0)  # type: ignore[arg-type]


def test_one_outcome_per_run_and_the_counts_add_up(setup) -> None:
    rows, _, summary = setup
    arc = summary["controllers"]["arc"]
    delay = np.array([r["delay_ms"] for r in rows if r["controller"] == "arc"])
    assert arc["outcomes"] == {"unstable": int((delay >= 4).sum()),
                               "chatter": int(((delay >= 3) & (delay < 4)).sum()),
                               "over_bound": int(((delay * 2e-4 + 2e-4 > BOUND)
                                                  & (delay < 3)).sum()),
                               "pass": arc["pass"]}
    assert sum(arc["outcomes"].values()) == arc["runs"] == N
    # the flags as set: every unstable run here chatters too
    assert arc["flagged"]["chatter"] == int((delay >= 3).sum())
    assert outcome({"rms_e_w": float("nan"), "chatter": False, "unstable": False},
                   BOUND) == "over_bound"


def test_the_table_and_the_map_legends_give_the_same_counts(setup, tmp_path: Path,
                                                            monkeypatch) -> None:
    rows, spec, summary = setup
    figures = []
    real = campaign_report.atomic_write

    def keep(path, mode):  # the figure is saved through this: catch the caller's figure
        import inspect

        figures.append(inspect.currentframe().f_back.f_locals["fig"])
        return real(path, mode)

    monkeypatch.setattr(campaign_report, "atomic_write", keep)
    files = campaign_report.plot_maps(rows, spec, tmp_path)
    assert files and all(f.is_file() for f in files)
    table = {r[0]: r for r in table_rows(summary)}
    for fig in figures:
        axes = fig.axes
        for j, c in enumerate(("arc", "pi")):
            bottom = axes[2 + j]  # row 2 of the 2 x 2 grid: the outcomes
            labels = [t.get_text() for t in bottom.get_legend().get_texts()]
            counts = {lab.split(" (")[0]: int(lab.split("(")[1].split(")")[0].split(";")[0])
                      for lab in labels}
            o = summary["controllers"][c]["outcomes"]
            want = {k.replace("_", " "): v for k, v in o.items() if v}
            assert counts == want, (c, labels)
            assert table[c][4:7] == [o["over_bound"], o["chatter"], o["unstable"]]
        text = " ".join(t.get_text() for t in fig.texts)
        assert "slope_deg" in text or "delay_ms" in text  # the conventions in the legend


def test_a_controller_failing_everywhere_is_shaded_by_its_rms(setup, tmp_path: Path,
                                                             monkeypatch) -> None:
    rows, spec, _ = setup
    shaded = []
    from matplotlib.axes import Axes

    real = Axes.scatter

    def scatter(self, x, y, *a, **kw):
        shaded.append((kw.get("label", ""), kw.get("c")))
        return real(self, x, y, *a, **kw)

    monkeypatch.setattr(Axes, "scatter", scatter)
    campaign_report.plot_maps(rows, spec, tmp_path)
    over = [c for label, c in shaded if label.startswith("over bound (60")]  # PI: all 60
    assert over and all(np.ptp(np.asarray(c, dtype=float)) > 0 for c in over)


def test_the_ranking_names_the_dimension_that_matters(setup) -> None:
    rows, spec, summary = setup
    arc = sensitivity(rows, spec, "arc")
    assert arc[0]["dimension"] == "delay_ms" and arc[0]["rho"] > 0.9
    pi = summary["controllers"]["pi"]["sensitivity"]
    assert pi[0]["dimension"] == "slope_deg" and pi[0]["rho"] == pytest.approx(1.0)
    assert {e["dimension"] for e in pi} == {"delay_ms", "slope_deg", "payload_1000kg"}


def test_the_failure_regions_say_where_the_failures_lie(setup) -> None:
    rows, spec, summary = setup
    regions = {e["outcome"]: e for e in failure_regions(rows, spec, "arc")}
    cu = regions["chatter/unstable"]
    delay = np.array([r["delay_ms"] for r in rows if r["controller"] == "arc"])
    assert cu["dimension"] == "delay_ms" and cu["direction"] == "above"
    assert cu["all_beyond"] == cu["threshold"] == pytest.approx(delay[delay >= 3].min())
    assert cu["failures_beyond"] == cu["runs"] == int((delay >= 3).sum())
    assert cu["fail_rate_beyond"] == 1.0 and cu["fail_rate_other_side"] == 0.0
    assert f"all at delay_ms >= {cu['threshold']:.3g} ms (100% of the runs there fail, 0% " \
        "below" in cu["text"]
    pi = failure_regions(rows, spec, "pi")
    assert pi == [{"outcome": "over bound", "runs": N, "of": N,
                   "text": f"over bound: {N} of {N} runs, everywhere in the box"}]
    lines = ranking_lines(summary)
    assert lines[0].startswith("ARC sensitivity (Spearman rho with log RMS e_w): delay_ms +")
    assert any("chatter/unstable" in x for x in lines)


def test_a_failure_no_dimension_explains_is_not_pinned_on_one(setup) -> None:
    rows, spec, _ = setup
    # every other variant fails, whatever its truth (rank correlations below 0.08 here)
    noisy = [dict(r, rms_e_w=1e-3 if r["variant"] % 2 == 0 else 1e-4) for r in rows
             if r["controller"] == "pi"]
    (entry,) = failure_regions(noisy, spec, "pi")
    assert abs(entry["rho"]) < campaign_report.WEAK_RHO
    assert entry["dimension"] is None and "spread over the box" in entry["text"]
    # a real tie: the failures are those at high delay, and some others
    tied = [dict(r, rms_e_w=1e-3 if (r["delay_ms"] > 4.5 or r["variant"] % 4 == 0) else 1e-4)
            for r in noisy]
    (entry,) = failure_regions(tied, spec, "pi")
    assert entry["dimension"] == "delay_ms" and entry["threshold"] > 4.0
    assert entry["fail_rate_beyond"] > entry["fail_rate_other_side"]


def test_spearman_handles_ties_and_constants() -> None:
    assert spearman(np.array([1.0, 2.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0, 4.0])) == (
        pytest.approx(0.9486832980505138))  # scipy.stats.spearmanr's value
    assert spearman(np.ones(4), np.arange(4.0)) is None


def test_the_summary_states_the_sign_conventions(setup) -> None:
    _, _, summary = setup
    conv = summary["conventions"]
    assert set(conv) == {"delay_ms", "slope_deg", "payload_1000kg", "rms_e_w"}
    assert conv["slope_deg"] == CONVENTIONS["slope_deg"] and "> 0" in conv["slope_deg"]
