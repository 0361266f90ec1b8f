"""The three layers import one way only (developers' guide): ``controller/`` is pure math and
imports neither ``plant_emulator/`` nor ``hil/``; ``plant_emulator/`` is pure physics and
imports neither ``controller/`` nor ``hil/`` (the two meet only through the DBC frames and the
``hil`` glue); ``hil/`` may import both. Checked on the source (every import statement,
function-level ones included), and by importing each pure package in a fresh interpreter."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "controller": {"plant_emulator", "hil", "can", "cantools", "zenoh", "threading", "socket"},
    "plant_emulator": {"controller", "hil", "can", "cantools", "zenoh", "socket"},
}


def imported_packages(path: Path) -> set[tuple[str, int]]:
    """Top-level package names imported anywhere in a module, with their line numbers."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[tuple[str, int]] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add((node.module.split(".")[0], node.lineno))
    return found


def test_the_scanner_sees_imports_everywhere(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\ndef f():\n    from hil.can.codec import Codec\n"
                   "    import can.bus\n")
    assert imported_packages(bad) == {("os", 1), ("hil", 4), ("can", 5)}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_pure_layers_import_nothing_above_or_beside_them(package: str) -> None:
    offences = [
        f"{path.relative_to(REPO)}:{line} imports {name}"
        for path in sorted((REPO / package).rglob("*.py"))
        for name, line in sorted(imported_packages(path))
        if name in FORBIDDEN[package]
    ]
    assert not offences, "\n".join(offences)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_pure_layers_load_without_the_others(package: str) -> None:
    """Import every module of the package in a fresh interpreter and list what got loaded."""
    modules = sorted(
        ".".join(p.relative_to(REPO).with_suffix("").parts)
        for p in (REPO / package).rglob("*.py") if p.name != "__init__.py"
    )
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(' '.join(sorted({k.split('.')[0] for k in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    assert package in out
    assert not FORBIDDEN[package] & set(out), FORBIDDEN[package] & set(out)


# -- inside hil: the CAN package and the 200 Hz service stay lean ------------------------------

HEAVY = {"zenoh", "matplotlib", "rich", "json5"}
LEAN_MODULES = sorted(
    [*(REPO / "hil" / "can").glob("*.py"), *(REPO / "hil" / "rt").glob("*.py"),
     *(REPO / "hil" / "service").glob("*.py")]
)


def _hil_imports(path: Path) -> set[str]:
    """Dotted names of every hil module imported by ``path`` (function-level too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", LEAN_MODULES, ids=lambda p: str(p.relative_to(REPO)))
def test_can_and_service_never_import_heavy_or_telemetry(path: Path) -> None:
    names = {n for n, _ in imported_packages(path)}
    assert not HEAVY & names, (path, HEAVY & names)
    if path.parent.name == "can":
        assert not any(m.startswith("hil.telemetry") for m in _hil_imports(path)), path


def test_lean_modules_load_without_heavy_packages() -> None:
    modules = [".".join(p.relative_to(REPO).with_suffix("").parts) for p in LEAN_MODULES
               if p.name != "__init__.py"]
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(' '.join(sorted({k.split('.')[0] for k in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    assert not HEAVY & set(out), HEAVY & set(out)


def test_the_controller_process_never_loads_plotting_or_web_code() -> None:
    """``hil controller`` as a process (the gateway's): run it briefly and list what it
    imported."""
    code = ("import sys\n"
            "from hil.cli import main\n"
            "rc = main(['controller', '--interface', 'virtual', '--channel', 'layers',\n"
            "           '--no-telemetry', '--duration', '0.2', '--log-level', 'WARNING'])\n"
            "print(rc, ' '.join(sorted({k.split('.')[0] for k in sys.modules})))")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rc, *mods = res.stdout.split()
    assert rc == "0"
    assert "hil" in mods and "can" in mods  # it did run
    for heavy in ("matplotlib", "PIL", "starlette", "uvicorn", "rich"):
        assert heavy not in mods, heavy
