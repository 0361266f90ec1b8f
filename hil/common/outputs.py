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


#: what to do about a failed write, the end of every such message
WRITE_ADVICE = "free space there (or choose another --out) and run it again"


class OutputWriteError(RuntimeError):
    """Results could not be written (a full disk, an I/O error): one line naming the file
    and what was kept (:func:`write_failure`), then what to do (:data:`WRITE_ADVICE`)."""

    user_error = True

    def __init__(self, what: str) -> None:
        super().__init__(f"{what}; {WRITE_ADVICE}")


def reason(exc: OSError) -> str:
    """An OSError's reason without its errno prefix ("No space left on device")."""
    return exc.strerror or str(exc) or type(exc).__name__


def write_failure(path: Path | str | None, exc: OSError, kept: str = "") -> str:
    """One line: ``path`` (else the file the error names), why writing it failed, and
    ``kept`` (what is on disk)."""
    where = path if path is not None else (exc.filename or "a result file")
    return f"writing {where} failed: {reason(exc)}" + (f"; {kept}" if kept else "")


def keep_whole_lines(path: Path | str) -> int:
    """Cut file ``path`` after its last newline (a write that failed part-way leaves half a
    line, which could even parse as a shorter number); return the lines it holds."""
    with open(path, "r+b") as fh:
        size = fh.seek(0, os.SEEK_END)
        pos, chunk = size, 65536
        while pos > 0:
            start = max(0, pos - chunk)
            fh.seek(start)
            block = fh.read(pos - start)
            nl = block.rfind(b"\n")
            if nl >= 0:
                end = start + nl + 1
                break
            pos = start
        else:
            end = 0
        if end < size:
            fh.truncate(end)
        fh.seek(0)
        return sum(block.count(b"\n") for block in iter(lambda: fh.read(1 << 20), b""))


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
def atomic_path(path: Path | str, suffix: str = ".part") -> Iterator[Path]:
    """The name of a new empty temporary file beside ``path`` (``.NAME.<random><suffix>``),
    for a writer that wants a file name (pyarrow, python-can's loggers); on a clean exit the
    file is synced and renamed to ``path``, on an exception it is removed (``path`` is left
    as it was). ``suffix`` ends the temporary name: a writer that picks its format by the
    suffix picks the right one. The one atomic write of hil (:func:`atomic_write` too)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)  # a failed write() names no file: name the one it was for
        raise


@contextlib.contextmanager
def atomic_write(path: Path | str, mode: str = "w", **open_kwargs: object) -> Iterator[IO]:
    """Open a temporary file beside ``path`` (:func:`atomic_path`); on a clean exit it is
    closed, synced and renamed to ``path``, on an exception it is removed (``path`` is left
    as it was)."""
    with (atomic_path(path) as tmp,
          open(tmp, mode, **open_kwargs) as fh):  # type: ignore[call-overload]
        yield fh


def atomic_text(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)
