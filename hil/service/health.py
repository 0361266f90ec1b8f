"""The controller's health on the bus and the J1939 network (CTRL_HEALTH, telemetry, status).

One small mutable record per service, :attr:`hil.service.service.ControllerService.health`.
The tick thread writes the bus fields (CAN state, error counters, transmit results); a
protocol node on its own thread (J1939 address claim, source-address trust) writes
``rej_source``, ``j1939_address`` and ``addr_lost`` by plain attribute assignment or
``+= 1`` on an int (one attribute store each: what a reader sees is always a value that was
written, never a torn one). The tick reads the record when it builds CTRL_HEALTH and its
fault bits; nothing here blocks or allocates per tick.

The CAN states are those of ISO 11898-1's fault confinement, in the order CTRL_HEALTH's
``bus_state`` value table gives them (docs/spec/architecture.md, "Fault policy": bus
states).
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field

from hil.can.canstate import CanState

#: J1939-81 "null address": the source address of a node that cannot claim one
J1939_NULL_ADDRESS = 254

#: the CAN controller state (CTRL_HEALTH ``bus_state``; ISO 11898-1 fault confinement)
BusState = CanState

#: errno of a send refused because the transmit queue is full (SocketCAN: the qdisc dropped
#: the frame, ENOBUFS; a non-blocking socket with its buffer full, EAGAIN)
_FULL_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN})
#: errno of an interface that is down or gone (SocketCAN: ENETDOWN after ip link set down)
_DOWN_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO})
#: how interfaces without an errno say "queue full" (python-can socketcan's select timeout:
#: "Transmit buffer full"; PCAN's QXMTFULL and similar)
_FULL_WORDS = ("buffer full", "queue full", "xmtfull", "tx full")


def tx_error_kind(exc: BaseException) -> str:
    """What a refused send or receive means: ``"full"`` (transmit queue full: try again
    later), ``"down"`` (the interface is down or gone) or ``"other"``. python-can's
    CanOperationError carries the OS errno as ``error_code``; a plain OSError as ``errno``."""
    code = getattr(exc, "error_code", None)
    if code is None:
        code = getattr(exc, "errno", None)
    if code in _FULL_ERRNOS:
        return "full"
    if code in _DOWN_ERRNOS:
        return "down"
    text = str(exc).lower()
    if any(w in text for w in _FULL_WORDS):
        return "full"
    return "other"


@dataclass
class Health:
    """The service's bus and network health (counters since start; module doc)."""

    bus_state: BusState = BusState.ERROR_ACTIVE
    rx_err: int = 0  #: receive error counter (REC) last reported by the interface, 0..255
    tx_err: int = 0  #: transmit error counter (TEC) last reported by the interface, 0..255
    error_frames: int = 0  #: error frames received since start (every class)
    #: error frames per class (linux/can/error.h class names, hil.can.canstate)
    error_classes: dict[str, int] = field(default_factory=dict)
    tx_full: int = 0  #: send attempts refused with a full transmit queue since start
    tx_queue_full: bool = False  #: the last VALVE_CMD could not be queued, retries included
    tx_fail_cycles: int = 0  #: consecutive control cycles without a sent VALVE_CMD
    tx_stalled: bool = False  #: tx_fail_cycles reached the configured limit
    bus_off_episodes: int = 0  #: times the interface went bus-off (or down) since start
    #: input frames of a PGN the controller reads from a foreign source address (J1939 node)
    rej_source: int = 0
    j1939_address: int = 0x21  #: the controller's source address now (254: cannot claim)
    addr_lost: bool = False  #: the J1939 address was lost, or none could be claimed

    @property
    def bus_off(self) -> bool:
        return self.bus_state is BusState.BUS_OFF

    @property
    def error_passive(self) -> bool:
        return self.bus_state is BusState.ERROR_PASSIVE

    def as_dict(self) -> dict[str, object]:
        """The fields for telemetry and the status answer (plain JSON types)."""
        return {
            "bus_state": self.bus_state.name.lower(), "rx_err": self.rx_err,
            "tx_err": self.tx_err, "error_frames": self.error_frames,
            "error_classes": dict(self.error_classes), "tx_full": self.tx_full,
            "tx_queue_full": self.tx_queue_full, "tx_stalled": self.tx_stalled,
            "tx_fail_cycles": self.tx_fail_cycles, "bus_off_episodes": self.bus_off_episodes,
            "rej_source": self.rej_source, "j1939_address": self.j1939_address,
            "addr_lost": self.addr_lost,
        }
