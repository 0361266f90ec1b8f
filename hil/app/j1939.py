"""The controller service as a J1939 node: a :class:`~hil.app.assembly.Sidecar` that claims
the address, holds the application frames until the claim holds, re-addresses them when the
address changes, answers the identification requests and follows the plant's address
(docs/spec/j1939.md).

What it does to the service (from the node's thread, by attribute writes the tick reads):

- ``service.tx_hold``: set (with the reason) until the claim holds and whenever the node has
  no address; the tick then sends no VALVE_CMD, CTRL_STATUS or CTRL_HEALTH and stays INIT or
  goes SAFE with that reason;
- ``service.codec.sender.set_source``: the controller's DBC frames go out from the claimed
  address;
- ``service.health``: ``j1939_address`` (254 after Cannot Claim), ``addr_lost`` and
  ``rej_source`` (sensor frames from a foreign source address, the codec's count);
- ``service.codec.trust_source``: the sensor frames are taken from the plant's address
  (``[j1939] plant_address``), and from where the plant's NAME claims next.

Answered requests (J1939-71): Software Identification (PGN 65242, fields ``*``-delimited:
the swing-hil version, the DBC's sha256, the parameter set) and ECU Identification (PGN
64965: part number, serial number = the machine id, location, type, manufacturer).
"""

from __future__ import annotations

import hashlib
import logging
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hil import version
from hil.can.routes import GLOBAL_ADDRESS, source_of
from hil.j1939.kernel import KernelLink, kernel_j1939_available
from hil.j1939.name import J1939Name
from hil.j1939.node import (
    NULL_ADDRESS,
    PGN_ADDRESS_CLAIMED,
    PGN_REQUEST,
    CanLink,
    J1939Node,
    Link,
    NodeConfig,
    let_pgns_through,
)
from hil.service.config import ConfigError, ServiceConfig
from hil.service.service import ControllerService

__all__ = ["PGN_ECU_ID", "PGN_SOFTWARE_ID", "Identification", "J1939Sidecar", "identity_number",
           "j1939_sidecar", "kernel_link", "name_of", "node_config", "node_of", "software_fields"]

log = logging.getLogger("hil.app.j1939")

PGN_SOFTWARE_ID = 0xFEDA  #: 65242 Software Identification (SOFT), J1939-71
PGN_ECU_ID = 0xFDC5  #: 64965 ECU Identification Information (ECUID), J1939-71
FIELD_DELIMITER = b"*"  #: J1939-71: ASCII fields of SOFT and ECUID end with '*'
#: how often the foreign-source count is copied into the health record [s] (CTRL_HEALTH's
#: cycle is 100 ms)
REJ_SOURCE_COPY_S = 0.1

#: the J1939 node of a built service (for the sidecars made after it: diagnostics)
_NODES: weakref.WeakKeyDictionary[ControllerService, J1939Node] = weakref.WeakKeyDictionary()


def node_of(service: ControllerService) -> J1939Node | None:
    """The J1939 node of ``service`` (None: none was made for it)."""
    return _NODES.get(service)


def identity_number(machine_id: str) -> int:
    """The NAME's 21-bit identity number of a machine id (its sha256's low 21 bits): one
    machine, one NAME, across restarts."""
    return int.from_bytes(hashlib.sha256(machine_id.encode()).digest()[:4], "little") & 0x1FFFFF


def name_of(cfg: ServiceConfig, machine_id: str) -> J1939Name:
    """The NAME of the ``[j1939]`` settings (identity -1: from ``machine_id``)."""
    ident = cfg.j1939_identity_number
    return J1939Name(
        identity_number=identity_number(machine_id) if ident < 0 else ident,
        manufacturer_code=cfg.j1939_manufacturer_code, ecu_instance=cfg.j1939_ecu_instance,
        function_instance=cfg.j1939_function_instance, function=cfg.j1939_function,
        vehicle_system=cfg.j1939_vehicle_system,
        vehicle_system_instance=cfg.j1939_vehicle_system_instance,
        industry_group=cfg.j1939_industry_group,
        arbitrary_address_capable=cfg.j1939_arbitrary_address_capable)


def node_config(cfg: ServiceConfig, machine_id: str, where: str = "[j1939]") -> NodeConfig:
    """The node's settings; a wrong address range is a :class:`ConfigError` naming ``where``."""
    if cfg.j1939_address_min > cfg.j1939_address_max:
        raise ConfigError(f"{where}: address_min {cfg.j1939_address_min} is above "
                          f"address_max {cfg.j1939_address_max}; give a range min <= max")
    return NodeConfig(name_of(cfg, machine_id), cfg.j1939_preferred_address,
                      (cfg.j1939_address_min, cfg.j1939_address_max),
                      cts_window_packets=cfg.j1939_cts_window_packets)


def _fields(*values: str) -> bytes:
    return b"".join(v.encode("ascii", "replace").replace(FIELD_DELIMITER, b"_")
                    + FIELD_DELIMITER for v in values)


def software_fields(dbc: Path, params_name: str) -> bytes:
    """The SOFT payload (J1939-71): the number of fields, then each ``*``-terminated:
    ``swing-hil <version>``, ``dbc-sha256 <hex>``, ``params <set>``."""
    digest = hashlib.sha256(Path(dbc).read_bytes()).hexdigest()
    values = (f"swing-hil {version()}", f"dbc-sha256 {digest}", f"params {params_name}")
    return bytes([len(values)]) + _fields(*values)


@dataclass(frozen=True)
class Identification:
    """What the identification requests are answered with."""

    software: bytes  #: the SOFT payload (:func:`software_fields`)
    ecu: bytes  #: the ECUID payload


class J1939Sidecar:
    """The controller's J1939 node beside its service (module doc)."""

    def __init__(self, service: ControllerService, config: NodeConfig, ident: Identification,
                 plant_address: int, link: Link | None = None) -> None:
        self.service = service
        codec = service.codec
        own = source_of(codec.frame_id("VALVE_CMD"))
        #: the controller's DBC frames (the DBC's controller address in their identifiers)
        self.own_frames = tuple(n for n in codec.message_names
                                if codec.is_extended(n) and source_of(codec.frame_id(n)) == own)
        #: the frames trusted from the plant's address (the sensor frames)
        self.plant_frames = tuple(n for n in codec.message_names if codec.is_extended(n)
                                  and source_of(codec.frame_id(n)) == source_of(
                                      codec.frame_id("SWING_STATE")))
        self.plant_address = plant_address
        self.plant_name: int | None = None  #: learnt from the first claim at plant_address
        codec.trust_source(self.plant_frames, plant_address)
        # the plant heard wherever it moves, a foreign sender seen (and counted)
        let_pgns_through(service.bus, [codec.frame_id(n) for n in self.plant_frames])
        self.node = J1939Node(config, link if link is not None else
                              CanLink(service.bus, service.routes))
        self.ident = ident
        self.node.provide(PGN_SOFTWARE_ID, lambda _sa: ident.software)
        self.node.provide(PGN_ECU_ID, lambda _sa: ident.ecu)
        self.node.on_address(self._on_address)
        self.node.on_pgn(PGN_ADDRESS_CLAIMED, self._on_claim)
        self.node.every(REJ_SOURCE_COPY_S, self._copy_counts)
        self._asked_claims = False
        service.tx_hold = (f"J1939: claiming address 0x{config.preferred_address:02X}")
        _NODES[service] = self.node

    def start(self) -> None:
        self.node.start()

    def close(self) -> None:
        self.node.close()

    # ------------------------------------------------------------------ node thread
    def _event(self, **fields: object) -> None:
        sink: Callable[[str, dict], None] | None = self.service.on_event
        if sink is not None:
            try:
                sink("j1939", dict(fields))
            except Exception:
                log.exception("event sink failed")

    def _on_address(self, address: int | None, state: str) -> None:
        svc, health = self.service, self.service.health
        if state == "claimed" and address is not None:
            svc.codec.sender.set_source(self.own_frames, address)
            health.j1939_address = address
            health.addr_lost = False
            svc.tx_hold = None
            log.info("J1939 address 0x%02X claimed: application frames from it", address)
            self._event(state=state, address=address, reason="address claimed")
            if not self._asked_claims:  # who is on the bus (the plant's NAME among them)
                self._asked_claims = True
                self.node.send_pgn(PGN_REQUEST, PGN_ADDRESS_CLAIMED.to_bytes(3, "little"),
                                   GLOBAL_ADDRESS)
        elif state == "cannot_claim":
            reason = "J1939: cannot claim an address (Cannot Claim sent); SAFE, no frames"
            svc.tx_hold = reason
            health.addr_lost = True
            health.j1939_address = NULL_ADDRESS
            log.error("%s", reason)
            self._event(state=state, address=NULL_ADDRESS, reason=reason)
        else:  # lost, claiming another
            reason = "J1939: address lost, claiming another"
            svc.tx_hold = reason
            health.addr_lost = True
            log.warning("%s", reason)
            self._event(state=state, address=None, reason=reason)

    def _on_claim(self, data: bytes, source: int, _destination: int) -> None:
        if len(data) != 8 or source >= NULL_ADDRESS:
            return
        name = int.from_bytes(data, "little")
        if name == self.node.config.name.to_int():
            return
        if self.plant_name is None and source == self.plant_address:
            self.plant_name = name
            log.info("J1939: the plant at 0x%02X has NAME 0x%016X", source, name)
        elif name == self.plant_name and source != self.plant_address:
            log.warning("J1939: the plant moved 0x%02X -> 0x%02X: sensor frames taken from "
                        "there", self.plant_address, source)
            self.plant_address = source
            self.service.codec.trust_source(self.plant_frames, source)
            self._event(state="plant_moved", address=source, reason="the plant claimed "
                        f"0x{source:02X}")

    def _copy_counts(self) -> None:
        self.service.health.rej_source = self.service.codec.source_rejects


def kernel_link(interface: str | None, channel: str | None, name: J1939Name) -> Link | None:
    """The kernel's ``CAN_J1939`` socket on a SocketCAN ``channel`` where this kernel has
    the J1939 stack; None elsewhere (the node then runs over python-can)."""
    if interface != "socketcan" or not channel or not kernel_j1939_available():
        return None
    return KernelLink(channel, name)


def j1939_sidecar(config: ServiceConfig, machine_id: str, params_name: str,
                  dbc: Path | None = None, *, where: str = "[j1939]",
                  interface: str | None = None, channel: str | None = None,
                  link: Callable[[ControllerService], Link] | None = None
                  ) -> Callable[[ControllerService], J1939Sidecar]:
    """A :data:`~hil.app.assembly.SidecarFactory` of the controller's J1939 node from the
    ``[j1939]`` settings (checked here: a :class:`ConfigError` before anything opens).
    On SocketCAN (``interface``, ``channel``) the kernel's J1939 socket carries it where the
    kernel has one, else python-can through the service's routes; ``link`` (tests): the
    node's link of the built service."""
    node_cfg = node_config(config, machine_id, where)

    def make(service: ControllerService) -> J1939Sidecar:
        ecu = _fields("swing-hil", machine_id, "swing", "swing controller", "swing-hil", "")
        ident = Identification(software_fields(dbc or service.codec.path, params_name), ecu)
        chosen = (link(service) if link is not None
                  else kernel_link(interface, channel, node_cfg.name))
        if chosen is not None:
            log.info("J1939 over %s", type(chosen).__name__)
        return J1939Sidecar(service, node_cfg, ident, config.j1939_plant_address, chosen)

    return make
