"""Network addresses written as text: ``host:port`` and whether a host is this machine.

One parser for every address hil reads (a Zenoh endpoint's address part, the dashboard's
``--listen``, the Dask scheduler's ``tcp://HOST:PORT``): a host name or an IPv4 address, or an
IPv6 address in brackets (``[::1]:7447``, as in a URL), then ``:`` and a decimal port.
"""

from __future__ import annotations

import ipaddress
import re

PORT_MAX = 65535  #: the largest TCP/UDP port number
#: a host name (RFC 1123 letters, digits, hyphens and dots; underscores as some resolvers allow)
#: or a dotted IPv4 address
_HOST_NAME = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9_.-]*[A-Za-z0-9_.])?")


class AddressError(ValueError):
    """Text that is not ``host:port`` (the message says what was expected)."""

    user_error = True


def parse_host_port(text: str, example: str = "127.0.0.1:7447") -> tuple[str, int]:
    """``"127.0.0.1:8050"`` / ``"[::1]:7447"`` / ``"localhost:0"`` -> (host, port), the host
    of a bracketed IPv6 address without its brackets; port 0..65535 (0: "any free port" where
    the caller allows it). An :class:`AddressError` otherwise, naming ``text`` and showing
    ``example``."""
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise AddressError(f"{text!r}: an IPv6 address is written [addr]:port, "
                               "e.g. [::1]:7447")
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise AddressError(f"{text!r}: {host!r} in brackets is not an IPv6 address") from None
        port_s = rest[1:]
    else:
        host, sep, port_s = text.rpartition(":")
        if ":" in host:
            raise AddressError(f"{text!r}: an IPv6 address is written [addr]:port, "
                               "e.g. [::1]:7447")
        if not sep or not host:
            raise AddressError(f"{text!r}: expected host:port, e.g. {example}")
        if _HOST_NAME.fullmatch(host) is None:
            raise AddressError(f"{text!r}: {host!r} is not a host name or an IP address")
    if not (port_s.isascii() and port_s.isdigit()):
        raise AddressError(f"{text!r}: port {port_s!r} is not a number (host:port, "
                           f"e.g. {example})")
    port = int(port_s)
    if port > PORT_MAX:
        raise AddressError(f"{text!r}: port {port} is outside 0..{PORT_MAX}")
    return host, port


def is_loopback_host(host: str) -> bool:
    """True if ``host`` is ``localhost`` or a loopback address (127.0.0.0/8, ::1); a host name
    other than localhost may resolve anywhere, so it is not."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
