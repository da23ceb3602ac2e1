"""str() of a bus fault (wire/faults.Fault) and of a sensor fault (sim_plant/sensors.SensorFault)
is a spec that parses back to the same fault, every float exactly (was `:g`: six digits, so
`offset:yaw_rate:5deg/s@2.0` printed as `offset:yaw_rate:0.0872665@2`, another fault)."""
from __future__ import annotations

import math

from hypothesis import given, settings, strategies as st

from rcp_gateway.wire.faults import KINDS, Fault, parse_fault
from sim_plant.sensors import MEASUREMENT_NAMES, SENSOR_FAULT_KINDS, SensorFault, parse_sensor_fault

# any finite float of the range, subnormals and -0.0 included (what repr must carry)
_start = st.floats(min_value=0.0, max_value=1e18, allow_nan=False, allow_infinity=False)
_ids = st.one_of(st.none(), st.frozensets(st.integers(0, 0x7FF), min_size=1, max_size=4))
_probability = st.one_of(st.just(1.0), st.floats(min_value=0.0, max_value=1.0, exclude_min=True))


@st.composite
def _window(draw, open_end_only=False):
    start = draw(_start)
    if open_end_only or draw(st.booleans()):
        return start, math.inf
    end = draw(st.floats(min_value=start, max_value=2e18, exclude_min=True, allow_infinity=False))
    return start, end


@st.composite
def faults(draw):
    kind = draw(st.sampled_from(KINDS))
    start, end = draw(_window(open_end_only=kind == "stop"))
    kw = {"ids": draw(_ids), "start": start, "end": end, "probability": draw(_probability)}
    if kind == "delay":
        kw["delay"] = draw(st.floats(min_value=0.0, max_value=10.0, exclude_min=True))
    elif kind == "corrupt":
        kw["corrupt"] = mode = draw(st.sampled_from(("bits", "bit", "dlc")))
        if mode == "bits":
            kw["bits"] = draw(st.integers(1, 64))
        elif mode == "bit":
            kw["bit"] = draw(st.integers(0, 63))
    elif kind == "flood":
        kw["ids"] = frozenset({draw(st.integers(0, 0x7FF))})
        kw["rate"] = draw(st.floats(min_value=0.0, max_value=20_000.0, exclude_min=True))
        kw["data"] = draw(st.binary(max_size=8))
    return Fault(kind, **kw)


@st.composite
def sensor_faults(draw):
    kind = draw(st.sampled_from(SENSOR_FAULT_KINDS))
    value = draw(st.floats(allow_nan=False, allow_infinity=False))
    if kind == "stuck" and draw(st.booleans()):
        value = None
    start, end = draw(_window())
    return SensorFault(kind, draw(st.sampled_from(MEASUREMENT_NAMES)), value, start, end)


@settings(max_examples=600, deadline=None, derandomize=True)
@given(faults())
def test_every_bus_fault_parses_back_from_its_str(f):
    back = parse_fault(str(f))
    assert back == f, (str(f), back)
    for name in ("start", "end", "probability", "delay", "rate"):
        assert repr(getattr(back, name)) == repr(getattr(f, name)) or getattr(f, name) == 0.0, (name, str(f))


@settings(max_examples=600, deadline=None, derandomize=True)
@given(sensor_faults())
def test_every_sensor_fault_parses_back_from_its_str(f):
    back = parse_sensor_fault(str(f))
    assert back == f, (str(f), back)
    if f.value is not None:      # the sign of a zero offset too
        assert repr(back.value) == repr(f.value), str(f)


def test_the_cases_of_the_report_and_what_printed_before_prints_the_same():
    f = parse_sensor_fault("offset:yaw_rate:5deg/s@2.0")
    assert str(f) == "offset:yaw_rate:0.08726646259971647@2" and parse_sensor_fault(str(f)) == f
    d = parse_fault("delay:0x0D0:12.3456789ms@1")
    assert str(d) == "delay:0x0D0:0.0123456789s@1" and parse_fault(str(d)) == d
    # what :g already carried exactly prints as before (fault summaries, the JSON's specs)
    for spec in ("drop:0x0D0@2-2.5", "stop:0x0D0@2", "delay:0x0D0:0.015s@2-2.5", "duplicate:0x0D0:p=0.3@2-2.5",
                 "corrupt:0x0D0:bit=60@2-2.5", "flood:0x000:2000/s@1-1.5", "reorder:*", "corrupt:0x0C0,0x0D0:dlc"):
        assert str(parse_fault(spec)) == spec
    for spec in ("stuck:steering_wheel_angle@1-3", "offset:yaw_rate:0.1@2", "stuck:yaw_rate:0@0"):
        assert str(parse_sensor_fault(spec)) == spec
    # a window in exponent notation (1e-05-2 would split at the exponent's "-") and -0.0
    tiny = Fault("drop", start=1e-05, end=2.0)
    assert str(tiny) == "drop:*@0.00001-2" and parse_fault(str(tiny)) == tiny
    assert str(Fault("drop", start=-0.0, end=1.0)) == "drop:*@0-1"
    assert str(SensorFault("offset", "yaw_rate", 1e-300, 1e-7)) == "offset:yaw_rate:1e-300@0.0000001"
