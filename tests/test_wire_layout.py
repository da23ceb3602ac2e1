"""The compiled layouts (wire/layout.py) give cantools' numbers, bit for bit.

Checked three ways: against cantools' own decode/encode of the same message (values and
their types), against the independent bit-level oracle of wire/fuzz.py, and through the
codec (decode and rejection reasons equal with and without the layouts). A second, made-up
DBC covers what ours does not use (Motorola byte order, offsets, value tables, a
multiplexed message that must stay with cantools).
"""
from __future__ import annotations

import random
from dataclasses import replace

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcp_gateway.wire.codec import Codec, FrameError
from rcp_gateway.wire.fuzz import FrameOracle
from rcp_gateway.wire.layout import compile_layout

CODEC = Codec()
MESSAGES = CODEC.db.messages
ORACLE = FrameOracle(CODEC)

OTHER_DBC = """VERSION ""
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
BO_ 102 Muxed: 8 A
 SG_ Mux M : 0|8@1+ (1,0) [0|255] "" B
 SG_ Mux_A m0 : 8|16@1+ (1,0) [0|65535] "" B
 SG_ Mux_B m1 : 8|16@1- (1,0) [-32768|32767] "" B
VAL_ 100 M_Mode 0 "off" 1 "on" 2 "sport" ;
"""
OTHER = cantools.database.load_string(OTHER_DBC, strict=False)


def _same(a, b) -> bool:
    return a == b and type(a) is type(b)


def _random_values(message, rng: random.Random) -> dict:
    """DBC-unit values inside each signal's range, on its grid and off it."""
    out = {}
    for s in message.signals:
        lo = s.minimum if s.minimum is not None else s.offset
        hi = s.maximum if s.maximum is not None else s.offset + s.scale * ((1 << s.length) - 1)
        v = rng.uniform(lo, hi)
        if rng.random() < 0.3:
            v = lo if rng.random() < 0.5 else hi
        if rng.random() < 0.3:
            v = s.offset + s.scale * round((v - s.offset) / s.scale)
        out[s.name] = int(round(v)) if s.scale == 1 and s.offset == 0 and rng.random() < 0.5 else v
    return out


def test_every_message_of_our_dbc_is_compiled():
    # else the codec silently falls back to cantools for it (correct, but slow)
    assert all(CODEC._by_name[m.name].layout is not None for m in MESSAGES)


@pytest.mark.parametrize("message", [*MESSAGES, *(m for m in OTHER.messages if m.name != "Muxed")],
                         ids=lambda m: m.name)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_decode_equals_cantools(message, data):
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    layout = compile_layout(message)
    ours = dict(zip(layout.names, layout.decode(payload)))
    theirs = message.decode(payload, decode_choices=False)
    assert ours.keys() == theirs.keys()
    for k in ours:
        assert _same(ours[k], theirs[k]), (k, ours[k], theirs[k])


@pytest.mark.parametrize("message", [*MESSAGES, *(m for m in OTHER.messages if m.name != "Muxed")],
                         ids=lambda m: m.name)
@settings(max_examples=80, deadline=None)
@given(rng=st.randoms(use_true_random=False))
def test_encode_equals_cantools(message, rng):
    values = _random_values(message, rng)
    assert compile_layout(message).encode(values) == message.encode(values, strict=False)


@pytest.mark.parametrize("message", [m for m in OTHER.messages if m.name != "Muxed"], ids=lambda m: m.name)
def test_a_raw_value_the_field_cannot_hold_fails_as_cantools_fails(message):
    layout = compile_layout(message)
    sig = message.signals[0]
    values = {s.name: s.offset for s in message.signals}
    values[sig.name] = sig.offset + sig.scale * (1 << (sig.length + 1))
    with pytest.raises(Exception) as theirs:
        message.encode(values, strict=False)
    with pytest.raises(type(theirs.value)):
        layout.encode(values)


def test_multiplexed_messages_stay_with_cantools():
    assert compile_layout(OTHER.get_message_by_name("Muxed")) is None
    assert compile_layout(OTHER.get_message_by_name("Motorola")) is not None


def test_a_signal_added_to_the_dbc_is_compiled_too():
    # (issue 14: layouts come from the DBC, so an E2E counter or CRC needs no code here)
    text = OTHER_DBC.replace(' SG_ X_Flag : 63|1@1+ (1,0) [0|1] "" B\n',
                             ' SG_ X_Flag : 63|1@1+ (1,0) [0|1] "" B\n SG_ X_Crc : 48|8@1+ (1,0) [0|255] "" B\n')
    db = cantools.database.load_string(text, strict=False)
    msg = db.get_message_by_name("Mixed")
    layout = compile_layout(msg)
    assert "X_Crc" in layout.names
    payload = bytes([0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xA5, 0x80])
    assert dict(zip(layout.names, layout.decode(payload))) == msg.decode(payload, decode_choices=False)


@settings(max_examples=60, deadline=None)
@given(rng=st.randoms(use_true_random=False))
def test_decode_equals_the_independent_oracle(rng):
    oracle = ORACLE
    frame_id = rng.choice(oracle.ids)
    payload = oracle.valid_payload(rng, frame_id)
    m = oracle.messages[frame_id]
    message = CODEC.db.get_message_by_frame_id(frame_id)
    layout = compile_layout(message)
    ours = layout.decode(payload)
    x = int.from_bytes(payload, "little")
    # the oracle's signals leave an E2E frame's CRC out (the codec checks it, it is no value)
    assert [float(v) for v in ours[:len(m.signals)]] == [oracle.physical(s, x) for s in m.signals]
    if m.crc_byte is not None:
        assert ours[len(m.signals):] == [payload[m.crc_byte]] == [oracle.crc(m, payload)]


# the fused functions (MessageLayout.compile_frames) off as well: the plain codec is the general path
NO_FUSED = dict(fast_frame=None, fast_message=None, fast_message_from=None)


def _without_layouts() -> Codec:
    c = Codec()
    for name, spec in list(c._by_name.items()):
        plain = replace(spec, layout=None, fast_decode=None, fast_encode=None, **NO_FUSED)
        c._by_name[name] = c._by_id[spec.message.frame_id] = plain
    return c


PLAIN = _without_layouts()


@settings(max_examples=100, deadline=None)
@given(rng=st.randoms(use_true_random=False))
def test_the_codec_decides_the_same_with_and_without_layouts(rng):
    fast, plain, oracle = CODEC, PLAIN, ORACLE
    for _ in range(20):
        msg = oracle.any_frame(rng)
        results = []
        for c in (fast, plain):
            try:
                f = c.decode(msg)
                results.append(("ok", f.name, tuple((k, v, type(v)) for k, v in f.values.items())))
            except FrameError as err:
                results.append(("rejected", err.reason, str(err)))
        assert results[0] == results[1]
    assert fast.stats.rejected == plain.stats.rejected and fast.stats.decoded == plain.stats.decoded


@settings(max_examples=100, deadline=None)
@given(rng=st.randoms(use_true_random=False))
def test_the_codec_encodes_the_same_with_and_without_layouts(rng):
    fast, plain = CODEC, PLAIN
    for message in MESSAGES:
        spec = fast._by_name[message.name]
        dbc = _random_values(message, rng)
        values = {}
        for s in spec.signals:
            v = dbc[s.dbc_name]
            values[s.name] = int(v) if s.to_si is None else v * s.to_si
        assert fast.encode(message.name, values) == plain.encode(message.name, values)


def _general_only(codec: Codec) -> Codec:
    """The codec with the straight-line functions switched off (layouts kept)."""
    for name, spec in list(codec._by_name.items()):
        plain = replace(spec, fast_decode=None, fast_encode=None, **NO_FUSED)
        codec._by_name[name] = codec._by_id[spec.message.frame_id] = plain
    return codec


GENERAL = _general_only(Codec())
SI_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(1 << 40), 1 << 40),
                      st.booleans(), st.none(), st.text(max_size=1))


@settings(max_examples=300, deadline=None)
@given(rng=st.randoms(use_true_random=False), junk=st.lists(SI_VALUES, min_size=1, max_size=3), data=st.data())
def test_straight_line_encode_equals_the_general_path(rng, junk, data):
    # in range, at the limits, out of range, NaN, wrong types, missing and unknown keys:
    # the same bytes or the same rejection
    message = data.draw(st.sampled_from(MESSAGES))
    spec = CODEC._by_name[message.name]
    dbc = _random_values(message, rng)
    values = {s.name: (int(dbc[s.dbc_name]) if s.to_si is None else dbc[s.dbc_name] * s.to_si) for s in spec.signals}
    what = data.draw(st.sampled_from(["as is", "junk", "missing", "unknown", "scaled"]))
    names = [s.name for s in spec.signals]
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
    results = []
    for c in (CODEC, GENERAL):
        try:
            results.append(("ok", c.encode(message.name, values)))
        except (FrameError, KeyError) as err:
            results.append((type(err).__name__, getattr(err, "reason", None), str(err)))
        except Exception as err:     # the general path's own failures (e.g. a type it cannot take)
            results.append((type(err).__name__,))
    assert results[0] == results[1]


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_straight_line_decode_equals_the_general_path(data):
    message = data.draw(st.sampled_from(MESSAGES))
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    results = []
    for c in (CODEC, GENERAL):
        try:
            f = c.decode_raw(message.frame_id, payload, 1.5)
            results.append(("ok", f.name, f.frame_id, f.timestamp, [(k, v, type(v)) for k, v in f.values.items()]))
        except FrameError as err:
            results.append(("rejected", err.reason, str(err)))
    assert results[0] == results[1]


def test_every_message_of_our_dbc_has_straight_line_functions():
    # an E2E-protected frame too: its CRC is checked before the straight-line decode and
    # filled in after the straight-line encode (codec._with_crc)
    assert all(CODEC._by_name[m.name].fast_decode is not None
               and CODEC._by_name[m.name].fast_encode is not None for m in MESSAGES)
    assert any(CODEC._by_name[m.name].crc_byte is not None for m in MESSAGES)


PROTECTED = [m for m in MESSAGES if CODEC._by_name[m.name].crc_byte is not None]


@settings(max_examples=300, deadline=None)
@given(rng=st.randoms(use_true_random=False), data=st.data())
def test_straight_line_decode_of_a_protected_frame_with_a_valid_crc_equals_the_general_path(rng, data):
    # random payloads almost never carry their CRC: give them the right one, so the values
    # behind it are decoded (and range-checked) by both paths; half of them are encodings of
    # in-range values (random bytes with a valid CRC are mostly out of range)
    message = data.draw(st.sampled_from(PROTECTED))
    spec = CODEC._by_name[message.name]
    if data.draw(st.booleans()):
        dbc = _random_values(message, rng)
        values = {s.name: (int(dbc[s.dbc_name]) if s.to_si is None else dbc[s.dbc_name] * s.to_si)
                  for s in spec.signals}
        payload = bytearray(GENERAL.encode(message.name, values))
    else:
        payload = bytearray(data.draw(st.binary(min_size=message.length, max_size=message.length)))
    payload[spec.crc_byte] = CODEC.crc(message.frame_id, bytes(payload))
    results = []
    for c in (CODEC, GENERAL):
        try:
            f = c.decode_raw(message.frame_id, bytes(payload), 1.5)
            results.append(("ok", f.name, [(k, v, type(v)) for k, v in f.values.items()]))
        except FrameError as err:
            results.append(("rejected", err.reason, str(err)))
    assert results[0] == results[1]