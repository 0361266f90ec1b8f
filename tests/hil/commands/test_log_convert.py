"""``hil log convert``: OUT appears only whole. A bad input frame, a cut input or a full disk
is one line naming the file at fault (exit 2) and leaves OUT as it was, with no temporary
file behind; a good conversion replaces OUT."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.harness.replay import REFERENCE_LOG


def _asc(path: Path) -> Path:
    w = can.ASCWriter(str(path))
    for m in can.LogReader(str(REFERENCE_LOG)):
        w.on_message_received(m)
    w.stop()
    return path


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_garbage_in_the_middle_leaves_out_as_it_was(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    lines = _asc(tmp_path / "ref.asc").read_text().splitlines(True)
    k = len(lines) // 2
    lines[k] = lines[k].split(" d ")[0] + " d 6 ZZ QQ\n"  # a frame that does not parse
    garbage = tmp_path / "garbage.asc"
    garbage.write_text("".join(lines))
    out = tmp_path / "out" / "out.asc"
    out.parent.mkdir()
    out.write_text("the previous file\n")
    assert main(["log", "convert", str(garbage), str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "IN " in err and "garbage.asc" in err and "frame" in err
    assert out.read_text() == "the previous file\n"
    assert _leftovers(out.parent) == []


def test_a_full_disk_names_out_and_leaves_nothing(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    written = {"n": 0}
    real = can.ASCWriter.on_message_received

    def fill_up(self: can.ASCWriter, msg: can.Message) -> None:
        written["n"] += 1
        if written["n"] > 500:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(self, msg)

    monkeypatch.setattr(can.ASCWriter, "on_message_received", fill_up)
    out = tmp_path / "out.asc"
    assert main(["log", "convert", str(REFERENCE_LOG), str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"OUT {out}" in err, err
    assert os.strerror(errno.ENOSPC) in err
    assert not out.exists() and _leftovers(tmp_path) == []


def test_a_good_conversion_replaces_out(tmp_path: Path) -> None:
    out = tmp_path / "out.log"
    out.write_text("old\n")
    assert main(["log", "convert", str(REFERENCE_LOG), str(out)]) == 0
    assert len(list(can.LogReader(str(out)))) == len(list(can.LogReader(str(REFERENCE_LOG))))
    assert _leftovers(tmp_path) == []
