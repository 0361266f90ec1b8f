"""J1939 identifier fields and the hand-off of protocol frames from the tick thread.

The controller service drains its bus on the tick thread (:mod:`hil.service.inputs`). Frames
that are not application inputs but belong to a protocol the node speaks (J1939 network
management and transport, UDS over ISO-TP, XCP on CAN) are handed to that protocol's own
thread through :class:`Routes`: one dictionary lookup by PGN on the tick thread and the
handler's O(1) enqueue, never the protocol's work. The routes also give the receive filters
the service's bus needs so that those frames reach it (:meth:`Routes.filters`).

29-bit J1939 identifier (J1939-21): priority (3 bits) | EDP | DP | PF (8) | PS (8) | SA (8).
PF < 240 (PDU1): PS is the destination address and not part of the PGN; PF >= 240 (PDU2): PS
is the group extension and the frame is broadcast.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

__all__ = ["GLOBAL_ADDRESS", "Routes", "destination_of", "j1939_id", "pgn_of", "source_of"]

GLOBAL_ADDRESS = 0xFF  #: J1939 destination "all nodes"
_PDU2_MIN_PF = 240  #: PF from which the PGN is broadcast (PDU2)
_PGN_MASK = 0x03FFFF00  #: EDP, DP, PF, PS in the identifier
_PF_MASK = 0x03FF0000  #: EDP, DP, PF (a PDU1 PGN to any destination)


def pgn_of(arbitration_id: int) -> int:
    """The parameter group number of a 29-bit identifier (PDU1: PS = 0)."""
    pf = (arbitration_id >> 16) & 0xFF
    if pf < _PDU2_MIN_PF:
        return (arbitration_id >> 8) & 0x3FF00
    return (arbitration_id >> 8) & 0x3FFFF


def source_of(arbitration_id: int) -> int:
    """The source address (low byte) of a 29-bit identifier."""
    return arbitration_id & 0xFF


def destination_of(arbitration_id: int) -> int:
    """The destination address: PS for PDU1, :data:`GLOBAL_ADDRESS` for PDU2."""
    if (arbitration_id >> 16) & 0xFF < _PDU2_MIN_PF:
        return (arbitration_id >> 8) & 0xFF
    return GLOBAL_ADDRESS


def j1939_id(pgn: int, source: int, destination: int = GLOBAL_ADDRESS,
             priority: int = 6) -> int:
    """The 29-bit identifier of ``pgn`` from ``source`` (to ``destination`` for PDU1)."""
    if not 0 <= priority <= 7 or not 0 <= source <= 0xFF or not 0 <= destination <= 0xFF:
        raise ValueError(f"j1939_id: priority {priority} (0..7), source {source} and "
                         f"destination {destination} (0..255) out of range")
    base = pgn & 0x3FFFF
    if (base >> 8) & 0xFF < _PDU2_MIN_PF:
        base = (base & 0x3FF00) | destination
    return (priority << 26) | (base << 8) | source


@dataclass(frozen=True)
class _Route:
    handler: Callable[[can.Message], None]
    destinations: frozenset[int] | None  #: PDU1 destinations taken (None: any)


class Routes:
    """Protocol frames by PGN, handed to their protocol's handler on the tick thread.

    A handler must return at once (append to a bounded queue, set an event): it runs inside
    the tick's drain. One handler per PGN; PDU1 routes may name the destination addresses they
    take (the node's own and the global one, say), frames to others are not taken.
    """

    def __init__(self) -> None:
        self._by_pgn: dict[int, _Route] = {}
        self.handed = 0  #: frames handed to a protocol
        self.handler_errors = 0  #: handlers that raised (the frame is dropped, counted)

    def add(self, pgn: int, handler: Callable[[can.Message], None], *,
            destinations: Iterable[int] | None = None) -> None:
        """Hand every frame of ``pgn`` (to one of ``destinations``, PDU1 only) to ``handler``."""
        if pgn in self._by_pgn:
            raise ValueError(f"Routes: PGN 0x{pgn:05X} already has a handler")
        dest = frozenset(destinations) if destinations is not None else None
        self._by_pgn[pgn] = _Route(handler, dest)

    def remove(self, pgn: int) -> None:
        """Stop handing ``pgn`` (no error when it had no route)."""
        self._by_pgn.pop(pgn, None)

    def __bool__(self) -> bool:
        return bool(self._by_pgn)

    @property
    def pgns(self) -> tuple[int, ...]:
        return tuple(self._by_pgn)

    def dispatch(self, msg: can.Message) -> bool:
        """Hand ``msg`` to its protocol (True) or leave it to the application decoder
        (False: 11-bit, error and remote frames, PGNs without a route)."""
        if not msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return False
        fid = msg.arbitration_id
        route = self._by_pgn.get(pgn_of(fid))
        if route is None:
            return False
        if route.destinations is not None and destination_of(fid) not in route.destinations:
            return False
        self.handed += 1
        try:
            route.handler(msg)
        except Exception:  # noqa: BLE001 - a protocol's bug never reaches the tick
            self.handler_errors += 1
        return True

    def filters(self) -> list[dict]:
        """python-can ``can_filters`` that let every routed frame through."""
        out: list[dict] = []
        for pgn, route in self._by_pgn.items():
            pdu1 = (pgn >> 8) & 0xFF < _PDU2_MIN_PF
            if pdu1 and route.destinations is not None:
                out.extend({"can_id": (pgn | d) << 8, "can_mask": _PGN_MASK, "extended": True}
                           for d in sorted(route.destinations))
            elif pdu1:
                out.append({"can_id": pgn << 8, "can_mask": _PF_MASK, "extended": True})
            else:
                out.append({"can_id": pgn << 8, "can_mask": _PGN_MASK, "extended": True})
        return out
