"""Opening a python-can bus with one clear message when it cannot be opened, and the
lockstep wait on a bus (the controller's for a sensor set, the plant's for a valve command)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import can

#: interfaces whose receive filters act before recv() returns (kernel or interface loop)
FILTERING_INTERFACES = frozenset({"socketcan", "swinghil"})


class BusError(RuntimeError):
    """The CAN interface/channel could not be opened (message says what to do)."""

    user_error = True


def _hint(interface: str, channel: str) -> str:
    if interface == "socketcan":
        return (
            f"create it with: sudo ip link add dev {channel} type vcan && "
            f"sudo ip link set up {channel}  (a real controller: sudo ip link set {channel} "
            "type can bitrate 500000 up); on a machine without SocketCAN use "
            "--interface virtual (one process) or --interface remote (python-can-remote)"
        )
    if interface == "remote":
        return (
            "start a python-can-remote server first, bound to loopback, e.g. "
            f"python -m can_remote -i virtual -c {channel or 'bus0'} -H 127.0.0.1 -p 54701, "
            "then pass --channel 127.0.0.1:54701"
        )
    if interface == "swinghil":
        return ("swinghil keeps one folder per channel under $SWINGHIL_BUS_DIR, else "
                "$XDG_RUNTIME_DIR/swing-hil-bus, else the temp folder's swing-hil-bus-<uid>")
    return f"check --interface (one of: {', '.join(sorted(can.VALID_INTERFACES))}) and --channel"


def open_bus(
    interface: str,
    channel: str,
    can_filters: Sequence[dict] | None = None,
    receive_own_messages: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open ``interface``/``channel``; ``can_filters`` are installed where they filter before
    a frame reaches the reader: in the kernel (SocketCAN) or in the interface's own receive
    loop (``swinghil``). Other interfaces get none: python-can's software filtering makes
    ``recv(timeout=0)`` return None at the first foreign frame even when frames of ours are
    still queued (found under a bus flood: the service's drain stopped early and used every
    set a period late), so there the receivers drop foreign identifiers themselves (counted
    as ``unknown_id``). SocketCAN opens :class:`~hil.can.timestamps.StampedSocketcanBus`
    (hardware receive stamps where the interface has them, non-blocking sends)."""
    if interface not in can.VALID_INTERFACES:
        allowed = ", ".join(sorted(can.VALID_INTERFACES))
        raise BusError(f"unknown CAN interface {interface!r}; allowed: {allowed}")
    try:
        filters = list(can_filters or []) if interface in FILTERING_INTERFACES else []
        if interface == "socketcan":  # the best receive stamps, sends that never block
            from hil.can.timestamps import StampedSocketcanBus

            return StampedSocketcanBus(channel, can_filters=filters or None,
                                       receive_own_messages=receive_own_messages, **kwargs)
        return can.Bus(
            interface=interface, channel=channel, can_filters=filters or None,
            receive_own_messages=receive_own_messages, **kwargs,
        )
    except (OSError, can.CanError, ValueError, ImportError, ConnectionError) as exc:
        raise BusError(
            f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}. "
            + _hint(interface, channel)
        ) from None


def recv_until(bus: can.BusABC, accept: Callable[[can.Message], bool],
               timeout_s: float) -> bool:
    """Lockstep: hand each frame received on ``bus`` to ``accept`` until it returns True
    (True), or until ``timeout_s`` [s] of wall time (``time.monotonic``) have passed without
    that (False). Frames ``accept`` does not want are consumed."""
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return False
        msg = bus.recv(timeout=remaining)
        if msg is None:
            return False
        if accept(msg):
            return True


def id_filters(frame_ids: Sequence[int]) -> list[dict]:
    """Exact-match filters for 29-bit identifiers (python-can ``can_filters`` format)."""
    return [
        {"can_id": fid, "can_mask": 0x1FFFFFFF, "extended": True} for fid in frame_ids
    ]
