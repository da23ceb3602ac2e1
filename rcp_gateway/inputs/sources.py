"""Input sources: the one decode path from a bus message to the gateway's native frames.

The `Gateway` takes one `InputSource` and hands it every message it receives; nothing else
decodes inputs. Design: the codec (`wire.codec.Codec`) is the only decoder of our DBC, and an
input source is the object that stands between a bus and the gateway with one interface:

- `NativeSource`, our own bus (dbc/rcp_gateway.dbc): the codec's strict decode, and the one
  own-frame rule (`wire.own_frames.is_gateway_output`): the gateway's own frames (0x3A0, 0x3B0, 0x3B1, 0x3A1) give
  no input;
- `inputs.signal_map.MappedSource`, another car's bus: its DBC (through `wire.dbc`) and a
  signal map fill our input frames, in SI units, from the foreign frames;
- wrappers that count what passes (`lockstep.compare.CountingSource`) implement the same
  protocol around either.

Whoever needs to know something about a source asks the protocol (`output_ids`,
`inputs_declared`, `channel`, `report()`, `reset()`), never its class.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import can

from rcp_gateway.algorithms.interface import SCALAR_FIELDS, WHEEL_FIELDS
from rcp_gateway.wire.codec import INPUT_FRAMES, WHEELS, Codec, Frame
from rcp_gateway.wire.own_frames import gateway_output_ids, is_gateway_output


@runtime_checkable
class InputSource(Protocol):
    name: str
    codec: Codec                              # our DBC's codec: the native frames it fills are this codec's
    expected_frames: tuple[str, ...]          # native input frames (INPUT_FRAMES keys) it can fill
    frame_timeouts: dict[str, float] | None   # per native frame timeout in s (None: SensorSnapshot's)
    missing_inputs: frozenset[str]            # EscInputs field names this source never provides
    inputs_declared: bool    # True: the source declares what the car has (a signal map), so an input it
    #                          fills that never came is the log's loss; False (our own bus): an input
    #                          no frame filled is one the bus does not carry
    channel: str | None      # only this channel's frames are the source's (None: every channel)
    output_ids: frozenset[int]   # the gateway's own IDs on this bus (our bus: every frame the DBC's GW node sends; a foreign bus: none)

    def frames(self, msg: can.Message) -> list[Frame]:
        """Native Frames (SI values) for one message; [] if irrelevant or one of the gateway's
        own outputs; FrameError if bad."""
        ...

    def is_output(self, msg: can.Message) -> bool:
        """Is this message one of the gateway's own outputs (the own-frame rule)? Asked only
        of a message for which frames() gave nothing."""
        ...

    def reset(self) -> None:
        """Start afresh (a new log): held values, learnt offsets, counts."""
        ...

    def report(self) -> dict:
        """What the source did, for compare's JSON ({} when there is nothing to say)."""
        ...


class NativeSource:
    """Our own bus: the codec's strict decode, nothing else.

    The gateway's own output frames (0x3A0, 0x3B0, 0x3B1, 0x3A1) are not inputs: `frames` returns [] for
    them (the live gateway counts them as another sender's, compare as the log's outputs)."""

    name = "native"
    inputs_declared = False
    channel = None

    def __init__(self, codec: Codec | None = None):
        self.codec = codec or Codec()
        self.expected_frames = tuple(INPUT_FRAMES)
        self.frame_timeouts = None
        self.missing_inputs = frozenset()
        self.output_ids = gateway_output_ids(self.codec)
        # ID -> the codec's fused decode of its classic data frames (Codec.frame_function), for
        # the IDs of the DBC that have one (asked once an ID)
        self._fused: dict[int, object] = {}

    def frames(self, msg: can.Message) -> list[Frame]:
        # (the ID test first: most frames are inputs, and this runs for every frame)
        frame_id = msg.arbitration_id
        if frame_id in self.output_ids and is_gateway_output(msg, self.output_ids):
            return []
        # codec.decode(msg)'s first step written in: the fused decode of a classic data frame,
        # counted as decode() counts it; whatever it leaves undecided (None), and any other
        # frame, through decode() itself
        fn = self._fused.get(frame_id)
        if fn is None and frame_id not in self._fused and len(self._fused) < 4096:
            fn = self._fused[frame_id] = self.codec.frame_function(frame_id)
        if (fn is not None and not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd)
                and (frame := fn(msg.data, msg.timestamp)) is not None):
            self.codec.stats.decoded[frame.name] += 1
            return [frame]
        return [self.codec.decode(msg)]

    def is_output(self, msg: can.Message) -> bool:
        return is_gateway_output(msg, self.output_ids)

    def reset(self) -> None:
        pass               # stateless: the codec's counts are the gateway's

    def report(self) -> dict:
        return {}


def input_frames(codec: Codec) -> dict[str, frozenset[str]]:
    """EscInputs field -> the native input frames whose signals fill it."""
    sigs = {f: set(codec.signal_names(f)) for f in INPUT_FRAMES}
    out = {}
    for name in SCALAR_FIELDS:
        out[name] = frozenset(f for f, s in sigs.items() if name in s)
    for name, pattern in WHEEL_FIELDS.items():
        wanted = {pattern.format(w) for w in WHEELS}
        out[name] = frozenset(f for f, s in sigs.items() if wanted & s)
    return out
