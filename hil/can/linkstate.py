"""The CAN interface's own view of itself: up or down, CAN state, error counters.

On SocketCAN the kernel keeps them per interface and gives them over rtnetlink, the source of
``ip -details -statistics link show can0`` (RTM_GETLINK: the link flags, and for a real CAN
device the ``IFLA_INFO_DATA`` of its ``IFLA_LINKINFO``: ``IFLA_CAN_STATE``,
``IFLA_CAN_BERR_COUNTER``, ``IFLA_CAN_RESTART_MS``; linux/can/netlink.h). A vcan has the flags
only. Where netlink cannot be read, ``/sys/class/net/<channel>/flags`` gives up/down.
python-can's ``bus.state`` is read where the interface implements it (IXXAT, ETAS: the
controller's state; not PCAN, whose ``state`` is the mode it was opened in).

Read from a poller thread (hil.service.linkpoll), never on the tick: a netlink round trip is
a system call and a few hundred bytes to parse.
"""

from __future__ import annotations

import contextlib
import socket
import struct
from dataclasses import dataclass
from pathlib import Path

import can

from hil.can.canstate import CanState

# -- linux/rtnetlink.h, linux/netlink.h, linux/if_link.h, linux/can/netlink.h -----------------
NETLINK_ROUTE = 0
RTM_NEWLINK = 16
RTM_GETLINK = 18
NLMSG_ERROR = 2
NLM_F_REQUEST = 0x1
IFLA_IFNAME = 3
IFLA_LINKINFO = 18
IFLA_INFO_KIND = 1
IFLA_INFO_DATA = 2
IFLA_CAN_STATE = 4
IFLA_CAN_RESTART_MS = 6
IFLA_CAN_BERR_COUNTER = 8
IFF_UP = 0x1
IFF_LOWER_UP = 0x10000  #: carrier: a CAN device drops it in bus-off
CAN_STATE_STOPPED = 4  #: enum can_state: the device is stopped (down)
_NLA_TYPE_MASK = 0x3FFF  #: without NLA_F_NESTED / NLA_F_NET_BYTEORDER

_NLMSGHDR = struct.Struct("=IHHII")  #: len, type, flags, seq, pid
_IFINFOMSG = struct.Struct("=BxHiII")  #: family, type, index, flags, change
_RTATTR = struct.Struct("=HH")  #: len, type
_RECV_BYTES = 65536
_TIMEOUT_S = 0.5


@dataclass(frozen=True)
class LinkState:
    """What the interface says about itself (None: it does not say)."""

    up: bool  #: administratively up (``ip link set up``)
    carrier: bool | None = None  #: lower layer up (a CAN device in bus-off has none)
    kind: str | None = None  #: the link kind ("can", "vcan", ...)
    state: CanState | None = None  #: the CAN controller state (real CAN devices)
    tx_err: int | None = None  #: TEC
    rx_err: int | None = None  #: REC
    restart_ms: int | None = None  #: the kernel's automatic restart after bus-off (0: none)

    @property
    def down(self) -> bool:
        """Nothing can be sent: the interface is down (or its CAN device stopped)."""
        return not self.up


def _align(n: int) -> int:
    return (n + 3) & ~3


def _attrs(buf: bytes, start: int, end: int) -> dict[int, bytes]:
    out: dict[int, bytes] = {}
    i = start
    while i + _RTATTR.size <= end:
        length, kind = _RTATTR.unpack_from(buf, i)
        if length < _RTATTR.size or i + length > end:
            break
        out[kind & _NLA_TYPE_MASK] = buf[i + _RTATTR.size:i + length]
        i += _align(length)
    return out


def parse_link(reply: bytes) -> LinkState | None:
    """The :class:`LinkState` of an RTM_NEWLINK reply (None: an error reply or none)."""
    i = 0
    while i + _NLMSGHDR.size <= len(reply):
        length, kind, _flags, _seq, _pid = _NLMSGHDR.unpack_from(reply, i)
        if length < _NLMSGHDR.size:
            return None
        if kind == RTM_NEWLINK:
            body = i + _NLMSGHDR.size
            _fam, _type, _index, flags, _change = _IFINFOMSG.unpack_from(reply, body)
            attrs = _attrs(reply, body + _IFINFOMSG.size, i + length)
            kind_s: str | None = None
            state = tx_err = rx_err = restart_ms = None
            info = attrs.get(IFLA_LINKINFO)
            if info is not None:
                nested = _attrs(info, 0, len(info))
                if IFLA_INFO_KIND in nested:
                    kind_s = nested[IFLA_INFO_KIND].rstrip(b"\0").decode("ascii", "replace")
                data = nested.get(IFLA_INFO_DATA)
                if data is not None:
                    can_attrs = _attrs(data, 0, len(data))
                    if IFLA_CAN_STATE in can_attrs:
                        (raw,) = struct.unpack_from("=I", can_attrs[IFLA_CAN_STATE])
                        state = CanState(raw) if raw <= CanState.BUS_OFF else None
                        if raw == CAN_STATE_STOPPED:
                            flags &= ~IFF_UP
                    if IFLA_CAN_BERR_COUNTER in can_attrs:
                        tx_err, rx_err = struct.unpack_from("=HH",
                                                            can_attrs[IFLA_CAN_BERR_COUNTER])
                    if IFLA_CAN_RESTART_MS in can_attrs:
                        (restart_ms,) = struct.unpack_from("=I", can_attrs[IFLA_CAN_RESTART_MS])
            return LinkState(bool(flags & IFF_UP), bool(flags & IFF_LOWER_UP), kind_s, state,
                             tx_err, rx_err, restart_ms)
        if kind == NLMSG_ERROR:
            return None
        i += _align(length)
    return None


def getlink_request(channel: str, seq: int = 1) -> bytes:
    """An RTM_GETLINK request for the interface named ``channel``."""
    name = channel.encode() + b"\0"
    attr = _RTATTR.pack(_RTATTR.size + len(name), IFLA_IFNAME) + name
    attr += b"\0" * (_align(len(attr)) - len(attr))
    body = _IFINFOMSG.pack(socket.AF_UNSPEC, 0, 0, 0, 0) + attr
    return _NLMSGHDR.pack(_NLMSGHDR.size + len(body), RTM_GETLINK, NLM_F_REQUEST, seq, 0) + body


def read_netlink(channel: str) -> LinkState | None:
    """The interface's state over rtnetlink (None: no such interface, or no netlink)."""
    try:
        with socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_ROUTE) as sock:
            sock.settimeout(_TIMEOUT_S)
            sock.send(getlink_request(channel))
            return parse_link(sock.recv(_RECV_BYTES))
    except (OSError, struct.error, AttributeError):  # (AttributeError: no AF_NETLINK)
        return None


def read_sysfs(channel: str, root: Path = Path("/sys/class/net")) -> LinkState | None:
    """Up/down from ``/sys/class/net/<channel>/flags`` (None: no such interface)."""
    try:
        flags = int((root / channel / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return None
    carrier = None
    with contextlib.suppress(OSError, ValueError):
        carrier = (root / channel / "carrier").read_text().strip() == "1"
    return LinkState(bool(flags & IFF_UP), carrier)


def read_link(channel: str) -> LinkState | None:
    """:func:`read_netlink`, else :func:`read_sysfs`."""
    return read_netlink(channel) or read_sysfs(channel)


#: interfaces whose python-can ``state`` is the mode they were opened in, not the controller's
_STATE_IS_MODE = frozenset({"PcanBus"})
_FROM_PYTHON_CAN = {can.BusState.ACTIVE: CanState.ERROR_ACTIVE,
                    can.BusState.PASSIVE: CanState.ERROR_PASSIVE,
                    can.BusState.ERROR: CanState.BUS_OFF}


def python_can_state(bus: can.BusABC) -> CanState | None:
    """python-can's ``bus.state`` as a CAN state, where the interface implements it (None
    otherwise: the base class answers ACTIVE whatever the controller does)."""
    cls = type(bus)
    if getattr(cls, "state", None) is can.BusABC.state or cls.__name__ in _STATE_IS_MODE:
        return None
    try:
        return _FROM_PYTHON_CAN.get(bus.state)
    except Exception:  # noqa: BLE001 - a driver call that fails says nothing
        return None
