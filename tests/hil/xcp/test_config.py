"""[xcp] in a gateway configuration and the seed & key file: checked with one line naming the
file and the key; the key file's path is taken relative to the configuration's folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.deploy.gateway import GatewayConfigError, load_gateway_config
from hil.xcp.seedkey import KeyFileError, key_for, load_key_file


def _gw(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "gateway.toml"
    f.write_text('[can]\ninterface = "virtual"\nchannel = "x"\n' + body)
    return f


def test_an_xcp_section_loads_with_its_key_file_beside_it(tmp_path: Path) -> None:
    cfg = load_gateway_config(_gw(tmp_path, '[xcp]\nenabled = true\nkey_file = "k.toml"\n'
                                  "master_id = 0x18EF21F2\nsession_timeout_s = 3.0\n"))
    assert cfg.xcp.enabled and cfg.xcp.master_id == 0x18EF21F2
    assert cfg.xcp.key_file == str(tmp_path / "k.toml") and cfg.xcp.session_timeout_s == 3.0
    assert load_gateway_config(_gw(tmp_path, "")).xcp.enabled is False  # off by default


@pytest.mark.parametrize("body,match", [
    ("[xcp]\nmaster_id = 0x18EFF121\n", "must differ"),
    ("[xcp]\nsession_timeout_s = 0\n", r"xcp\.session_timeout_s must be"),
    ("[xcp]\nmaster_id = 0x20000000\n", r"xcp\.master_id must be"),
    ("[xcp]\nkey = 1\n", r"unknown key xcp\.key"),
])
def test_a_bad_xcp_setting_is_one_line_naming_it(tmp_path: Path, body: str, match: str) -> None:
    with pytest.raises(GatewayConfigError, match=match) as exc:
        load_gateway_config(_gw(tmp_path, body))
    assert "\n" not in str(exc.value) and "gateway.toml" in str(exc.value)


def test_the_key_file(tmp_path: Path) -> None:
    f = tmp_path / "k.toml"
    f.write_text('algorithm = "hmac-sha256"\nsecret_hex = "' + "ab" * 32 + '"\n')
    key = load_key_file(f)
    assert key.key(1, b"\x00" * 6) != key.key(4, b"\x00" * 6)  # per resource
    assert key_for(f, 1, b"abcdef") == key.key(1, b"abcdef") and len(key.key(1, b"x")) == 6
    for text, match in (('algorithm = "xor"\nsecret_hex = "00"\n', "algorithm"),
                        ('algorithm = "hmac-sha256"\nsecret_hex = "abcd"\n', "16 bytes"),
                        ('algorithm = "hmac-sha256"\nsecret_hex = "' + "ab" * 32
                         + '"\nlevel = 1\n', "unknown key 'level'")):
        f.write_text(text)
        with pytest.raises(KeyFileError, match=match):
            load_key_file(f)
