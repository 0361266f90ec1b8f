"""A CAN log on a disk that fills up: the summary counts the frames the file really holds
(frames a failed writer had buffered are not "written"), and says why."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import can
import pytest

from hil.can.bus import open_bus
from hil.can.logtap import LoggingBus, frames_in_log
from tests.hil.small_disk import FillingFile, small_disk  # noqa: F401 - a fixture

_channels = itertools.count()
FRAMES = 40_000  #: random payloads: 0.6 MB of BLF, 2.5 MB of ASC (the small disk: 0.5 MB)


def _log(path: Path, room: int | None = None) -> LoggingBus:
    """FRAMES frames sent through a LoggingBus to ``path`` (``room``: bytes its file takes
    before ENOSPC); returns the shut-down bus."""
    bus = LoggingBus(open_bus("virtual", f"logtap-full-{next(_channels)}"), path,
                     queue_frames=FRAMES + 1)
    if room is not None:
        bus._writer.file = FillingFile(bus._writer.file, room)
    for k in range(FRAMES):
        bus.send(can.Message(arbitration_id=0x100 + k % 16, data=os.urandom(8),
                             is_extended_id=True))
    bus.shutdown()
    return bus


def _check(bus: LoggingBus, path: Path) -> None:
    assert bus.error is not None and "No space left on device" in bus.error
    assert str(path) in bus.error
    held = len(list(can.LogReader(str(path)))) if path.suffix == ".asc" else frames_in_log(path)
    assert 0 < bus.logged == held < FRAMES  # what is in the file, not what was handed over
    assert bus.logged + bus.unwritten + bus.dropped == FRAMES
    assert f"holds the first {bus.logged} frames" in bus.error


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_injected_enospc_counts_what_the_file_holds(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"c{suffix}"
    _check(_log(path, room=150_000), path)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_a_full_small_disk_counts_what_the_file_holds(small_disk: Path,  # noqa: F811
                                                      suffix: str) -> None:
    path = small_disk / f"c{suffix}"
    _check(_log(path), path)


def test_frames_in_log_of_a_good_file(tmp_path: Path) -> None:
    bus = LoggingBus(open_bus("virtual", f"logtap-full-{next(_channels)}"), tmp_path / "g.blf")
    for k in range(50):
        bus.send(can.Message(arbitration_id=0x10 + k, data=b"\x01" * 8, is_extended_id=True))
    bus.shutdown()
    assert bus.error is None and bus.logged == frames_in_log(tmp_path / "g.blf") == 50
