"""purekit.schema.Key: types, ranges (open and closed ends), hostile numbers, one message."""

from __future__ import annotations

import math

import pytest

from purekit.schema import REQUIRED, Key, message


class BadFileError(ValueError):
    pass


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e308, -1.0, 0.0, True, "1"])
def test_a_positive_key_refuses(value: object) -> None:
    k = Key("gain", float, 0.0, 1.0, lo_open=True)
    assert not k.accepts(value)
    with pytest.raises(BadFileError) as info:
        k.check(value, "f.toml: sync.gain", BadFileError)
    assert str(info.value) == f"f.toml: sync.gain must be a finite number > 0 and <= 1, " \
                              f"got {value!r}"


def test_ends_and_types() -> None:
    assert Key("x", float, 0.0, 1.0).accepts(0) and Key("x", float, 0.0, 1.0).accepts(1.0)
    assert not Key("x", float, 0.0, 1.0, hi_open=True).accepts(1.0)
    assert Key("n", int, 1, 10).check(3, "w", BadFileError) == 3
    assert not Key("n", int, 1, 10).accepts(3.0)
    assert isinstance(Key("x").check(2, "w", BadFileError), float)
    assert Key("on", bool).accepts(False) and not Key("on", bool).accepts(0)
    assert Key("s", str).accepts("a") and not Key("s", str).accepts(1)


def test_descriptions() -> None:
    assert Key("x", float, 0.0, 1.0, lo_open=True).describe() == "a finite number > 0 and <= 1"
    assert Key("n", int, -1, 1023).describe() == "an integer >= -1 and <= 1023"
    assert Key("x").describe() == "a finite number"
    assert Key("x", hi=5.0, hi_open=True).describe() == "a finite number < 5"
    assert Key("on", bool).describe() == "true or false"
    assert message("w", "a string", 3) == "w must be a string, got 3"


def test_defaults() -> None:
    assert Key("x").required and Key("x").default is REQUIRED
    assert not Key("x", default=2.0).required


def test_an_integer_of_any_size_is_compared_exactly_never_overflows() -> None:
    big = 10**400  # TOML integers are not bounded by Python's parser
    assert not Key("n", int, 0, 10).accepts(big)
    assert Key("n", int).accepts(big)
    assert not Key("x", float).accepts(big) and not Key("x", float, 0.0, 1.0).accepts(big)
    with pytest.raises(BadFileError, match="must be a finite number"):
        Key("x").check(-big, "w", BadFileError)


def test_pick_a_key_or_its_default() -> None:
    table = {"gain": 0.5}
    assert Key("gain", float, 0.0, 1.0).pick(table, "gain", "f: s.gain", BadFileError) == 0.5
    assert Key("wait_s", float, default=0.25).pick(table, "wait_s", "f: s.wait_s",
                                                   BadFileError) == 0.25
    with pytest.raises(BadFileError, match=r"^f: s\.wait_s: missing key$"):
        Key("wait_s").pick(table, "wait_s", "f: s.wait_s", BadFileError)
    with pytest.raises(BadFileError, match=r"must be a finite number <= 0\.1"):
        Key("gain", float, hi=0.1).pick(table, "gain", "f: s.gain", BadFileError)
