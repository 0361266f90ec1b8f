"""purekit.tomlfile: one line naming the file for every way a data file can be unreadable."""

from __future__ import annotations

from pathlib import Path

import pytest

from purekit.tomlfile import read_toml


class BadFileError(ValueError):
    pass


def test_reads_a_valid_file(tmp_path: Path) -> None:
    p = tmp_path / "a.toml"
    p.write_text("[s]\nx_m = 1.5\n")
    assert read_toml(p, BadFileError) == {"s": {"x_m": 1.5}}


@pytest.mark.parametrize(("content", "words"), [
    (None, "cannot read the thing"),
    (b"\xff\xfe\x00bad", "not a text file (expected TOML the thing)"),
    (b"x = [1,", "not valid TOML"),
    (b"x = " + b"[" * 5000 + b"]" * 5000, "nested too deeply"),
])
def test_one_line_naming_the_file(tmp_path: Path, content: bytes | None, words: str) -> None:
    p = tmp_path / "b.toml"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(BadFileError) as info:
        read_toml(p, BadFileError, "the thing")
    msg = str(info.value)
    assert msg.startswith(f"{p}: ") and words in msg and "\n" not in msg, msg
