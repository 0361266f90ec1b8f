"""``hil replay`` on logs that are not a whole, ordered controller log: a cut or damaged
file, frames out of order, an empty file, another format under a .blf name. Each is an input
error (exit 2, one line naming the file), never a verdict over part of a run.

Every bad log is made here from the committed reference log, whatever its exact contents.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from hil.can.codec import Codec
from hil.can.logtap import MAX_SKEW_S, log_defect
from hil.cli import main
from hil.harness.replay import REFERENCE_LOG, ReplayError, read_controller_log


def _messages() -> list[can.Message]:
    return list(can.LogReader(str(REFERENCE_LOG)))


def _write(path: Path, msgs: list[can.Message]) -> Path:
    w = can.Logger(str(path))
    for m in msgs:
        w.on_message_received(m)
    w.stop()
    return path


def _refused(capsys: pytest.CaptureFixture, path: Path, *words: str) -> str:
    """``hil replay path`` exits 2 with one line naming the file and ``words``, no verdict."""
    rc = main(["replay", str(path)])
    captured = capsys.readouterr()
    assert rc == 2, captured
    assert "PASS" not in captured.out and "DIFFERENT" not in captured.out
    err = captured.err
    assert err.count("\n") == 1 and str(path) in err, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err
    return err


def test_a_half_truncated_blf_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = REFERENCE_LOG.read_bytes()
    half = tmp_path / "half.blf"
    half.write_bytes(data[:len(data) // 2])
    _refused(capsys, half, "truncated", f"{len(data)} bytes")


def test_a_blf_whose_writer_never_closed_it_is_refused(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "killed.blf"
    w = can.BLFWriter(str(path))
    for m in _messages()[:2000]:
        w.on_message_received(m)
    w._flush()  # the frames reach the file, the header is never rewritten (a kill)
    w.file.flush()
    assert path.stat().st_size > 1000
    _refused(capsys, path, "not finalised")
    w.file.close()


def test_an_asc_cut_at_a_line_end_is_refused(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    whole = _write(tmp_path / "whole.asc", _messages())
    text = whole.read_text()
    cut = tmp_path / "cut.asc"
    cut.write_text(text[:text.index("\n", len(text) // 2) + 1])
    _refused(capsys, cut, "End TriggerBlock")


def test_a_text_log_with_a_cut_last_line_is_refused(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    whole = _write(tmp_path / "whole.log", _messages()).read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(whole[:whole.index(b"\n", len(whole) // 2) + 8])
    _refused(capsys, cut, "last line is cut")


def test_a_log_ending_before_the_stop_command_is_refused(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    """A candump log has no footer: the controller's stop command is what says it ended."""
    msgs = _messages()
    log = _write(tmp_path / "part.log", msgs[:len(msgs) // 2])
    assert log_defect(log) is None  # nothing in the file itself shows the cut
    with pytest.raises(ReplayError, match="without the controller's stop command"):
        read_controller_log(log)
    _refused(capsys, log, "stop command", "ticks")


def test_a_log_in_reverse_time_order_is_refused(tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    rev = _write(tmp_path / "reverse.blf", _messages()[::-1])
    assert log_defect(rev) is None  # a well-formed file ...
    _refused(capsys, rev, "time goes backwards")  # ... with time running backwards


def test_one_frame_far_back_in_time_is_refused(tmp_path: Path) -> None:
    msgs = _messages()
    k = len(msgs) // 2
    msgs[k].timestamp -= 3 * MAX_SKEW_S
    with pytest.raises(ReplayError, match=f"time goes backwards at frame {k + 1}"):
        read_controller_log(_write(tmp_path / "jump.blf", msgs))


def test_a_received_frame_slightly_behind_the_last_command_is_accepted(tmp_path: Path) -> None:
    """A real-time log stamps a received frame with its own (kernel) time, which can lie a
    little before the VALVE_CMD sent just before the tick that drained it."""
    msgs = _messages()
    valve_id = Codec().frame_id("VALVE_CMD")
    k = next(i for i in range(len(msgs) // 2, len(msgs))
             if msgs[i].arbitration_id == valve_id) + 1
    assert msgs[k].arbitration_id != valve_id
    msgs[k].timestamp = msgs[k - 1].timestamp - 0.5 * MAX_SKEW_S
    log = read_controller_log(_write(tmp_path / "skew.blf", msgs))
    assert log.stop is not None and len(log.ticks) == len(read_controller_log(
        REFERENCE_LOG).ticks)


@pytest.mark.parametrize("command", [("replay",), ("log", "decode"), ("log", "convert")])
def test_an_empty_blf_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                  command: tuple[str, ...]) -> None:
    empty = tmp_path / "empty.blf"
    empty.write_bytes(b"")
    extra = [str(tmp_path / "out.asc")] if command[-1] == "convert" else []
    assert main([*command, str(empty), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty.blf" in err and "empty file" in err, err
    assert not (tmp_path / "out.asc").exists()


@pytest.mark.parametrize("command", [("replay",), ("log", "decode"), ("log", "convert")])
def test_asc_text_in_a_blf_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                       command: tuple[str, ...]) -> None:
    asc = _write(tmp_path / "ref.asc", _messages()[:200])
    wrong = tmp_path / "wrong.blf"
    wrong.write_bytes(asc.read_bytes())
    extra = [str(tmp_path / "out.asc")] if command[-1] == "convert" else []
    assert main([*command, str(wrong), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "wrong.blf" in err and "BLF" in err, err
    assert not (tmp_path / "out.asc").exists()


def test_decode_of_a_cut_log_warns_and_shows_what_is_there(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = REFERENCE_LOG.read_bytes()
    half = tmp_path / "half.blf"
    half.write_bytes(data[:len(data) // 2])
    assert main(["log", "decode", str(half), "--limit", "3"]) == 0
    captured = capsys.readouterr()
    assert len(captured.out.splitlines()) == 3
    assert "warning" in captured.err and "truncated" in captured.err and "half.blf" in \
        captured.err


def test_a_new_reference_that_does_not_fit_leaves_the_old_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--update-ref`` copies the recorded log into place; a full disk names the log and
    keeps the old file whole."""
    import errno
    import os
    import shutil

    from hil.harness.replay import install_log

    old = tmp_path / "ref.blf"
    old.write_bytes(b"the old reference")
    new = tmp_path / "new.blf"
    new.write_bytes(REFERENCE_LOG.read_bytes())

    def full(src: object, dst: object, *args: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(shutil, "copyfileobj", full)
    with pytest.raises(ReplayError, match=f"LOG {old}: cannot write .*No space"):
        install_log(new, old)
    assert old.read_bytes() == b"the old reference"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.blf", "ref.blf"]
    monkeypatch.undo()
    assert install_log(new, old) == old and old.read_bytes() == REFERENCE_LOG.read_bytes()
