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
then ``<channel>/``, both created with mode 0700), and keeps one socket connected to each
other member; a send is one non-blocking ``send`` per member. No network, no port, nothing
leaves the machine.

Bursts: the kernel queues at most ``net.unix.max_dgram_qlen`` datagrams (10 by default) for
one receiving socket, fewer than a DAQ list's DTOs of one tick, a block-mode UPLOAD or a BAM.
A frame a member's full queue refuses is kept in the sender's *backlog* of that member (at
most :data:`BACKLOG_FRAMES`, in order: while a backlog holds frames every new one for that
member joins it), and the bus's flush thread sends the backlog as the member reads (it
waits in ``poll`` for the connected socket to become writable, which the kernel signals when
the member takes a datagram). So a member that reads at its own pace loses nothing of a
burst, the frames arrive in the order sent, and ``send`` never waits: a member whose backlog
is full loses the frame, counted in :attr:`SwingHilBus.dropped`.

Filters: a member's receive filters (python-can's ``can_filters``, :meth:`set_filters`) are
applied where it reads, and also published beside its socket (``<socket>.filters``, JSON), so
that senders skip it for frames it would drop: a plant emulator that takes only VALVE_CMD is
not sent a DAQ list's DTOs, which would fill its queue and hold its VALVE_CMD in the backlog
behind them (as a CAN controller's acceptance filter keeps them off a real node's queue).

Members: the channel folder holds a member counter, ``.members`` (8 bytes, mode 0600), that
each new member increments (under ``flock``) once its socket is bound, and again whenever it
publishes new filters. Every member maps it
into memory and compares it at each send with the value it last listed the folder at, a
memory read and no system call (a ``stat`` of the folder per frame would be one in every
200 Hz tick): a member that joined is sent to from the next frame on. A member that left or
died is found by its connected socket: the send says nobody is there (a member that died
leaves its socket file; the first connect or send that finds nobody behind it removes it).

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
import fcntl
import json
import mmap
import os
import re
import select
import socket
import stat
import struct
import tempfile
import threading
import time
import uuid
import weakref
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
#: frames kept for one member whose socket queue is full, at most (the module docstring):
#: room for a BAM (255 packets, J1939-21), a block-mode UPLOAD (37 packets) and 100 ticks of
#: a DAQ list of all 17 measurement objects (17 DTOs a tick) together
BACKLOG_FRAMES = 4096
#: the member counter's file in the channel folder (module docstring)
MEMBERS_FILE = ".members"
#: what a member's published receive filters file adds to its socket's name
FILTERS_SUFFIX = ".filters"
_COUNTER = struct.Struct("<Q")  #: the member counter: u64, little-endian
#: [ms] the flush thread's poll of the backlogged members' sockets: the kernel wakes it when a
#: member reads; the timeout is a fallback for kernels that do not signal it
_FLUSH_POLL_MS = 100
#: [s] how long :meth:`SwingHilBus.shutdown` lets members take their backlog without progress
_SHUTDOWN_FLUSH_S = 0.1
#: errors of a send or connect that mean nobody is bound to the member's socket any more
_GONE = (errno.ECONNREFUSED, errno.ENOENT, errno.ENOTSOCK, errno.ECONNRESET, errno.ENOTCONN,
         errno.EDESTADDRREQ)
#: errors that mean the member's queue (or this socket's send buffer) is full for now
_FULL = (errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS)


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


def _count_up(path: Path, keep_map: bool = False) -> mmap.mmap | None:
    """Increment the channel's member counter at ``path`` (created, mode 0600, if missing;
    ``flock`` keeps two members from one value); with ``keep_map`` map it for reading."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), SOCKET_MODE)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            old = os.pread(fd, _COUNTER.size, 0)
            count = _COUNTER.unpack(old)[0] if len(old) == _COUNTER.size else 0
            os.pwrite(fd, _COUNTER.pack((count + 1) % (1 << 64)), 0)
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
        return mmap.mmap(fd, _COUNTER.size, mmap.MAP_SHARED, mmap.PROT_READ) if keep_map \
            else None
    finally:
        os.close(fd)


def _join(path: Path) -> mmap.mmap:
    """Count a new member at the member counter ``path``; the counter mapped for reading."""
    counter = _count_up(path, keep_map=True)
    assert counter is not None
    return counter


def _remove(sock_path: str) -> None:
    """Remove a member's socket file and its published filters (either may be gone)."""
    for path in (sock_path, sock_path + FILTERS_SUFFIX):
        with contextlib.suppress(OSError):
            os.unlink(path)


def _flush_loop(ref: weakref.ref[SwingHilBus], wake_r: int) -> None:
    """The flush thread: send the backlogs as their members read (module docstring); it
    waits in one poll for its wake-up pipe ``wake_r`` and the full members' sockets."""
    poller = select.poll()
    poller.register(wake_r, select.POLLIN)
    while True:
        bus = ref()
        if bus is None or bus._closing:
            return
        fds = bus._flush_once()
        del bus  # not held while waiting
        for fd in fds:
            poller.register(fd, select.POLLOUT)
        with contextlib.suppress(OSError, ValueError):  # a socket closed: look again
            poller.poll(_FLUSH_POLL_MS if fds else None)
        for fd in fds:
            with contextlib.suppress(KeyError, ValueError, OSError):
                poller.unregister(fd)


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


class _Peer:
    """Another member: a non-blocking socket connected to its socket file, and the frames
    its full queue has not taken yet (oldest first)."""

    __slots__ = ("backlog", "filters", "path", "sock")

    def __init__(self, path: str) -> None:
        self.path = path
        #: its published receive filters, (can_id, can_mask, extended or None) each; None:
        #: it takes every frame
        self.filters: tuple[tuple[int, int, bool | None], ...] | None = None
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.connect(path)
        except OSError:
            self.sock.close()
            raise
        self.backlog: collections.deque[bytes] = collections.deque()

    def read_filters(self) -> None:
        """Read the member's published filters (none, or unreadable: it takes everything)."""
        try:
            raw = json.loads(Path(self.path + FILTERS_SUFFIX).read_text(encoding="utf-8"))
            self.filters = tuple((int(f[0]), int(f[1]), None if f[2] is None else bool(f[2]))
                                 for f in raw) or None
        except (OSError, ValueError, TypeError, IndexError, KeyError):
            self.filters = None

    def takes(self, arbitration_id: int, extended: bool) -> bool:
        """Whether a frame passes the member's filters (python-can's rule)."""
        filters = self.filters
        if filters is None:
            return True
        for can_id, can_mask, ext in filters:
            if ext is not None and ext != extended:
                continue
            if (arbitration_id ^ can_id) & can_mask == 0:
                return True
        return False

    def flush(self) -> bool:
        """Send the backlog until the member's queue is full; False if the member is gone."""
        backlog, send = self.backlog, self.sock.send
        while backlog:
            try:
                send(backlog[0])
            except BlockingIOError:
                return True
            except OSError as exc:
                if exc.errno in _GONE:
                    return False
                if exc.errno in _FULL:
                    return True
                # anything else is this frame's fault (as the sender's send would have
                # raised it): it is dropped so that the rest can go
            backlog.popleft()
        return True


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
        backlog_frames: frames kept for one member whose queue is full, at most
            (:data:`BACKLOG_FRAMES`; the module docstring).
    """

    def __init__(self, channel: Any = "default", receive_own_messages: bool = False,
                 can_filters: Any = None, bus_dir: str | Path | None = None,
                 preserve_timestamps: bool = False, backlog_frames: int = BACKLOG_FRAMES,
                 **kwargs: Any) -> None:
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
        self._backlog_max = max(0, int(backlog_frames))
        self._peers: dict[str, _Peer] = {}
        self._members_seen = b""  #: the member counter when the folder was last listed
        self._lock = threading.Lock()  # the peers and their backlogs: senders and flusher
        # the flush thread's wake-up: a byte when a backlog starts (a pipe, so that the
        # thread waits in one poll for it and for the backlogged members' sockets)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._woken = False  #: a wake-up byte is in the pipe (not yet read by the thread)
        self._closing = False
        self.dropped = 0  #: frames a member could not take (its queue and backlog were full)
        self.channel_info = f"swinghil channel {name} ({self._dir})"
        self._name = name
        try:
            self._counter = _join(self._dir / MEMBERS_FILE)
        except OSError as exc:
            self._sock.close()
            with contextlib.suppress(OSError):
                os.unlink(self._path)
            raise can.CanInitializationError(
                f"swinghil channel {name!r}: cannot use {self._dir / MEMBERS_FILE}: "
                f"{exc.strerror}; remove it and start again") from None
        super().__init__(channel=name, can_filters=can_filters, **kwargs)
        # the thread holds the bus weakly: a bus nobody shuts down is still collected (and
        # shut down by python-can's __del__), as before it had a thread
        self._flusher = threading.Thread(target=_flush_loop,
                                         args=(weakref.ref(self), self._wake_r), daemon=True,
                                         name=f"swinghil-flush-{name}")
        self._flusher.start()

    # ------------------------------------------------------------------ members
    def _refresh(self, seen: bytes) -> None:
        """List the folder (the member counter reads ``seen``): connect to new members, drop
        those whose file went. Under the lock."""
        self._members_seen = seen
        own = self._path.name
        try:
            names = {str(self._dir / f) for f in os.listdir(self._dir)
                     if f.endswith(".sock") and f != own}
        except OSError:
            return
        for path in [p for p in self._peers if p not in names]:  # left: its file is gone
            self._peers.pop(path).sock.close()
        for path in names - self._peers.keys():
            try:
                self._peers[path] = _Peer(path)
            except OSError as exc:
                if exc.errno in _GONE:
                    _remove(path)  # nobody is bound to it any more: a member that died
        for peer in self._peers.values():  # a member that set new filters counted up too
            peer.read_filters()

    def _forget(self, peer: _Peer) -> None:
        """``peer`` is gone (nobody behind its socket file): close, remove. Under the lock."""
        _remove(peer.path)  # nobody is bound to it any more: a member that died
        peer.sock.close()
        self._peers.pop(peer.path, None)

    def _put(self, peer: _Peer, data: bytes) -> bool:
        """``data`` to ``peer``, or into its backlog (a full backlog drops it, counted);
        False if the member is gone. Under the lock."""
        backlog = peer.backlog
        if not backlog:
            try:
                peer.sock.send(data)
                return True
            except BlockingIOError:
                pass
            except OSError as exc:
                if exc.errno not in _FULL:
                    if exc.errno in _GONE:
                        return False
                    raise can.CanOperationError(f"swinghil send to {peer.path}: {exc}"
                                                ) from None
            self._wake()
        if len(backlog) < self._backlog_max:
            backlog.append(data)
        else:
            self.dropped += 1  # the member reads too slowly even for the backlog
        return True

    def _wake(self) -> None:
        """Wake the flush thread (one byte in its pipe until it reads it)."""
        if not self._woken:
            self._woken = True
            with contextlib.suppress(OSError):  # full: a byte is there already
                os.write(self._wake_w, b"!")

    def _flush_once(self) -> list[int]:
        """One pass of the flush thread: every backlog sent as far as its member takes it;
        the sockets of the members whose queue is still full."""
        with self._lock:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 64)
            self._woken = False
            waiting = [p for p in list(self._peers.values()) if p.backlog]
            for peer in waiting:
                if not peer.flush():
                    self._forget(peer)
            return [p.sock.fileno() for p in waiting if p.backlog and p.path in self._peers]

    def backlog(self) -> int:
        """Frames waiting in this member's backlogs for members whose queue is full."""
        with self._lock:
            return sum(len(p.backlog) for p in self._peers.values())

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: Message, timeout: float | None = None) -> None:
        data = pack(msg, None if self._preserve else time.time())
        with self._lock:
            seen = self._counter[:_COUNTER.size]
            if seen != self._members_seen:
                self._refresh(seen)
            arb, ext = msg.arbitration_id, msg.is_extended_id
            gone = [peer for peer in self._peers.values()
                    if peer.takes(arb, ext) and not self._put(peer, data)]
            for peer in gone:
                self._forget(peer)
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

    def _apply_filters(self, filters: Any) -> None:
        """Publish the receive filters beside the socket (module docstring; they are
        applied in :meth:`_recv_internal` too) and count up the member counter, so that
        senders read them at their next send."""
        published = self._path.with_name(self._path.name + FILTERS_SUFFIX)
        rows = [[int(f["can_id"]), int(f["can_mask"]),
                 None if "extended" not in f else bool(f["extended"])] for f in filters or ()]
        try:
            if rows:
                tmp = published.with_name(published.name + ".tmp")
                tmp.write_text(json.dumps(rows), encoding="utf-8")
                os.chmod(tmp, SOCKET_MODE)
                os.replace(tmp, published)
            else:
                try:
                    os.unlink(published)
                except FileNotFoundError:
                    return  # none published before, none now: nothing for senders to read
            _count_up(self._dir / MEMBERS_FILE)
        except OSError:
            pass  # not published: senders send everything, the filters here still apply

    def shutdown(self) -> None:
        """Leave the bus; members that are reading get their backlog first, as long as
        they keep taking it (:data:`_SHUTDOWN_FLUSH_S` without progress ends the wait)."""
        if self._is_shutdown:
            return
        left, since = self.backlog(), time.monotonic()
        while left and time.monotonic() - since < _SHUTDOWN_FLUSH_S:
            time.sleep(_SHUTDOWN_FLUSH_S / 20)
            now_left = self.backlog()
            if now_left < left:
                left, since = now_left, time.monotonic()
        self._closing = True
        with self._lock:
            self._woken = False
            self._wake()
        if threading.current_thread() is not self._flusher:  # (__del__ may run on it)
            self._flusher.join(timeout=1.0)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        with self._lock:
            self.dropped += sum(len(p.backlog) for p in self._peers.values())
            for peer in self._peers.values():
                peer.sock.close()
            self._peers.clear()
        with contextlib.suppress(OSError):
            self._sock.close()
        _remove(str(self._path))
        with contextlib.suppress(OSError, ValueError, BufferError):
            self._counter.close()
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
