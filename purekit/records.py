"""Fast construction of the frozen per-step records (controller outputs, plant truth, sensor
readings, the batch loop's rows)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any


def fast_constructor(cls: type) -> Callable[..., Any]:
    """A positional constructor for the frozen slots dataclass ``cls``, ~4x faster than its
    ``__init__`` (which sets every field through ``object.__setattr__``): the fields are
    stored on a mutable twin with the same slots, which then takes ``cls`` as its class (the
    same memory layout, so the result *is* a ``cls`` instance: equal, hashable, frozen and
    picklable like one made by ``cls(...)``). A class that is not a slots dataclass (whose
    slots are its fields, in order) raises TypeError."""
    names = [f.name for f in dataclasses.fields(cls)]
    if tuple(names) != tuple(getattr(cls, "__slots__", ())):
        raise TypeError(f"{cls.__name__}: fast_constructor needs a slots dataclass")
    twin = type(f"_{cls.__name__}Builder", (), {"__slots__": tuple(names)})
    src = (f"def new({', '.join(names)}):\n    o = _twin()\n"
           + "".join(f"    o.{n} = {n}\n" for n in names)
           + "    o.__class__ = _cls\n    return o\n")
    ns: dict[str, Any] = {"_twin": twin, "_cls": cls}
    exec(src, ns)
    new: Callable[..., Any] = ns["new"]
    new.__doc__ = f"``{cls.__name__}(*fields)``, positional, fast"
    return new
