"""The campaign folder's rows: the parts a store wrote come back from memory, as a read of
the file gives them; the others (an earlier run's) are read."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.sim import campaign_store
from hil.sim.campaign_spec import make_spec, spec_json
from hil.sim.campaign_store import CampaignStore, read_rows
from hil.sim.campaign_task import run_task
from tests.hil.sim.test_campaign import short_scenario


def test_rows_of_the_parts_written_here_are_not_read_back(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    spec = make_spec(3, 4, {}, controllers=("arc", "pi"),
                     scenario=short_scenario(tmp_path, 0.3))
    rows = run_task(spec_json(spec), range(3))
    earlier = CampaignStore.open(tmp_path / "c", spec)
    old = earlier.write_part(rows[:2])  # variant 0: an earlier run's part
    store = CampaignStore.open(tmp_path / "c", spec)  # this run's store
    new = [store.write_part(rows[2:4]), store.write_part(rows[4:])]
    read: list[Path] = []

    def counting(path: Path) -> list[dict]:
        read.append(path)
        return read_rows(path)

    monkeypatch.setattr(campaign_store, "read_rows", counting)
    got = store.rows()
    assert read == [old]  # only the part this store did not write
    typed = [{k: (type(v), v) for k, v in r.items()} for r in got]
    assert typed == [{k: (type(v), v) for k, v in r.items()}  # as read from the files
                     for p in (old, *new) for r in read_rows(p)]
    assert [(r["variant"], r["controller"]) for r in got] == [
        (k, c) for k in range(3) for c in ("arc", "pi")]
