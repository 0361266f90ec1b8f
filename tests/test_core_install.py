"""A core install (``pip install swing-hil``, what a gateway runs) against the ``lab`` extra.

The core dependency list holds none of the lab's packages (read from pyproject.toml), and on
an install without them (emulated: tests/coreinstall/sitecustomize.py on ``PYTHONPATH`` makes
them unimportable in every process) ``hil --help`` works, the controller and the emulator close
the loop over one bus, and a lab command says in one line what to install."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hil.commands import lab

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
BLOCKER = REPO / "tests" / "coreinstall"
#: distribution name (as pyproject.toml spells it) -> the import names it provides
IMPORT_NAMES = {"dask[distributed]": ("dask", "distributed")}
#: never loaded by the gateway's two processes either (rich: the lab's and the terminal's)
NOT_IN_THE_LOOP = sorted(lab.LAB_PACKAGES | {"rich"})
#: python-can's MF4 support, only loaded for an MF4 log (hil/common/pythoncan.py)
MF4_ONLY = ("asammdf", "pandas")
#: how long a process of these tests may take on a loaded machine [s]
TIMEOUT_S = 240.0


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def _dist(requirement: str) -> str:
    """``'dask[distributed]>=2024.1'`` -> ``'dask[distributed]'``; ``'numpy>=1.24'`` ->
    ``'numpy'``."""
    return re.split(r"[<>=!~;\s]", requirement, maxsplit=1)[0].lower()


def _imports(requirement: str) -> tuple[str, ...]:
    dist = _dist(requirement)
    return IMPORT_NAMES.get(dist, (dist.partition("[")[0].replace("-", "_"),))


def test_the_core_dependencies_hold_no_lab_package() -> None:
    project = _pyproject()["project"]
    core = {name for req in project["dependencies"] for name in _imports(req)}
    lab_extra = project["optional-dependencies"]["lab"]
    offenders = core & {name for req in lab_extra for name in _imports(req)}
    assert not offenders, f"lab packages in the core dependencies: {sorted(offenders)}"
    assert {"matplotlib", "starlette", "uvicorn", "pyarrow", "dask"} <= {
        name for req in lab_extra for name in _imports(req)}
    # what the gateway runs stays: the bus, the DBC, the compiled step, telemetry
    assert {"python-can", "cantools", "numpy", "numba", "eclipse-zenoh", "json5"} <= {
        _dist(r) for r in project["dependencies"]}


def test_the_hint_knows_every_package_of_the_lab_extra() -> None:
    lab_extra = _pyproject()["project"]["optional-dependencies"]["lab"]
    assert {name for req in lab_extra for name in _imports(req)} == lab.LAB_PACKAGES


def test_the_test_extra_includes_the_lab_extra() -> None:
    extras = _pyproject()["project"]["optional-dependencies"]
    test = {_dist(r) for r in extras["test"]}
    assert "swing-hil[lab]" in test or {_dist(r) for r in extras["lab"]} <= test


def core_env(tmp: Path, blocked: list[str] | tuple[str, ...] = tuple(lab.LAB_PACKAGES)
             ) -> dict[str, str]:
    """The environment of a process on a core install: ``blocked`` cannot be imported."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", SWING_HIL_BLOCK=",".join(sorted(blocked)),
               SWINGHIL_BUS_DIR=str(tmp / "bus"))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(BLOCKER), env.get("PYTHONPATH")]))
    return env


#: ``hil ARGS`` in-process, then the top-level packages it loaded (last line of stdout)
RUN_AND_LIST = ("import sys\n"
                "from hil.cli import main\n"
                "rc = main(sys.argv[1:])\n"
                "print(rc, ' '.join(sorted({k.split('.')[0] for k in sys.modules})))\n"
                "sys.exit(rc)\n")


def test_the_blocker_makes_a_package_unimportable(tmp_path: Path) -> None:
    code = ("import importlib.util\n"
            "try:\n    import matplotlib\nexcept ModuleNotFoundError as e:\n    print(e.name)\n"
            "print(importlib.util.find_spec('json') is not None)")
    out = subprocess.run([sys.executable, "-c", code], env=core_env(tmp_path, ["matplotlib"]),
                         capture_output=True, text=True, timeout=TIMEOUT_S, check=True).stdout
    assert out.split() == ["matplotlib", "True"]


def test_hil_help_works_on_a_core_install(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "hil.cli", "--help"], cwd=tmp_path,
                         env=core_env(tmp_path), capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    assert "controller" in res.stdout and "dashboard" in res.stdout and not res.stderr


@pytest.mark.parametrize("argv, command", [
    (["dashboard", "--replay", "missing.jsonl"], "hil dashboard"),
    (["simulate", "--scenario", "paper-flat"], "hil simulate"),
])
def test_a_lab_command_on_a_core_install_says_what_to_install(
        tmp_path: Path, argv: list[str], command: str) -> None:
    res = subprocess.run([sys.executable, "-m", "hil.cli", *argv], cwd=tmp_path,
                         env=core_env(tmp_path), capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    assert res.returncode == 2
    assert res.stderr.splitlines() == [
        f"{command} needs the lab extra: pip install 'swing-hil[lab]'"], res.stderr
    assert not list(tmp_path.glob("runs")), "it must stop before it writes anything"


def _short_scenario(tmp: Path) -> Path:
    """const-flat cut to 1 s (the swing command ends at 0.5 s)."""
    text = (REPO / "plant_emulator" / "scenarios" / "const-flat.toml").read_text()
    text = (text.replace('name = "const-flat"', 'name = "short-flat"')
            .replace("duration_s = 10.0", "duration_s = 1.0")
            .replace("[5.0, 0.0]", "[0.5, 0.0]"))
    assert "duration_s = 1.0" in text and "[0.5, 0.0]" in text
    path = tmp / "short-flat.toml"
    path.write_text(text)
    return path


def test_the_controller_and_the_emulator_run_on_a_core_install(tmp_path: Path) -> None:
    """The gateway's two processes close the loop in lockstep over one ``swinghil`` bus with
    every lab package and rich unimportable, and neither loads python-can's MF4 support."""
    env = core_env(tmp_path, NOT_IN_THE_LOOP)
    common = ["--interface", "swinghil", "--channel", "core", "--lockstep"]
    logs = {name: (tmp_path / f"{name}.out").open("w") for name in ("controller", "emulator")}
    ctrl = subprocess.Popen(
        [sys.executable, "-c", RUN_AND_LIST, "controller", *common, "--no-telemetry",
         "--record", str(tmp_path / "ticks.csv"), "--log-level", "WARNING"],
        cwd=tmp_path, env=env, stdout=logs["controller"], stderr=subprocess.STDOUT, text=True)
    emu = subprocess.Popen(
        [sys.executable, "-c", RUN_AND_LIST, "emulator", *common, "--scenario",
         str(_short_scenario(tmp_path)), "--sensors", "ideal", "--out",
         str(tmp_path / "truth.csv"), "--log-level", "WARNING"],
        cwd=tmp_path, env=env, stdout=logs["emulator"], stderr=subprocess.STDOUT, text=True)
    try:
        emu_rc = emu.wait(timeout=TIMEOUT_S)
        ctrl.send_signal(signal.SIGTERM)
        ctrl_rc = ctrl.wait(timeout=TIMEOUT_S)
    finally:
        for p in (ctrl, emu):
            if p.poll() is None:
                p.kill()
                p.wait()
        for fh in logs.values():
            fh.close()
    out = {name: (tmp_path / f"{name}.out").read_text() for name in logs}
    assert emu_rc == 0, out["emulator"][-3000:]
    assert ctrl_rc == 0, out["controller"][-3000:]
    for name, text in out.items():
        rc, *mods = text.strip().splitlines()[-1].split()
        assert rc == "0" and "hil" in mods and "can" in mods, (name, text[-2000:])
        assert not set(MF4_ONLY) & set(mods), (name, set(MF4_ONLY) & set(mods))
    ticks = (tmp_path / "ticks.csv").read_text().splitlines()
    state = ticks[0].split(",").index("state")
    active = sum(1 for row in ticks[1:] if row.split(",")[state] in ("1", "1.0"))
    assert active >= 100, f"{active} ACTIVE ticks of {len(ticks) - 1}"  # 1 s at 200 Hz: ~200


def test_the_gateways_other_commands_run_on_a_core_install(tmp_path: Path) -> None:
    """``hil replay`` (the reference log), ``hil config check``, ``hil dbc show`` and ``hil log
    decode`` in one interpreter with the lab packages unimportable."""
    commands = [["replay"], ["config", "check", str(REPO / "deploy" / "gateway.toml")],
                ["dbc", "show"], ["log", "decode", str(REPO / "tests" / "data" /
                                                        "paper-flat-ref.blf")]]
    code = ("import sys\n"
            "from hil.cli import main\n"
            f"print('rcs', *(main(argv) for argv in {commands!r}))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=core_env(tmp_path),
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr[-3000:]
    last = res.stdout.strip().splitlines()[-1]
    assert last == "rcs 0 0 0 0", (last, res.stderr[-3000:])
