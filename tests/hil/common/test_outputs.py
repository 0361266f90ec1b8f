"""The one atomic write (hil/common/outputs.py): a file appears under its name only whole, for
writers that take an open file (atomic_write) and writers that want a file name
(atomic_path: pyarrow, python-can's loggers)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from hil.common.outputs import atomic_path, atomic_text, atomic_write


def test_atomic_path_renames_the_written_file_into_place(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "results.parquet"
    with atomic_path(target, suffix=".tmp") as tmp:
        assert tmp.parent == target.parent and tmp.is_file() and tmp.stat().st_size == 0
        assert tmp.name.startswith(".results.parquet.") and tmp.name.endswith(".tmp")
        assert not target.exists()
        tmp.write_bytes(b"rows")
    assert target.read_bytes() == b"rows"
    assert [p.name for p in target.parent.iterdir()] == ["results.parquet"]


def test_the_suffix_ends_the_temporary_name(tmp_path: Path) -> None:
    """A writer that picks its format by the suffix (python-can's Logger) sees OUT's."""
    with atomic_path(tmp_path / "out.blf", suffix=".part.blf") as tmp:
        assert tmp.suffix == ".blf" and tmp.name.endswith(".part.blf")
        tmp.write_text("x")


def test_atomic_path_leaves_the_old_file_and_nothing_else_on_an_error(tmp_path: Path) -> None:
    target = tmp_path / "out.asc"
    target.write_text("the previous file")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("half of the new one")
        raise KeyboardInterrupt
    assert target.read_text() == "the previous file"
    assert [p.name for p in tmp_path.iterdir()] == ["out.asc"]


def test_a_failed_write_names_the_file_it_was_for(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    with pytest.raises(OSError) as info, atomic_path(target):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert info.value.filename == str(target)
    with pytest.raises(OSError) as info, atomic_write(target) as fh:
        fh.write("x")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert info.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_and_text_go_through_the_same_rename(tmp_path: Path) -> None:
    target = tmp_path / "metrics.json"
    with atomic_write(target, "wb") as fh:
        fh.write(b"{}")
    assert target.read_bytes() == b"{}"
    assert atomic_text(target, "[]") == target and target.read_text() == "[]"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
