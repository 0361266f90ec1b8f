"""Our own HIL suites, written with the swing_hil pytest plugin as a user writes theirs: the
plugin turned on for this folder only (docs/testing.md, "Turning it on"), the rest of the
project's suite runs without it."""

from __future__ import annotations

import pytest

from hil.testing.entry import enable


def pytest_configure(config: pytest.Config) -> None:
    enable(config)
