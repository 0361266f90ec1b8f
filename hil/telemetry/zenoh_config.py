"""Build a :class:`zenoh.Config` from ``--zenoh-config FILE`` plus command-line shortcuts.

Sources, in order (later wins):

1. ``--zenoh-config FILE``: Zenoh's own JSON5 configuration format (any Zenoh key is allowed);
2. ``--zenoh-mode peer|client|router``: replaces the file's ``mode`` (default: ``default_mode``);
3. ``--zenoh-connect ENDPOINT`` (repeatable): replaces the file's ``connect/endpoints``;
4. ``--zenoh-listen ENDPOINT`` (repeatable): replaces the file's ``listen/endpoints``.

Two rules are always applied, whatever the file says (see docs/telemetry.md):

- multicast scouting is forced OFF (``scouting/multicast/enabled = false``): swing-hil never
  sends multicast; peers find each other only through the endpoints you list;
- if nothing sets ``listen/endpoints``, it is set to ``[]``: Zenoh's own default for a peer is
  ``tcp/[::]:0`` (every interface), and swing-hil never binds a port you did not ask for.

Endpoints are checked (``<proto>/<host>:<port>``, a known protocol, a port in range). A listen
endpoint on a non-loopback address is allowed in your own files and on the command line; every
config shipped in ``hil/configs/`` is loopback only (a test checks that). Any problem raises
:class:`ZenohConfigError` (a user error: one line naming the file and the key).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import json5

from hil.common.netaddr import is_loopback_host, parse_host_port

#: modes Zenoh knows
MODES = ("peer", "client", "router")
#: the machine id (key prefix swing-hil/<id>/...) when none is given
DEFAULT_MACHINE_ID = "excavator-1"
#: protocols whose address part is ``host:port``
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: protocols without a host:port address (accepted, never a network bind)
OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")
#: the folder of the configs shipped with swing-hil
SHIPPED_CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
#: telemetry profiles of the controller: name -> shipped config (None: the open default)
PROFILES: dict[str, str | None] = {"open": None, "secure": "zenoh-secure-gateway.json5"}


class ZenohConfigError(ValueError):
    """A Zenoh configuration file or endpoint the user gave is not usable."""

    user_error = True


@dataclass(frozen=True)
class ZenohOptions:
    """What the user asked for (``hil.commands.args.add_zenoh_arguments`` fills it from the
    command line)."""

    config_file: Path | None = None
    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()


def profile_config(profile: str) -> Path | None:
    """The shipped config file of a telemetry profile (``secure``: the controller is a Zenoh
    router on loopback whose access control lets other sessions only subscribe and query;
    ``open``: None, the loopback peer default that lets any local session publish)."""
    if profile not in PROFILES:
        raise ZenohConfigError(f"unknown telemetry profile {profile!r}; allowed: "
                               + ", ".join(PROFILES))
    name = PROFILES[profile]
    return SHIPPED_CONFIG_DIR / name if name else None


def shipped_configs() -> list[Path]:
    """Every ``*.json5`` config shipped in ``hil/configs/``, sorted."""
    return sorted(SHIPPED_CONFIG_DIR.glob("*.json5"))


def load_config_file(path: Path) -> dict[str, Any]:
    """Parse a Zenoh JSON5 config file into a dict (errors name the file)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ZenohConfigError(f"zenoh config {path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = json5.loads(text)
    except ValueError as exc:
        raise ZenohConfigError(f"zenoh config {path}: not valid JSON5: {exc}") from None
    except RecursionError:  # the parser recurses once per nested array or object
        raise ZenohConfigError(f"zenoh config {path}: cannot read: arrays or objects nested "
                               "too deeply; flatten them") from None
    if not isinstance(data, dict):
        raise ZenohConfigError(
            f"zenoh config {path}: the top level must be an object {{...}}, "
            f"not {type(data).__name__}"
        )
    return data


def split_endpoint(endpoint: str) -> tuple[str, str]:
    """``"tcp/127.0.0.1:7447?x=y#z"`` -> ``("tcp", "127.0.0.1:7447")`` (metadata stripped)."""
    proto, sep, address = endpoint.partition("/")
    address = address.split("?", 1)[0].split("#", 1)[0]
    if not sep or not proto or not address:
        raise ValueError("expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447")
    return proto, address


def check_endpoint(endpoint: object, *, listen: bool) -> str:
    """Validate one endpoint string; raises ValueError with what is allowed."""
    if not isinstance(endpoint, str):
        raise ValueError(f"an endpoint is a string, not {type(endpoint).__name__}")
    proto, address = split_endpoint(endpoint)
    if proto in OTHER_PROTOCOLS:
        return endpoint
    if proto not in HOST_PORT_PROTOCOLS:
        allowed = ", ".join(HOST_PORT_PROTOCOLS + OTHER_PROTOCOLS)
        raise ValueError(f"unknown protocol {proto!r} (allowed: {allowed})")
    _, port = parse_host_port(address)
    if port == 0 and not listen:
        raise ValueError("a connect endpoint needs a port > 0")
    return endpoint


def is_loopback_endpoint(endpoint: str) -> bool:
    """True if the endpoint's host is a loopback address (127.0.0.0/8, ::1, localhost)."""
    proto, address = split_endpoint(endpoint)
    if proto in OTHER_PROTOCOLS:
        return True  # local IPC, never a network address
    host, _ = parse_host_port(address)
    return is_loopback_host(host)


def endpoint_lists(section: object) -> list[object]:
    """The endpoints in a ``listen``/``connect`` ``endpoints`` value (a list or per-mode)."""
    if section is None:
        return []
    if isinstance(section, list):
        return list(section)
    if isinstance(section, dict):  # {"router": [...], "peer": [...], "client": [...]}
        out: list[object] = []
        for value in section.values():
            out.extend(value if isinstance(value, list) else [value])
        return out
    return [section]


def _get(d: Mapping[str, Any], path: str) -> Any:
    node: Any = d
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _set(d: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split("/")
    node = d
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def loopback_violations(cfg: Mapping[str, Any]) -> list[str]:
    """Reasons a config dict is not loopback-only with multicast off (empty if it is)."""
    problems: list[str] = []
    if _get(cfg, "scouting/multicast/enabled") is not False:
        problems.append("scouting/multicast/enabled is not false")
    for kind in ("listen", "connect"):
        for ep in endpoint_lists(_get(cfg, f"{kind}/endpoints")):
            try:
                check_endpoint(ep, listen=kind == "listen")
                if not is_loopback_endpoint(str(ep)):
                    problems.append(f"{kind}/endpoints: {ep} is not a loopback address")
            except ValueError as exc:
                problems.append(f"{kind}/endpoints: {ep!r}: {exc}")
    return problems


def build_config_dict(opts: ZenohOptions, *, default_mode: str = "peer") -> dict[str, Any]:
    """The merged config as a plain dict (file, then shortcuts, then the forced rules)."""
    source = str(opts.config_file) if opts.config_file is not None else "command line"
    cfg: dict[str, Any] = load_config_file(opts.config_file) if opts.config_file else {}
    mode = opts.mode or cfg.get("mode") or default_mode
    if mode not in MODES:
        raise ZenohConfigError(f"zenoh config {source}: mode {mode!r} is not one of {MODES}")
    cfg["mode"] = mode
    if opts.connect:
        _set(cfg, "connect/endpoints", list(opts.connect))
    if opts.listen:
        _set(cfg, "listen/endpoints", list(opts.listen))
    if _get(cfg, "listen/endpoints") is None:
        _set(cfg, "listen/endpoints", [])  # never Zenoh's default tcp/[::]:0 (all interfaces)
    _set(cfg, "scouting/multicast/enabled", False)  # forced off, always

    for kind in ("connect", "listen"):
        where = "command line" if getattr(opts, kind) else source
        for ep in endpoint_lists(_get(cfg, f"{kind}/endpoints")):
            try:
                check_endpoint(ep, listen=kind == "listen")
            except ValueError as exc:
                raise ZenohConfigError(f"zenoh config {where}: {kind}/endpoints {ep!r}: {exc}"
                                       ) from None
    listens = endpoint_lists(_get(cfg, "listen/endpoints"))
    if mode == "client" and listens and isinstance(_get(cfg, "listen/endpoints"), list):
        raise ZenohConfigError(
            f"zenoh config {source}: a client only connects; listen endpoints {listens} need "
            "mode peer or router")
    if mode == "client" and not endpoint_lists(_get(cfg, "connect/endpoints")):
        raise ZenohConfigError(
            f"zenoh config {source}: a client needs at least one connect endpoint "
            "(e.g. --connect tcp/127.0.0.1:7447); multicast scouting is off")
    return cfg


def build_config(opts: ZenohOptions, *, default_mode: str = "peer") -> Any:
    """A :class:`zenoh.Config` from the options (see the module docstring for the rules)."""
    import zenoh

    cfg = build_config_dict(opts, default_mode=default_mode)
    source = str(opts.config_file) if opts.config_file is not None else "command line"
    try:
        return zenoh.Config.from_json5(json.dumps(cfg))
    except Exception as exc:  # noqa: BLE001 - zenoh raises ZError with its own message
        raise ZenohConfigError(f"zenoh config {source}: rejected by Zenoh: {exc}") from None


def describe(cfg: Mapping[str, Any]) -> str:
    """One line for logs: ``mode=peer listen=[...] connect=[...]``."""
    return (f"mode={cfg.get('mode')} listen={endpoint_lists(_get(cfg, 'listen/endpoints'))} "
            f"connect={endpoint_lists(_get(cfg, 'connect/endpoints'))}")


def open_session(opts: ZenohOptions, *, default_mode: str = "peer") -> Any:
    """Open a :class:`zenoh.Session`; a failure to connect becomes a clear user error."""
    import zenoh

    config = build_config(opts, default_mode=default_mode)
    try:
        return zenoh.open(config)
    except Exception as exc:  # noqa: BLE001
        cfg = build_config_dict(opts, default_mode=default_mode)
        raise ZenohConfigError(f"cannot open a Zenoh session ({describe(cfg)}): {exc}") from None


def iter_endpoints(cfg: Mapping[str, Any], kind: str) -> Iterable[str]:
    """The ``kind`` ("listen" or "connect") endpoints of a config dict, as strings."""
    return [str(e) for e in endpoint_lists(_get(cfg, f"{kind}/endpoints"))]
