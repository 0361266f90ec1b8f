"""purekit.suggest: one "did you mean" rule."""

from __future__ import annotations

from purekit.suggest import did_you_mean


def test_a_close_name_is_suggested() -> None:
    assert did_you_mean("hold_time", ["hold_time_s", "stale_cycles"]) == \
        " (did you mean 'hold_time_s'?)"


def test_a_prefix_is_suggested_when_difflib_finds_nothing() -> None:
    assert did_you_mean("p", ["p_relief_bar", "zeta"]) == " (did you mean 'p_relief_bar'?)"


def test_nothing_close_gives_nothing() -> None:
    assert did_you_mean("xyzzy", ("alpha", "beta")) == ""
    assert did_you_mean("x", []) == ""


def test_any_iterable_of_names() -> None:
    assert did_you_mean("gamm", (n for n in ("gamma", "delta"))) == " (did you mean 'gamma'?)"
