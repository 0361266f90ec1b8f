"""The controller service's settings file (``hil/configs/service.toml``).

Every key of :class:`ServiceConfig` can be set from the file; each number
must be finite and inside the range stated in :data:`KEYS` (NaN, inf, 1e308 and out-of-range values
are refused with one line naming the file and the key: a NaN stale limit would otherwise
switch the stale-input safety off, since ``age > nan`` is never true). Unknown sections and
keys are errors with a suggestion.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

DEFAULT_SERVICE_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "service.toml"


#: section -> key -> rule (units in the key names; ranges are what the service can honour)
KEYS: dict[str, dict[str, Key]] = {
    "fault_policy": {
        # at least one cycle (a shorter limit would call every input stale); the upper end is
        # the fault reaction time's (check_fault_reaction: 12 with the shipped DBC), 1000 only
        # with the test-bench switch (ServiceConfig.test_slow_fault_reaction)
        "stale_cycles": Key("stale_cycles", float, 1.0, 1000.0),
        "hold_time_s": Key("hold_time_s", float, 0.0, 60.0, lo_open=True),
        "neutral_band_rad_s": Key("neutral_band_rad_s", float, 0.0, 0.5),
        "max_step_errors": Key("max_step_errors", int, 1, 1000),
    },
    "plausibility": {
        "omega_max_rad_s": Key("omega_max_rad_s", float, 0.0, 3.0, lo_open=True),
        "p_min_bar": Key("p_min_bar", float, -50.0, 0.0),
        "p_max_bar": Key("p_max_bar", float, 1.0, 600.0),
        "q_max_rad": Key("q_max_rad", float, 0.0, 6.2832, lo_open=True),
    },
    "sync": {
        "enabled": Key("sync_enabled", bool),
        "offset_s": Key("sync_offset_s", float, 0.0, 0.005, hi_open=True),
        "gain": Key("sync_gain", float, 0.0, 1.0, lo_open=True),
        "max_step_s": Key("sync_max_step_s", float, 0.0, 0.005),
        "wait_s": Key("sync_wait_s", float, 0.0, 0.005, hi_open=True),
    },
    "delay": {
        "monitor": Key("delay_monitor", bool),
        "margin_ms": Key("delay_margin_ms", float, 0.5, 100.0),
        "long_delay_feedback_scale": Key("long_delay_feedback_scale", float, 0.0, 1.0,
                                         lo_open=True),
        "window_ticks": Key("delay_window_ticks", int, 10, 100_000),
        "trigger_fraction": Key("delay_trigger_fraction", float, 0.0, 1.0, lo_open=True),
        "recover_s": Key("delay_recover_s", float, 0.0, 600.0),
        # the part of the sample-to-valve delay a real-time loop cannot observe, added to
        # its estimate (below one period: more is a slow transport, which the estimate sees)
        "unobserved_ms": Key("delay_unobserved_ms", float, 0.0, 5.0, hi_open=True),
    },
    "bus": {
        # a full transmit queue: VALVE_CMD is tried again this many times within its tick...
        "tx_retries": Key("tx_retries", int, 0, 10),
        "tx_retry_wait_ms": Key("tx_retry_wait_ms", float, 0.0, 1.0),
        # ...never later than this after the tick's start (and never past the period)
        "tx_retry_budget_ms": Key("tx_retry_budget_ms", float, 0.0, 2.5),
        # this many consecutive control cycles without a sent VALVE_CMD: SAFE (flt_tx_stalled)
        "tx_stall_cycles": Key("tx_stall_cycles", int, 1, 200),
        # the interface's state (up/down, CAN state, error counters) is read this often
        "state_poll_ms": Key("state_poll_ms", float, 10.0, 10_000.0),
    },
    "j1939": {  # the controller as a J1939 node (docs/spec/j1939.md)
        "enabled": Key("j1939_enabled", bool),
        # J1939-81: 0..253 are addresses (254 is the null address, 255 global)
        "preferred_address": Key("j1939_preferred_address", int, 0, 253),
        "address_min": Key("j1939_address_min", int, 0, 253),
        "address_max": Key("j1939_address_max", int, 0, 253),
        "arbitrary_address_capable": Key("j1939_arbitrary_address_capable", bool),
        # the NAME's fields (J1939-81; bit widths 21, 11, 8, 5, 3, 7, 4, 3); identity -1: from
        # the machine id
        "identity_number": Key("j1939_identity_number", int, -1, 2**21 - 1),
        "manufacturer_code": Key("j1939_manufacturer_code", int, 0, 2**11 - 1),
        "function": Key("j1939_function", int, 0, 255),
        "function_instance": Key("j1939_function_instance", int, 0, 31),
        "ecu_instance": Key("j1939_ecu_instance", int, 0, 7),
        "vehicle_system": Key("j1939_vehicle_system", int, 0, 127),
        "vehicle_system_instance": Key("j1939_vehicle_system_instance", int, 0, 15),
        "industry_group": Key("j1939_industry_group", int, 0, 7),
        # TP.DT packets asked per CTS when receiving an RTS/CTS message (J1939-21)
        "cts_window_packets": Key("j1939_cts_window_packets", int, 1, 255),
        # the sensor frames are taken only from this source address (and where its node moves)
        "plant_address": Key("j1939_plant_address", int, 0, 253),
    },
    "realtime": {
        "priority": Key("realtime_priority", int, 0, 99),
        "cpu": Key("cpu", int, -1, 1023),
        "lock_memory": Key("lock_memory", bool),
        "switch_interval_s": Key("switch_interval_s", float, 0.0, 0.1),
    },
}


class ConfigError(ValueError):
    """A bad service settings file (the message names the file and the key)."""

    user_error = True


@dataclass(frozen=True)
class ServiceConfig:
    """Fault-policy, timing and real-time settings (``hil/configs/service.toml``).

    Defined here, with the file's keys and checks, so that the service imports its
    settings and the settings never import the service."""

    stale_cycles: float = 3.0  #: an input older than this many of its cycles is stale
    hold_time_s: float = 0.5  #: inputs fresh this long before SAFE -> ACTIVE [s]
    neutral_band_rad_s: float = 0.005  #: |omega_input| below this counts as neutral [rad/s]
    max_step_errors: int = 3  #: step exceptions/non-finite results before latched FAULT
    sync_enabled: bool = True  #: phase-lock the tick grid to the sensor schedule
    sync_offset_s: float = 0.0005  #: tick this long after the sensor set arrives [s]
    sync_gain: float = 0.2  #: fraction of the phase error corrected per tick
    sync_max_step_s: float = 0.0005  #: largest phase correction per tick [s]
    sync_wait_s: float = 0.002  #: locked: wait this long past the deadline for a late set [s]
    delay_monitor: bool = True  #: estimate the loop delay and schedule the long-delay gains
    delay_margin_ms: float = 4.5  #: the nominal gains' delay margin [ms] (docs/tuning.md)
    long_delay_feedback_scale: float = 0.5  #: k_w, k_p scale beyond the margin
    delay_window_ticks: int = 200  #: ticks the delay decision looks back over
    delay_trigger_fraction: float = 0.25  #: fraction of them above the margin to switch
    delay_recover_s: float = 2.0  #: below 0.8 x margin this long to switch back [s]
    #: added to a real-time loop's delay estimate: the sensor's sample to its frame, the
    #: fastest transfer both ways, the tick to its command, the valve's update step [ms]
    #: (hil/service/delay.py; lockstep, on virtual time, adds nothing)
    delay_unobserved_ms: float = 0.4
    omega_max_rad_s: float = 2.0  #: plausibility: largest |omega| this machine can have
    p_min_bar: float = -10.0  #: plausibility: lowest absolute pressure [bar]
    p_max_bar: float = 400.0  #: plausibility: highest absolute pressure [bar]
    q_max_rad: float = 6.28  #: plausibility: largest |link angle| [rad]
    tx_retries: int = 2  #: a refused VALVE_CMD (full TX queue) is tried again this often
    tx_retry_wait_ms: float = 0.2  #: wait before each retry [ms]
    tx_retry_budget_ms: float = 1.0  #: retries end this long after the tick's start [ms]
    tx_stall_cycles: int = 4  #: cycles without a sent VALVE_CMD before SAFE (flt_tx_stalled)
    state_poll_ms: float = 200.0  #: the interface's state is read this often [ms]
    j1939_enabled: bool = False  #: claim an address and answer requests (J1939 node)
    j1939_preferred_address: int = 0x21  #: the address claimed first (the DBC's controller)
    j1939_address_min: int = 0x80  #: an arbitrary-address-capable node's other addresses...
    j1939_address_max: int = 0xF7  #: ...up to this one (J1939's self-configurable range)
    j1939_arbitrary_address_capable: bool = True  #: may take another address on contention
    j1939_identity_number: int = -1  #: NAME identity number (-1: derived from the machine id)
    j1939_manufacturer_code: int = 0  #: NAME manufacturer code (0: none assigned)
    j1939_function: int = 129  #: NAME function (128..253: industry-group specific)
    j1939_function_instance: int = 0  #: NAME function instance
    j1939_ecu_instance: int = 0  #: NAME ECU instance
    j1939_vehicle_system: int = 0  #: NAME vehicle system
    j1939_vehicle_system_instance: int = 0  #: NAME vehicle system instance
    j1939_industry_group: int = 3  #: NAME industry group (3: construction)
    j1939_cts_window_packets: int = 16  #: TP.DT packets per CTS when receiving RTS/CTS
    j1939_plant_address: int = 0x11  #: the sensor frames' trusted source (the DBC's plant)
    realtime_priority: int = 0  #: SCHED_FIFO priority when permitted (0: off)
    cpu: int = -1  #: pin the control thread to this CPU when permitted (-1: off)
    lock_memory: bool = False  #: mlockall(MCL_CURRENT | MCL_FUTURE) when permitted
    switch_interval_s: float = 2e-4  #: sys.setswitchinterval [s] (0: Python's default, 5 ms)
    #: a test bench's switch (``hil controller --test-slow-fault-reaction``, never in a file):
    #: allows a fault reaction time beyond the safety limit (hil/configs/safety.toml), with a
    #: WARNING at every start and the flag in CTRL_STATUS and the status answer
    test_slow_fault_reaction: bool = False

    def __post_init__(self) -> None:
        # the same rules as the settings file (KEYS), so no caller can build a config whose NaN
        # or inf silently disables a check
        for section, keys in KEYS.items():
            for key, rule in keys.items():
                rule.check(getattr(self, rule.field),
                           f"ServiceConfig.{rule.field} ([{section}] {key})", ConfigError)


def load_service_config(path: Path | str | None = None) -> ServiceConfig:
    """The settings of ``path`` (default: the shipped ``service.toml``) as a ServiceConfig."""
    path = Path(path) if path is not None else DEFAULT_SERVICE_CONFIG
    data = read_toml(path, ConfigError)
    kwargs: dict[str, object] = {}
    for section, body in data.items():
        if section not in KEYS or not isinstance(body, dict):
            raise ConfigError(f"{path}: unknown section [{section}]"
                              f"{did_you_mean(section, list(KEYS))}; allowed: "
                              + ", ".join(f"[{s}]" for s in KEYS))
        for key, value in body.items():
            rule = KEYS[section].get(key)
            if rule is None:
                raise ConfigError(f"{path}: unknown key {section}.{key}"
                                  f"{did_you_mean(key, list(KEYS[section]))}; allowed: "
                                  + ", ".join(KEYS[section]))
            kwargs[rule.field] = rule.check(value, f"{path}: {section}.{key}", ConfigError)
    return ServiceConfig(**kwargs)  # type: ignore[arg-type]


class FaultReactionError(ConfigError):
    """A configuration whose fault reaction time exceeds the safety limit."""


@dataclass(frozen=True)
class FaultReaction:
    """The fault reaction time bound of one configuration (docs/spec/architecture.md,
    "Fault policy"): ``bound_s = stale_s + detection_s``.

    ``stale_s`` is the largest stale limit of the inputs (``stale_cycles`` x the input's
    GenMsgCycleTime), the one of ``input``; ``detection_s`` the longest time from the moment
    an input crosses its limit to the tick that sees it and sends the neutral VALVE_CMD, i.e.
    the longest time between two tick starts: one control period, and with the phase lock on
    its largest move of a deadline (a tracking step ``sync_max_step_s``, or the acquisition
    jump, at most ``sync_offset_s + sync_wait_s`` later) plus its wait for a late sensor set
    (``sync_wait_s``). Ticks are taken to start at their deadlines: a late wake-up adds its
    lateness (reported per tick; beyond one period it is an overrun in CTRL_STATUS).
    """

    stale_cycles: float
    input: str  #: the input with the largest stale limit
    cycle_s: float  #: its cycle time [s]
    stale_s: float  #: its stale limit [s]
    detection_s: float  #: the tick's detection latency [s]
    limit_s: float  #: the safety limit [s] (hil/configs/safety.toml)

    @property
    def bound_s(self) -> float:
        """Last fresh input frame -> neutral VALVE_CMD, at most [s]."""
        return self.stale_s + self.detection_s

    @property
    def ok(self) -> bool:
        return self.bound_s <= self.limit_s + 1e-12

    @property
    def max_stale_cycles(self) -> float:
        """The largest ``stale_cycles`` this configuration's cycle times allow."""
        return (self.limit_s - self.detection_s) / self.cycle_s

    def as_dict(self) -> dict[str, object]:
        """For the status answer and ``hil config check`` [ms]."""
        return {"bound_ms": self.bound_s * 1e3, "limit_ms": self.limit_s * 1e3,
                "slowest_input": self.input, "slowest_cycle_ms": self.cycle_s * 1e3,
                "stale_limit_ms": self.stale_s * 1e3, "detection_ms": self.detection_s * 1e3}


def fault_reaction(config: ServiceConfig, cycle_times_s: Mapping[str, float],
                   dt_s: float) -> FaultReaction:
    """The fault reaction bound of ``config`` with the inputs' cycle times [s] (input name ->
    GenMsgCycleTime) and the control period ``dt_s`` [s] (see :class:`FaultReaction`)."""
    from hil.common.safety import safety_limits

    name = max(cycle_times_s, key=lambda n: cycle_times_s[n])
    cycle = cycle_times_s[name]
    detection = dt_s
    if config.sync_enabled:
        detection += (max(config.sync_max_step_s, config.sync_offset_s + config.sync_wait_s)
                      + config.sync_wait_s)
    return FaultReaction(config.stale_cycles, name, cycle, config.stale_cycles * cycle,
                         detection, safety_limits().fault_reaction_max_s)


def check_fault_reaction(config: ServiceConfig, cycle_times_s: Mapping[str, float],
                         dt_s: float, where: str, dbc: str = "the DBC") -> FaultReaction:
    """:func:`fault_reaction`; a :class:`FaultReactionError` (one line: ``where``, the limit,
    the computed value and the input and cycle time behind it) when it exceeds the limit,
    unless ``config.test_slow_fault_reaction`` allows it."""
    r = fault_reaction(config, cycle_times_s, dt_s)
    if r.ok or config.test_slow_fault_reaction:
        return r
    raise FaultReactionError(
        f"{where}: fault reaction time {r.bound_s * 1e3:.1f} ms exceeds the limit of "
        f"{r.limit_s * 1e3:g} ms (hil/configs/safety.toml): fault_policy.stale_cycles = "
        f"{r.stale_cycles:g} x {r.input}'s cycle time {r.cycle_s * 1e3:g} ms in {dbc} = "
        f"{r.stale_s * 1e3:.1f} ms + {r.detection_s * 1e3:.1f} ms detection; set "
        f"fault_policy.stale_cycles to at most {math.floor(r.max_stale_cycles * 100) / 100:g}"
        + (" (or shorten that input's GenMsgCycleTime)" if r.max_stale_cycles < 1 else ""))


# -- diagnostics over UDS (ISO 14229 on ISO 15765-2; docs/spec/uds.md) ----------------------

#: the gateway configuration's [uds] keys -> UdsConfig field (units in the key names)
UDS_KEYS: dict[str, Key] = {
    "enabled": Key("enabled", bool),
    # ISO 15765-2 normal fixed addressing: N_TA/N_SA are J1939 addresses (0..253)
    "address": Key("address", int, 0, 253),
    "tester_address": Key("tester_address", int, 0, 253),
    "functional_address": Key("functional_address", int, 0, 255),
    "s3_server_s": Key("s3_server_s", float, 0.5, 60.0),
    "p2_server_ms": Key("p2_server_ms", int, 1, 1000),
    "p2_star_server_ms": Key("p2_star_server_ms", int, 10, 60_000),
    "stmin_ms": Key("stmin_ms", int, 0, 127),
    "block_size": Key("block_size", int, 0, 255),
    "max_requests_per_s": Key("max_requests_per_s", float, 1.0, 10_000.0),
    "max_frames_per_s": Key("max_frames_per_s", float, 10.0, 100_000.0),
    "queue_frames": Key("queue_frames", int, 16, 100_000),
    "security_attempts_max": Key("security_attempts_max", int, 1, 100),
    "security_delay_s": Key("security_delay_s", float, 0.0, 3600.0),
    "key_file": Key("key_file", str),
    "self_test_window_s": Key("self_test_window_s", float, 0.01, 10.0),
    # ISO 15765-2 timeouts: the tester's flow control after our first frame (N_Bs) and its
    # next consecutive frame (N_Cr)
    "n_bs_ms": Key("n_bs_ms", int, 10, 60_000),
    "n_cr_ms": Key("n_cr_ms", int, 10, 60_000),
}


@dataclass(frozen=True)
class UdsConfig:
    """The UDS server's settings (the gateway configuration's ``[uds]``; docs/spec/uds.md).

    Defined here, beside the service settings, so that the gateway configuration (which may
    not import :mod:`hil.uds`) and the server share one schema."""

    enabled: bool = True  #: answer diagnostic requests
    address: int = 0x21  #: the controller's address (N_TA of physical requests)
    tester_address: int = 0xF1  #: the tester's address (N_SA of requests, N_TA of responses)
    functional_address: int = 0x33  #: N_TA of functional requests (ISO 15765-4 / SAE J1939)
    s3_server_s: float = 5.0  #: non-default session timeout (ISO 14229-2 S3server) [s]
    p2_server_ms: int = 50  #: response time announced in the session response [ms]
    p2_star_server_ms: int = 5000  #: response time after a responsePending 0x78 [ms]
    stmin_ms: int = 0  #: separation time our flow control asks of the tester [ms]
    block_size: int = 8  #: consecutive frames per flow control we ask for (0: all)
    max_requests_per_s: float = 50.0  #: requests served per second at most (more: dropped)
    #: diagnostic frames taken from the loop's drain per second at most (more: dropped there,
    #: before they wake the server: a flood's cost stays bounded)
    max_frames_per_s: float = 400.0
    queue_frames: int = 512  #: diagnostic frames queued from the tick's drain at most
    security_attempts_max: int = 3  #: invalid keys before exceededNumberOfAttempts 0x36
    security_delay_s: float = 10.0  #: then seeds are refused this long (0x37) [s]
    key_file: str = ""  #: SecurityAccess key file ("": security access is never granted)
    self_test_window_s: float = 0.2  #: the self-test routine watches the inputs this long [s]
    n_bs_ms: int = 1000  #: wait this long for the tester's flow control (N_Bs) [ms]
    n_cr_ms: int = 1000  #: wait this long for its next consecutive frame (N_Cr) [ms]

    def __post_init__(self) -> None:
        for key, rule in UDS_KEYS.items():
            rule.check(getattr(self, rule.field), f"UdsConfig.{rule.field} ([uds] {key})",
                       ConfigError)
