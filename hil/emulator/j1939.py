"""The plant emulator as a J1939 node (docs/spec/j1939.md): it claims the plant's address
(0x11, J1939-81) the way the controller does, sends no frame before the claim holds (nor
while it has no address), stamps the address it holds into its sensor frames, and takes
VALVE_CMD from the controller's address, following the controller's NAME (learnt at its
first claim there) when that node claims another.

The node's frames come from the emulator's own drain (:attr:`ValveInbox.routes`, one lookup
per frame) and go out from the node's thread on the emulator's bus; or, on SocketCAN, the
kernel's J1939 socket carries them (``link``: :class:`~hil.j1939.kernel.KernelLink`).

The plant's NAME and addresses are the ``[j1939]`` table of a settings file: the shipped
``hil/configs/plant_j1939.toml``, or another one (``hil emulator --plant-config FILE``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import can

from hil.can.routes import source_of
from hil.emulator.node import Emulator
from hil.j1939.name import J1939Name
from hil.j1939.node import (
    NULL_ADDRESS,
    PGN_ADDRESS_CLAIMED,
    CanLink,
    J1939Node,
    Link,
    NodeConfig,
    let_pgns_through,
)
from purekit.schema import Key
from purekit.suggest import did_you_mean
from purekit.tomlfile import read_toml

__all__ = ["DEFAULT_PLANT_CONFIG", "PLANT_NAME", "PLANT_NODE_CONFIG", "PlantConfigError",
           "PlantNode", "load_plant_node_config"]

log = logging.getLogger("hil.emulator.j1939")

#: the shipped plant node settings (``[j1939]``)
DEFAULT_PLANT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "plant_j1939.toml"


class PlantConfigError(ValueError):
    """The plant's J1939 settings are invalid (one line naming the file and the key)."""

    user_error = True


#: ``[j1939]`` key -> its rule (the J1939Name field of the same name)
_NAME_KEYS: dict[str, Key] = {
    "identity_number": Key("identity_number", int, 0, 2**21 - 1),
    "manufacturer_code": Key("manufacturer_code", int, 0, 2**11 - 1),
    "ecu_instance": Key("ecu_instance", int, 0, 7),
    "function_instance": Key("function_instance", int, 0, 31),
    "function": Key("function", int, 0, 255),
    "vehicle_system": Key("vehicle_system", int, 0, 127),
    "vehicle_system_instance": Key("vehicle_system_instance", int, 0, 15),
    "industry_group": Key("industry_group", int, 0, 7),
    "arbitrary_address_capable": Key("arbitrary_address_capable", bool),
}
#: ``[j1939]`` key -> its rule (the addresses of the NodeConfig)
_ADDRESS_KEYS: dict[str, Key] = {
    "preferred_address": Key("preferred_address", int, 0, 253),
    "address_min": Key("address_min", int, 0, 253),
    "address_max": Key("address_max", int, 0, 253),
}


def load_plant_node_config(path: Path | str | None = None) -> NodeConfig:
    """The plant node's NAME and addresses from the ``[j1939]`` table of ``path`` (default:
    :data:`DEFAULT_PLANT_CONFIG`); every key is required, each range-checked, and a wrong
    file raises :class:`PlantConfigError` with one line naming the file and the key."""
    path = Path(path) if path is not None else DEFAULT_PLANT_CONFIG
    data = read_toml(path, PlantConfigError, "plant J1939 settings")
    table = data.get("j1939")
    if set(data) != {"j1939"} or not isinstance(table, dict):
        raise PlantConfigError(f"{path}: expected one table [j1939] (the plant's NAME and "
                               "addresses, as hil/configs/plant_j1939.toml), got "
                               + (", ".join(f"[{k}]" for k in data) or "nothing"))
    keys = {**_NAME_KEYS, **_ADDRESS_KEYS}
    for key in table:
        if key not in keys:
            raise PlantConfigError(f"{path}: unknown key j1939.{key}"
                                   f"{did_you_mean(key, list(keys))}; allowed: "
                                   + ", ".join(keys))
    values: dict[str, Any] = {}
    for key, rule in keys.items():
        if key not in table:
            raise PlantConfigError(f"{path}: j1939.{key} is missing; give {rule.describe()}")
        values[key] = rule.check(table[key], f"{path}: j1939.{key}", PlantConfigError)
    lo, hi = values["address_min"], values["address_max"]
    if lo > hi:
        raise PlantConfigError(f"{path}: j1939.address_min {lo} is above address_max {hi}; "
                               "give a range min <= max")
    name = J1939Name(**{k: values[k] for k in _NAME_KEYS})
    return NodeConfig(name, values["preferred_address"], (lo, hi))


#: the plant node as shipped (DEFAULT_PLANT_CONFIG): NAME of construction (industry group 3),
#: function 128 (the first industry-specific function), arbitrary-address capable, at 0x11
PLANT_NODE_CONFIG = load_plant_node_config()
PLANT_NAME = PLANT_NODE_CONFIG.name  #: the shipped plant NAME


class PlantNode:
    """The plant's J1939 node on ``emulator`` (module doc); ``bus``: the bus the emulator
    was given (not the fault injector around it)."""

    def __init__(self, emulator: Emulator, bus: can.BusABC,
                 config: NodeConfig | None = None, link: Link | None = None) -> None:
        codec = emulator.codec
        self.emulator = emulator
        plant = source_of(codec.frame_id("SWING_STATE"))
        #: the plant's DBC frames (its address in their identifiers)
        self.own_frames = tuple(n for n in codec.message_names if codec.is_extended(n)
                                and source_of(codec.frame_id(n)) == plant)
        self.controller_address = source_of(codec.frame_id("VALVE_CMD"))
        self.controller_name: int | None = None
        #: the node's NAME and addresses (default: the shipped ``plant_j1939.toml``)
        self.config = config or PLANT_NODE_CONFIG
        self.node = J1939Node(self.config, link if link is not None
                              else CanLink(bus, emulator.inbox.routes))
        self.node.on_address(self._on_address)
        self.node.on_pgn(PGN_ADDRESS_CLAIMED, self._on_claim)
        # the node's PGNs and VALVE_CMD from any source reach the emulator's drain
        let_pgns_through(bus, [codec.frame_id("VALVE_CMD")], emulator.inbox.routes.filters())
        emulator.tx_hold = f"J1939: claiming address 0x{self.config.preferred_address:02X}"

    def start(self) -> None:
        self.node.start()

    def close(self) -> None:
        self.node.close()

    def _on_address(self, address: int | None, state: str) -> None:
        emu = self.emulator
        if state == "claimed" and address is not None:
            emu.codec.sender.set_source(self.own_frames, address)
            emu.tx_hold = None
            log.info("plant: J1939 address 0x%02X claimed", address)
        elif state == "cannot_claim":
            emu.tx_hold = "J1939: cannot claim an address"
            log.error("plant: J1939 Cannot Claim (NAME 0x%016X): no frames",
                      self.config.name.to_int())
        else:
            emu.tx_hold = "J1939: address lost, claiming another"

    def _on_claim(self, data: bytes, source: int, _destination: int) -> None:
        if len(data) != 8 or source >= NULL_ADDRESS:
            return
        name = int.from_bytes(data, "little")
        if name == self.config.name.to_int():
            return
        if self.controller_name is None and source == self.controller_address:
            self.controller_name = name
        elif name == self.controller_name and source != self.controller_address:
            log.info("plant: the controller moved 0x%02X -> 0x%02X", self.controller_address,
                     source)
            self.controller_address = source
            self.emulator.codec.trust_source(["VALVE_CMD"], source)
