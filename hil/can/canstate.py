"""CAN error frames and the CAN controller state (error-active, warning, passive, bus-off).

SocketCAN reports bus errors as *error frames* (``linux/can/error.h``): the identifier carries
``CAN_ERR_FLAG`` and a set of error-class bits, the 8 data bytes the details. python-can's
``socketcan`` bus receives them (it sets the raw socket's ``CAN_RAW_ERR_FILTER`` to every
class unless ``ignore_rx_error_frames``) as messages with ``is_error_frame`` set and the class
bits as ``arbitration_id``; a vcan passes error frames written to it to every reader whose
error mask is set. Other python-can interfaces that report errors do it the same way.

:class:`ErrorFrameCounter` counts them by class and follows the controller state they report:
the controller-problem byte (``data[1]``: warning, passive, back to active), bus-off and
restarted classes, and the error counters (``data[6]`` TEC, ``data[7]`` REC) where the
driver gives them (``CAN_ERR_CNT``, or any controller-problem frame of drivers that fill
them). Pure bookkeeping: no I/O, no allocation for a known class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

# -- linux/can/error.h: error class (mask) in can_id -------------------------------------------
CAN_ERR_FLAG = 0x20000000  #: can_id flag of an error frame (linux/can.h)
CAN_ERR_TX_TIMEOUT = 0x00000001  #: TX timeout (by netdevice driver)
CAN_ERR_LOSTARB = 0x00000002  #: lost arbitration (data[0]: bit number)
CAN_ERR_CRTL = 0x00000004  #: controller problems (data[1])
CAN_ERR_PROT = 0x00000008  #: protocol violations (data[2] type, data[3] location)
CAN_ERR_TRX = 0x00000010  #: transceiver status (data[4])
CAN_ERR_ACK = 0x00000020  #: received no ACK on transmission
CAN_ERR_BUSOFF = 0x00000040  #: bus off
CAN_ERR_BUSERROR = 0x00000080  #: bus error (may flood)
CAN_ERR_RESTARTED = 0x00000100  #: controller restarted
CAN_ERR_CNT = 0x00000200  #: TX error counter / data[6], RX error counter / data[7]

# -- linux/can/error.h: controller problems (data[1]) ------------------------------------------
CAN_ERR_CRTL_RX_OVERFLOW = 0x01  #: RX buffer overflow
CAN_ERR_CRTL_TX_OVERFLOW = 0x02  #: TX buffer overflow
CAN_ERR_CRTL_RX_WARNING = 0x04  #: reached warning level for RX errors
CAN_ERR_CRTL_TX_WARNING = 0x08  #: reached warning level for TX errors
CAN_ERR_CRTL_RX_PASSIVE = 0x10  #: reached error passive status RX
CAN_ERR_CRTL_TX_PASSIVE = 0x20  #: reached error passive status TX (at least one counter > 127)
CAN_ERR_CRTL_ACTIVE = 0x40  #: recovered to error active state

CAN_ERR_DLC = 8  #: every error frame has 8 data bytes
CRTL_BYTE = 1  #: data[1]: controller problems
TEC_BYTE = 6  #: data[6]: TX error counter
REC_BYTE = 7  #: data[7]: RX error counter

#: error classes by name, in bit order (the names telemetry and the status answer use)
ERROR_CLASSES: tuple[tuple[str, int], ...] = (
    ("tx_timeout", CAN_ERR_TX_TIMEOUT),
    ("lost_arbitration", CAN_ERR_LOSTARB),
    ("controller", CAN_ERR_CRTL),
    ("protocol", CAN_ERR_PROT),
    ("transceiver", CAN_ERR_TRX),
    ("no_ack", CAN_ERR_ACK),
    ("bus_off", CAN_ERR_BUSOFF),
    ("bus_error", CAN_ERR_BUSERROR),
    ("restarted", CAN_ERR_RESTARTED),
    ("counters", CAN_ERR_CNT),
)
_CLASS_BITS = 0x3FF  #: every class bit error.h defines


class CanState(IntEnum):
    """ISO 11898-1 fault confinement states, in CTRL_HEALTH ``bus_state`` order."""

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1  #: an error counter at 96 or more
    ERROR_PASSIVE = 2  #: an error counter at 128 or more
    BUS_OFF = 3  #: TEC passed 255: the controller takes no part in bus traffic


def classes_of(class_bits: int) -> tuple[str, ...]:
    """The error-class names of an error frame's identifier bits (``unknown`` for bits
    error.h does not define)."""
    names = tuple(name for name, bit in ERROR_CLASSES if class_bits & bit)
    if class_bits & ~_CLASS_BITS & ~CAN_ERR_FLAG & 0x1FFFFFFF:
        names += ("unknown",)
    return names


def state_of(class_bits: int, data: bytes | bytearray) -> CanState | None:
    """The controller state an error frame reports, None when it says nothing about it.

    Bus-off wins; a restart or ``CAN_ERR_CRTL_ACTIVE`` is back to error-active; the
    controller-problem byte's passive bits are error-passive, its warning bits warning."""
    if class_bits & CAN_ERR_BUSOFF:
        return CanState.BUS_OFF
    if class_bits & CAN_ERR_RESTARTED:
        return CanState.ERROR_ACTIVE
    if class_bits & CAN_ERR_CRTL and len(data) > CRTL_BYTE:
        crtl = data[CRTL_BYTE]
        if crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            return CanState.ERROR_PASSIVE
        if crtl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            return CanState.ERROR_WARNING
        if crtl & CAN_ERR_CRTL_ACTIVE:
            return CanState.ERROR_ACTIVE
    return None


@dataclass
class ErrorFrameCounter:
    """Error frames by class and the controller state and error counters they report."""

    frames: int = 0  #: error frames seen
    by_class: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        [n for n, _ in ERROR_CLASSES] + ["unknown"], 0))
    state: CanState = CanState.ERROR_ACTIVE  #: the state the newest frame that told one said
    tx_err: int = 0  #: TEC from the newest frame that carried the counters, 0..255
    rx_err: int = 0  #: REC from the newest frame that carried the counters, 0..255

    def feed(self, class_bits: int, data: bytes | bytearray) -> bool:
        """Count one error frame (identifier bits without ``CAN_ERR_FLAG``, data bytes);
        True when the state or the error counters changed."""
        self.frames += 1
        by_class = self.by_class
        for name in classes_of(class_bits):
            by_class[name] += 1
        changed = False
        new = state_of(class_bits, data)
        if new is not None and new is not self.state:
            self.state = new
            changed = True
        if (class_bits & (CAN_ERR_CNT | CAN_ERR_CRTL)) and len(data) == CAN_ERR_DLC:
            tec, rec = data[TEC_BYTE], data[REC_BYTE]
            if (class_bits & CAN_ERR_CNT or tec or rec) and (tec, rec) != (self.tx_err,
                                                                           self.rx_err):
                self.tx_err, self.rx_err = tec, rec
                changed = True
        if (class_bits & CAN_ERR_RESTARTED and not class_bits & CAN_ERR_BUSOFF
                and (self.tx_err, self.rx_err) != (0, 0)):  # a restart clears both counters
            self.tx_err = self.rx_err = 0
            changed = True
        return changed


def error_frame_data(class_bits: int, crtl: int = 0, tec: int = 0, rec: int = 0) -> bytes:
    """The 8 data bytes of an error frame (for tests and tools that write error frames)."""
    data = bytearray(CAN_ERR_DLC)
    data[CRTL_BYTE] = crtl
    data[TEC_BYTE] = tec
    data[REC_BYTE] = rec
    return bytes(data)
