"""``hil compare`` as a controls engineer uses it: several parameter sets in one table, each
row labelled by its set; ``hil simulate``'s --sensors, --delay-ms and --seed reaching every
run; speed columns that leave the one-time costs out (their structure only: no timing is
asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from tests.hil.commands.test_demo_cli import short_scenario


def _table(out: Path) -> list[dict]:
    return json.loads((out / "comparison.json").read_text())


def test_two_sets_give_one_table_with_a_label_per_set(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, 0.5)
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--params", "arc-n", "--params", "arc-paper",
                 "--controller", "arc", "--out", str(out)]) == 0
    rows = _table(out)
    # the same law on two sets: never two rows called plain "ARC"
    assert [(d["label"], d["law"], d["params"]) for d in rows] == [
        ("ARC-N (arc-n)", "ARC-N", "arc-n"), ("ARC (arc-paper)", "ARC", "arc-paper")]
    md = (out / "comparison.md").read_text()
    assert "| short-flat | ARC-N (arc-n) |" in md and "| short-flat | ARC (arc-paper) |" in md
    assert "RMS vs ARC-N (arc-n)" in md
    # one folder per set and law; one overlaid plot per scenario and one of them all
    for d in rows:
        assert json.loads((out / "short-flat" / d["folder"] / "metrics.json").read_text())[
            "params"] == d["params"]
    assert {d["folder"] for d in rows} == {"arc-n/arc-n", "arc-paper/arc"}
    assert (out / "tracking_error_short-flat.png").stat().st_size > 10_000
    assert (out / "tracking_error.png").stat().st_size > 10_000  # every scenario, one figure


def test_every_controller_runs_on_every_set() -> None:
    from hil.commands.simulate import compare_rows

    rows = compare_rows(["arc", "pi"], ["arc-paper", "arc-n"])
    assert [r.label for r in rows] == ["ARC (arc-paper)", "PI (arc-paper)", "ARC-N (arc-n)",
                                       "PI (arc-n)"]
    assert len({r.folder for r in rows}) == 4


def test_files_of_the_same_or_an_inherited_name_get_labels_of_their_own(tmp_path: Path
                                                                        ) -> None:
    """A file based on arc-paper without a name of its own is not labelled arc-paper (its
    file's stem instead); two files of one name are numbered."""
    from hil.commands.simulate import compare_rows

    files = []
    for folder, text in (("a", 'name = "kw"\n'), ("b", 'name = "kw"\n'), ("c", "")):
        path = tmp_path / folder / "kw40.toml"
        path.parent.mkdir()
        path.write_text(f'base = "arc-paper"\n{text}[arc]\nk_w = 40.0\n')
        files.append(str(path))
    rows = compare_rows(["arc"], ["arc-paper", *files])
    assert [r.label for r in rows] == ["ARC (arc-paper)", "ARC (kw)", "ARC (kw-2)",
                                       "ARC (kw40)"]
    assert len({r.folder for r in rows}) == 4


def test_sensors_delay_and_seed_reach_the_runs(tmp_path: Path) -> None:
    """The options are hil simulate's: a row is the run hil simulate makes with them (the
    same RMS), and a loop delay changes it."""
    sc = short_scenario(tmp_path, 1.0)
    common = ["--scenario", str(sc), "--params", "arc-paper", "--controller", "arc"]
    opts = ["--sensors", "machine", "--delay-ms", "4", "--seed", "3"]
    assert main(["compare", *common, "--out", str(tmp_path / "plain")]) == 0
    assert main(["compare", *common, *opts, "--out", str(tmp_path / "opts")]) == 0
    assert main(["simulate", *common, *opts, "--out", str(tmp_path / "sim")]) == 0
    (plain,), (row,) = _table(tmp_path / "plain"), _table(tmp_path / "opts")
    sim = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert (plain["sensors"], plain["delay_s"], plain["seed"]) == ("scenario", 0.0, 0)
    assert (row["sensors"], row["delay_s"], row["seed"]) == ("machine", 0.004, 3)
    assert row["sensors_used"] == "machine" and plain["sensors_used"] == "scenario (ideal)"
    assert row["rms_e_w"] == sim["rms_e_w"]  # the same run as hil simulate's
    assert row["rms_e_w"] != plain["rms_e_w"]
    md = (tmp_path / "opts" / "comparison.md").read_text()
    assert "Sensors machine; loop delay 4 ms; seed 3" in md


def test_speed_columns_leave_the_one_time_costs_out(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Every kind's compiled loop is loaded and each scenario's first row run once untimed
    before the timed rows: no row's time holds a load (loop_load_seconds 0 in every row,
    though this process's record of loaded loops was emptied), and the table says so."""
    import hil.commands.simulate as simulate
    import hil.sim.batch as batch

    monkeypatch.setattr(batch, "_LOADED", set())
    calls: list[tuple[str, str, bool]] = []
    real = simulate.run_batch

    def spy(scenario, controller, params, **kw):  # type: ignore[no-untyped-def]
        calls.append((scenario.name, controller, kw.get("timeseries") is not None))
        return real(scenario, controller, params, **kw)

    monkeypatch.setattr(simulate, "run_batch", spy)
    sc = short_scenario(tmp_path, 0.5)
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--controller", "drc", "--controller", "pi",
                 "--params", "arc-paper", "--out", str(out)]) == 0
    assert calls == [("short-flat", "drc", False), ("short-flat", "drc", True),
                     ("short-flat", "pi", True)]
    rows = _table(out)
    assert [d["loop_load_seconds"] for d in rows] == [0.0, 0.0]
    for d in rows:
        assert d["realtime_factor"] > 0 and d["loop_realtime_factor"] > 0
    md = (out / "comparison.md").read_text()
    assert "| RT x | loop RT x |" in md and "Neither counts a one-time cost" in md
