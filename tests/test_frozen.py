"""rcp_gateway.frozen: when filling a new instance's __dict__ is what a frozen dataclass'
__init__ does, and the objects the hot paths build that way equal their constructors'."""
from __future__ import annotations

import pickle
from dataclasses import dataclass, field

from rcp_gateway.frozen import dict_fill_is_init


@dataclass(frozen=True)
class Plain:
    a: float
    b: tuple = ()


@dataclass(frozen=True)
class PostInit:
    a: float

    def __post_init__(self):
        object.__setattr__(self, "a", float(self.a))


@dataclass(frozen=True, slots=True)
class Slotted:
    a: float


@dataclass(frozen=True)
class Derived:
    a: float
    b: float = field(init=False, default=0.0)


class NotADataclass:
    a = 1.0


def test_plain_frozen_dataclass_with_its_fields_in_order():
    assert dict_fill_is_init(Plain, ("a", "b"))
    p = object.__new__(Plain)
    p.__dict__.update({"a": 1.0, "b": (2,)})
    q = Plain(1.0, (2,))
    assert p == q and hash(p) == hash(q) and repr(p) == repr(q)
    assert pickle.loads(pickle.dumps(p)) == q


def test_anything_init_would_do_besides_storing_the_fields_says_no():
    assert not dict_fill_is_init(PostInit, ("a",))
    assert not dict_fill_is_init(Slotted, ("a",))
    assert not dict_fill_is_init(Derived, ("a", "b"))
    assert not dict_fill_is_init(NotADataclass, ("a",))


def test_other_fields_or_another_order_says_no():
    assert not dict_fill_is_init(Plain, ("b", "a"))
    assert not dict_fill_is_init(Plain, ("a",))
    assert not dict_fill_is_init(Plain, ("a", "b", "c"))


def test_the_hot_paths_build_the_same_objects_as_the_constructors():
    from rcp_gateway.algorithms import allocation, interface
    from rcp_gateway.runtime import snapshot
    from rcp_gateway.wire import codec

    assert codec._PLAIN_FRAME and snapshot._PLAIN_INIT and interface._PLAIN_COMMAND_INIT and allocation._RESULT_PLAIN
    f = codec._frame("WHL_SPD", 0x2A1, {"x": 1.0}, 2.5)
    assert f == codec.Frame("WHL_SPD", 0x2A1, {"x": 1.0}, 2.5) and repr(f) == repr(codec.Frame("WHL_SPD", 0x2A1, {"x": 1.0}, 2.5))
    r = allocation._result([1.0, 2.0, 3.0, 4.0], 5.0, 6.0, [0.0] * 4, [9.0] * 4, "solved", 7)
    assert r == allocation.AllocationResult((1.0, 2.0, 3.0, 4.0), 5.0, 6.0, (0.0,) * 4, (9.0,) * 4, "solved", 7)
    c = interface.command((0.0,) * 4, 0, False, 0, 0.0, "", {})
    assert c == interface.EscCommand((0.0,) * 4, 0, False, 0, 0.0, "", {})
