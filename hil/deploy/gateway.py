"""The controller service's one configuration file on a machine's gateway (TOML), and the
start-up checks that make a wrong set-up fail with one clear line.

One file says everything ``hil controller`` needs (``deploy/gateway.toml`` is the annotated
example; ``hil config check FILE`` validates it and prints the effective configuration):

============== =====================================================================
section         what
============== =====================================================================
[machine]       ``id``: the machine id (the Zenoh key chunk ``swing-hil/<id>/...``)
[can]           ``interface``, ``channel`` (python-can)
[dbc]           ``path`` ("" = the shipped DBC) and its expected ``sha256`` (a mismatch
                refuses the start)
[controller]    ``kind`` (arc, drc, pi), ``params`` (set name or file), ``model`` (the
                controller's nominal model: a machine file, "" = Table 2) and
                ``[controller.overrides]``: parameter fields by name (e.g. ``w_p``)
[limits]        the supervisory limits of the parameter set (``p_relief_bar``,
                ``relief_margin_bar``, ``i_max_mA``, ``di_max_mA_per_tick``)
[timeouts]      ``startup_window_s`` (no input frames within it: the service says which
                are missing), ``idle_timeout_s`` (lockstep)
[zenoh]         ``enabled``, ``profile`` (secure, open), ``config`` (a Zenoh JSON5 file),
                ``mode``, ``listen``, ``connect``, ``wait_for_subscriber_s``
[logging]       ``level``
[can_log]       ``file`` (a CAN log, the suffix picks the format; ``strftime``
                placeholders such as ``%Y%m%dT%H%M%S`` keep one file per start), ``queue_frames``
[uds]           the diagnostic server (ISO 14229 over ISO-TP): addresses, session and
                response times, flow control, the request rate limit, SecurityAccess
                ``key_file`` and attempts (docs/spec/uds.md)
[xcp]           the XCP on CAN slave (measurement and calibration): ``enabled``, the CAN ids,
                session timeouts, DAQ limits, the seed & key ``key_file``
                (docs/calibration.md)
[diagnostics]   ``fault_memory_file``: the one fault memory's file (UDS and J1939 DM1/DM2)
[fault_policy] [plausibility] [sync] [delay] [realtime]
                the service settings, with the rules of ``hil/service/config.py`` (the same
                keys as ``hil/configs/service.toml``)
============== =====================================================================

Every number must be finite and inside its range, every key known (an unknown one is an
error with a suggestion), relative paths are relative to the file's folder. A file that holds
only the service sections is the service settings file of old and keeps its defaults (the
command line's); a file with any gateway section defaults to the gateway's choices
(``channel = "can0"``, Zenoh profile ``secure``).

Start-up checks (:func:`check_dbc`, :func:`check_can_interface`, :class:`StartupMonitor`):
the DBC's sha256, a SocketCAN interface that is missing or down, and input frames that do not
arrive within the start-up window (the service stays in INIT; a log line and the status say
which frames are missing).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller.params import DEFAULT_SET, set_file
from hil.service.config import KEYS as SERVICE_KEYS
from hil.service.config import UDS_KEYS, UdsConfig
from hil.telemetry.record import MACHINE_ID_PATTERN, MACHINE_ID_RULE
from hil.xcp.config import XCP_KEYS, XcpConfig
from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

if TYPE_CHECKING:  # pragma: no cover
    from controller.nominal import NominalModel
    from controller.params import ControllerParams
    from hil.service.service import ControllerService, ServiceConfig

log = logging.getLogger("hil.deploy.gateway")

PROFILES = ("secure", "open")
ZENOH_MODES = ("", "peer", "client", "router")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
CONTROLLER_KINDS = ("arc", "drc", "pi")  #: controller.factory.CONTROLLER_KINDS (checked in tests)
#: [limits] key -> ControllerParams field (the parameter files' [limits] table)
LIMIT_FIELDS = {"p_relief_bar": "p_relief", "relief_margin_bar": "relief_margin",
                "i_max_mA": "i_max_mA", "di_max_mA_per_tick": "di_max_mA_per_tick"}
SYSFS_NET = Path("/sys/class/net")
IFF_UP = 0x1


class GatewayConfigError(ValueError):
    """A bad gateway file or a failed start-up check (one line: file, key, what to do)."""

    user_error = True


@dataclass(frozen=True)
class Str:
    """A string key; ``choices`` limit it, ``pattern`` must match (regular expression)."""

    choices: tuple[str, ...] = ()
    pattern: str = ""
    what: str = "a string"

    def check(self, value: object) -> str | None:
        if not isinstance(value, str):
            return None
        if self.choices and value not in self.choices:
            return None
        if self.pattern and not re.fullmatch(self.pattern, value):
            return None
        return value

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return self.what


@dataclass(frozen=True)
class StrList:
    """A list of strings."""

    def check(self, value: object) -> tuple[str, ...] | None:
        if isinstance(value, list) and all(isinstance(x, str) for x in value):
            return tuple(value)
        return None

    def describe(self) -> str:
        return "a list of strings"


Rule = Key | Str | StrList

#: the gateway-only sections: section -> key -> rule (units in the key names)
GATEWAY_KEYS: dict[str, dict[str, Rule]] = {
    "machine": {"id": Str(pattern=MACHINE_ID_PATTERN, what=MACHINE_ID_RULE)},
    "can": {"interface": Str(pattern=r"[A-Za-z0-9_]{1,32}", what="a python-can interface name"),
            "channel": Str(pattern=r".{1,256}", what="a non-empty channel name")},
    "dbc": {"path": Str(), "sha256": Str(pattern=r"(|[0-9a-fA-F]{64})",
                                         what="64 hex digits (or \"\" for no check)")},
    "controller": {"kind": Str(choices=CONTROLLER_KINDS), "params": Str(pattern=r".{1,4096}"),
                   # the nominal model (controller/nominal.py): a machine file, "" = Table 2
                   "model": Str(pattern=r".{0,4096}")},
    # the parameter files' [limits]: checked by controller.params' own rules (LIMIT_FIELDS)
    "limits": dict.fromkeys(LIMIT_FIELDS, Str()),
    "timeouts": {
        "startup_window_s": Key("startup_window_s", float, 0.0, 600.0, lo_open=True),
        "idle_timeout_s": Key("idle_timeout_s", float, 0.0, 1e6),
    },
    "zenoh": {
        "enabled": Key("enabled", bool), "profile": Str(choices=PROFILES), "config": Str(),
        "mode": Str(choices=ZENOH_MODES), "listen": StrList(), "connect": StrList(),
        "wait_for_subscriber_s": Key("wait_for_subscriber_s", float, 0.0, 3600.0),
    },
    "logging": {"level": Str(choices=LOG_LEVELS)},
    "can_log": {"file": Str(),
                "queue_frames": Key("queue_frames", int, 100, 10_000_000)},
    # diagnostics (ISO 14229 over ISO 15765-2): hil/service/config.py UDS_KEYS, docs/spec/uds.md
    "uds": dict(UDS_KEYS),
    # the one fault memory (UDS and J1939 DM1/DM2 read it): its file ("" = in memory only)
    "diagnostics": {"fault_memory_file": Str()},
    # measurement and calibration (ASAM XCP on CAN): hil/xcp/config.py, docs/calibration.md
    "xcp": dict(XCP_KEYS),
}
#: gateway sections a bench's service settings file may hold too (not a gateway file then)
BENCH_SECTIONS = frozenset({"uds", "diagnostics"})
#: sub-tables that hold parameter fields by name (checked by controller.params' rules)
PARAM_TABLES = {("controller", "overrides")}


@dataclass(frozen=True)
class GatewayConfig:
    """The effective configuration (file values, or defaults; the command line may still
    override some, see ``hil controller --help``)."""

    path: Path | None = None  #: the file it came from
    is_gateway: bool = False  #: the file has a gateway section (not only service settings)
    machine_id: str = "excavator-1"
    interface: str = "socketcan"
    channel: str = "vcan0"
    dbc_path: Path | None = None  #: None = the shipped DBC
    dbc_sha256: str = ""  #: "" = not checked
    controller: str = "arc"
    params: str = DEFAULT_SET
    param_overrides: Mapping[str, Any] = field(default_factory=dict)  #: field -> value
    #: the controller's nominal model: a machine file (None = Table 2, controller.nominal)
    model: Path | None = None
    #: the [limits] keys the file set (their values are in param_overrides)
    limit_keys: tuple[str, ...] = ()
    startup_window_s: float = 2.0  #: [s]
    idle_timeout_s: float = 0.0  #: lockstep: stop after this long without frames [s] (0 off)
    zenoh_enabled: bool = True
    zenoh_profile: str = "open"
    zenoh_config: Path | None = None
    zenoh_mode: str = ""
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    wait_for_subscriber_s: float = 0.0  #: [s]
    log_level: str = "INFO"
    can_log: str = ""  #: CAN log file pattern ("" = none)
    can_log_queue_frames: int = 20_000
    service: ServiceConfig | None = None  #: None = the shipped service.toml's values
    #: the UDS server's settings ([uds]; key_file made absolute against the file's folder)
    uds: UdsConfig = field(default_factory=UdsConfig)
    #: the XCP slave's settings ([xcp]; key_file made absolute against the file's folder)
    xcp: XcpConfig = field(default_factory=XcpConfig)
    fault_memory_file: str = ""  #: the fault memory's file ("" = in memory only)

    def service_config(self) -> ServiceConfig:
        from hil.service.config import load_service_config

        return self.service if self.service is not None else load_service_config()

    def fault_memory_path(self) -> Path | None:
        """The fault memory's file (kept across restarts), or None (in memory only)."""
        return Path(self.fault_memory_file) if self.fault_memory_file else None

    def can_log_path(self, now: float | None = None) -> Path | None:
        """The CAN log file for a start at ``now`` (strftime placeholders filled), or None."""
        if not self.can_log:
            return None
        return Path(time.strftime(self.can_log, time.localtime(now)))

    def controller_params(self) -> ControllerParams:
        """The parameter set with the overrides and limits applied (checked)."""
        return apply_param_overrides(self.params, self.param_overrides,
                                     str(self.path or "gateway config"))

    def nominal_model(self) -> NominalModel:
        """``controller.model`` loaded and checked (Table 2 when it is not set); a bad file
        is a :class:`GatewayConfigError` naming the configuration, the key and the file."""
        from controller.model import ModelDataError
        from controller.nominal import load_nominal_model

        try:
            return load_nominal_model(self.model)
        except ModelDataError as exc:
            raise GatewayConfigError(f"{self.path}: controller.model: {exc}") from None

    def effective(self) -> dict[str, Any]:
        """Everything as plain data, section by section (what ``hil config check`` prints)."""
        svc = self.service_config()
        params = self.controller_params()
        model = self.nominal_model()
        out: dict[str, Any] = {
            "machine": {"id": self.machine_id},
            "can": {"interface": self.interface, "channel": self.channel},
            "dbc": {"path": str(self.dbc_path or _shipped_dbc()),
                    "sha256": self.dbc_sha256 or "(not checked)",
                    "actual_sha256": _sha256_or_error(self.dbc_path or _shipped_dbc())},
            "controller": {"kind": self.controller, "params": self.params,
                           "model": str(model.path), "model_sha256": model.sha256,
                           "overrides": {k: v for k, v in self.param_overrides.items()
                                         if k not in {LIMIT_FIELDS[x] for x in self.limit_keys}}},
            "limits": {k: getattr(params, f) for k, f in LIMIT_FIELDS.items()},
            "timeouts": {"startup_window_s": self.startup_window_s,
                         "idle_timeout_s": self.idle_timeout_s},
            "zenoh": {"enabled": self.zenoh_enabled, "profile": self.zenoh_profile,
                      "config": str(self.zenoh_config or ""), "mode": self.zenoh_mode,
                      "listen": list(self.zenoh_listen), "connect": list(self.zenoh_connect),
                      "wait_for_subscriber_s": self.wait_for_subscriber_s},
            "logging": {"level": self.log_level},
            "can_log": {"file": self.can_log, "queue_frames": self.can_log_queue_frames},
            "uds": {k: getattr(self.uds, rule.field) for k, rule in UDS_KEYS.items()},
            "diagnostics": {"fault_memory_file": self.fault_memory_file},
            "xcp": {k: getattr(self.xcp, rule.field) for k, rule in XCP_KEYS.items()},
        }
        for section, keys in SERVICE_KEYS.items():
            out[section] = {k: getattr(svc, rule.field) for k, rule in keys.items()}
        return out


def _shipped_dbc() -> Path:
    from dbc import DEFAULT_DBC

    return DEFAULT_DBC


def _sha256_or_error(path: Path) -> str:
    try:
        return file_sha256(path)
    except OSError as exc:
        return f"(cannot read: {exc.strerror or exc})"


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, as 64 hex digits."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _check_param_field(name: str, value: object, where: str) -> Any:
    from controller.params import FIELD_SPECS, ControllerParamsError, check_field

    if name not in FIELD_SPECS or name in ("name", "description", "source"):
        allowed = [f for f in FIELD_SPECS if f not in ("name", "description", "source")]
        raise GatewayConfigError(f"{where}: unknown parameter field {name!r}"
                                 f"{did_you_mean(name, allowed)}; allowed: {', '.join(allowed)}")
    try:
        return check_field(name, value, where)
    except ControllerParamsError as exc:
        raise GatewayConfigError(str(exc)) from None


def apply_param_overrides(params: str, overrides: Mapping[str, Any], where: str
                          ) -> ControllerParams:
    """The parameter set ``params`` with fields replaced (each checked by the parameter
    files' own rule, then the set's consistency)."""
    from controller.params import ControllerParamsError, check_consistency, load_controller_params

    base = load_controller_params(params)
    if not overrides:
        return base
    checked = {k: _check_param_field(k, v, f"{where}: [controller.overrides] {k}")
               for k, v in overrides.items()}
    p = dataclasses.replace(base, **checked)
    try:
        check_consistency(p, Path(where))
    except ControllerParamsError as exc:
        raise GatewayConfigError(f"{exc} (after the overrides)") from None
    return p


def load_gateway_config(path: Path | str) -> GatewayConfig:
    """Read and check a gateway (or service settings) file; see the module docstring."""
    from hil.service.config import load_service_config

    path = Path(path)
    data = read_toml(path, GatewayConfigError)
    sections = [*GATEWAY_KEYS, *SERVICE_KEYS]
    values: dict[str, dict[str, Any]] = {}
    service_kwargs: dict[str, Any] = {}
    overrides: dict[str, Any] = {}
    limit_keys: list[str] = []
    for section, body in data.items():
        if section not in sections or not isinstance(body, dict):
            raise GatewayConfigError(f"{path}: unknown section [{section}]"
                                     f"{did_you_mean(section, sections)}; allowed: "
                                     + ", ".join(f"[{s}]" for s in sections))
        rules: Mapping[str, Rule] = GATEWAY_KEYS.get(section) or SERVICE_KEYS[section]
        for key, value in body.items():
            where = f"{path}: {section}.{key}"
            if (section, key) in PARAM_TABLES:
                if not isinstance(value, dict):
                    raise GatewayConfigError(f"{where} must be a table of parameter fields, "
                                             "e.g. [controller.overrides] w_p = 1e-8")
                for name, v in value.items():
                    overrides[name] = _check_param_field(
                        name, v, f"{path}: {section}.{key}.{name}")
                continue
            rule = rules.get(key)
            if rule is None:
                allowed = [*rules, *(k for s, k in PARAM_TABLES if s == section)]
                raise GatewayConfigError(f"{path}: unknown key {section}.{key}"
                                         f"{did_you_mean(key, allowed)}; allowed: "
                                         + ", ".join(allowed))
            if section == "limits":
                limit_keys.append(key)
                overrides[LIMIT_FIELDS[key]] = _check_param_field(LIMIT_FIELDS[key], value,
                                                                  where)
                continue
            if isinstance(rule, Key):
                checked: Any = rule.check(value, where, GatewayConfigError)
            else:
                checked = rule.check(value)
                if checked is None:
                    raise GatewayConfigError(f"{where} must be {rule.describe()}, "
                                             f"got {value!r}")
            if section in SERVICE_KEYS:
                service_kwargs[rule.field] = checked  # type: ignore[union-attr]
            else:
                values.setdefault(section, {})[key] = checked
    # the diagnostic sections alone do not make a gateway file: a bench's service settings may
    # name a SecurityAccess key file or a fault memory file and keep the bench's defaults
    is_gateway = any(s in GATEWAY_KEYS and s not in BENCH_SECTIONS for s in data)
    folder = path.resolve().parent

    def rel(p: str) -> Path | None:
        if not p:
            return None
        q = Path(p).expanduser()
        return q if q.is_absolute() else folder / q

    def get(section: str, key: str, default: Any) -> Any:
        return values.get(section, {}).get(key, default)

    params = get("controller", "params", DEFAULT_SET)
    if set_file(params) is None:
        params = str(rel(params))
    model = rel(get("controller", "model", ""))
    cfg = GatewayConfig(
        path=path, is_gateway=is_gateway,
        machine_id=get("machine", "id", "excavator-1"),
        interface=get("can", "interface", "socketcan"),
        channel=get("can", "channel", "can0" if is_gateway else "vcan0"),
        dbc_path=rel(get("dbc", "path", "")), dbc_sha256=get("dbc", "sha256", "").lower(),
        controller=get("controller", "kind", "arc"), params=params,
        param_overrides=overrides, limit_keys=tuple(limit_keys), model=model,
        startup_window_s=get("timeouts", "startup_window_s", 2.0),
        idle_timeout_s=get("timeouts", "idle_timeout_s", 0.0),
        zenoh_enabled=get("zenoh", "enabled", True),
        zenoh_profile=get("zenoh", "profile", "secure" if is_gateway else "open"),
        zenoh_config=rel(get("zenoh", "config", "")), zenoh_mode=get("zenoh", "mode", ""),
        zenoh_listen=get("zenoh", "listen", ()), zenoh_connect=get("zenoh", "connect", ()),
        wait_for_subscriber_s=get("zenoh", "wait_for_subscriber_s", 0.0),
        log_level=get("logging", "level", "INFO"),
        can_log=str(rel(get("can_log", "file", "")) or ""),
        can_log_queue_frames=get("can_log", "queue_frames", 20_000),
        service=dataclasses.replace(load_service_config(), **service_kwargs),
        uds=_uds_config(values.get("uds", {}), rel),
        xcp=_xcp_config(values.get("xcp", {}), rel, path),
        fault_memory_file=str(rel(get("diagnostics", "fault_memory_file", "")) or ""),
    )
    return cfg


def _uds_config(values: Mapping[str, Any], rel: Callable[[str], Path | None]) -> UdsConfig:
    """The [uds] section's checked values as a :class:`UdsConfig` (the key file's path
    relative to the configuration's folder)."""
    kwargs = {UDS_KEYS[k].field: v for k, v in values.items()}
    if kwargs.get("key_file"):
        kwargs["key_file"] = str(rel(kwargs["key_file"]))
    return UdsConfig(**kwargs)


def _xcp_config(values: Mapping[str, Any], rel: Callable[[str], Path | None],
                path: Path) -> XcpConfig:
    """The [xcp] section's checked values as an :class:`XcpConfig` (the key file's path
    relative to the configuration's folder)."""
    kwargs = {XCP_KEYS[k].field: v for k, v in values.items()}
    if kwargs.get("key_file"):
        kwargs["key_file"] = str(rel(kwargs["key_file"]))
    try:
        return XcpConfig(**kwargs)
    except ValueError as exc:
        raise GatewayConfigError(f"{path}: {exc}") from None


def check_gateway_config(cfg: GatewayConfig) -> list[str]:
    """Everything that can be checked without opening the bus or Zenoh; raises
    :class:`GatewayConfigError` on the first problem, returns notes (warnings) otherwise."""
    from hil.can.logtap import LogTapError, check_log_path

    notes: list[str] = []
    where = str(cfg.path or "configuration")
    check_dbc(cfg.dbc_path, cfg.dbc_sha256, where)
    if not cfg.dbc_sha256:
        notes.append(f"{where}: dbc.sha256 is not set: the DBC is not checked at start-up "
                     "(set it to the actual_sha256 shown)")
    from hil.can.codec import Codec

    codec = Codec(cfg.dbc_path)  # the DBC's own rules
    params = cfg.controller_params()
    from controller.nominal import apply_model

    try:
        apply_model(params, cfg.nominal_model())  # the model file, and the set on it
    except ValueError as exc:
        if isinstance(exc, GatewayConfigError):
            raise
        raise GatewayConfigError(f"{where}: controller.model: {exc}") from None
    from hil.can import frames
    from hil.service.config import check_fault_reaction

    check_fault_reaction(cfg.service_config(),
                         {n: codec.cycle_time_s(n) for n in frames.INPUTS}, params.dt_s,
                         where, str(codec.path))
    log_path = cfg.can_log_path()
    if log_path is not None:
        try:
            check_log_path(log_path, f"{where}: can_log.file")
        except LogTapError as exc:
            raise GatewayConfigError(str(exc)) from None
    if cfg.zenoh_enabled:
        from hil.telemetry.zenoh_config import build_config_dict

        build_config_dict(zenoh_options(cfg))
    return notes


def zenoh_options(cfg: GatewayConfig) -> Any:
    """The :class:`~hil.telemetry.zenoh_config.ZenohOptions` of a gateway configuration
    (the profile's shipped file unless ``zenoh.config`` names one)."""
    from hil.telemetry.zenoh_config import ZenohOptions, profile_config

    config_file = cfg.zenoh_config or profile_config(cfg.zenoh_profile)
    return ZenohOptions(config_file=config_file, mode=cfg.zenoh_mode or None,
                        connect=tuple(cfg.zenoh_connect), listen=tuple(cfg.zenoh_listen))


# -- start-up checks --------------------------------------------------------------------------

def check_dbc(path: Path | None, expected_sha256: str, where: str) -> str:
    """The DBC's sha256; a :class:`GatewayConfigError` if it differs from the expected one."""
    p = path or _shipped_dbc()
    try:
        actual = file_sha256(p)
    except OSError as exc:
        raise GatewayConfigError(f"{where}: dbc.path {p}: cannot read: "
                                 f"{exc.strerror or exc}") from None
    if expected_sha256 and actual != expected_sha256.lower():
        raise GatewayConfigError(
            f"{where}: DBC {p} does not match dbc.sha256 (expected {expected_sha256[:12]}..., "
            f"the file has {actual[:12]}...): install the DBC this gateway was validated "
            "with, or set dbc.sha256 after validating the new one (hil config check FILE "
            "prints it)")
    return actual


def check_can_interface(interface: str, channel: str, sysfs: Path = SYSFS_NET) -> None:
    """A SocketCAN interface must exist and be up (other interfaces are not checked)."""
    if interface != "socketcan":
        return
    dev = sysfs / channel
    up = f"sudo ip link set {channel} up type can bitrate 500000"
    if not dev.exists():
        raise GatewayConfigError(
            f"CAN interface {channel!r} does not exist: on the machine check the CAN adapter "
            f"and its driver, then {up}; for a virtual bus: sudo ip link add dev {channel} "
            f"type vcan && sudo ip link set up {channel}")
    try:
        flags = int((dev / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return  # cannot tell: python-can will say so when it opens it
    if not flags & IFF_UP:
        raise GatewayConfigError(
            f"CAN interface {channel!r} is down: {up} (a vcan: sudo ip link set up {channel})")


class StartupMonitor:
    """Watches the first ``window_s`` of a service: if it is still in INIT then, a warning
    names the inputs that never arrived (once) and :meth:`status` says so; when every input
    is there, an info line says after how long. Call :meth:`check` from any thread (the
    watchdog thread does, a few times a second: never the tick)."""

    def __init__(self, service: ControllerService, window_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.service = service
        self.window_s = window_s
        self._clock = clock
        self.started = clock()
        self.reported = False
        self.missing: list[str] = []
        self.all_present_after_s: float | None = None
        self._lock = threading.Lock()

    def missing_inputs(self) -> list[str]:
        """Inputs without a valid frame so far."""
        from hil.can import frames

        latest = self.service.inputs.latest
        return [n for n in frames.INPUTS if n not in latest]

    def check(self) -> None:
        elapsed = self._clock() - self.started
        missing = self.missing_inputs()
        with self._lock:
            self.missing = missing
            if not missing and self.all_present_after_s is None:
                self.all_present_after_s = elapsed
                if self.reported:
                    log.info("start-up: every input frame present after %.1f s", elapsed)
                return
            if (missing and not self.reported and elapsed >= self.window_s
                    and self.service.state.name == "INIT"):
                self.reported = True
                log.warning("start-up: no %s frames within %.1f s: staying in INIT; check the "
                            "bus wiring, the bitrate and that the machine's sensors send",
                            ", ".join(missing), self.window_s)

    def status(self) -> dict[str, Any]:
        """For the status document: ``{"startup": {...}}``."""
        with self._lock:
            return {"startup": {
                "window_s": self.window_s, "missing_inputs": list(self.missing),
                "window_passed": self._clock() - self.started >= self.window_s,
                "all_present_after_s": self.all_present_after_s}}
