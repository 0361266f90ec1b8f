"""Bad input that used to get through (probing the CLI and files): each case gets one clear
message, a safe state, and nothing lost. One test (or a few) per finding."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dbc import DEFAULT_DBC
from hil.codec import Codec, DbcError


# -- a DBC signal narrower than its declared range ---------------------------------------------

def test_dbc_signal_too_narrow_for_its_range_is_an_error_naming_it(tmp_path: Path) -> None:
    text = DEFAULT_DBC.read_text()
    narrow = re.sub(r"SG_ omega : 0\|16@1- \(0\.0001,0\) \[-3\|3\]",
                    "SG_ omega : 0|12@1- (0.0001,0) [-3|3]", text)
    assert narrow != text
    bad = tmp_path / "narrow.dbc"
    bad.write_text(narrow)
    with pytest.raises(DbcError) as info:
        Codec(bad)
    msg = str(info.value)
    assert "SWING_STATE" in msg and "signal omega" in msg and "12-bit" in msg, msg
    assert "[-3|3]" in msg and "\n" not in msg


def test_every_clip_at_encode_is_counted() -> None:
    codec = Codec()
    codec.encode("SWING_STATE", {"omega": 1.0, "theta": 0.0}, clip=True)
    assert codec.clip_totals() == {} and codec.clipped_total == 0
    codec.encode("SWING_STATE", {"omega": 7.0, "theta": 0.0}, clip=True)
    codec.encode("SWING_STATE", {"omega": -7.0, "theta": 0.0}, clip=True)
    assert codec.clip_totals() == {"SWING_STATE.omega": 2}
    assert codec.clipped_total == 2
