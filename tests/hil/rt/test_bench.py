"""hil.rt.bench: the figures and goals logic on a synthetic measurement (the measurements
themselves are wall-clock: they run in ``hil bench``, never as asserts here)."""

from __future__ import annotations

from hil.rt.bench import GOALS, figures, meets


def test_worst_and_median_per_figure() -> None:
    run = {"active_fraction": 1.0, "overruns": 0, "plant_clock_slips": 0, "safe_episodes": 0,
           "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0, "rms_vs_lockstep": 1.01,
           "compute_p50_ms": 0.05, "compute_p99_ms": 0.1}
    worse = {**run, "active_fraction": 0.97, "overruns": 2, "lateness_p99_ms": 0.4}
    doc = {"series": [run, run, worse], "loaded": [{**run, "safe_episodes": 1}],
           "tick_us": {"p50": 40.0, "p99": 160.0},
           "long": {"overruns": 0, "rss_growth_mb_controller": 3.0,
                    "rss_growth_mb_plant": 5.0}}
    f = figures(doc)
    assert f["active_fraction"] == {"worst": 0.97, "median": 1.0}  # the worst is the lowest
    assert f["overruns"] == {"worst": 2, "median": 0}
    assert f["lateness_p99_ms"]["worst"] == 0.4 and f["lateness_p99_ms"]["median"] == 0.1
    assert f["loaded_safe_episodes"]["worst"] == 1
    assert f["long_rss_growth_mb"]["worst"] == 5.0
    assert meets("active_fraction", 0.97) is False and meets("active_fraction", 1.0) is True
    assert meets("tick_p99_us", 160.0) is False and meets("tick_p50_us", 40.0) is True
    assert meets("compute_p50_ms", 1.0) is None  # reported, no goal
    assert set(GOALS) <= set(f) | {"loaded_overruns"}
