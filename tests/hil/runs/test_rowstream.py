"""hil/runs/rowstream.py: the caller's append wakes the writer thread once per
NOTIFY_EVERY_ROWS rows, not once per row (each wake hands the writer the GIL, as often as a
lockstep run ticks); the writer still writes everything on its own clock and at close."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.runs import rowstream
from hil.runs.rowstream import RowStream


def test_the_writer_is_woken_per_batch_not_per_row(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rowstream, "FLUSH_EVERY_S", 0.02)  # the writer's own wake-up
    stream = RowStream(tmp_path / "rows.csv", ("k",))
    wakes = []
    notify = stream._cond.notify
    monkeypatch.setattr(stream._cond, "notify", lambda *a: (wakes.append(1), notify(*a)))
    for k in range(3):  # one row at a time into an empty queue: each once woke the writer
        stream.append((k,))
        deadline = time.monotonic() + 10.0
        while stream.written <= k and time.monotonic() < deadline:
            time.sleep(0.005)
    assert stream.written == 3 and wakes == []  # written on the writer's own clock
    for k in range(rowstream.NOTIFY_EVERY_ROWS):
        stream.append((k,))
    assert len(wakes) <= 1  # a full batch wakes it (if it had not taken the rows yet)
    stream.close()
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 1 + 3 + (
        rowstream.NOTIFY_EVERY_ROWS)
