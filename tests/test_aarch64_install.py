"""A 64-bit ARM gateway can install the core (docs/first-machine.md §1): every core dependency,
and every dependency of theirs as installed here, is pure Python or has an aarch64 wheel
recorded in deploy/aarch64-wheels.txt (found with pip download, the command in its header).
No network: the installed distributions say whether they are pure (their WHEEL file)."""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.tags import parse_tag
from packaging.utils import canonicalize_name, parse_wheel_filename

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
RECORD = REPO / "deploy" / "aarch64-wheels.txt"
#: the markers of a Linux aarch64 gateway with CPython 3.11
GATEWAY = {"platform_machine": "aarch64", "sys_platform": "linux", "platform_system": "Linux",
           "os_name": "posix", "python_version": "3.11", "python_full_version": "3.11.0",
           "implementation_name": "cpython", "platform_python_implementation": "CPython",
           "extra": ""}


def core_closure() -> dict[str, metadata.Distribution]:
    """The core dependencies and theirs, as installed here (markers for the gateway)."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    todo = [Requirement(r) for r in deps]
    seen: dict[str, metadata.Distribution] = {}
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate(GATEWAY):
            continue
        name = canonicalize_name(req.name)
        if name in seen:
            continue
        dist = metadata.distribution(req.name)
        seen[name] = dist
        todo.extend(Requirement(r) for r in dist.requires or ())
    return seen


def is_pure(dist: metadata.Distribution) -> bool:
    return bool(re.search(r"^Root-Is-Purelib:\s*true", dist.read_text("WHEEL") or "", re.M))


def recorded() -> dict[str, list[str]]:
    """name -> the platform tags of its recorded wheel(s)."""
    out: dict[str, list[str]] = {}
    for line in RECORD.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, _, tags = parse_wheel_filename(line.strip())
            out.setdefault(canonicalize_name(name), []).extend(t.platform for t in tags)
    return out


def test_every_compiled_core_dependency_has_an_aarch64_wheel() -> None:
    wheels = recorded()
    closure = core_closure()
    assert {"numpy", "numba", "eclipse-zenoh", "python-can", "cantools"} <= set(closure)
    compiled = sorted(n for n, d in closure.items() if not is_pure(d))
    assert "numpy" in compiled and "numba" in compiled  # the check sees compiled packages
    missing = [n for n in compiled if n not in wheels]
    assert not missing, (f"compiled core dependencies without a recorded aarch64 wheel: "
                         f"{missing}; check them with the pip download in {RECORD}")
    for name in compiled:
        assert any(p.endswith("_aarch64") for p in wheels[name]), (name, wheels[name])


def test_the_record_holds_only_aarch64_cpython_311_wheels() -> None:
    for line in RECORD.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            tags = parse_tag(line.strip()[:-len(".whl")].split("-", 2)[2])
            assert all(t.platform.endswith("_aarch64") for t in tags), line
            assert all(t.interpreter in ("cp311", "cp39") for t in tags), line  # cp39-abi3
