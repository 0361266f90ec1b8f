"""``swinghil``: a python-can interface that joins processes on one machine into one CAN bus.

Why: a machine without SocketCAN (no ``vcan``, e.g. this build machine, macOS-like CI
containers) still needs separate processes on one bus, so that the plant emulator does not
share the controller's interpreter (and its GIL). python-can's ``virtual`` interface works
only inside one process, and python-can-remote relays every frame through one Python
websocket server (milliseconds of jitter). This interface is registered through python-can's
``can.interface`` entry point, so *every* python-can tool can join the same bus::

    python -m can.logger -i swinghil -c demo            # log what the demo sends
    python -m can.viewer -i swinghil -c demo
    hil controller --interface swinghil --channel demo
    hil emulator --interface swinghil --channel demo

How: each bus object binds a Unix datagram socket (mode 0600) in the channel's folder
(``$SWINGHIL_BUS_DIR`` or ``$XDG_RUNTIME_DIR/swing-hil-bus`` or ``/tmp/swing-hil-bus-<uid>``,
then ``<channel>/``, both created with mode 0700), and a send is one ``sendto`` per other
member (non-blocking: a member that does not read loses frames, it never stalls the sender;
counted in :attr:`SwingHilBus.dropped`). Members are found by listing the folder, cached
until the folder changes. A member that died leaves its socket file; the first send that
finds nobody behind it removes it. No network, no port, nothing leaves the machine.

Only the user's own folders are joined: in a shared temp folder another user could create
``swing-hil-bus-<uid>/<channel>`` first, open to everyone, and then read every frame sent on
it and delete the members' sockets. So the root and the channel folder must belong to the
current user (a symbolic link too) and be writable by nobody else, or the bus refuses to
open with one line naming the folder. Every process of one user with the same environment
(the demo's plant child, the controller, ``python -m can.logger -i swinghil``) computes the
same folder.

Frame format (one datagram per frame, little-endian): ``timestamp f64`` (the send time,
``time.time()``, as python-can's virtual bus stamps it: receivers use it as the arrival
time), ``arbitration_id u32``, ``flags u8``
(bit 0 extended, 1 remote, 2 error, 3 FD, 4 BRS, 5 ESI), ``dlc u8``, then the data bytes.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import re
import select
import socket
import stat
import struct
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import can
from can import BusABC, Message
from can.typechecking import AutoDetectedConfig

_HEADER = struct.Struct("<dIBB")
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_CHANNEL = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
#: receive buffer asked for [bytes] (a slow reader keeps this much queued)
RCVBUF = 1 << 20
#: mode of the folders this interface creates (owner only)
DIR_MODE = 0o700
#: mode of each member's socket file (owner only; sendto needs write permission)
SOCKET_MODE = 0o600
#: permission bits that let another user into a folder: group or world write
_FOREIGN_WRITE = stat.S_IWGRP | stat.S_IWOTH


def bus_root() -> Path:
    """The folder under which every channel has its own folder of member sockets."""
    env = os.environ.get("SWINGHIL_BUS_DIR")
    if env:
        return Path(env)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "swing-hil-bus"
    return Path(tempfile.gettempdir()) / f"swing-hil-bus-{os.getuid()}"


def _refusal(folder: Path, why: str) -> can.CanInitializationError:
    return can.CanInitializationError(
        f"swinghil bus folder {folder} {why}: it must belong to you and be writable by you "
        "only; remove it (or set SWINGHIL_BUS_DIR to a folder of your own) and start again")


def _own_folder(folder: Path, create: bool = True) -> None:
    """Create ``folder`` with mode 0700 if it is missing (and ``create``); refuse one that is
    not a folder of the current user, or that others may write into (module docstring)."""
    if create:
        try:
            os.mkdir(folder, DIR_MODE)
        except FileExistsError:
            pass
        except OSError as exc:
            raise can.CanInitializationError(
                f"swinghil bus folder {folder}: cannot create it: {exc.strerror}") from None
    try:
        st = os.lstat(folder)
        if stat.S_ISLNK(st.st_mode):
            if st.st_uid != os.getuid():
                raise _refusal(folder, f"is a link owned by uid {st.st_uid}")
            st = os.stat(folder)
    except OSError as exc:
        raise can.CanInitializationError(
            f"swinghil bus folder {folder}: cannot read it: {exc.strerror}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise _refusal(folder, "is not a folder")
    if st.st_uid != os.getuid():
        raise _refusal(folder, f"belongs to uid {st.st_uid}, not to you (uid {os.getuid()})")
    if st.st_mode & _FOREIGN_WRITE:
        raise _refusal(folder, f"has mode {stat.S_IMODE(st.st_mode):04o} (others may write)")


def pack(msg: Message, timestamp: float | None = None) -> bytes:
    """One frame as a datagram (see the module docstring); ``timestamp`` replaces the
    message's own (the bus stamps the send time, as python-can's virtual bus does)."""
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    ts = msg.timestamp if timestamp is None else timestamp
    return _HEADER.pack(ts, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data or b"")


def unpack(data: bytes, channel: str) -> Message | None:
    """A datagram back into a Message (None for a malformed one)."""
    if len(data) < _HEADER.size:
        return None
    ts, arb, flags, dlc = _HEADER.unpack_from(data)
    return Message(timestamp=ts, arbitration_id=arb, is_extended_id=bool(flags & _EXT),
                   is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                   is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                   error_state_indicator=bool(flags & _ESI), dlc=dlc,
                   data=data[_HEADER.size:], channel=channel, is_rx=True, check=False)


class SwingHilBus(BusABC):
    """A CAN bus among the processes of one machine (see the module docstring).

    Args:
        channel: the bus name (letters, digits, ``.``, ``_``, ``-``); every member that opens
            the same channel sees the others' frames.
        receive_own_messages: also receive the frames this object sends.
        bus_dir: the root folder (default :func:`bus_root`).
        preserve_timestamps: send the message's own timestamp instead of the send time
            (``time.time()``, what receivers use as the arrival time; python-can's virtual
            bus has the same option).
    """

    def __init__(self, channel: Any = "default", receive_own_messages: bool = False,
                 can_filters: Any = None, bus_dir: str | Path | None = None,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        name = str(channel if channel is not None else "default")
        if not _CHANNEL.match(name):
            raise can.CanInitializationError(
                f"swinghil channel {name!r}: use 1-64 letters, digits, '.', '_' or '-'")
        root = Path(bus_dir) if bus_dir is not None else bus_root()
        # the root's own parent (/tmp, $XDG_RUNTIME_DIR, a folder the user chose) may be
        # missing; it is made as mkdir -p would, the two folders that hold sockets are checked
        with contextlib.suppress(OSError):
            root.parent.mkdir(parents=True, exist_ok=True)
        _own_folder(root)
        self._dir = root / name
        _own_folder(self._dir)
        self._path = self._dir / f"{os.getpid()}-{uuid.uuid4().hex[:8]}.sock"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        try:
            self._sock.bind(str(self._path))
            os.chmod(self._path, SOCKET_MODE)
        except OSError as exc:
            self._sock.close()
            raise can.CanInitializationError(
                f"swinghil channel {name!r}: cannot bind {self._path}: {exc.strerror}") from None
        self._sock.setblocking(False)
        self._own = receive_own_messages
        self._preserve = preserve_timestamps
        self._own_queue: collections.deque[Message] = collections.deque()
        self._peers: list[str] = []
        self._dir_mtime = -1
        self.dropped = 0  #: frames a member could not take (its queue was full)
        self.channel_info = f"swinghil channel {name} ({self._dir})"
        self._name = name
        super().__init__(channel=name, can_filters=can_filters, **kwargs)

    # ------------------------------------------------------------------ members
    def _members(self) -> list[str]:
        try:
            mtime = os.stat(self._dir).st_mtime_ns
        except OSError:
            return []
        if mtime != self._dir_mtime:
            own = self._path.name
            with contextlib.suppress(OSError):
                self._peers = [str(self._dir / f) for f in os.listdir(self._dir)
                               if f.endswith(".sock") and f != own]
            self._dir_mtime = mtime
        return self._peers

    def _forget(self, peer: str) -> None:
        with contextlib.suppress(OSError):
            os.unlink(peer)  # nobody is bound to it any more: a member that died
        with contextlib.suppress(ValueError):
            self._peers.remove(peer)

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: Message, timeout: float | None = None) -> None:
        data = pack(msg, None if self._preserve else time.time())
        sendto = self._sock.sendto
        for peer in list(self._members()):
            try:
                sendto(data, peer)
            except (ConnectionRefusedError, FileNotFoundError):
                self._forget(peer)
            except BlockingIOError:
                self.dropped += 1  # the member's queue is full: it loses this frame
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ENOENT, errno.ENOTSOCK):
                    self._forget(peer)
                elif exc.errno in (errno.EAGAIN, errno.ENOBUFS):
                    self.dropped += 1
                else:
                    raise can.CanOperationError(f"swinghil send to {peer}: {exc}") from None
        if self._own:
            own = unpack(data, self._name)
            if own is not None:
                own.is_rx = False
                self._own_queue.append(own)

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        """The next frame that passes the filters (they are applied here, so that
        ``recv(timeout=0)`` returns None only when nothing of ours is queued)."""
        if self._own_queue:
            return self._own_queue.popleft(), False
        sock = self._sock
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                data = sock.recv(4096)
            except BlockingIOError:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0.0:
                    return None, True
                try:
                    ready, _, _ = select.select([sock], [], [], remaining)
                except (OSError, ValueError):  # closed while waiting
                    return None, True
                if not ready:
                    return None, True
                continue
            except OSError:
                return None, True
            msg = unpack(data, self._name)
            if msg is not None and self._matches_filters(msg):
                return msg, True

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        with contextlib.suppress(OSError):
            self._sock.close()
        with contextlib.suppress(OSError):
            os.unlink(self._path)
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        root = bus_root()
        try:
            _own_folder(root, create=False)
            names = sorted(p.name for p in root.iterdir() if p.is_dir())
        except (OSError, can.CanInitializationError):
            return []
        return [AutoDetectedConfig(interface="swinghil", channel=n) for n in names]
