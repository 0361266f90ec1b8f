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
    assert _metrics(out / "short-flat" / "pi")["complete"] is True
    docs = json.loads((out / "comparison.json").read_text())
    assert [d["complete"] for d in docs] == [True]
