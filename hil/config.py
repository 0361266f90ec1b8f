"""The controller service's settings file (``hil/configs/service.toml``)."""

from __future__ import annotations

import sys
from pathlib import Path

from hil.service import ServiceConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_SERVICE_CONFIG = Path(__file__).with_name("configs") / "service.toml"

_KEYS: dict[str, dict[str, tuple[str, type]]] = {
    "fault_policy": {
        "stale_cycles": ("stale_cycles", float),
        "hold_time_s": ("hold_time_s", float),
        "neutral_band_rad_s": ("neutral_band_rad_s", float),
        "max_step_errors": ("max_step_errors", int),
    },
    "realtime": {"priority": ("realtime_priority", int), "cpu": ("cpu", int)},
}


class ConfigError(ValueError):
    """A bad service settings file (the message names the file and the key)."""

    user_error = True


def load_service_config(path: Path | str | None = None) -> ServiceConfig:
    path = Path(path) if path is not None else DEFAULT_SERVICE_CONFIG
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    kwargs: dict[str, object] = {}
    for section, body in data.items():
        if section not in _KEYS or not isinstance(body, dict):
            raise ConfigError(f"{path}: unknown section [{section}]; allowed: "
                              + ", ".join(f"[{s}]" for s in _KEYS))
        for key, value in body.items():
            if key not in _KEYS[section]:
                raise ConfigError(f"{path}: unknown key {section}.{key}; allowed: "
                                  + ", ".join(_KEYS[section]))
            field, typ = _KEYS[section][key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                typ is int and not isinstance(value, int)
            ):
                kind = "an integer" if typ is int else "a number"
                raise ConfigError(f"{path}: {section}.{key} must be {kind}, got {value!r}")
            if field in ("stale_cycles", "hold_time_s", "max_step_errors") and value <= 0:
                raise ConfigError(f"{path}: {section}.{key} must be > 0, got {value!r}")
            if field == "neutral_band_rad_s" and value < 0:
                raise ConfigError(f"{path}: {section}.{key} must be >= 0, got {value!r}")
            kwargs[field] = typ(value)
    return ServiceConfig(**kwargs)  # type: ignore[arg-type]
