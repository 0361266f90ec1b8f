"""Errors for people: a bad DBC, a bad config, a missing interface, a bad scenario or parameter
file each give one clear line naming the file/field and what to do — never a traceback.

In process (``hil_cli``: an exception escaping ``hil.cli.main`` fails the test); the bad DBC
also as a separate ``hil`` process, end to end (exit code 2, no traceback on stderr)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.service.config import ConfigError, load_service_config
from tests.conftest import CliRun


def run_hil(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def assert_one_line_error(res: subprocess.CompletedProcess | CliRun, *fragments: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    errors = [line for line in res.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, res.stderr
    for f in fragments:
        assert f in errors[0], (f, errors[0])


def test_missing_socketcan_interface_says_how_to_create_it(hil_cli) -> None:
    res = hil_cli("controller", "--interface", "socketcan", "--channel", "vcan-nope",
                  "--no-telemetry", "--duration", "0.1")
    assert_one_line_error(res, "vcan-nope", "sudo ip link add dev vcan-nope type vcan")


def test_unknown_interface_lists_the_allowed_ones(hil_cli) -> None:
    res = hil_cli("emulator", "--interface", "carrier-pigeon", "--channel", "x")
    assert_one_line_error(res, "carrier-pigeon", "allowed:", "socketcan", "virtual")


BAD_DBC = "VERSION \"\"\nBO_ 1 X: 8 N\n SG_ a : 0|8@1+ (1,0) [0|1] \"\" N\n"


def test_bad_dbc_names_the_file(tmp_path: Path, hil_cli) -> None:
    bad = tmp_path / "broken.dbc"
    bad.write_text(BAD_DBC)
    res = hil_cli("controller", "--interface", "virtual", "--channel", "x", "--dbc", str(bad),
                  "--no-telemetry", "--duration", "0.1")
    assert_one_line_error(res, str(bad))


def test_bad_dbc_in_a_hil_process_exits_2_without_a_traceback(tmp_path: Path) -> None:
    """The same error end to end: the installed entry point's exit code and stderr."""
    bad = tmp_path / "broken.dbc"
    bad.write_text(BAD_DBC)
    res = run_hil("controller", "--interface", "virtual", "--channel", "x", "--dbc", str(bad),
                  "--no-telemetry", "--duration", "0.1")
    assert_one_line_error(res, str(bad))


def test_bad_scenario_names_file_and_key(tmp_path: Path, hil_cli) -> None:
    sc = tmp_path / "sc.toml"
    sc.write_text('name = "x"\nduration_s = 2.0\nslope_degrees = 3\n')
    res = hil_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert_one_line_error(res, str(sc), "slope_degrees")


def test_bad_params_file(tmp_path: Path, hil_cli) -> None:
    p = tmp_path / "p.toml"
    p.write_text('base = "arc-paper"\nname = "p"\n[arc]\nw_p = "fast"\n')
    res = hil_cli("simulate", "--params", str(p), "--out", str(tmp_path / "o"))
    assert_one_line_error(res, str(p), "w_p")


def test_bad_delay_is_a_user_error(tmp_path: Path, hil_cli) -> None:
    res = hil_cli("simulate", "--delay-ms", "0.7", "--out", str(tmp_path / "o"))
    assert_one_line_error(res, "--delay-ms", "multiple of --plant-dt")
    res = hil_cli("simulate", "--delay-ms", "-1", "--out", str(tmp_path / "o"))
    assert_one_line_error(res, "--delay-ms")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[fault_policy]\nstale_cycle = 3\n", "unknown key fault_policy.stale_cycle"),
        ("[fault_policy]\nhold_time_s = -1\n", "must be a finite number > 0"),
        ("[fault_policy]\nmax_step_errors = 2.5\n", "must be an integer"),
        ("[realtim]\ncpu = 0\n", "unknown section [realtim]"),
        ("[fault_policy\n", "not valid TOML"),
    ],
)
def test_service_config_errors_name_file_and_key(tmp_path: Path, text: str, fragment: str):
    f = tmp_path / "service.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_service_config(f)
    assert str(f) in str(exc.value) and fragment in str(exc.value)


def test_shipped_service_config_loads() -> None:
    cfg = load_service_config()
    assert cfg.stale_cycles == 3.0 and cfg.hold_time_s == 0.5


def test_service_config_error_via_cli(tmp_path: Path, hil_cli) -> None:
    f = tmp_path / "service.toml"
    f.write_text("[fault_policy]\nstale_cycles = 0\n")
    res = hil_cli("controller", "--interface", "virtual", "--channel", "x", "--config", str(f),
                  "--no-telemetry", "--duration", "0.1")
    assert_one_line_error(res, str(f), "stale_cycles")
