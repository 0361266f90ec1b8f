"""The three layers import one way only (developers' guide): ``controller/`` is pure math and
imports neither ``plant_emulator/`` nor ``hil/``; ``plant_emulator/`` is pure physics and
imports neither ``controller/`` nor ``hil/`` (the two meet only through the DBC frames and the
``hil`` glue); ``hil/`` may import both. Checked on the source (every import statement,
function-level ones included), and by importing each pure package in a fresh interpreter."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "controller": {"plant_emulator", "hil", "can", "cantools", "zenoh", "threading", "socket"},
    "plant_emulator": {"controller", "hil", "can", "cantools", "zenoh", "socket"},
    # the pure layers' helpers: the standard library only (numba only in its callers' compile
    # steps, so importing it loads no threading or socket either)
    "purekit": {"controller", "plant_emulator", "hil", "can", "cantools", "zenoh", "numba",
                "threading", "socket"},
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
    imported. Neither the lab extra's packages (tests/test_core_install.py runs it without
    them) nor python-can's MF4 support (asammdf, pandas: hil/common/pythoncan.py)."""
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
    for heavy in ("matplotlib", "PIL", "starlette", "uvicorn", "rich", "pyarrow", "dask",
                  "distributed", "asammdf", "pandas"):
        assert heavy not in mods, heavy


# -- inside hil: which subpackage may import which (a DAG) -------------------------------------

#: What each hil subpackage may import of hil (besides itself and ``from hil import version``).
#: ``hil/cli.py`` is the entry point; every other module lives in a subpackage. Kept in step
#: with the Layout section of README.md and docs/spec/architecture.md ("Packages").
HIL_SUBPACKAGES = ("common", "rt", "can", "faults", "runs", "service", "telemetry", "emulator",
                   "sim", "app", "harness", "bench", "deploy", "dashboard", "diag", "j1939",
                   "uds", "xcp", "identify", "testing", "commands")
HIL_MAY_IMPORT: dict[str, frozenset[str]] = {
    "common": frozenset(),
    "rt": frozenset({"common"}),
    "can": frozenset({"common"}),
    "faults": frozenset({"can", "common"}),
    "runs": frozenset({"can", "faults", "common"}),
    "service": frozenset({"rt", "can", "runs", "common"}),
    "telemetry": frozenset({"service", "can", "runs", "common"}),
    "emulator": frozenset({"rt", "can", "faults", "runs", "j1939", "common"}),
    "sim": frozenset({"runs", "common"}),
    "app": frozenset({"service", "telemetry", "deploy", "emulator", "diag", "j1939", "can",
                      "faults", "runs", "rt", "common"}),
    "harness": frozenset({"app", "service", "emulator", "telemetry", "diag", "j1939", "sim",
                          "runs", "faults", "can", "rt", "common"}),
    "bench": frozenset({"harness", "app", "service", "telemetry", "runs", "can", "rt",
                        "common"}),
    "deploy": frozenset({"service", "telemetry", "xcp", "can", "runs", "common"}),
    "dashboard": frozenset({"telemetry", "can", "common"}),
    "diag": frozenset({"service", "can", "common"}),
    "j1939": frozenset({"can", "common"}),
    "uds": frozenset({"service", "can", "common"}),
    "xcp": frozenset({"service", "can", "common"}),
    "identify": frozenset({"can", "common"}),
    "testing": frozenset({"harness", "diag", "runs", "faults", "can", "common"}),
    "commands": frozenset(HIL_SUBPACKAGES) - {"commands"},
    "cli": frozenset({"commands", "common"}),
}


def shipped_packages() -> tuple[str, ...]:
    """The top-level packages the wheel ships (pyproject's ``packages.find`` include)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    with (REPO / "pyproject.toml").open("rb") as f:
        include = tomllib.load(f)["tool"]["setuptools"]["packages"]["find"]["include"]
    return tuple(sorted({name.rstrip("*") for name in include}))


SHIPPED = shipped_packages()


def module_name(path: Path, root: Path) -> str:
    """Dotted module name of a source file under ``root`` (a package is its ``__init__``)."""
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str, root: Path) -> bool:
    base = root.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imported_modules(path: Path, root: Path) -> list[tuple[str, int]]:
    """Absolute dotted names of what a module imports, with line numbers, from every import
    statement (function-level and ``TYPE_CHECKING`` ones too): relative imports are resolved,
    and ``from P import x`` names ``P.x`` when that is a module under ``root``, else ``P``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path, root)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    found: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                found.append((sub if _is_module(sub, root) else source, node.lineno))
    return list(dict.fromkeys(found))  # one entry per name and line


def hil_layer_offences(root: Path) -> list[str]:
    """Every import inside ``root/hil`` that the table ``HIL_MAY_IMPORT`` does not allow, and
    every module directly in ``hil/`` other than ``__init__`` and ``cli``."""
    offences: list[str] = []
    for path in sorted((root / "hil").rglob("*.py")):
        rel = path.relative_to(root)
        where = rel.parts[1] if len(rel.parts) > 2 else rel.stem
        if where == "__init__":
            continue
        if where not in HIL_MAY_IMPORT:
            offences.append(f"{rel}: not in a hil subpackage (put it in one of: "
                            f"{', '.join(sorted(HIL_SUBPACKAGES))})")
            continue
        allowed = HIL_MAY_IMPORT[where]
        for name, line in imported_modules(path, root):
            parts = name.split(".")
            if parts[0] != "hil" or len(parts) == 1 or parts[1] in (where, "version"):
                continue
            if parts[1] not in allowed:
                offences.append(f"{rel}:{line} imports {name} ({where} may import: "
                                f"{', '.join(sorted(allowed)) or 'nothing in hil'})")
    return offences


def test_hil_subpackages_import_only_what_the_table_allows() -> None:
    offences = hil_layer_offences(REPO)
    assert not offences, "\n".join(offences)


def test_the_table_has_every_hil_subpackage_and_is_a_dag() -> None:
    on_disk = {p.parent.name for p in (REPO / "hil").glob("*/__init__.py")}
    assert on_disk <= set(HIL_SUBPACKAGES), on_disk - set(HIL_SUBPACKAGES)
    assert set(HIL_MAY_IMPORT) == {*HIL_SUBPACKAGES, "cli"}
    assert not cycles({k: set(v) for k, v in HIL_MAY_IMPORT.items()})


def documented_table(text: str) -> dict[str, set[str] | None]:
    """The hil rows of the package table in docs/spec/architecture.md: package -> the hil
    packages its last column names (None: "any")."""
    table: dict[str, set[str] | None] = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not re.fullmatch(r"`hil/(\w+)(\.py)?`", cells[0]):
            continue
        name = cells[0].strip("`").removeprefix("hil/").removesuffix(".py")
        named = set(re.findall(r"`(\w+)`", cells[-1])) & set(HIL_SUBPACKAGES)
        table[name] = None if cells[-1].startswith("any") else named
    return table


def test_the_architecture_docs_show_the_same_table() -> None:
    table = documented_table((REPO / "docs" / "spec" / "architecture.md").read_text())
    assert set(table) == set(HIL_MAY_IMPORT), set(table) ^ set(HIL_MAY_IMPORT)
    for name, allowed in table.items():
        want = None if name == "commands" else set(HIL_MAY_IMPORT[name])
        assert allowed == want, (name, allowed, want)


def readme_layout(text: str) -> dict[str, set[str] | None]:
    """The hil lines of README.md's Layout block: package -> the hil packages after its ``<``
    (``hil/common`` implied; None: "any"). ``hil/cli.py < commands`` is on the commands line."""
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    layout: dict[str, set[str] | None] = {}
    for line in block.splitlines():
        for m in re.finditer(r"hil/(\w+)(?:/|\.py)\s.*?<\s*([\w ,]+?)(?=;|$)", line):
            names = {n.strip() for n in m.group(2).split(",")}
            layout[m.group(1)] = None if names == {"any"} else names - {"nothing", "common"}
    return layout


def test_the_readme_layout_shows_the_same_table() -> None:
    layout = readme_layout((REPO / "README.md").read_text())
    assert set(layout) == set(HIL_MAY_IMPORT), set(layout) ^ set(HIL_MAY_IMPORT)
    for name, allowed in layout.items():
        want = None if name == "commands" else set(HIL_MAY_IMPORT[name]) - {"common"}
        assert allowed == want, (name, allowed, want)


def test_a_readme_layout_line_that_differs_is_seen() -> None:
    layout = readme_layout("## Layout\n\n```\nhil/sim/   the core   < runs, can\n"
                           "hil/commands/  one per command < any; hil/cli.py < commands\n```\n")
    assert layout == {"sim": {"runs", "can"}, "commands": None, "cli": {"commands"}}
    assert layout["sim"] != set(HIL_MAY_IMPORT["sim"]) - {"common"}


def test_a_row_that_differs_from_the_table_is_seen() -> None:
    table = documented_table("| `hil/sim` | the core | `runs`, `can`, `common` |\n"
                             "| `hil/commands` | the command line | any `hil` package |\n")
    assert table == {"sim": {"runs", "can", "common"}, "commands": None}
    assert table["sim"] != set(HIL_MAY_IMPORT["sim"])


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_the_layer_check_names_file_line_and_what_is_allowed(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "hil/__init__.py": "", "hil/can/__init__.py": "", "hil/service/__init__.py": "",
        "hil/service/x.py": "",
        "hil/can/ok.py": "from hil import version\nfrom hil.common import outputs\n"
                         "from . import bad\n",
        "hil/can/bad.py": "import os\n\ndef f():\n    from ..service import x\n",
        "hil/can/worse.py": "import hil.service.x\n",
    })
    assert hil_layer_offences(root) == [
        "hil/can/bad.py:4 imports hil.service.x (can may import: common)",
        "hil/can/worse.py:1 imports hil.service.x (can may import: common)",
    ]


def test_a_module_directly_in_hil_fails_the_layer_check(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"hil/__init__.py": "", "hil/cli.py": "import hil.commands\n",
                            "hil/stray.py": "import os\n"})
    [offence] = hil_layer_offences(root)
    assert offence.startswith("hil/stray.py: not in a hil subpackage"), offence


# -- no import cycle between modules anywhere --------------------------------------------------

def module_graph(root: Path, packages: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """Module -> {module it imports: line of the first such import}, over the packages' modules
    (an import of a name inside a module counts as an import of that module)."""
    paths = {module_name(p, root): p
             for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, dict[str, int]] = {}
    for module, path in paths.items():
        edges = graph.setdefault(module, {})
        for name, line in imported_modules(path, root):
            parts = name.split(".")
            target = next((".".join(parts[:n]) for n in range(len(parts), 0, -1)
                           if ".".join(parts[:n]) in paths), None)
            if target is not None and target != module:
                edges.setdefault(target, line)
    return graph


def cycles(graph: dict[str, dict[str, int]] | dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def _source_of(module: str, root: Path) -> str:
    base = Path(*module.split("."))
    return str(base.with_suffix(".py") if (root / base).with_suffix(".py").is_file()
               else base / "__init__.py")


def describe_cycles(graph: dict[str, dict[str, int]], root: Path) -> list[str]:
    """One entry per cycle: its modules, then each import inside it with its file and line."""
    described = []
    for component in cycles(graph):
        members = set(component)
        edges = [f"{a} -> {b} ({_source_of(a, root)}:{line})"
                 for a in component for b, line in sorted(graph[a].items()) if b in members]
        described.append(f"cycle of {len(component)}: {', '.join(component)}\n    "
                         + "\n    ".join(edges))
    return described


def test_the_cycle_finder_finds_function_level_and_relative_cycles(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "pkg/__init__.py": "", "pkg/a.py": "from . import b\n",
        "pkg/b.py": "def f():\n    from pkg.c import thing\n", "pkg/c.py": "import pkg.a\n",
        "pkg/d.py": "from pkg import a\n", "pkg/e.py": "from .f import x\n",
        "pkg/f.py": "from pkg.e import y\n",
    })
    graph = module_graph(root, ("pkg",))
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c"], ["pkg.e", "pkg.f"]]
    assert "pkg.b -> pkg.c (pkg/b.py:2)" in describe_cycles(graph, root)[0]


@pytest.fixture(scope="module")
def shipped_cycles() -> list[tuple[str, list[str]]]:
    """Every cycle of the shipped packages' module graph with its description, found once for
    the module's tests (the graph parses every shipped source file)."""
    graph = module_graph(REPO, SHIPPED)
    return list(zip(describe_cycles(graph, REPO), cycles(graph), strict=True))


@pytest.mark.parametrize("package", SHIPPED)
def test_no_import_cycle_between_modules(package: str,
                                         shipped_cycles: list[tuple[str, list[str]]]) -> None:
    found = [c for c, component in shipped_cycles if component[0].split(".")[0] == package]
    assert not found, "\n".join(found)
