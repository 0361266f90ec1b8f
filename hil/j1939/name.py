"""The 64-bit J1939 NAME (J1939-81, "NAME"): the node's identity in the address claim.

Bit layout, least significant first: identity number (21 bits), manufacturer code (11),
ECU instance (3), function instance (5), function (8), a reserved bit, vehicle system (7),
vehicle system instance (4), industry group (3), arbitrary address capable (1). On the bus it
is the 8 data bytes of Address Claimed, little endian. Of two nodes claiming one address the
one with the numerically lower NAME wins.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["J1939Name"]

#: (field, bit position, width) of the NAME (J1939-81, "NAME")
_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
)
_ARBITRARY_BIT = 63  #: arbitrary address capable (J1939-81)
NAME_BYTES = 8  #: the NAME's length on the bus [bytes]


@dataclass(frozen=True)
class J1939Name:
    """One node's NAME; every field range-checked on construction (ValueError)."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: bool = False

    def __post_init__(self) -> None:
        for field, _pos, width in _FIELDS:
            v = getattr(self, field)
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v < (1 << width):
                raise ValueError(f"J1939 NAME: {field} = {v!r} is not an integer in "
                                 f"0..{(1 << width) - 1} ({width} bits, J1939-81)")

    def to_int(self) -> int:
        """The NAME as a 64-bit integer (lower = higher claim priority)."""
        x = 0
        for field, pos, _width in _FIELDS:
            x |= getattr(self, field) << pos
        if self.arbitrary_address_capable:
            x |= 1 << _ARBITRARY_BIT
        return x

    def to_bytes(self) -> bytes:
        """The 8 data bytes of Address Claimed (little endian)."""
        return self.to_int().to_bytes(NAME_BYTES, "little")

    @classmethod
    def from_int(cls, x: int) -> J1939Name:
        """The NAME of a 64-bit integer (the reserved bit is ignored)."""
        if not 0 <= x < (1 << 64):
            raise ValueError(f"J1939 NAME: {x!r} is not a 64-bit unsigned integer")
        fields = {f: (x >> pos) & ((1 << width) - 1) for f, pos, width in _FIELDS}
        return cls(**fields, arbitrary_address_capable=bool(x >> _ARBITRARY_BIT & 1))

    @classmethod
    def from_bytes(cls, b: bytes | bytearray) -> J1939Name:
        """The NAME of Address Claimed's 8 data bytes (ValueError on another length)."""
        if len(b) != NAME_BYTES:
            raise ValueError(f"J1939 NAME: {len(b)} bytes, expected {NAME_BYTES}")
        return cls.from_int(int.from_bytes(bytes(b), "little"))
