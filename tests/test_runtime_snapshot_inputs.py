"""SensorSnapshot.inputs() fills EscInputs' __dict__ in one go instead of calling its frozen
__init__ (runtime/snapshot.py, _esc_inputs): the value must be the one __init__ builds."""
import copy
import math
import pickle

from rcp_gateway.algorithms.interface import EscInputs
from rcp_gateway.runtime.snapshot import SensorSnapshot, _esc_inputs
from rcp_gateway.wire.codec import Codec


def _same(a: EscInputs, b: EscInputs) -> None:
    assert type(a) is type(b) is EscInputs
    assert list(vars(a).items()) == list(vars(b).items())     # the fields, in the same order
    assert a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert pickle.dumps(a) == pickle.dumps(b)                # byte for byte
    assert repr(pickle.loads(pickle.dumps(a))) == repr(pickle.loads(pickle.dumps(b)))
    assert repr(copy.deepcopy(a)) == repr(copy.deepcopy(b))


def test_inputs_are_the_value_the_dataclass_builds():
    snap = SensorSnapshot(Codec())
    for now in (0.0, 1.0):                       # everything stale, NaN: the faults named
        got = snap.inputs(now)
        _same(got, EscInputs(**vars(got)))
        assert got.faults and math.isnan(got.yaw_rate)


def test_esc_inputs_is_frozen_and_complete():
    kw = dict(steering_wheel_angle=0.1, yaw_rate=-0.0, lateral_accel=1.0, longitudinal_accel=math.nan,
              wheel_speed=(1.0, 2.0, 3.0, 4.0), lateral_force=None, longitudinal_force=None, normal_force=None,
              wheel_pressure_bar=(0.0,) * 4, steering_wheel_rate=None, faults=frozenset({"yaw_rate_stale"}))
    fast = _esc_inputs(dict(kw))
    _same(fast, EscInputs(**kw))
    try:
        fast.yaw_rate = 1.0
    except AttributeError:
        pass
    else:
        raise AssertionError("EscInputs built by _esc_inputs must stay immutable")
