"""Campaign resuming and its outputs: a resume never reuses rows computed from other
inputs (parameter values, scenario values, code), a part cut short is rebuilt and said so, a
full disk is one line naming the file, and the disk space is estimated and checked before any
run. The runs use the 1 s scenario of test_campaign.py."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest

from controller.params import DEFAULT_SET
from hil.cli import main
from hil.common.outputs import OutputPathError
from hil.sim import campaign_run, campaign_spec, campaign_task
from hil.sim.campaign_run import run_campaign
from hil.sim.campaign_spec import CampaignError, make_spec
from hil.sim.campaign_store import RESULTS, SPEC_FILE, parquet_bytes, read_rows
from tests.hil.sim.test_campaign import comparable, short_scenario

PARAMS = """# a parameter file of the test
base = "{base}"
[arc]
k_w = {k_w}
"""


def _params(folder: Path, k_w: float, comment: str = "") -> str:
    path = folder / "p.toml"
    path.write_text(PARAMS.format(base=DEFAULT_SET, k_w=k_w) + comment)
    return str(path)


def _spec(sc: str, params: str = DEFAULT_SET, samples: int = 2) -> campaign_spec.CampaignSpec:
    return make_spec(samples, 5, {"payload_1000kg": (0.0, 6.0)}, controllers=("arc",),
                     scenario=sc, params=params)


def test_changed_params_values_are_refused_and_fresh_runs_them_again(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    first = run_campaign(_spec(sc, _params(tmp_path, 62.8)), out, report=False)
    assert first.ran == 2
    _params(tmp_path, 62.8, comment="# only a comment more\n")  # the same values: resumes
    assert run_campaign(_spec(sc, str(tmp_path / "p.toml")), out, report=False).ran == 0
    changed = _spec(sc, _params(tmp_path, 10.0))
    with pytest.raises(CampaignError, match=r"controller parameters .* changed since; add "
                                            r"--fresh"):
        run_campaign(changed, out, report=False)
    again = run_campaign(changed, out, report=False, fresh=True)
    assert again.ran == 2 and again.skipped == 0
    assert [r["rms_e_w"] for r in again.rows] != [r["rms_e_w"] for r in first.rows]
    whole = run_campaign(changed, tmp_path / "other", report=False)
    assert comparable(again.rows) == comparable(whole.rows)


def test_changed_params_on_the_command_line(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    sc = short_scenario(tmp_path)
    args = ["campaign", "--samples", "2", "--seed", "1", "--controller", "arc",
            "--payload-1000kg", "0:6", "--scenario", sc, "--no-maps", "--quiet",
            "--params", _params(tmp_path, 62.8), "--out", str(tmp_path / "c")]
    assert main(args) == 0
    capsys.readouterr()
    _params(tmp_path, 10.0)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller parameters" in err[0] and "--fresh" in err[0], err
    assert main([*args, "--fresh"]) == 0
    text = capsys.readouterr()
    assert "2 runs now, 0 found finished" in text.out
    assert "--fresh: removed" in text.err


def test_changed_scenario_values_and_code_are_refused(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    run_campaign(_spec(sc), out, report=False)
    path = Path(sc)
    path.write_text(path.read_text().replace("m_L_1000kg = 3.0", "m_L_1000kg = 3.5"))
    with pytest.raises(CampaignError, match=r"the scenario \(--scenario"):
        run_campaign(_spec(sc), out, report=False)
    path.write_text(path.read_text().replace("m_L_1000kg = 3.5", "m_L_1000kg = 3.0")
                    + "# a comment: the same values\n")
    assert run_campaign(_spec(sc), out, report=False).ran == 0
    monkeypatch.setattr(campaign_spec, "code_digest", lambda: "another-version")
    with pytest.raises(CampaignError, match="the code that computes a row"):
        run_campaign(_spec(sc), out, report=False)


def test_a_folder_without_recorded_inputs_is_refused(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    run_campaign(_spec(sc), out, report=False)
    doc = json.loads((out / SPEC_FILE).read_text())
    del doc["spec"]["inputs"]  # as campaigns wrote it before they recorded their inputs
    (out / SPEC_FILE).write_text(json.dumps(doc))
    with pytest.raises(CampaignError, match="before a campaign recorded its inputs"):
        run_campaign(_spec(sc), out, report=False)


def test_the_code_digest_covers_the_row_code() -> None:
    assert campaign_spec.code_digest() == campaign_spec.code_digest()
    assert {"controller", "plant_emulator", "purekit"} <= set(campaign_spec.ROW_CODE_PACKAGES)
    assert {"hil.sim.campaign_variants", "hil.sim.campaign_metrics", "hil.sim.campaign_task",
            "hil.sim.compiled_loop", "hil.sim.loop"} <= set(campaign_spec.ROW_CODE_MODULES)
    assert _spec_inputs_keys() == set(campaign_spec.INPUT_NAMES)


def _spec_inputs_keys() -> set[str]:
    return set(campaign_spec.input_digests(DEFAULT_SET, "paper-flat"))


def test_a_truncated_part_is_rebuilt_and_said(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    spec = _spec(sc, samples=4)
    whole = run_campaign(spec, out, report=False)
    parts = sorted((out / "parts").glob("part-*.parquet"))
    victim = parts[-1]
    lost = len(read_rows(victim))
    data = victim.read_bytes()
    victim.write_bytes(data[:len(data) // 2])  # what a full disk or a crash can leave
    said: list[str] = []
    again = run_campaign(spec, out, report=False, on_notice=said.append)
    assert any(victim.name in m and "unreadable" in m and "run again" in m for m in said), said
    assert again.ran == lost and again.complete
    assert comparable(again.rows) == comparable(whole.rows)
    assert comparable(read_rows(out / RESULTS)) == comparable(whole.rows)


def test_a_full_disk_is_one_line_naming_the_file(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import pyarrow.parquet as pq

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    sc = short_scenario(tmp_path)
    from hil.sim import campaign_store

    with monkeypatch.context() as m:
        m.setattr(campaign_store, "atomic_text", full)
        with pytest.raises(OutputPathError, match=r"cannot write .*campaign\.json: No space"):
            run_campaign(_spec(sc), tmp_path / "z", report=False)
    from hil.sim import campaign_report

    with monkeypatch.context() as m:
        m.setattr(campaign_report, "atomic_text", full)
        with pytest.raises(OutputPathError, match=r"cannot write the summary .*No space"):
            run_campaign(_spec(sc), tmp_path / "y", maps=False)
    monkeypatch.setattr(pq, "write_table", full)
    with pytest.raises(OutputPathError, match=r"cannot write .*part-.*\.parquet: No space"):
        run_campaign(_spec(sc), tmp_path / "a", report=False)
    out = tmp_path / "b"
    assert main(["campaign", "--samples", "2", "--seed", "1", "--controller", "arc",
                 "--payload-1000kg", "0:6", "--scenario", sc, "--no-maps", "--quiet",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hil campaign: error: ") and "No space" in err[-1], err
    assert "Traceback" not in "".join(err)
    assert not list((out / "parts").glob("*"))  # no temporary file left


def test_the_disk_is_checked_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    real = shutil.disk_usage

    def small(path: object) -> object:
        return real(path)._replace(free=20_000)

    monkeypatch.setattr(shutil, "disk_usage", small)
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    assert main(["campaign", "--samples", "1000000", "--seed", "1", "--scenario", sc,
                 "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3000000 runs need about" in err[0] and "free" in err[0], err
    assert not list((out / "parts").glob("part-*"))


def test_the_estimates_come_first_and_hold(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "c"
    said: list[tuple[str, int]] = []

    def note(message: str) -> None:
        said.append((message, len(list((out / "parts").glob("part-*.parquet")))))

    spec = make_spec(12, 1, {"payload_1000kg": (0.0, 6.0), "delay_ms": (0.0, 4.0)},
                     controllers=("arc", "pi"), scenario=sc)
    res = run_campaign(spec, out, maps=False, on_notice=note)
    disk = [(m, n) for m, n in said if "on disk" in m]
    assert len(disk) == 1 and disk[0][1] == 0, said  # before any part was written
    assert "24 runs to do" in disk[0][0]
    timing = [m for m, _ in said if "s per run" in m]
    n_timed = campaign_run.CALIBRATION_VARIANTS
    assert len(timing) == 1 and f"other {2 * (12 - n_timed)} runs" in timing[0], said
    written = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()
                  and p.name != SPEC_FILE)
    need = float(disk[0][0].split("about ")[1].split(" kB")[0]) * 1e3
    assert need >= written, (need, written)
    size = (out / RESULTS).stat().st_size
    assert 0.5 * size <= parquet_bytes(len(res.rows), 2) <= 2 * size


def test_a_worker_with_other_code_refuses_to_compute_rows(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """What a Dask worker on another checkout (or a local worker after an edit) would see."""
    spec = _spec(short_scenario(tmp_path))
    monkeypatch.setattr(campaign_spec, "code_digest", lambda: "a-worker-elsewhere")
    with pytest.raises(CampaignError, match=r"other inputs than the campaign was started "
                                            r"with: the code that computes a row"):
        campaign_task.run_task(campaign_spec.spec_json(spec), [0])
