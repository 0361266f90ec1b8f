"""A service or gateway file nested too deeply for the TOML parser is one error line naming
the file (hil/service/config.py's read_toml), also through the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main
from hil.deploy.gateway import GatewayConfigError, load_gateway_config
from hil.service.config import ConfigError, load_service_config

DEPTH = 100_000  # far beyond the interpreter's recursion limit


@pytest.fixture
def deep(tmp_path: Path) -> Path:
    f = tmp_path / "gateway.toml"
    f.write_text("[machine]\nid = " + "[" * DEPTH + "]" * DEPTH + "\n")
    return f


def test_the_readers_name_the_file(deep: Path) -> None:
    with pytest.raises(ConfigError, match="nested too deeply") as info:
        load_service_config(deep)
    assert str(info.value).startswith(f"{deep}: ")
    with pytest.raises(GatewayConfigError, match="nested too deeply"):
        load_gateway_config(deep)


def test_config_check_says_it_in_one_line(deep: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["config", "check", str(deep)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(deep) in err and "nested too deeply" in err
