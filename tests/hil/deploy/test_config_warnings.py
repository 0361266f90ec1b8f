"""``hil config check`` warns when a gateway's loop would run without its real-time set-up
(priority 0, no CPU, memory not locked): a warning line each, exit 0, or 1 with --strict."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hil.commands.config import realtime_warnings
from hil.deploy.gateway import load_gateway_config

REPO = Path(__file__).resolve().parents[3]
EXAMPLE = REPO / "deploy" / "gateway.toml"


def _minimal(tmp_path: Path, realtime: str = "") -> Path:
    """A gateway configuration with only what it needs (and ``realtime``)."""
    f = tmp_path / "gateway.toml"
    f.write_text('[can]\ninterface = "virtual"\nchannel = "can0"\n' + realtime)
    return f


def test_the_example_has_its_real_time_set_up() -> None:
    assert realtime_warnings(load_gateway_config(EXAMPLE)) == []


def test_a_minimal_gateway_gets_a_warning_per_missing_set_up(tmp_path: Path) -> None:
    lines = realtime_warnings(load_gateway_config(_minimal(tmp_path)))
    assert len(lines) == 3
    assert "realtime.priority = 0" in lines[0] and "realtime.cpu = -1" in lines[1]
    assert "realtime.lock_memory = false" in lines[2]
    full = _minimal(tmp_path, "[realtime]\npriority = 80\ncpu = 1\nlock_memory = true\n")
    assert realtime_warnings(load_gateway_config(full)) == []
    part = _minimal(tmp_path, "[realtime]\npriority = 80\n")
    assert [x.split(": ")[1] for x in realtime_warnings(load_gateway_config(part))] == [
        "realtime.cpu = -1", "realtime.lock_memory = false"]


def test_service_settings_get_no_warning() -> None:
    cfg = load_gateway_config(REPO / "hil" / "configs" / "service.toml")
    assert not cfg.is_gateway and realtime_warnings(cfg) == []


def test_the_command_warns_exit_0_and_strict_exit_1(tmp_path: Path) -> None:
    f = _minimal(tmp_path)
    cmd = [sys.executable, "-m", "hil.cli", "config", "check", str(f)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "valid gateway configuration" in res.stdout
    warnings = [x for x in res.stderr.splitlines() if x.startswith("warning: ")]
    assert len(warnings) == 3 and "Traceback" not in res.stderr
    strict = subprocess.run([*cmd, "--strict"], capture_output=True, text=True, timeout=120)
    assert strict.returncode == 1 and strict.stderr.count("warning: ") == 3
    ok = subprocess.run([*cmd[:-1], str(EXAMPLE), "--strict"], capture_output=True, text=True,
                        timeout=120)
    assert ok.returncode == 0 and "warning: " not in ok.stderr, ok.stderr
