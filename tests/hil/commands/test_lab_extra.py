"""Commands that need the ``lab`` extra (plots, dashboard, campaigns) say so in one line on an
install without it, before they do any work; core commands do not notice. In-process: the lab
packages are made unimportable for the test (``None`` in :data:`sys.modules`, what Python
reads as "not installed"); tests/test_core_install.py does the same in fresh processes."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from hil import cli
from hil.commands import lab

HINT = "needs the lab extra: pip install 'swing-hil[lab]'"


@pytest.fixture
def core_install(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in lab.LAB_PACKAGES:
        monkeypatch.setitem(sys.modules, name, None)


LAB_COMMANDS = [
    (["demo", "--lockstep"], "hil demo"),
    (["bench", "--runs", "1"], "hil bench"),
    (["simulate", "--scenario", "paper-flat"], "hil simulate"),
    (["compare", "--scenario", "paper-flat"], "hil compare"),
    (["sweep", "--param", "w_p", "--values", "1e-8"], "hil sweep"),
    (["tune"], "hil tune"),
    (["plant", "step"], "hil plant step"),
    (["campaign", "--samples", "2", "--seed", "1", "--out", "OUT"], "hil campaign"),
    (["dashboard", "--replay", "run.jsonl"], "hil dashboard"),
    (["soak", "--minutes", "1"], "hil soak"),
    (["telemetry", "plot", "run.jsonl"], "hil telemetry plot"),
]


@pytest.mark.parametrize("argv, command", LAB_COMMANDS, ids=[c for _, c in LAB_COMMANDS])
def test_a_lab_command_says_what_to_install(
        core_install: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], argv: list[str], command: str) -> None:
    monkeypatch.chdir(tmp_path)
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [f"{command} {HINT}"], err
    assert list(tmp_path.iterdir()) == []  # refused before it wrote anything


def test_campaign_without_maps_needs_only_pyarrow(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "dask", None)
    seen: list[tuple[str, ...]] = []
    real = lab.require

    def spy(*packages: str) -> None:
        seen.append(packages)
        real(*packages)
        raise SystemExit(0)  # stop before the campaign itself runs

    monkeypatch.setattr(lab, "require", spy)
    with pytest.raises(SystemExit):
        cli.main(["campaign", "--samples", "2", "--seed", "1", "--out", str(tmp_path / "c"),
                  "--no-maps"])
    assert seen == [lab.CAMPAIGN]


def test_a_missing_lab_package_deep_in_a_command_gives_the_same_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The safety net: a lazy import that fails after the command's own check."""
    import hil.commands.dbc as dbc_cmd

    def handler(_args: object) -> int:
        raise ModuleNotFoundError("No module named 'starlette.routing'", name="starlette.routing")

    for name in ("cmd_busload", "cmd_show"):
        if hasattr(dbc_cmd, name):
            monkeypatch.setattr(dbc_cmd, name, handler)
    assert cli.main(["dbc", "show"]) == 2
    assert capsys.readouterr().err.splitlines() == [f"hil dbc show {HINT}"]


def test_a_command_module_that_imports_a_lab_package_gives_the_line(
        core_install: None, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    fake = types.ModuleType("hil.commands.fakelab")

    def register(_sub: object) -> None:
        import matplotlib  # noqa: F401 - what a careless command module would do

    fake.register = register  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "hil.commands.fakelab", fake)
    monkeypatch.setitem(cli.COMMANDS, "fakelab", "fakelab")
    assert cli.main(["fakelab"]) == 2
    assert capsys.readouterr().err.splitlines() == [f"hil fakelab {HINT}"]


def test_other_import_errors_are_not_taken_for_the_lab(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.commands.dbc as dbc_cmd

    def handler(_args: object) -> int:
        raise ModuleNotFoundError("No module named 'cantools'", name="cantools")

    for name in ("cmd_busload", "cmd_show"):
        if hasattr(dbc_cmd, name):
            monkeypatch.setattr(dbc_cmd, name, handler)
    with pytest.raises(ModuleNotFoundError):
        cli.main(["dbc", "show"])


def test_core_commands_run_without_the_lab(core_install: None,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["dbc", "busload"]) == 0
    assert "VALVE_CMD" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:  # argparse's --help
        cli.main(["--help"])
    assert done.value.code == 0
    assert "dashboard" in capsys.readouterr().out


def test_installed_and_missing() -> None:
    assert lab.installed("json") and not lab.installed("no_such_package_here")
    assert lab.missing(ModuleNotFoundError("x", name="pyarrow.parquet"))
    assert not lab.missing(ModuleNotFoundError("x", name="numpy"))
    assert not lab.missing(ImportError("x", name="matplotlib"))  # broken, not missing
