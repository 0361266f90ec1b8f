"""``hil bench --params SET``: the set reaches every demo of the series and the tick's cost,
and is named in the JSON and the table's header; a bad name is one line naming it and the
sets there are. The demos and the tick are stand-ins here (the real ones take minutes)."""

from __future__ import annotations

import json

import pytest

from controller.params import DEFAULT_SET, PARAM_SETS, ControllerParams
from hil import cli
from hil.bench import iofloor, suite
from hil.rt.stats import Histogram


def _hist() -> Histogram:
    h = Histogram()
    for x in (1e-4, 2e-4, 3e-4):
        h.add(x)
    return h


@pytest.fixture
def calls(monkeypatch) -> list[tuple[str, str]]:
    """(what ran, the parameter set's name) per demo and tick-cost call."""
    seen: list[tuple[str, str]] = []

    def demo_once(params: ControllerParams, seed: int, duration_s: float = 10.0,
                  lockstep: bool = False, sample_rss: bool = False,
                  j1939: bool = False) -> suite.DemoFigures:
        seen.append(("lockstep" if lockstep else "demo", params.name))
        return suite.DemoFigures(seed=seed, active_fraction=1.0, overruns=0,
                                 plant_clock_slips=0, safe_episodes=0, lateness_p99_ms=0.1,
                                 sample_to_command_p99_ms=0.5, compute_p50_ms=0.08,
                                 compute_p99_ms=0.16, rms_e_w=1e-4)

    def tick_cost(params: ControllerParams, ticks: int = 4000, j1939: bool = False
                  ) -> Histogram:
        seen.append(("tick", params.name))
        return _hist()

    monkeypatch.setattr(suite, "demo_once", demo_once)
    monkeypatch.setattr(suite, "tick_cost", tick_cost)
    monkeypatch.setattr(iofloor, "io_floor", lambda **_kw: _hist())
    return seen


@pytest.mark.parametrize("name", ["arc-paper", None])
def test_the_set_reaches_every_demo_and_is_recorded(calls, tmp_path, capsys, name) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "--runs", "2", "--loaded-runs", "1", "--long-s", "0", "--json", str(out)]
    assert cli.main(argv + (["--params", name] if name else [])) == 0
    want = name or DEFAULT_SET
    assert calls == [("demo", want), ("lockstep", want)] * 2 + [("demo", want), ("tick", want)]
    doc = json.loads(out.read_text())
    assert doc["params"]["set"] == want and doc["params"]["source"].endswith(".toml")
    assert f"hil bench: params {want}, 2 demos" in capsys.readouterr().out


def test_a_bad_set_name_is_one_line_naming_it_and_the_sets(calls, tmp_path, capsys) -> None:
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--params", "arc-papr", "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'arc-papr'" in err
    assert all(s in err for s in PARAM_SETS)
    assert calls == [] and not out.exists()
