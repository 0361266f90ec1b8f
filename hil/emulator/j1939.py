"""The plant emulator as a J1939 node (docs/spec/j1939.md): it claims the plant's address
(0x11, J1939-81) the way the controller does, sends no frame before the claim holds (nor
while it has no address), stamps the address it holds into its sensor frames, and takes
VALVE_CMD from the controller's address, following the controller's NAME (learnt at its
first claim there) when that node claims another.

The node's frames come from the emulator's own drain (:attr:`ValveInbox.routes`, one lookup
per frame) and go out from the node's thread on the emulator's bus; or, on SocketCAN, the
kernel's J1939 socket carries them (``link``: :class:`~hil.j1939.kernel.KernelLink`).
"""

from __future__ import annotations

import logging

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

__all__ = ["PLANT_NAME", "PlantNode"]

log = logging.getLogger("hil.emulator.j1939")

#: the emulated plant ECU's NAME: construction (industry group 3), function 128 (the first
#: industry-specific function), arbitrary-address capable; identity 0x11 like its address
PLANT_NAME = J1939Name(identity_number=0x11, function=128, industry_group=3,
                       arbitrary_address_capable=True)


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
        self.config = config or NodeConfig(PLANT_NAME, plant)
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
