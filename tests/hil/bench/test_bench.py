"""hil.bench.suite: the figures and goals logic on a synthetic measurement (the measurements
themselves are wall-clock: they run in ``hil bench``, never as asserts here)."""

from __future__ import annotations

import math

from hil.bench.suite import GOALS, figures, meets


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


def test_host_steal_is_read_per_cpu(tmp_path) -> None:
    import os

    from hil.bench.suite import host_steal_ms, steal_between

    hz = os.sysconf("SC_CLK_TCK")
    stat = tmp_path / "stat"
    stat.write_text("cpu  10 0 5 100 0 0 0 30 0 0\n"
                    "cpu0 5 0 2 50 0 0 0 10 0 0\ncpu1 5 0 3 50 0 0 0 20 0 0\n"
                    "intr 123\nctxt 456\n")
    before = host_steal_ms(stat)
    assert before == [1e3 * 10 / hz, 1e3 * 20 / hz]  # the total "cpu" line is not a CPU
    stat.write_text("cpu  10 0 5 100 0 0 0 30 0 0\n"
                    "cpu0 5 0 2 50 0 0 0 13 0 0\ncpu1 5 0 3 50 0 0 0 21 0 0\n")
    assert steal_between(before, host_steal_ms(stat)) == 1e3 * 3 / hz  # the busiest CPU
    assert host_steal_ms(tmp_path / "missing") == []
    assert steal_between([], []) != steal_between([], [])  # NaN: not known


def test_steal_is_a_reported_figure_without_a_goal() -> None:
    run = {"active_fraction": 1.0, "overruns": 0, "plant_clock_slips": 0, "safe_episodes": 0,
           "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0, "rms_vs_lockstep": 1.0,
           "compute_p50_ms": 0.05, "compute_p99_ms": 0.1, "host_steal_ms": 20.0}
    doc = {"series": [run, {**run, "host_steal_ms": 300.0}], "loaded": [run],
           "tick_us": {"p50": 40.0, "p99": 160.0, "host_steal_ms": 0.0},
           "long": {"overruns": 0, "rss_growth_mb_controller": 1.0, "rss_growth_mb_plant": 1.0,
                    "host_steal_ms": 900.0}}
    f = figures(doc)
    assert f["host_steal_ms"]["worst"] == 300.0 and f["loaded_host_steal_ms"]["worst"] == 20.0
    assert f["long_host_steal_ms"]["worst"] == 900.0 and f["tick_host_steal_ms"]["worst"] == 0.0
    assert meets("host_steal_ms", 300.0) is None


def test_the_floor_is_reported_per_regime_without_a_goal() -> None:
    doc = {"series": [], "loaded": [], "tick_us": {"p50": 240.0, "p99": 410.0},
           "floor_us": {"back_to_back": {"p50": 18.0, "p99": 50.0},
                        "periodic": {"p50": 100.0, "p99": 204.0}}}
    f = figures(doc)
    assert f["floor_back_to_back_p50_us"] == {"worst": 18.0, "median": 18.0}
    assert f["floor_periodic_p99_us"]["worst"] == 204.0
    assert meets("floor_periodic_p50_us", 100.0) is None  # context for goal 3, not a goal
    from hil.commands.bench import LABELS

    assert {k for k in f if k.startswith("floor_")} <= set(LABELS)


def test_attribution_counts_quiet_runs_and_ranks_steal() -> None:
    from hil.bench.suite import attribution, meets_every_goal

    good = {"active_fraction": 1.0, "overruns": 0, "plant_clock_slips": 0, "safe_episodes": 0,
            "lateness_p99_ms": 0.05, "sample_to_command_p99_ms": 1.1, "rms_vs_lockstep": 1.01,
            "host_steal_ms": 10.0, "quiet_late_ticks": 0, "stolen_late_ticks": 0}
    series = [
        good,
        {**good, "host_steal_ms": 20.0, "lateness_p99_ms": 0.08},
        {**good, "host_steal_ms": 300.0, "lateness_p99_ms": 2.0, "overruns": 3,
         "sample_to_command_p99_ms": 3.0, "stolen_late_ticks": 3},
        {**good, "host_steal_ms": 30.0, "sample_to_command_p99_ms": 1.6},  # quiet, a miss
        {**good, "host_steal_ms": 120.0, "lateness_p99_ms": 0.5, "quiet_late_ticks": 1},
    ]
    assert meets_every_goal(good) and not meets_every_goal(series[3])
    assert not meets_every_goal({k: v for k, v in good.items() if k != "rms_vs_lockstep"})
    a = attribution(series)
    assert a["runs"] == 5 and a["runs_meeting_every_goal"] == 2
    assert a["quiet_runs"] == 3 and a["quiet_runs_meeting_every_goal"] == 2
    assert a["spearman_steal"]["lateness_p99_ms"] > 0.8
    assert a["late_ticks_quiet"] == 1 and a["late_ticks_stolen"] == 3
    assert a["safe_entries_quiet"] != a["safe_entries_quiet"]  # not measured: NaN
    series[2]["stolen_safe_entries"] = 2
    series[0]["quiet_safe_entries"] = 0
    a = attribution(series)
    assert a["safe_entries_stolen"] == 2 and a["safe_entries_quiet"] == 0


def test_each_miss_names_its_seed_steal_and_goals() -> None:
    from hil.bench.suite import attribution, missed_goals
    from hil.commands.bench import attribution_lines

    good = {"seed": 0, "active_fraction": 1.0, "overruns": 0, "plant_clock_slips": 0,
            "safe_episodes": 0, "lateness_p99_ms": 0.05, "sample_to_command_p99_ms": 1.1,
            "rms_vs_lockstep": 1.01, "host_steal_ms": 10.0}
    bad = {**good, "seed": 3, "host_steal_ms": 300.0, "lateness_p99_ms": 2.0, "overruns": 3}
    assert missed_goals(good) == {}
    assert missed_goals(bad) == {"overruns": 3.0, "lateness_p99_ms": 2.0}
    unmeasured = {k: v for k, v in good.items() if k != "rms_vs_lockstep"}
    assert list(missed_goals(unmeasured)) == ["rms_vs_lockstep"]  # NaN: not shown to meet
    a = attribution([good, bad, {**good, "seed": 5}])
    assert a["misses"] == [{"seed": 3, "host_steal_ms": 300.0,
                            "missed": {"overruns": 3.0, "lateness_p99_ms": 2.0}}]
    lines = attribution_lines(a)
    assert "  missed: seed 3 (300 ms of steal): overruns 3, lateness_p99_ms 2" in lines


def test_unmeasured_split_figures_are_left_out() -> None:
    run = {"active_fraction": 1.0, "overruns": 0, "plant_clock_slips": 0, "safe_episodes": 0,
           "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0, "rms_vs_lockstep": 1.0,
           "compute_p50_ms": 0.05, "compute_p99_ms": 0.1, "quiet_lateness_p99_ms": math.nan}
    f = figures({"series": [run, {**run, "quiet_lateness_p99_ms": 0.04}]})
    assert f["quiet_lateness_p99_ms"] == {"worst": 0.04, "median": 0.04}  # NaN dropped
    assert "quiet_late_ticks" not in f


def test_attribution_lines_leave_out_what_was_not_split() -> None:
    from hil.commands.bench import attribution_lines

    host = {"runs": 2, "runs_meeting_every_goal": 1, "quiet_run_ms": 40.0, "quiet_runs": 1,
            "quiet_runs_meeting_every_goal": 1,
            "spearman_steal": {"lateness_p99_ms": math.nan, "sample_to_command_p99_ms": 0.5,
                               "rms_vs_lockstep": 0.1},
            "late_ticks_quiet": math.nan, "late_ticks_stolen": math.nan,
            "safe_entries_quiet": 0.0, "safe_entries_stolen": 3.0}
    lines = attribution_lines(host)
    assert len(lines) == 3 and "1 of 2" in lines[0] and "lateness p99 -" in lines[1]
    assert "0 begun while the host left the machine alone, 3 while" in lines[2]
    assert attribution_lines(None) == [] and attribution_lines({"runs": 0}) == []


def test_set_usage_and_delay_switches_are_reported_per_series() -> None:
    from hil.bench.suite import _figures

    base = {"active_fraction": 1.0, "rms_e_w": 3e-4, "plant_clock_slips": 0, "safe_episodes": 0}
    bus = {"overruns": 0, "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0,
           "compute_p50_ms": 0.1, "compute_p99_ms": 0.2}
    full = _figures({**base, "bus": {**bus, "ticks_without_new_set": 3, "sets_unused": 1,
                                     "long_delay_switches": 2}}, seed=4)
    assert (full.ticks_without_new_set, full.sets_unused, full.long_delay_switches) == (3, 1, 2)
    old = _figures({**base, "bus": bus}, seed=5)  # a metrics.json from before these keys
    assert math.isnan(old.ticks_without_new_set) and math.isnan(old.long_delay_switches)
    run = {"active_fraction": 1.0, "overruns": 0, "rms_vs_lockstep": 1.0,
           "ticks_without_new_set": 0, "sets_unused": 0, "long_delay_switches": 0}
    f = figures({"series": [run, {**run, "ticks_without_new_set": 7, "long_delay_switches": 2},
                            {**run, "sets_unused": math.nan}]})
    assert f["ticks_without_new_set"] == {"worst": 7, "median": 0}
    assert f["long_delay_switches"]["worst"] == 2
    assert f["sets_unused"] == {"worst": 0, "median": 0}  # the unmeasured run is left out
    assert meets("long_delay_switches", 2) is None  # reported, no goal


def test_the_loop_delay_told_and_at_the_plant_are_reported_per_series() -> None:
    """What explains the RMS ratio to lockstep (docs/performance.md, real time against
    lockstep): the estimate ARC-N was told and when the plant applied the commands."""
    from hil.bench.suite import _figures

    base = {"active_fraction": 1.0, "rms_e_w": 3e-4, "plant_clock_slips": 0, "safe_episodes": 0}
    bus = {"overruns": 0, "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0,
           "compute_p50_ms": 0.1, "compute_p99_ms": 0.2}
    act = {"applied_after_sample_ms": {"1": 1990, "1.5": 10},
           "applied_after_sample_mean_ms": 1.0025}
    full = _figures({**base, "bus": {**bus, "loop_delay_estimate_p50_ms": 1.01,
                                     "actuation_emulator": act}}, seed=0)
    assert (full.loop_delay_estimate_p50_ms, full.applied_after_sample_ms) == (1.01, 1.0025)
    old = _figures({**base, "bus": {**bus, "actuation_emulator": None}}, seed=1)
    assert math.isnan(old.loop_delay_estimate_p50_ms) and math.isnan(old.applied_after_sample_ms)
    run = {"active_fraction": 1.0, "loop_delay_estimate_p50_ms": 1.0,
           "applied_after_sample_ms": 1.0}
    f = figures({"series": [run, {**run, "applied_after_sample_ms": 1.5}]})
    assert f["applied_after_sample_ms"] == {"worst": 1.5, "median": 1.25}
    assert meets("applied_after_sample_ms", 1.5) is None  # reported, no goal


def test_a_plant_stall_caught_up_counts_as_a_slip_does() -> None:
    """A plant that stalled alone catches up instead of slipping (hil/emulator/node.py); the
    series still shows it, in the same figure and against the same goal."""
    from hil.bench.suite import _figures, meets_every_goal

    base = {"active_fraction": 1.0, "rms_e_w": 3e-4, "plant_clock_slips": 1, "safe_episodes": 0}
    bus = {"overruns": 0, "lateness_p99_ms": 0.1, "sample_to_command_p99_ms": 1.0,
           "compute_p50_ms": 0.1, "compute_p99_ms": 0.2}
    assert _figures({**base, "plant_stalls_caught_up": 2, "bus": bus}, seed=0
                    ).plant_clock_slips == 3
    caught = _figures({**base, "plant_clock_slips": 0, "plant_stalls_caught_up": 1, "bus": bus},
                      seed=0)
    caught.rms_lockstep = caught.rms_e_w
    run = {k: getattr(caught, k) for k in ("active_fraction", "overruns", "plant_clock_slips",
                                           "safe_episodes", "lateness_p99_ms",
                                           "sample_to_command_p99_ms")}
    assert not meets_every_goal({**run, "rms_vs_lockstep": 1.0})
    assert meets_every_goal({**run, "plant_clock_slips": 0, "rms_vs_lockstep": 1.0})
