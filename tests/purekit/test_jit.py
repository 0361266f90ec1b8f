"""purekit.jit: the on/off switch, the package stamp the numba cache is keyed on, and the
cache locators (installed once, only for their folder or file)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from purekit import jit


@pytest.mark.parametrize(("value", "on"), [("0", False), (" Off ", False), ("no", False),
                                           ("false", False), ("1", True), ("", True)])
def test_the_switch(monkeypatch: pytest.MonkeyPatch, value: str, on: bool) -> None:
    monkeypatch.setenv(jit.ENV_VAR, value)
    assert jit.enabled() is on


def test_the_stamp_changes_with_any_source_file(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.txt").write_text("not python\n")
    base = jit.package_stamp(tmp_path)
    (tmp_path / "b.txt").write_text("changed\n")
    assert jit.package_stamp(tmp_path) == base
    (tmp_path / "a.py").write_text("x = 2\n")
    assert jit.package_stamp(tmp_path) != base


class _Base:
    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        return cls()


def test_locators_are_installed_once_and_only_for_their_folder(tmp_path: Path) -> None:
    caching = SimpleNamespace(CacheImpl=SimpleNamespace(_locator_classes=[_Base]),
                              InTreeCacheLocator=_Base, UserWideCacheLocator=_Base)
    jit.install_locator(caching, tmp_path, b"stamp")
    jit.install_locator(caching, tmp_path, b"stamp")
    classes = caching.CacheImpl._locator_classes
    assert len(classes) == 3
    inside = classes[0].from_function(None, str(tmp_path / "m.py"))
    assert inside.get_source_stamp() == b"stamp"
    assert classes[0].from_function(None, str(tmp_path.parent / "m.py")) is None
    only = tmp_path / "one.py"
    jit.install_locator(caching, tmp_path, b"s2", only=only)
    assert len(classes) == 5
    assert classes[0].from_function(None, str(tmp_path / "m.py")) is None
    assert classes[0].from_function(None, str(only)).get_source_stamp() == b"s2"


def test_entry_point_falls_back_to_the_dispatcher() -> None:
    d = SimpleNamespace(overloads={})
    assert jit.entry_point(d) is d
    ep = SimpleNamespace(entry_point=len)
    assert jit.entry_point(SimpleNamespace(overloads={"sig": ep})) is len
