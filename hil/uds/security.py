"""SecurityAccess (ISO 14229-1, service 0x27): the key file, the seed/key algorithm and the
attempt counter with its delay (docs/spec/uds.md, "Security").

The key file (TOML, named by the gateway configuration's ``uds.key_file``; keep it readable by
the service's user only)::

    algorithm = "hmac-sha256"   # key = the first key_bytes of HMAC-SHA256(secret, seed)
    secret_hex = "00112233..."  # 16..64 bytes as hex
    level = 1                   # the requestSeed sub-function (odd, 1..0x41); sendKey = level+1

A tester computes the same key from the seed it was sent (:func:`compute_key`).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

__all__ = ["KeyFile", "KeyFileError", "SecurityAccess", "compute_key", "load_key_file"]

ALGORITHMS = ("hmac-sha256",)
SEED_BYTES = 4  #: seed and key length [bytes]
#: the requestSeed sub-functions ISO 14229-1 leaves to the vehicle manufacturer: odd values
#: 0x01..0x41 (sendKey is the next even value)
_LEVEL_RULE = Key("level", int, 1, 0x41)
_SECRET_BYTES = (16, 64)


class KeyFileError(ValueError):
    """A bad key file (one line naming the file and the key)."""

    user_error = True


@dataclass(frozen=True)
class KeyFile:
    algorithm: str
    secret: bytes = b""
    level: int = 1  #: requestSeed sub-function; sendKey is level + 1

    def __repr__(self) -> str:  # never print the secret
        return f"KeyFile(algorithm={self.algorithm!r}, level={self.level})"


def load_key_file(path: Path | str) -> KeyFile:
    """The key file at ``path``, checked."""
    path = Path(path)
    data = read_toml(path, KeyFileError)
    allowed = ("algorithm", "secret_hex", "level")
    for k in data:
        if k not in allowed:
            raise KeyFileError(f"{path}: unknown key {k}{did_you_mean(k, list(allowed))}; "
                               f"allowed: {', '.join(allowed)}")
    algorithm = data.get("algorithm", "hmac-sha256")
    if algorithm not in ALGORITHMS:
        raise KeyFileError(f"{path}: algorithm must be one of {', '.join(ALGORITHMS)}, "
                           f"got {algorithm!r}")
    try:
        secret = bytes.fromhex(str(data.get("secret_hex", "")))
    except ValueError:
        raise KeyFileError(f"{path}: secret_hex must be hex digits") from None
    lo, hi = _SECRET_BYTES
    if not lo <= len(secret) <= hi:
        raise KeyFileError(f"{path}: secret_hex must hold {lo}..{hi} bytes, got "
                           f"{len(secret)}: generate one with: python -c \"import secrets; "
                           "print(secrets.token_hex(32))\"")
    level = _LEVEL_RULE.check(data.get("level", 1), f"{path}: level", KeyFileError)
    if level % 2 == 0:
        raise KeyFileError(f"{path}: level must be odd (a requestSeed sub-function), got "
                           f"{level}")
    return KeyFile(algorithm, secret, level)


def compute_key(key_file: KeyFile, seed: bytes) -> bytes:
    """The key for ``seed`` (what the tester sends back)."""
    return hmac.new(key_file.secret, bytes(seed), hashlib.sha256).digest()[:SEED_BYTES]


class SecurityAccess:
    """The seed/key exchange's state: one level, ``attempts_max`` invalid keys then
    ``delay_s`` [s] during which no seed is given (ISO 14229-1, "SecurityAccess": NRC 0x35
    invalidKey, 0x36 exceededNumberOfAttempts, 0x37 requiredTimeDelayNotExpired)."""

    def __init__(self, key_file: KeyFile | None, attempts_max: int, delay_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.key_file = key_file
        self.attempts_max = attempts_max
        self.delay_s = delay_s
        self._clock = clock
        self.unlocked = False
        self.failed = 0  #: invalid keys since the last valid one (or the delay)
        self.invalid_keys = 0  #: invalid keys in total
        self._seed: bytes | None = None
        self._locked_until = 0.0

    def lock(self) -> None:
        """Back to locked (a session change, the S3 timeout)."""
        self.unlocked = False
        self._seed = None

    def delay_active(self) -> bool:
        return self._clock() < self._locked_until

    def request_seed(self) -> bytes:
        """A fresh seed (all zero when already unlocked, as ISO 14229-1 says)."""
        if self.unlocked:
            return bytes(SEED_BYTES)
        self._seed = secrets.token_bytes(SEED_BYTES)
        return self._seed

    def has_seed(self) -> bool:
        return self._seed is not None

    def send_key(self, key: bytes) -> str:
        """"ok", "invalid" (0x35) or "exceeded" (0x36: the delay starts)."""
        assert self.key_file is not None and self._seed is not None
        want = compute_key(self.key_file, self._seed)
        self._seed = None  # one key per seed
        if hmac.compare_digest(want, bytes(key)):
            self.unlocked = True
            self.failed = 0
            return "ok"
        self.failed += 1
        self.invalid_keys += 1
        if self.failed >= self.attempts_max:
            self.failed = 0
            self._locked_until = self._clock() + self.delay_s
            return "exceeded"
        return "invalid"
