"""``"complete"`` in a command's results agrees with its exit status: a run that went to its
end says true and exits 0; only a run that stopped early (a signal, an error, a full disk)
says false, and then it exits non-zero. In process, with short scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from tests.hil.commands.test_demo_cli import short_scenario


def _metrics(path: Path) -> dict:
    return json.loads((path / "metrics.json").read_text())


@pytest.mark.parametrize("extra", [(), ("--fault", "drop:SWING_STATE@0.2+0.1")],
                         ids=["lockstep", "lockstep-cosim-fault"])
def test_a_finished_lockstep_demo_is_complete(tmp_path: Path, extra: tuple[str, ...]) -> None:
    out = tmp_path / "demo"
    sc = short_scenario(tmp_path, 0.5)
    rc = main(["demo", "--lockstep", "--no-telemetry", "--quiet", "--scenario", str(sc),
               "--out", str(out), *extra])
    assert rc == 0
    assert _metrics(out)["complete"] is True


@pytest.mark.realtime
def test_a_finished_realtime_demo_is_complete(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    sc = short_scenario(tmp_path, 0.5)
    rc = main(["demo", "--no-telemetry", "--quiet", "--no-realtime-setup", "--scenario",
               str(sc), "--out", str(out)])
    assert rc == 0
    assert _metrics(out)["complete"] is True


def test_a_finished_simulate_is_complete(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    sc = short_scenario(tmp_path, 0.5)
    assert main(["simulate", "--scenario", str(sc), "--out", str(out)]) == 0
    assert _metrics(out)["complete"] is True


def test_a_finished_compare_is_complete(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    sc = short_scenario(tmp_path, 0.3)
    assert main(["compare", "--scenario", str(sc), "--controller", "pi", "--out", str(out)]) == 0
    assert _metrics(out / "short-flat" / "arc-n" / "pi")["complete"] is True  # <set>/<law>
    docs = json.loads((out / "comparison.json").read_text())
    assert [d["complete"] for d in docs] == [True]


def test_a_campaign_with_rows_missing_is_not_a_success(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture) -> None:
    """Rows that never reached the store (a lost task): summary.json says complete: false,
    and the exit status says so too."""
    from hil.sim.campaign_store import CampaignStore
    from tests.hil.sim.test_campaign import short_scenario as campaign_scenario

    keep = CampaignStore.write_part
    parts = [0]

    def lose_the_first(self: CampaignStore, rows: list[dict]) -> Path | None:
        parts[0] += 1
        return None if parts[0] == 1 else keep(self, rows)

    monkeypatch.setattr(CampaignStore, "write_part", lose_the_first)
    out = tmp_path / "camp"
    rc = main(["campaign", "--samples", "2", "--seed", "1", "--controller", "pi",
               "--scenario", campaign_scenario(tmp_path, 0.3), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False
    assert rc == 1
    assert "complete: false" in capsys.readouterr().err
