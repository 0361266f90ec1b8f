"""XCP seed & key (GET_SEED / UNLOCK): the key algorithm of a key file.

The key file (named by the gateway configuration's ``[xcp] key_file``) is a TOML file::

    algorithm = "hmac-sha256"
    secret_hex = "…"          # the shared secret, at least 16 bytes, hex

and the key of a seed for a resource (the XCP resource bit: CAL/PAG 0x01, DAQ 0x04) is the
first :data:`KEY_BYTES` bytes of HMAC-SHA256(secret, resource byte + seed) (RFC 2104). A tool
computes the same with :func:`key_for` (pyxcp: ``seed_n_key_function``; docs/calibration.md).
Keep the file readable by the service's user only: whoever has it may calibrate.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from pathlib import Path

from purekit.tomlfile import read_toml

__all__ = ["KEY_BYTES", "SEED_BYTES", "KeyFile", "KeyFileError", "key_for", "load_key_file"]

#: seed and key lengths [bytes]: each fits one CAN CTO (MAX_CTO 8 - PID - length byte)
SEED_BYTES = 6
KEY_BYTES = 6
ALGORITHMS = ("hmac-sha256",)
_MIN_SECRET_BYTES = 16


class KeyFileError(ValueError):
    """The key file cannot be used (the message names the file and the key)."""

    user_error = True


@dataclass(frozen=True)
class KeyFile:
    """A loaded key file: its algorithm and secret."""

    path: Path
    secret: bytes
    algorithm: str = "hmac-sha256"

    def key(self, resource: int, seed: bytes) -> bytes:
        """The key of ``seed`` for ``resource`` (the XCP resource bit)."""
        mac = hmac.new(self.secret, bytes([resource & 0xFF]) + bytes(seed), hashlib.sha256)
        return mac.digest()[:KEY_BYTES]


def load_key_file(path: Path | str) -> KeyFile:
    """The key file at ``path``; :class:`KeyFileError` with one line naming what is wrong."""
    p = Path(path)
    data = read_toml(p, KeyFileError, "XCP key file")
    algorithm = data.get("algorithm")
    if algorithm not in ALGORITHMS:
        raise KeyFileError(f"{p}: key 'algorithm' must be one of {', '.join(ALGORITHMS)}, "
                           f"got {algorithm!r}")
    text = data.get("secret_hex")
    try:
        secret = bytes.fromhex(text) if isinstance(text, str) else b""
    except ValueError:
        secret = b""
    if len(secret) < _MIN_SECRET_BYTES:
        raise KeyFileError(f"{p}: key 'secret_hex' must be at least {_MIN_SECRET_BYTES} bytes "
                           "as hex digits (e.g. python -c 'import secrets; "
                           "print(secrets.token_hex(32))')")
    unknown = sorted(set(data) - {"algorithm", "secret_hex"})
    if unknown:
        raise KeyFileError(f"{p}: unknown key {unknown[0]!r}; allowed: algorithm, secret_hex")
    return KeyFile(p, secret, algorithm)


def key_for(path: Path | str, resource: int, seed: bytes) -> bytes:
    """The key of ``seed`` for ``resource`` with the key file at ``path`` (for tools)."""
    return load_key_file(path).key(resource, seed)
