"""Per-message bit layouts, compiled once from the DBC: payload <-> DBC-unit values with
shifts and masks instead of cantools' general decoder on every frame.

The layout is derived from cantools' own view of the DBC, never written by hand: each
signal's bits are found by asking cantools to encode that signal alone at all ones
(raw), so a signal added to the DBC (an E2E counter, a CRC) is compiled like any other.
Values are scaled exactly as cantools scales them (raw * scale + offset on decode,
the signal's own `numeric_scaled_to_raw` on encode), so the results are the same
numbers, bit for bit, as `Message.decode(data, decode_choices=False)` and
`Message.encode(values, strict=False)` (tests/test_wire_layout.py checks both against
cantools and against the independent oracle of wire/fuzz.py).

A message this module cannot compile (multiplexed, container, float signals, a signal
whose bits are not contiguous in its byte order) gets no layout: `compile_layout`
returns None and the codec keeps using cantools for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cantools


@dataclass(frozen=True)
class _Field:
    name: str              # DBC signal name
    little: bool           # byte order: the payload read as a little- (True) or big-endian int
    shift: int             # lowest bit of the field in that int
    mask: int              # (1 << length) - 1
    sign_bit: int          # 1 << (length - 1) if signed, else 0
    scale: float | int     # cantools' conversion (int for an integer conversion, as cantools)
    offset: float | int
    identity: bool         # scale 1, offset 0: cantools hands out the raw integer itself
    to_raw: object         # the signal's conversion.numeric_scaled_to_raw (encode)
    linear: bool = False   # cantools' LinearConversion (not float): raw = round((v - offset) / scale)


class MessageLayout:
    """decode(payload) -> DBC-unit values in `names` order; encode(values) -> payload."""

    def __init__(self, message: cantools.database.can.Message, fields: tuple[_Field, ...]):
        self.message = message
        self.length = message.length
        self.names = tuple(f.name for f in fields)
        self._fields = fields
        self._dec = tuple((order, group) for order, group in (
            ("little", tuple((f.shift, f.mask, f.sign_bit, f.scale, f.offset, f.identity) for f in fields if f.little)),
            ("big", tuple((f.shift, f.mask, f.sign_bit, f.scale, f.offset, f.identity) for f in fields if not f.little)))
            if group)
        # decode order: little-endian fields first, then big-endian; put back in DBC order
        order = [i for i, f in enumerate(fields) if f.little] + [i for i, f in enumerate(fields) if not f.little]
        self._reorder = None if order == list(range(len(fields))) else tuple(order.index(i) for i in range(len(fields)))
        self._enc = tuple((f.name, f.to_raw, -f.sign_bit, f.mask >> 1 if f.sign_bit else f.mask,
                           f.mask, f.shift, f.little) for f in fields)

    def decode(self, data: bytes) -> list:
        """DBC-unit values of a payload of the right length (the codec checks the length)."""
        out = []
        for order, fields in self._dec:
            x = int.from_bytes(data, order)
            for shift, mask, sign_bit, scale, offset, identity in fields:
                raw = (x >> shift) & mask
                if raw & sign_bit:
                    raw -= sign_bit << 1
                out.append(raw if identity else raw * scale + offset)
        if self._reorder is not None:
            out = [out[i] for i in self._reorder]
        return out

    def encode(self, values: dict) -> bytes:
        """Payload from DBC-unit values by DBC signal name (every signal given). A raw value
        the field cannot hold goes to cantools, which raises as it always did."""
        le = be = 0
        for name, to_raw, lowest, highest, mask, shift, little in self._enc:
            raw = to_raw(values[name])
            if not lowest <= raw <= highest:
                return self.message.encode(values, strict=False)
            if little:
                le |= (raw & mask) << shift
            else:
                be |= (raw & mask) << shift
        n = self.length
        if not be:
            return le.to_bytes(n, "little")
        return (int.from_bytes(le.to_bytes(n, "little"), "big") | be).to_bytes(n, "big")


    # -- straight-line code for the codec ----------------------------------------------
    def compile_si(self, signals, zero: str | None = None) -> tuple:
        """(decode, encode) functions of this message in the code's SI units, generated once
        as straight-line Python (no loop, no lookups: about 3x quicker than the general
        path). `signals`: the codec's specs in DBC order (dbc_name, name, to_si or None for
        an integer, minimum, maximum, low, high).

        decode(payload) -> {name: SI value}, or None if a value is outside [low, high];
        encode({name: SI value}) -> payload, or None if a value is missing, not a number,
        outside [low, high], a key is unknown, or a raw value does not fit its field.
        None means "take the codec's general path", which then rejects with the reason, so
        both are only ever quicker ways to the same bytes and numbers (the general path's
        operations, in its order: tests/test_wire_layout.py compares them).

        zero: the DBC name of an unsigned field whose every raw value is in its range (an E2E
        CRC byte, filled in afterwards): encode writes 0 there without asking `values` for it
        (what asking for a 0 would do) and decode leaves it out (its check cannot fail)."""
        consts: dict[str, object] = {}
        c = _constants(consts)
        lines, items = self._decode_lines(signals, zero, c)
        dec = ["def decode(data):", *lines, "    return {" + ", ".join(items) + "}"]
        asked = len(signals) - (zero in self.names)
        enc = ["def encode(values):", f"    if len(values) != {asked}:", "        return None",
               "    le = be = 0", "    try:", *self._encode_lines(signals, zero, c),
               "    except (KeyError, TypeError, ValueError, OverflowError):", "        return None",
               f"    return {self._payload()}"]
        namespace = _exec(consts, dec + [""] + enc, self.message.name)
        return namespace["decode"], namespace["encode"]

    def compile_frames(self, signals, *, name: str, frame_id: int, zero: str | None, reserved_mask: int,
                       crc: tuple | None, make_frame: tuple, make_message, counter: str | None) -> tuple:
        """(frame, message, message_from): the straight-line functions of compile_si fused with
        what the codec does around them, for the frames of a bus (one call per frame instead
        of four or five, no intermediate dict or payload):

        frame(data, timestamp) -> the decoded `Frame` (make_frame = (new, cls): its fields
        put into the instance's dict, as codec._frame does), or None if the length, a
        reserved bit, the E2E CRC or a value's range is wrong;
        message(values, timestamp) -> the `can.Message` (make_message(frame_id, payload,
        timestamp)) of encode(values) with its CRC filled in, or None where encode says None;
        message_from(source, count, timestamp): message() of the values {s: count if s is
        `counter` else source[s] for every signal s}, without that dict (a node that sends
        its measurements and an alive counter); None as message(), also for a missing key.

        crc: None, or (crc byte, K, ((byte index, table), ...)): the E2E CRC of the payload
        is K ^ table[payload[index]] ^ ... over the other bytes (codec._crc_tables). None
        always means: the codec's general path decides (and rejects with its reason)."""
        consts: dict[str, object] = {}
        c = _constants(consts)
        n = self.length
        lines, items = self._decode_lines(signals, zero, c, lean=True)
        dec = ["def frame(data, timestamp):", f"    if len(data) != {n}:", "        return None"]
        if crc is not None:
            crc_byte, k, tables = crc
            terms = " ^ ".join([c(k)] + [f"{c(t)}[data[{i}]]" for i, t in tables])
            dec += [f"    if data[{crc_byte}] != {terms}:", "        return None"]
        if reserved_mask:
            if lines[0].startswith("    xl ="):
                dec += [lines.pop(0), f"    if xl & {reserved_mask}:", "        return None"]
            else:
                dec += [f"    if int.from_bytes(data, 'little') & {reserved_mask}:", "        return None"]
        new, cls = make_frame
        dec += lines + [f"    f = {c(new)}({c(cls)})", "    d = f.__dict__", f"    d['name'] = {name!r}",
                        f"    d['frame_id'] = {frame_id}", "    d['values'] = {" + ", ".join(items) + "}",
                        "    d['timestamp'] = timestamp", "    return f"]
        tail = self._message_tail(c, crc, make_message, frame_id)
        asked = len(signals) - (zero in self.names)
        catch = ["    except (KeyError, TypeError, ValueError, OverflowError):", "        return None"]
        msg = ["def message(values, timestamp):", f"    if len(values) != {asked}:", "        return None",
               "    le = be = 0", "    try:", *self._encode_lines(signals, zero, c, lean=True), *catch, *tail]
        names = [s.name for f, s in zip(self._fields, signals) if f.name != zero]
        if counter is not None and counter not in names:
            raise ValueError(f"{self.message.name}: no signal {counter!r}")
        frm = ["def message_from(source, count, timestamp):", "    le = be = 0", "    try:",
               *self._encode_lines(signals, zero, c, lambda s: "count" if s == counter else f"source[{s!r}]",
                                   lean=True),
               *catch, *tail]
        namespace = _exec(consts, dec + [""] + msg + [""] + frm, self.message.name)
        return namespace["frame"], namespace["message"], namespace["message_from"]

    def compile_message_at(self, signals, *, frame_id: int, zero: str | None, crc: tuple | None, make_message,
                           counter: str | None, positions) -> object:
        """compile_frames' message_from with the values in a sequence instead of a mapping:
        message_at(source, count, timestamp) is message_from(m, count, timestamp) where
        m[s] is source[positions[s]] for every signal s but `counter` (a node whose
        measurements are an array's list: no dict to build). The same lines with `source[i]`
        for `source[name]`: the same operations in the same order. None where message_from
        says None, also for a source too short (IndexError). KeyError: a signal without a
        position (then there is no such function: the caller keeps message_from)."""
        consts: dict[str, object] = {}
        c = _constants(consts)
        names = [s.name for f, s in zip(self._fields, signals) if f.name != zero]
        if counter is not None and counter not in names:
            raise ValueError(f"{self.message.name}: no signal {counter!r}")
        missing = [n for n in names if n != counter and n not in positions]
        if missing:
            raise KeyError(f"{self.message.name}: no position for {missing}")
        index = {n: int(positions[n]) for n in names if n != counter}
        if any(i < 0 for i in index.values()):
            raise ValueError(f"{self.message.name}: negative positions {index}")
        lines = ["def message_at(source, count, timestamp):", "    le = be = 0", "    try:",
                 *self._encode_lines(signals, zero, c, lambda s: "count" if s == counter else f"source[{index[s]}]",
                                     lean=True),
                 "    except (KeyError, TypeError, ValueError, OverflowError, IndexError):", "        return None",
                 *self._message_tail(c, crc, make_message, frame_id)]
        return _exec(consts, lines, self.message.name)["message_at"]

    def _message_tail(self, c, crc: tuple | None, make_message, frame_id: int) -> list:
        """compile_frames' lines after the encode: the payload of le and be, its E2E CRC, the
        can.Message (make_message(frame_id, payload, timestamp))."""
        n = self.length
        tail = []
        if crc is None:
            tail.append(f"    data = {self._payload()}")
        elif all(f.little for f in self._fields):
            crc_byte, k, tables = crc
            shifted = [f"(le >> {8 * i}) & 255" if i else "le & 255" for i, _ in tables]
            terms = " ^ ".join([c(k)] + [f"{c(t)}[{x}]" for (_, t), x in zip(tables, shifted)])
            tail += [f"    data = (le | ({terms}) << {8 * crc_byte}).to_bytes({n}, 'little')"]
        else:
            crc_byte, k, tables = crc
            terms = " ^ ".join([c(k)] + [f"{c(t)}[data[{i}]]" for i, t in tables])
            tail += [f"    data = {self._payload()}",
                     f"    data = data[:{crc_byte}] + bytes(({terms},)) + data[{crc_byte + 1}:]"]
        tail.append(f"    return {c(make_message)}({frame_id}, data, timestamp)")
        return tail

    def _decode_lines(self, signals, zero, c, lean: bool = False) -> tuple[list, list]:
        """compile_si's decode: the lines that set v0, v1, ... from `data` (returning None for
        a value out of range), and the items of the values dict. lean: without `+ offset` where
        it cannot change a bit (_adds_nothing)."""
        if tuple(s.dbc_name for s in signals) != self.names:
            raise ValueError(f"{self.message.name}: signals {[s.dbc_name for s in signals]} are not the layout's {self.names}")
        dec = []
        if any(f.little for f in self._fields):
            dec.append("    xl = int.from_bytes(data, 'little')")
        if not all(f.little for f in self._fields):
            dec.append("    xb = int.from_bytes(data, 'big')")
        out = []
        for i, (f, s) in enumerate(zip(self._fields, signals)):
            if f.name == zero:
                if f.sign_bit or not (s.to_si is None and f.identity and s.low <= 0 and f.mask <= s.high):
                    raise ValueError(f"{self.message.name}.{zero}: not a field that can be left out")
                continue
            x = "xl" if f.little else "xb"
            bits = f"({x} >> {f.shift}) & {f.mask}" if f.shift else f"{x} & {f.mask}"
            if s.to_si is None and f.identity and not f.sign_bit and s.low <= 0 and f.mask <= s.high:
                # an unsigned integer whose every raw value is in range (a flag, a counter): the
                # check below cannot fail and int() of the int is the int itself
                dec.append(f"    v{i} = {bits}")
                out.append(f"{s.name!r}: v{i}")
                continue
            dec.append(f"    r = {bits}")
            if f.sign_bit:
                dec += [f"    if r & {f.sign_bit}:", f"        r -= {f.sign_bit << 1}"]
            if f.identity:
                dec.append("    v = r")
            elif lean and _adds_nothing(f.scale, f.offset):
                dec.append(f"    v = r * {c(f.scale)}")
            else:
                dec.append(f"    v = r * {c(f.scale)} + {c(f.offset)}")
            dec += [f"    if not ({c(s.low)} <= v <= {c(s.high)}):", "        return None"]
            dec.append(f"    v{i} = int(v)" if s.to_si is None else f"    v{i} = v * {c(s.to_si)}")
            out.append(f"{s.name!r}: v{i}")
        return dec, out

    def _encode_lines(self, signals, zero, c, get=None, lean: bool = False) -> list:
        """compile_si's encode: the lines (inside its try) that put each raw value into le or
        be, returning None for anything the general path must say; get(name): the source
        expression of a signal's value (default values[name]). lean: without what cannot change
        a bit or fail there: `- offset` of a zero offset (x - 0 is x, -0.0 included), the raw
        value's check where the clamped value's raws all fit the field (round() and (v - offset)
        / scale are monotonic: the raws lie between those of the clamp limits, computed here
        with the same operations), `& mask` where those raws are all in [0, mask]."""
        if tuple(s.dbc_name for s in signals) != self.names:
            raise ValueError(f"{self.message.name}: signals {[s.dbc_name for s in signals]} are not the layout's {self.names}")
        if get is None:
            get = lambda name: f"values[{name!r}]"      # noqa: E731
        enc = []
        for f, s in zip(self._fields, signals):
            if f.name == zero:
                continue                # raw 0: no bits to set
            hi = f.mask >> 1 if f.sign_bit else f.mask
            if (s.to_si is None and f.identity and float(s.minimum).is_integer() and float(s.maximum).is_integer()
                    and s.minimum - 1 < s.low and s.high < s.maximum + 1 and -f.sign_bit <= s.minimum and s.maximum <= hi):
                # an integer in [low, high] is in [minimum, maximum] (integers, less than a bit
                # apart from low and high): the clamps below leave it, round() of it is itself
                # and the field holds it, so only the range check can say no
                bits = "v" if lean and 0 <= s.minimum and s.maximum <= f.mask else f"(v & {f.mask})"
                enc += [f"        v = int({get(s.name)})", f"        if not ({c(s.low)} <= v <= {c(s.high)}):",
                        "            return None", f"        {'le' if f.little else 'be'} |= {bits} << {f.shift}"]
                continue
            if s.to_si is None:
                enc.append(f"        v = int({get(s.name)})")
            elif s.to_si == 1.0:
                enc.append(f"        v = float({get(s.name)})")          # x / 1.0 is x
            else:
                enc.append(f"        v = float({get(s.name)}) / {c(s.to_si)}")
            mn, mx = c(s.minimum), c(s.maximum)
            enc += [f"        if not ({c(s.low)} <= v <= {c(s.high)}):", "            return None",
                    f"        if {mn} > v:", f"            v = {mn}",            # min(max(v, mn), mx)
                    f"        if {mx} < v:", f"            v = {mx}"]
            raws = None          # (lowest, highest) raw of a clamped value, where known
            known = lean and _finite(s.minimum, s.maximum)
            if f.identity:
                enc.append("        r = round(v)")
                if known:
                    raws = (round(s.minimum), round(s.maximum))
            elif f.linear:
                if lean and _subtracts_nothing(f.offset):
                    enc.append(f"        r = round(v / {c(f.scale)})")
                else:
                    enc.append(f"        r = round((v - {c(f.offset)}) / {c(f.scale)})")
                if known and _finite(f.offset, f.scale) and f.scale != 0:
                    lo, hi_ = ((s.minimum - f.offset) / f.scale, (s.maximum - f.offset) / f.scale)
                    if _finite(lo, hi_):
                        raws = (round(lo), round(hi_))
            else:
                enc.append(f"        r = {c(f.to_raw)}(v)")
            if raws is not None:
                raws = (min(raws), max(raws))
            if not (lean and raws is not None and -f.sign_bit <= raws[0] and raws[1] <= hi):
                enc += [f"        if not ({-f.sign_bit} <= r <= {hi}):", "            return None"]
            bits = "r" if lean and raws is not None and 0 <= raws[0] and raws[1] <= f.mask else f"(r & {f.mask})"
            enc += [f"        {'le' if f.little else 'be'} |= {bits} << {f.shift}"]
        return enc

    def _payload(self) -> str:
        """The payload of le and be (compile_si's encode)."""
        n = self.length
        if all(f.little for f in self._fields):
            return f"le.to_bytes({n}, 'little')"
        return f"(int.from_bytes(le.to_bytes({n}, 'little'), 'big') | be).to_bytes({n}, 'big')"


def _adds_nothing(scale, offset) -> bool:
    """r * scale + offset == r * scale, bit for bit and type, for every int r: a zero offset
    and a positive float scale (r * scale is then a float, never -0.0: 0 * scale is +0.0 and
    |r| >= 1 gives at least scale; x + 0 is x for any other x)."""
    return type(scale) is float and scale > 0.0 and type(offset) in (int, float) and offset == 0


def _subtracts_nothing(offset) -> bool:
    """v - offset == v for every float v: offset int 0 or +0.0 (not -0.0: -0.0 - -0.0 is +0.0)."""
    return (type(offset) is int and offset == 0) or (type(offset) is float and offset == 0.0
                                                     and math.copysign(1.0, offset) > 0)


def _finite(*values) -> bool:
    return all(type(v) in (int, float) and math.isfinite(v) for v in values)


def _constants(consts: dict):
    def c(value) -> str:     # a constant of the generated code, by name (exact, any type)
        key = f"k{len(consts)}"
        consts[key] = value
        return key
    return c


def _exec(consts: dict, lines: list, name: str) -> dict:
    namespace = dict(consts)
    exec(compile("\n".join(lines) + "\n", f"<layout {name}>", "exec"), namespace)
    return namespace


def _field_bits(message: cantools.database.can.Message, signal) -> tuple[int, int] | None:
    """(shift, length) of a signal in the payload int of its byte order, found with cantools."""
    raw_all_ones = -1 if signal.is_signed else (1 << signal.length) - 1
    data = {s.name: 0 for s in message.signals}
    data[signal.name] = raw_all_ones
    payload = message.encode(data, scaling=False, strict=False)
    mask = int.from_bytes(payload, "little" if signal.byte_order == "little_endian" else "big")
    if mask == 0:
        return None
    shift = (mask & -mask).bit_length() - 1
    if mask >> shift != (1 << signal.length) - 1:
        return None          # not contiguous: leave it to cantools
    return shift, signal.length


def compile_layout(message: cantools.database.can.Message) -> MessageLayout | None:
    """The message's layout, or None if it needs cantools' general machinery."""
    if message.is_container or message.is_multiplexed() or not message.signals:
        return None
    fields = []
    for sig in message.signals:
        conv = sig.conversion
        # a signal with a value table wraps its numeric conversion: scale as that one does
        inner = getattr(conv, "_conversion", conv)
        if conv.is_float or inner.is_float:
            return None
        bits = _field_bits(message, sig)
        if bits is None:
            return None
        shift, length = bits
        identity = isinstance(inner, cantools.database.conversion.IdentityConversion)
        linear = type(inner) is cantools.database.conversion.LinearConversion
        fields.append(_Field(sig.name, sig.byte_order == "little_endian", shift, (1 << length) - 1,
                             (1 << (length - 1)) if sig.is_signed else 0, inner.scale, inner.offset,
                             identity, conv.numeric_scaled_to_raw, linear))
    return MessageLayout(message, tuple(fields))
