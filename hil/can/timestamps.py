"""SocketCAN receive timestamps from the best clock the interface has, and sends that never
block: :class:`StampedSocketcanBus`, python-can's ``socketcan`` bus with two changes.

**Receive.** python-can 4.6 asks the raw socket for ``SO_TIMESTAMPNS`` only: the kernel's
software stamp, taken when the driver hands the frame to the stack. This bus asks for
``SO_TIMESTAMPING`` with ``SOF_TIMESTAMPING_RX_HARDWARE | SOF_TIMESTAMPING_RAW_HARDWARE |
SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE`` (Linux
Documentation/networking/timestamping.rst) and reads the ``SCM_TIMESTAMPING`` control
message of each frame, ``struct scm_timestamping { struct timespec ts[3]; }``: ``ts[2]`` is
the raw hardware stamp, set by drivers whose controller stamps frames (SocketCAN drivers
convert it to the kernel's real-time clock, the domain of ``time.time()``), ``ts[0]`` the
kernel's software stamp. The frame's ``timestamp`` is the hardware stamp where the driver set
it, else the software one, else (no control message: a kernel that refused the option) the
time of the read in user space. Which one the frames carry is counted
(:attr:`StampedSocketcanBus.stamp_counts`, :attr:`~StampedSocketcanBus.stamp_source`), and
what the interface offers is read at open with ``ETHTOOL_GET_TS_INFO``
(:func:`interface_stamping`) and logged: the startup log says which clock the input stamps
come from.

**Send.** python-can writes with a blocking ``send`` after a zero-timeout ``select``; a raw
CAN socket whose send buffer is full (frames of this socket still held in the qdisc or the
driver) sleeps in ``sock_alloc_send_skb`` unless the write is non-blocking, and another
thread writing on the same socket (a protocol node) can fill it between the ``select`` and
the ``send``. This bus writes with ``MSG_DONTWAIT`` and without the ``select``: a full send
buffer is ``EAGAIN`` and a full transmit queue (the qdisc dropped the frame) ``ENOBUFS``, both
raised at once as ``can.CanOperationError`` with the errno, which the service counts as a
full queue (docs/faults.md, "Bus failures"). One system call per frame instead of two.

The frame decoding is python-can's own (``dissect_can_frame``); only the timestamp and the
send flags differ.
"""

from __future__ import annotations

import ctypes
import fcntl
import logging
import select
import socket
import struct
import time
from typing import Any

import can
from can.interfaces.socketcan import constants
from can.interfaces.socketcan.socketcan import SocketcanBus, build_can_frame, dissect_can_frame

__all__ = [
    "HARDWARE", "KERNEL_SOFTWARE", "SOF_RX_FLAGS", "STAMP_SOURCES", "USER_SPACE",
    "StampedSocketcanBus", "capture", "interface_stamping", "stamp_of",
]

log = logging.getLogger("hil.can.timestamps")

# -- asm-generic/socket.h, linux/net_tstamp.h ----------------------------------------------
SO_TIMESTAMPNS = 35  #: SO_TIMESTAMPNS_OLD; its control message is SCM_TIMESTAMPNS
SO_TIMESTAMPING = 37  #: SO_TIMESTAMPING_OLD; its control message is SCM_TIMESTAMPING
SOF_TIMESTAMPING_RX_HARDWARE = 1 << 2  #: ask the driver for hardware receive stamps
SOF_TIMESTAMPING_RX_SOFTWARE = 1 << 3  #: ask the stack for software receive stamps
SOF_TIMESTAMPING_SOFTWARE = 1 << 4  #: report software stamps (ts[0])
SOF_TIMESTAMPING_RAW_HARDWARE = 1 << 6  #: report raw hardware stamps (ts[2])
#: what the receive socket asks for: hardware stamps where the driver has them, and the
#: kernel's software stamp always
SOF_RX_FLAGS = (SOF_TIMESTAMPING_RX_HARDWARE | SOF_TIMESTAMPING_RAW_HARDWARE
                | SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE)

# -- linux/sockios.h, linux/ethtool.h ------------------------------------------------------
SIOCETHTOOL = 0x8946  #: the ethtool ioctl
ETHTOOL_GET_TS_INFO = 0x41  #: struct ethtool_ts_info: what stamps the interface gives
#: struct ethtool_ts_info: cmd, so_timestamping, phc_index, tx_types, tx_reserved[3],
#: rx_filters, rx_reserved[3]
_TS_INFO = struct.Struct("=IIiI3II3I")
_IFNAMSIZ = 16  #: linux/if.h
#: struct ifreq (40 bytes on 64-bit) with ifr_data: the name, a pointer, the union's rest
_IFREQ_DATA = struct.Struct(f"{_IFNAMSIZ}sP16x")

_TIMESPEC = struct.Struct("@ll")  #: struct timespec (native long: as python-can reads it)
_SCM_TIMESTAMPING = struct.Struct("@llllll")  #: struct scm_timestamping: ts[3]
_NS = 1e-9

HARDWARE = "hardware"  #: the interface's hardware stamp (ts[2])
KERNEL_SOFTWARE = "kernel software"  #: the kernel's software stamp (ts[0] or SO_TIMESTAMPNS)
USER_SPACE = "user space"  #: time.time() at the read: no stamp came with the frame
STAMP_SOURCES = (HARDWARE, KERNEL_SOFTWARE, USER_SPACE)

#: room for SCM_TIMESTAMPNS and SCM_TIMESTAMPING (a kernel may send both)
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(
    _SCM_TIMESTAMPING.size)


def stamp_of(ancdata: list[tuple[int, int, bytes]]) -> tuple[float, str]:
    """The receive time [s since the epoch] and its source (one of :data:`STAMP_SOURCES`)
    from ``recvmsg``'s control messages: the hardware stamp where set, else the kernel's
    software stamp, else ``time.time()``."""
    software = None
    for level, kind, data in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == SO_TIMESTAMPING and len(data) >= _SCM_TIMESTAMPING.size:
            s0, n0, _s1, _n1, s2, n2 = _SCM_TIMESTAMPING.unpack_from(data)
            if s2 or n2:
                return s2 + n2 * _NS, HARDWARE
            if s0 or n0:
                software = s0 + n0 * _NS
        elif kind == SO_TIMESTAMPNS and software is None and len(data) >= _TIMESPEC.size:
            s, n = _TIMESPEC.unpack_from(data)
            software = s + n * _NS
    if software is not None:
        return software, KERNEL_SOFTWARE
    return time.time(), USER_SPACE


def capture(sock: Any, channel: str | None = None) -> tuple[can.Message, str]:
    """Read one frame from the raw CAN socket ``sock`` as python-can's ``capture_message``
    does, stamped by :func:`stamp_of`; also the stamp's source. An OSError is raised as
    ``can.CanOperationError`` with its errno."""
    try:
        cf, ancdata, msg_flags, addr = sock.recvmsg(constants.CANFD_MTU, _ANCILLARY_BYTES)
    except OSError as error:
        raise can.CanOperationError(f"Error receiving: {error.strerror}",
                                    error.errno) from error
    if not channel:
        channel = addr[0] if isinstance(addr, tuple) else addr
    can_id, can_dlc, flags, data = dissect_can_frame(cf)
    timestamp, source = stamp_of(ancdata)
    extended = bool(can_id & constants.CAN_EFF_FLAG)
    msg = can.Message(
        timestamp=timestamp, channel=channel,
        arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
        is_extended_id=extended,
        is_remote_frame=bool(can_id & constants.CAN_RTR_FLAG),
        is_error_frame=bool(can_id & constants.CAN_ERR_FLAG),
        is_fd=len(cf) == constants.CANFD_MTU,
        is_rx=not bool(msg_flags & socket.MSG_DONTROUTE),  # set for frames of this host
        bitrate_switch=bool(flags & constants.CANFD_BRS),
        error_state_indicator=bool(flags & constants.CANFD_ESI),
        dlc=can_dlc, data=data)
    return msg, source


def interface_stamping(channel: str) -> tuple[int, int] | None:
    """What ``channel`` says it stamps (``ETHTOOL_GET_TS_INFO``): its ``SOF_TIMESTAMPING_*``
    capability bits and its PTP hardware clock index (-1: none); None when it cannot be
    asked (no such interface, no ethtool support, not Linux)."""
    buf = ctypes.create_string_buffer(_TS_INFO.pack(ETHTOOL_GET_TS_INFO, 0, -1, 0, 0, 0, 0, 0,
                                                    0, 0, 0))
    ifreq = _IFREQ_DATA.pack(channel.encode()[:_IFNAMSIZ - 1], ctypes.addressof(buf))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            fcntl.ioctl(s.fileno(), SIOCETHTOOL, ifreq)
    except OSError:
        return None
    _cmd, caps, phc, *_rest = _TS_INFO.unpack(buf.raw[:_TS_INFO.size])
    return caps, phc


class StampedSocketcanBus(SocketcanBus):
    """python-can's ``socketcan`` bus with the best receive stamps and non-blocking sends
    (module doc). Same arguments as ``can.Bus(interface="socketcan", ...)``."""

    def __init__(self, channel: str = "", *args: Any, **kwargs: Any) -> None:
        super().__init__(channel, *args, **kwargs)
        #: frames received by the source of their stamp
        self.stamp_counts: dict[str, int] = dict.fromkeys(STAMP_SOURCES, 0)
        self.stamp_source = ""  #: the newest frame's stamp source ("" before the first)
        try:
            # python-can's SO_TIMESTAMPNS stays on: the software stamp whatever the kernel
            # puts into ts[0]
            self.socket.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPING, SOF_RX_FLAGS)
            self.timestamping = True  #: SO_TIMESTAMPING is on (else SO_TIMESTAMPNS only)
        except OSError as exc:
            self.timestamping = False
            log.warning("CAN %s: SO_TIMESTAMPING refused (%s): the kernel's SO_TIMESTAMPNS "
                        "software stamps are used", channel, exc)
        #: the interface's SOF_TIMESTAMPING_* bits and PHC index (None: not known)
        self.interface_stamping = interface_stamping(channel) if channel else None
        log.info("CAN %s: input timestamps from %s", channel or "(all)",
                 self.expected_source_text())

    def expected_source_text(self) -> str:
        """Which clock the input stamps come from, in words (the startup log's)."""
        info = self.interface_stamping
        hw = info is not None and bool(info[0] & SOF_TIMESTAMPING_RX_HARDWARE)
        if self.timestamping and hw:
            assert info is not None
            return (f"the interface's {HARDWARE} clock (SO_TIMESTAMPING; PHC {info[1]}), the "
                    f"{KERNEL_SOFTWARE} stamp for a frame without one")
        why = ("the interface gives no hardware stamps" if info is not None
               else "the interface does not say whether it stamps in hardware")
        return (f"the {KERNEL_SOFTWARE} clock ({why}; hardware stamps are used if the "
                "driver sets them)" if self.timestamping
                else f"the {KERNEL_SOFTWARE} clock (SO_TIMESTAMPNS)")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            ready, _, _ = select.select([self.socket], [], [], timeout)
        except OSError as error:  # the interface went down, ...
            raise can.CanOperationError(f"Failed to receive: {error.strerror}",
                                        error.errno) from error
        if not ready:
            return None, self._is_filtered
        msg, source = capture(self.socket, self.channel)
        self.stamp_counts[source] += 1
        self.stamp_source = source
        return msg, self._is_filtered

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Write ``msg`` without blocking; ``timeout`` given: python-can's wait for the
        socket to be writable, at most that long (then each write is non-blocking too)."""
        if timeout:
            super().send(msg, timeout)
            return
        data = build_can_frame(msg)
        if self._send_once(data, str(msg.channel) if msg.channel else None) != len(data):
            raise can.CanOperationError("Transmit buffer full: frame written in part")

    def _send_once(self, data: bytes, channel: str | None = None) -> int:
        try:
            if self.channel == "" and channel:
                return self.socket.sendto(data, socket.MSG_DONTWAIT, (channel,))
            return self.socket.send(data, socket.MSG_DONTWAIT)
        except OSError as error:
            raise can.CanOperationError(f"Failed to transmit: {error.strerror}",
                                        error.errno) from error
