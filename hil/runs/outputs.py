"""Output paths and files: checked at start-up, written atomically.

Every command that writes results checks its output paths *before* it does any work
(:func:`check_output_dir`, :func:`check_output_file`): a folder that cannot be created, a path
that names a file where a folder is wanted (or the reverse), or a place that is not writable
gives one line naming the option and the path (exit 2), instead of a traceback after the run.

Every file is written to a temporary name beside its destination and renamed into place
(:func:`atomic_write`, :func:`atomic_text`): an interrupted or failed write never leaves a
truncated file under the final name (``os.replace`` is atomic on POSIX within one folder).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


class OutputPathError(ValueError):
    """An output path cannot be used (the message names the option, the path and why)."""

    user_error = True


def _probe(folder: Path, what: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-check-", dir=folder)
    except OSError as exc:
        raise OutputPathError(f"{what} {folder}: not writable ({exc.strerror or exc})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_output_dir(path: Path | str, what: str = "--out") -> Path:
    """Create folder ``path`` (with parents) if needed and check it is writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path}: is a file, not a folder; give a folder name")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(
            f"{what} {path}: cannot create the folder ({exc.strerror or exc}); choose a "
            "writable place") from None
    _probe(path, what)
    return path


def check_output_file(path: Path | str, what: str = "--out") -> Path:
    """Check that file ``path`` can be written: its folder exists or can be created and is
    writable, and ``path`` is not a folder. Nothing is written under ``path`` itself."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a folder, not a file; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    check_output_dir(parent, what=f"{what} {path}: folder")
    return path


@contextlib.contextmanager
def atomic_write(path: Path | str, mode: str = "w", **open_kwargs: object) -> Iterator[IO]:
    """Open a temporary file beside ``path``; on a clean exit it is flushed, synced and
    renamed to ``path``, on an exception it is removed (``path`` is left as it was)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as fh:  # type: ignore[call-overload]
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_text(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)
