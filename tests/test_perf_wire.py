"""Issue 14, fourth round: the wire's and the plant node's fast paths against the general code
they stand in for (same bytes, values, types, errors and counts; no timing here).

- the fused per-message functions (MessageLayout.compile_frames: decode with its checks and
  the Frame, encode with its CRC and the can.Message, the encode from a node's measurements)
  against the codec with every fast path off;
- the E2E CRC from per-position tables against the table walk;
- SimulatedClock's idle stand-in, CommandSourceMonitor.quiet and PlantNode.idle against the
  plain tick: the same runs, frame for frame.
"""
from __future__ import annotations

import copy
import os
import random
from dataclasses import replace

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.wire import codec as C
from rcp_gateway.wire.codec import Codec, FrameError
from rcp_gateway.wire.fuzz import FrameOracle
from sim_plant import node as N
from sim_plant.command_source import CommandSourceMonitor

from test_wire_lockstep_neutral import _same_run as _same   # truth, gateway arrays and JSON, bit for bit

FAST = Codec()
ORACLE = FrameOracle(FAST)
MESSAGES = FAST.db.messages


def _general() -> Codec:
    """The codec with every straight-line and fused function off (layouts kept)."""
    c = Codec()
    for name, spec in list(c._by_name.items()):
        plain = replace(spec, fast_decode=None, fast_encode=None, fast_frame=None, fast_message=None,
                        fast_message_from=None)
        c._by_name[name] = c._by_id[spec.frame_id] = plain
    return c


def _msg_fields(m: can.Message) -> list:
    fields = [f for f in can.Message.__slots__ if f != "__weakref__"]
    return [(f, type(getattr(m, f)), getattr(m, f)) for f in fields]


def _decoded(codec: Codec, call, *args):
    try:
        f = call(codec)(*args)
    except FrameError as err:
        return ("rejected", err.reason, str(err))
    assert type(f) is C.Frame
    return ("ok", f.name, f.frame_id, f.timestamp, type(f.values), [(k, v, type(v)) for k, v in f.values.items()])


def test_every_message_has_fused_functions():
    for m in MESSAGES:
        spec = FAST._by_name[m.name]
        assert spec.fast_frame is not None and spec.fast_message is not None and spec.fast_message_from is not None


@settings(max_examples=200, deadline=None)
@given(rng=st.randoms(use_true_random=False))
def test_fused_decode_equals_the_general_path(rng):
    # the oracle's frames: good ones, wrong DLC, unknown IDs, error / remote / extended / FD
    # frames, reserved bits, bad CRCs, out-of-range values
    fast, general = Codec(), _general()
    for _ in range(30):
        msg = ORACLE.any_frame(rng)
        a = _decoded(fast, lambda c: c.decode, msg)
        b = _decoded(general, lambda c: c.decode, msg)
        assert a == b
        raw = (msg.arbitration_id, bytes(msg.data), 2.5)
        assert _decoded(fast, lambda c: c.decode_raw, *raw) == _decoded(general, lambda c: c.decode_raw, *raw)
    assert fast.stats == general.stats


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fused_decode_of_protected_frames_with_their_crc_equals_the_general_path(data):
    # random payloads with the right CRC, so that the values behind it are decoded and
    # range-checked by both; a bytearray (can.Message's data) and bytes
    message = data.draw(st.sampled_from([m for m in MESSAGES if FAST._by_name[m.name].crc_byte is not None]))
    spec = FAST._by_name[message.name]
    payload = bytearray(data.draw(st.binary(min_size=message.length, max_size=message.length)))
    payload[spec.crc_byte] = FAST.crc(message.frame_id, bytes(payload))
    fast, general = Codec(), _general()
    for p in (payload, bytes(payload)):
        assert _decoded(fast, lambda c: c.decode_raw, message.frame_id, p, 0.25) == \
            _decoded(general, lambda c: c.decode_raw, message.frame_id, p, 0.25)
    msg = C._data_frame(message.frame_id, bytes(payload), 0.75)
    assert _decoded(fast, lambda c: c.decode, msg) == _decoded(general, lambda c: c.decode, msg)
    assert fast.stats == general.stats


SI_JUNK = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(1 << 40), 1 << 40),
                    st.booleans(), st.none(), st.text(max_size=1))


def _values(message, rng: random.Random) -> dict:
    spec = FAST._by_name[message.name]
    out = {}
    for s in spec.signals:
        v = rng.uniform(s.minimum, s.maximum)
        if rng.random() < 0.2:
            v = s.minimum if rng.random() < 0.5 else s.maximum
        out[s.name] = int(round(v)) if s.to_si is None else v * s.to_si
    return out


def _encoded(codec: Codec, name: str, values, ts: float):
    try:
        return ("ok", _msg_fields(codec.message(name, values, ts)))
    except (FrameError, KeyError) as err:
        return (type(err).__name__, getattr(err, "reason", None), str(err))
    except Exception as err:     # the general path's own failures (a type it cannot take)
        return (type(err).__name__,)


@settings(max_examples=300, deadline=None)
@given(rng=st.randoms(use_true_random=False), junk=st.lists(SI_JUNK, min_size=1, max_size=3), data=st.data())
def test_fused_message_equals_the_general_path(rng, junk, data):
    message = data.draw(st.sampled_from(MESSAGES))
    values = _values(message, rng)
    names = list(values)
    what = data.draw(st.sampled_from(["as is", "junk", "missing", "unknown", "scaled"]))
    if what == "junk":
        for v in junk:
            values[data.draw(st.sampled_from(names))] = v
    elif what == "missing":
        values.pop(data.draw(st.sampled_from(names)))
    elif what == "unknown":
        values["no_such_signal"] = 1.0
    elif what == "scaled":
        k = data.draw(st.sampled_from(names))
        values[k] = values[k] * data.draw(st.floats(-3.0, 3.0))
    fast, general = Codec(), _general()
    assert _encoded(fast, message.name, values, 0.125) == _encoded(general, message.name, values, 0.125)
    assert fast.stats == general.stats


def _node_values(codec: Codec, name: str, source, count):
    """What the plant node builds for the general path (sim_plant.node._send_due)."""
    return {sig: count if sig.endswith("_counter") else source[sig] for sig in codec.signal_names(name)}


def _counter_is_the_nodes(name: str) -> bool:
    spec = FAST._by_name[name]
    return [s.name for s in spec.signals if s.name.endswith("_counter")] == ([spec.counter] if spec.counter else [])


def test_the_node_asks_message_from_only_where_its_alive_counter_is_the_codecs():
    from rcp_gateway.wire.inprocess import InProcessBus
    from sim_plant.maneuvers import make_maneuver
    from sim_plant.params import load_vehicle
    from sim_plant.plant import Plant
    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=100.0))
    bus = InProcessBus("perf-wire-counters")
    try:
        node = N.PlantNode(bus, FAST, plant, frames=tuple(m.name for m in MESSAGES))
    finally:
        bus.shutdown()
    fast = {entry[2]: entry[5] for entry in node._schedule}
    assert fast == {m.name: _counter_is_the_nodes(m.name) for m in MESSAGES}
    assert not fast["GW_Status"] and fast["SAS_Steering"] and fast["HUB_LateralForce"]   # cycle_counter is no alive counter


@settings(max_examples=300, deadline=None)
@given(rng=st.randoms(use_true_random=False), junk=st.lists(SI_JUNK, min_size=1, max_size=2), data=st.data())
def test_message_from_equals_message_of_the_nodes_values(rng, junk, data):
    # (frames whose alive counter is the node's: the node asks message_from for no other)
    message = data.draw(st.sampled_from([m for m in MESSAGES if _counter_is_the_nodes(m.name)]))
    spec = FAST._by_name[message.name]
    counter = [spec.counter] if spec.counter else []
    source = {k: v for k, v in _values(message, rng).items() if k not in counter}
    source["unrelated_measurement"] = rng.random()          # a source holds more than the frame
    count = data.draw(st.integers(0, 15)) if data.draw(st.booleans()) else data.draw(SI_JUNK)
    what = data.draw(st.sampled_from(["as is", "junk", "missing", "scaled"]))
    names = [s.name for s in spec.signals if s.name not in counter]
    if what == "junk":
        for v in junk:
            source[data.draw(st.sampled_from(names))] = v
    elif what == "missing":
        source.pop(data.draw(st.sampled_from(names)))
    elif what == "scaled":
        k = data.draw(st.sampled_from(names))
        source[k] = source[k] * data.draw(st.floats(-3.0, 3.0))
    fast, general = Codec(), _general()
    assert general.message_from(message.name, source, count, 0.5) is None      # nothing compiled: ask message()
    msg = fast.message_from(message.name, source, count, 0.5)
    try:
        values = _node_values(general, message.name, source, count)
    except KeyError:
        assert msg is None        # the node then builds the dict and fails as it always did
        return
    expected = _encoded(general, message.name, values, 0.5)
    if msg is None:               # the general path decides: it must be a rejection
        assert expected[0] != "ok"
    else:
        assert ("ok", _msg_fields(msg)) == expected
        assert fast.stats.encoded == general.stats.encoded


def test_crc_from_position_tables_is_the_table_walk():
    rng = random.Random(3)
    for _ in range(300):
        frame_id, n = rng.randrange(0x800), rng.randrange(1, 9)
        k = rng.randrange(n)
        crc_byte, base, tables = C._crc_tables(frame_id, n, k)
        assert crc_byte == k and [i for i, _ in tables] == [i for i in range(n) if i != k]
        for _ in range(20):
            data = os.urandom(n)
            x = base
            for i, t in tables:
                x ^= t[data[i]]
            assert x == C._e2e_crc(frame_id, data, k) == C._e2e_crc_from(C._crc_seed(frame_id), data, k)


# -- the clock's idle stand-in ---------------------------------------------------------------
def test_clock_calls_idle_instead_of_the_callback_and_the_callback_where_idle_says_no():
    calls = []

    def callback(t):
        calls.append(("tick", t))

    def idle(t):
        calls.append(("idle", t))
        return round(t * 1e3) % 3 != 0

    clock = SimulatedClock(tick=1e-3)
    clock.on_tick(callback, idle=idle)
    clock.sleep_until(0.0095)
    plain = SimulatedClock(tick=1e-3)
    times = []
    plain.on_tick(times.append)
    plain.sleep_until(0.0095)
    assert [t for what, t in calls if what == "idle"] == times       # every tick, on the same grid
    assert [t for what, t in calls if what == "tick"] == [t for t in times if round(t * 1e3) % 3 == 0]
    assert clock.now() == plain.now() == 0.0095


def test_clock_ignores_idle_with_a_second_callback():
    seen = []
    clock = SimulatedClock(tick=1e-3)
    clock.on_tick(lambda t: seen.append(("a", t)), idle=lambda t: True)
    clock.on_tick(lambda t: seen.append(("b", t)))
    clock.sleep_until(0.003)
    assert seen == [("a", 0.001), ("b", 0.001), ("a", 0.002), ("b", 0.002), ("a", 0.003), ("b", 0.003)]


# -- the command source's quiet() ----------------------------------------------------------
def _state(m: CommandSourceMonitor):
    d = copy.deepcopy(m.__dict__)
    d["episodes"] = [e.to_dict() for e in m.episodes]
    return d


@pytest.mark.parametrize("seed", range(4))
def test_command_source_quiet_means_check_changes_nothing(seed):
    rng = random.Random(seed)
    m = CommandSourceMonitor(0.005)
    t, counter, quiet_seen = 0.0, 0, 0
    for _ in range(6000):
        t += rng.choice((0.001, 0.001, 0.0005, 0.003, 0.2 if rng.random() < 0.002 else 0.001))
        r = rng.random()
        if r < 0.15:
            m.command((rng.choice((0.0, 1.0, 2.0)),), t)
        elif r < 0.3:
            counter += rng.choice((1, 1, 1, 2))
            m.status(counter % 65536, t)
        if m.quiet(t):
            quiet_seen += 1
            before = _state(m)
            amb = m.ambiguous
            assert m.check(t) == amb and _state(m) == before
        else:
            m.check(t)
    assert quiet_seen > 1000 and m.episodes


# -- the node's idle ticks -----------------------------------------------------------------
def _lockstep(monkeypatch=None, never_idle=False, **kw):
    if never_idle:
        monkeypatch.setattr(N.PlantNode, "idle", lambda self, t: False)
    frames = []
    r = simulate(bus_listeners=(lambda m: frames.append((m.arbitration_id, bytes(m.data), repr(m.timestamp))),),
                 **kw)
    return r, frames


@pytest.mark.parametrize("kw", [
    dict(maneuver="sine-with-dwell", algorithm="lateral-force", maneuver_params={"amplitude_deg": 270.0}),
    dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="suv-in-wheel-motors",
         maneuver_params={"amplitude_deg": 200.0}, rate_hz=250.0),
], ids=["lf270", "motors-250Hz"])
def test_idle_ticks_give_the_run_of_ticks_every_ms(monkeypatch, kw):
    calls = {"idle": 0}
    idle = N.PlantNode.idle

    def counting(self, t):
        done = idle(self, t)
        calls["idle"] += done
        return done
    with monkeypatch.context() as m:
        m.setattr(N.PlantNode, "idle", counting)
        fast, f1 = _lockstep(**kw)
    assert calls["idle"] > 1000            # the stand-in did run
    with monkeypatch.context() as m:
        plain, f2 = _lockstep(m, never_idle=True, **kw)
    assert f1 == f2 and len(f1) > 5000
    _same(fast, plain)


def test_node_is_never_idle_on_a_closed_bus_so_receive_errors_are_counted():
    from rcp_gateway.wire.inprocess import InProcessBus
    from sim_plant.maneuvers import make_maneuver
    from sim_plant.params import load_vehicle
    from sim_plant.plant import Plant
    bus = InProcessBus("perf-wire-closed")
    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=100.0))
    node = N.PlantNode(bus, Codec(), plant, defer_steps=True)
    node.tick(0.001)
    assert node.idle(0.002)               # nothing arrived, nothing due
    bus.shutdown()
    assert not node.idle(0.003)
    node.tick(0.003)
    assert node.counters.receive_errors == 1


# -- the lean straight-line code on layouts our DBC does not have ---------------------------
LEAN_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 Motorola: 8 A
 SG_ M_Speed : 7|16@0+ (0.01,0) [0|655.35] "km/h" B
 SG_ M_Temp : 23|8@0- (1,-40) [-168|87] "degC" B
 SG_ M_Mode : 31|3@0+ (1,0) [0|7] "" B
 SG_ M_Odd : 28|13@0- (0.5,2.5) [-2045.5|2050] "" B
BO_ 101 Mixed: 8 A
 SG_ X_Le : 0|12@1+ (2,1) [1|8191] "" B
 SG_ X_Be : 39|12@0- (0.25,0) [-512|511.75] "" B
 SG_ X_Flag : 63|1@1+ (1,0) [0|1] "" B
BO_ 102 Odd: 8 A
 SG_ O_Neg : 0|16@1- (-0.5,0) [-1000|1000] "" B
 SG_ O_NegZero : 16|12@1+ (0.25,-0) [0|1023.75] "" B
 SG_ O_Wide : 28|8@1+ (0.1,0) [0|30] "" B
 SG_ O_Narrow : 36|10@1- (1,0) [-100|100] "" B
 SG_ O_Int : 46|4@1+ (1,0) [2|9] "" B
 SG_ O_Big : 50|14@1- (3,-7) [-20000|20000] "" B
"""


def _lean_cases():
    import cantools
    from rcp_gateway.wire.dbc import signal_limits
    from rcp_gateway.wire.layout import compile_layout
    db = cantools.database.load_string(LEAN_DBC, strict=False)
    out = []
    for message in db.messages:
        layout = compile_layout(message)
        specs = []
        for i, sig in enumerate(message.signals):
            integer = sig.scale == 1 and sig.offset == 0 and sig.length <= 4
            to_si = None if integer else (1.0, 0.017453292519943295, 3.6)[i % 3]
            specs.append(C._SignalSpec(sig.name, sig.name.lower(), to_si, float(sig.minimum), float(sig.maximum),
                                       *signal_limits(sig)))
        out.append((message, layout, tuple(specs)))
    return out


LEAN = _lean_cases()


@settings(max_examples=200, deadline=None)
@given(rng=st.randoms(use_true_random=False), junk=st.lists(SI_JUNK, min_size=1, max_size=2), data=st.data())
def test_lean_fused_code_equals_compile_si_on_other_layouts(rng, junk, data):
    # offsets, negative and -0 offsets, a negative scale, Motorola and mixed byte orders, fields
    # wider and narrower than their ranges: the fused functions (lean) against compile_si's
    message, layout, specs = data.draw(st.sampled_from(LEAN))
    decode, encode = layout.compile_si(specs)
    frame, msg, msg_from = layout.compile_frames(
        specs, name=message.name, frame_id=message.frame_id, zero=None, reserved_mask=0, crc=None,
        make_frame=(object.__new__, C.Frame), make_message=lambda i, d, t: (i, d, t), counter=None)
    payload = data.draw(st.binary(min_size=8, max_size=8))
    f, d = frame(payload, 1.0), decode(payload)
    assert (f is None) == (d is None)
    if d is not None:
        assert [(k, v, type(v)) for k, v in f.values.items()] == [(k, v, type(v)) for k, v in d.items()]
    values = {}
    for s in specs:
        v = rng.uniform(s.low - 2.0, s.high + 2.0) if rng.random() < 0.3 else rng.uniform(s.minimum, s.maximum)
        if rng.random() < 0.3:
            v = rng.choice((s.minimum, s.maximum, s.low, s.high))
        values[s.name] = int(round(v)) if s.to_si is None else v * s.to_si
    if data.draw(st.booleans()):
        for v in junk:
            values[data.draw(st.sampled_from(list(values)))] = v
    expected = encode(values)
    got = msg(values, 2.0)
    assert (None if got is None else got[1]) == expected
    got = msg_from(values, None, 2.0)
    assert (None if got is None else got[1]) == expected


def test_the_lean_rules_for_a_zero_offset():
    from rcp_gateway.wire.layout import _adds_nothing, _subtracts_nothing
    rng = random.Random(5)
    floats = [0.0, -0.0, 1e-300, -1e-300, 5e-324, float("inf"), -float("inf")] + [rng.uniform(-1e6, 1e6) for _ in range(2000)]
    for off in (0, 0.0, -0.0, 1, 0.5):
        if _subtracts_nothing(off):
            assert all(repr(v - off) == repr(v) for v in floats)
        else:
            assert off != 0 or repr(off) == "-0.0"
    for scale in (0.1, 0.03125, 1e-300, 2.0):
        for off in (0, 0.0, -0.0):
            assert _adds_nothing(scale, off)
            for r in [0, 1, -1, 32767, -32768] + [rng.randrange(-1 << 20, 1 << 20) for _ in range(2000)]:
                a, b = r * scale + off, r * scale
                assert repr(a) == repr(b) and type(a) is type(b)
    assert not _adds_nothing(-0.5, 0) and not _adds_nothing(1, 0) and not _adds_nothing(0.5, 1)
