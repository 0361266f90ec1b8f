"""purekit.records.fast_constructor gives real instances of the frozen slots dataclass."""

from __future__ import annotations

import dataclasses
import pickle
from dataclasses import dataclass

import pytest

from purekit.records import fast_constructor


@dataclass(frozen=True, slots=True)
class Rec:
    a: float
    b: tuple[float, float]


def test_equal_to_the_dataclass_and_frozen() -> None:
    new = fast_constructor(Rec)
    r = new(1.0, (2.0, 3.0))
    assert type(r) is Rec and r == Rec(1.0, (2.0, 3.0)) and hash(r) == hash(Rec(1.0, (2.0, 3.0)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.a = 2.0  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(r)) == r


def test_refuses_a_class_without_slots() -> None:
    @dataclass(frozen=True)
    class NoSlots:
        a: float

    with pytest.raises(TypeError, match="NoSlots: fast_constructor needs a slots dataclass"):
        fast_constructor(NoSlots)
