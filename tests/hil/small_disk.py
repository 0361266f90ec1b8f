"""A real, small file system for disk-full tests: a 512 KiB tmpfs mounted under the test's
temporary folder (needs root, or skipped with the reason), and an ENOSPC injector for the
tests that must run everywhere."""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

#: the small file system's size [KiB]
SMALL_DISK_KIB = 512


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A folder on a fresh :data:`SMALL_DISK_KIB` KiB tmpfs (unmounted afterwards)."""
    where = tmp_path / "small-disk"
    where.mkdir()
    try:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL_DISK_KIB}k", "tmpfs",
                              str(where)], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a small tmpfs here ({exc}); the injected ENOSPC tests "
                    "cover the same paths")
    if res.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({res.stderr.strip() or res.returncode}:"
                    " needs root); the injected ENOSPC tests cover the same paths")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=30)


def enospc(path: object = None) -> OSError:
    """The error a full disk gives."""
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), *([path] if path else []))


class FillingFile:
    """A binary or text file object that takes ``room`` bytes (characters), writes the part of
    a write that still fits and then raises ENOSPC, like a file on a disk that fills up."""

    def __init__(self, fh: object, room: int) -> None:
        self._fh = fh
        self.room = room

    def write(self, data: bytes | str) -> int:
        if len(data) > self.room:
            self._fh.write(data[: self.room])  # type: ignore[attr-defined]
            self.room = 0
            raise enospc()
        self.room -= len(data)
        return self._fh.write(data)  # type: ignore[attr-defined, no-any-return]

    def __getattr__(self, name: str) -> object:
        return getattr(self._fh, name)
