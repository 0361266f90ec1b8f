"""``hil dashboard`` on the command line: help, one-line errors that say what to do, a full
start and stop from a replay, nothing of it loaded by the controller, files shipped."""

from __future__ import annotations

import fnmatch
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.dashboard.server import STATIC_DIR, bind_socket
from tests.hil.dashboard import synth

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture()
def replay_file(tmp_path: Path) -> Path:
    return synth.write_jsonl(tmp_path / "run.jsonl", synth.records(100))


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["dashboard", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--connect", "--zenoh-config", "--listen", "--replay", "--events", "--speed",
                 "--paused", "--window"):
        assert flag in out


@pytest.mark.parametrize(("argv", "message"), [
    ([], "say where the telemetry comes from: --connect tcp/127.0.0.1:7447"),
    (["--replay", "{missing}"], "cannot read"),
    (["--replay", "{bad}"], r"bad.jsonl:1: not a JSON telemetry record"),
    (["--replay", "{good}", "--connect", "tcp/127.0.0.1:7447"],
     "--replay plays a file without Zenoh"),
    (["--events", "{good}", "--connect", "tcp/127.0.0.1:7447"], "--events goes with --replay"),
    (["--replay", "{good}", "--window", "60", "--history", "30"], "shorter than --window"),
    (["--connect", "udp7447"], "connect/endpoints"),
])
def test_user_errors_are_one_line_and_exit_2(
        argv: list[str], message: str, tmp_path: Path, replay_file: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text("hello\n")
    paths = {"{missing}": str(tmp_path / "nope.jsonl"), "{bad}": str(bad),
             "{good}": str(replay_file)}
    argv = [paths.get(a, a) for a in argv]
    code, _, err = run(["dashboard", *argv, "--listen", "127.0.0.1:0"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil dashboard: error: "), err
    assert re.search(message, lines[0]), lines[0]


def test_a_port_in_use_says_how_to_pick_another(replay_file: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    sock = bind_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    try:
        code, _, err = run(["dashboard", "--replay", str(replay_file), "--listen",
                            f"127.0.0.1:{port}"], capsys)
    finally:
        sock.close()
    assert code == 2
    assert f"cannot serve on 127.0.0.1:{port}: the port is already in use" in err
    assert "--listen 127.0.0.1:PORT" in err


def test_a_bad_listen_address_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["dashboard", "--listen", "8050"])
    assert info.value.code == 2
    assert "'8050': expected host:port, e.g. 127.0.0.1:8050" in capsys.readouterr().err


def test_a_replay_starts_serves_and_stops(replay_file: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["dashboard", "--replay", str(replay_file), "--listen", "127.0.0.1:0",
                          "--duration", "0.5", "--speed", "10"], capsys)
    assert code == 0, err
    assert out.startswith("dashboard: http://127.0.0.1:")
    assert "replay of" in out and "100 records" in out


def test_the_controller_never_loads_the_dashboard() -> None:
    """The controller and the demo (the processes of the loop) do not import the web stack;
    ``hil dashboard --help`` does not either (it is imported when the command runs)."""
    code = (
        "import sys\n"
        "import hil.commands.controller, hil.commands.demo, hil.service.service, hil.harness.demo\n"
        "from hil.cli import build_parser\n"
        "build_parser('controller'); build_parser('demo'); build_parser('dashboard')\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('starlette', 'uvicorn', 'websockets', 'playwright') or m.startswith('hil.dashboard'))))"
    )
    out = subprocess.run([sys.executable, "-c", "import json\n" + code], cwd=REPO,
                         capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == []


def test_setuptools_ships_every_static_file() -> None:
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - python 3.10
        import tomli as tomllib
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = cfg["tool"]["setuptools"]["package-data"]["hil"]
    files = [p.relative_to(REPO / "hil").as_posix() for p in STATIC_DIR.rglob("*")
             if p.is_file()]
    assert {"dashboard/static/index.html", "dashboard/static/uPlot.iife.min.js",
            "dashboard/static/uPlot.LICENSE"} <= set(files)
    missing = [f for f in files if not any(fnmatch.fnmatch(f, p) for p in patterns)]
    assert not missing, f"not in [tool.setuptools.package-data] hil: {missing}"
    deps = " ".join(cfg["project"]["optional-dependencies"]["lab"])  # the dashboard is lab
    for dist in ("starlette", "uvicorn", "websockets"):
        assert dist in deps


def test_the_vendored_uplot_carries_its_licence_and_version() -> None:
    head = (STATIC_DIR / "uPlot.iife.min.js").read_text()[:200]
    assert "uPlot (v1.6." in head
    assert "MIT License" in (STATIC_DIR / "uPlot.LICENSE").read_text()
