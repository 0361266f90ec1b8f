"""The one host:port parser (hil/common/netaddr.py): what it accepts, and one clear line for
what it does not."""

from __future__ import annotations

import pytest

from hil.common.netaddr import AddressError, is_loopback_host, parse_host_port


@pytest.mark.parametrize(("text", "want"), [
    ("127.0.0.1:8050", ("127.0.0.1", 8050)), ("[::1]:0", ("::1", 0)),
    ("localhost:80", ("localhost", 80)), ("[::1]:7447", ("::1", 7447)),
    ("0.0.0.0:65535", ("0.0.0.0", 65535)), ("gateway-1.local:7447", ("gateway-1.local", 7447)),
    ("[fe80::1%eth0]:7447", ("fe80::1%eth0", 7447)),
])
def test_listen_addresses(text: str, want: tuple[str, int]) -> None:
    assert parse_host_port(text) == want


@pytest.mark.parametrize("text", ["8050", ":8050", "127.0.0.1:x", "127.0.0.1:70000", "[::1]"])
def test_bad_listen_addresses(text: str) -> None:
    with pytest.raises(ValueError):
        parse_host_port(text)


@pytest.mark.parametrize(("text", "says"), [
    ("127.0.0.1", "'127.0.0.1': expected host:port, e.g. 127.0.0.1:7447"),
    (":7447", "':7447': expected host:port"),
    ("127.0.0.1:", "'127.0.0.1:': port '' is not a number"),
    ("127.0.0.1:7x", "port '7x' is not a number"),
    ("127.0.0.1:-1", "port '-1' is not a number"),
    ("127.0.0.1: 80", "port ' 80' is not a number"),
    ("127.0.0.1:65536", "'127.0.0.1:65536': port 65536 is outside 0..65535"),
    ("::1:7447", "'::1:7447': an IPv6 address is written [addr]:port, e.g. [::1]:7447"),
    ("[::1]", "'[::1]': an IPv6 address is written [addr]:port"),
    ("[::1]7447", "an IPv6 address is written [addr]:port"),
    ("[127.0.0.1]:7447", "'127.0.0.1' in brackets is not an IPv6 address"),
    ("[]:7447", "'' in brackets is not an IPv6 address"),
    ("a b:7447", "'a b' is not a host name or an IP address"),
    ("host/x:7447", "'host/x' is not a host name or an IP address"),
])
def test_a_bad_address_is_one_line_naming_it(text: str, says: str) -> None:
    with pytest.raises(AddressError) as info:
        parse_host_port(text)
    message = str(info.value)
    assert says in message and "\n" not in message, message
    assert info.value.user_error is True


def test_the_example_is_the_callers() -> None:
    with pytest.raises(AddressError, match=r"e\.g\. 127\.0\.0\.1:8050"):
        parse_host_port("8050", example="127.0.0.1:8050")


@pytest.mark.parametrize(("host", "loop"), [
    ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True), ("localhost", True),
    ("0.0.0.0", False), ("::", False), ("10.0.0.1", False), ("example.com", False),
    ("localhost.example.com", False),
])
def test_loopback_hosts(host: str, loop: bool) -> None:
    assert is_loopback_host(host) is loop
