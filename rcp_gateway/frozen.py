"""Frozen dataclasses made on the hot paths by filling a new instance's __dict__.

A frozen dataclass' generated __init__ stores each field through object.__setattr__, several
times the cost of a dict store. The objects made per frame or per cycle (a decoded `Frame`,
`EscInputs`, `EscCommand`, `AllocationResult`) are built instead as `object.__new__(cls)` with
their fields put into `__dict__` in the declared order: the same value, equal, hashed,
printed and pickled alike, and still frozen. That holds only while `__init__` does nothing
else, which `dict_fill_is_init` checks once, at import; where it does not hold, the callers
use the constructor.
"""
from __future__ import annotations

from dataclasses import fields, is_dataclass


def dict_fill_is_init(cls: type, names: tuple[str, ...]) -> bool:
    """True if filling a new instance's __dict__ with `names`, in this order, makes what
    cls(...) makes: a dataclass without __post_init__ or __slots__ whose fields are exactly
    `names` in this order, each set by __init__ (no init=False field left to a default)."""
    if not is_dataclass(cls) or hasattr(cls, "__post_init__") or hasattr(cls, "__slots__"):
        return False
    fs = fields(cls)
    return tuple(f.name for f in fs) == tuple(names) and all(f.init for f in fs)
