"""The one own-frame rule: which frames are the gateway's own outputs, not inputs.

`gateway_output_ids(codec)` are the IDs the gateway sends (ESC_TgPrs 0x3A0, GW_Status 0x3B0,
GW_Reference 0x3B1, and GW_MotorTorque 0x3A1): the DBC's frames of the gateway node;
`is_gateway_output(msg, ids)` is the rule every reader applies: a data frame (not an error or
remote frame: those the codec rejects) with a standard ID among them is an output, never an
input (the native input source gives nothing for it; the live gateway counts it as another
node sending our frames; compare counts it as the log's output).

Are a log's 0x3A0/0x3B0/0x3B1 (and, on a car with electric machines, 0x3A1) frames our gateway's
own, or another car's frames on the same IDs?

Our gateway sends ESC_TgPrs (0x3A0) and GW_Status (0x3B0) once per cycle, GW_Reference (0x3B1)
every 20 ms (rounded to whole cycles), and GW_MotorTorque (0x3A1) on a car with machines:
every frame the DBC says the gateway node sends is judged. A production
car's bus may carry anything on these IDs (a climate-control message on 0x3B0, say). Taking
such a frame for ours aligns compare's cycles to it and makes replay's --drop-commands drop
it. So the frames of a gateway ID are taken as ours only if, over the first WINDOW_S of the
log (at most SAMPLE frames of the ID):

- every one decodes strictly under our DBC (wire.codec: DLC, reserved bits, ranges);
- they come at a gateway's cycle: median spacing within the gateway's rate range
  (runtime.gateway.RATE_RANGE_HZ: 1-20 ms; GW_Reference, sent every round(20 ms x rate)
  cycles: 10-30 ms), and regular (90 % of the spacings within
  +-50 % of the median, logger timestamps' resolution allowing);
- GW_Status' cycle_counter counts up by one from frame to frame (mod 2^16), and an E2E
  protected frame's alive counter (GW_MotorTorque's MOT_Counter, mod 16), in at least 90 % of
  the pairs (a dropped frame or two is not a foreign sender).

Otherwise they are foreign frames: one verdict per ID with its reason, reported once; the
frames are then neither outputs nor inputs (compare) and are replayed (replay).
"""
from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Iterable

import can

from rcp_gateway.wire.codec import (COMMAND_FRAME, MOTOR_COMMAND_FRAME, REFERENCE_FRAME, STATUS_FRAME, Codec,
                                    FrameError)
from rcp_gateway.wire.ids import GATEWAY_NODE

WINDOW_S = 2.0
SAMPLE = 40
MIN_FRAMES = 3
CYCLE_RANGE_S = (1e-3, 20e-3)      # 1000 .. 50 Hz (runtime.gateway.RATE_RANGE_HZ)
# GW_Reference: every round(0.020 x rate) cycles: 13.4 ms (74.9 Hz, 1 cycle) to 26.7 ms (75 Hz, 2)
CYCLE_RANGE_BY_FRAME_S = {REFERENCE_FRAME: (10e-3, 30e-3)}
REGULAR_SHARE = 0.9
COUNTER_SHARE = 0.9


@dataclass(frozen=True)
class OwnFrameVerdict:
    frame_id: int
    name: str
    ours: bool
    frames_judged: int
    reason: str

    def to_dict(self) -> dict:
        return {"id": f"0x{self.frame_id:03X}", "name": self.name, "ours": self.ours,
                "frames_judged": self.frames_judged, "reason": self.reason}

    def __str__(self) -> str:
        who = "the gateway's own" if self.ours else "NOT the gateway's (foreign frames on its ID)"
        return f"0x{self.frame_id:03X} ({self.name}): {who}: {self.reason}"


def gateway_output_ids(codec: Codec | None = None) -> frozenset[int]:
    """The IDs of the frames the DBC says the gateway node sends (0x3A0, 0x3A1, 0x3B0, 0x3B1): the DBC decides."""
    codec = codec or Codec()
    return frozenset(codec.frame_id(n) for n in codec.frames_sent_by(GATEWAY_NODE))


# sent once per cycle whatever the rate; every other frame of the gateway node (GW_Reference)
# every round(its DBC cycle time x rate) cycles, at least every cycle
EVERY_CYCLE = (COMMAND_FRAME, MOTOR_COMMAND_FRAME, STATUS_FRAME)


def send_interval_cycles(codec: Codec, name: str, rate_hz: float) -> int:
    """Every how many cycles the gateway sends its frame `name` (runtime.gateway), from the first."""
    return 1 if name in EVERY_CYCLE else max(1, round(codec.cycle_time(name) * rate_hz))


def frames_sent_in(cycles: int, rate_hz: float, codec: Codec | None = None, *,
                   motors: bool = False) -> dict[str, int]:
    """How many of each of its frames a transmitting gateway sends in its first `cycles` cycles
    (link up): the DBC's frames of the gateway node at send_interval_cycles; GW_MotorTorque only
    on a car with electric machines (motors)."""
    codec = codec or Codec()
    return {n: -(-cycles // send_interval_cycles(codec, n, rate_hz))
            for n in codec.frames_sent_by(GATEWAY_NODE) if motors or n != MOTOR_COMMAND_FRAME}


def is_gateway_output(msg: can.Message, ids: frozenset[int]) -> bool:
    """The own-frame rule (module docstring): a data frame, standard ID, one of `ids`."""
    return (msg.arbitration_id in ids and not msg.is_extended_id
            and not msg.is_error_frame and not msg.is_remote_frame)


def judge_gateway_frames(messages: Iterable[can.Message], codec: Codec | None = None, *,
                         window_s: float = WINDOW_S, sample: int = SAMPLE) -> dict[int, OwnFrameVerdict]:
    """Read `messages` (a log, in order) up to window_s after its first frame, or until every
    gateway ID has `sample` frames; a verdict for every gateway ID seen."""
    codec = codec or Codec()
    names = {codec.frame_id(n): n for n in codec.frames_sent_by(GATEWAY_NODE)}
    seen: dict[int, list[can.Message]] = {}
    t0 = None
    for msg in messages:
        if t0 is None:
            t0 = msg.timestamp
        if msg.timestamp - t0 > window_s:
            break
        if msg.arbitration_id in names and not msg.is_extended_id and not msg.is_error_frame:
            got = seen.setdefault(msg.arbitration_id, [])
            if len(got) < sample:
                got.append(msg)
            if len(seen) == len(names) and all(len(v) >= sample for v in seen.values()):
                break
    return {i: _judge(i, names[i], frames, codec) for i, frames in seen.items()}


def _judge(frame_id: int, name: str, frames: list[can.Message], codec: Codec) -> OwnFrameVerdict:
    n = len(frames)

    def foreign(reason: str) -> OwnFrameVerdict:
        return OwnFrameVerdict(frame_id, name, False, n, reason)

    decoded = []
    for m in frames:
        if m.is_remote_frame:
            return foreign("a remote frame")
        try:
            decoded.append(codec.decode(m))
        except FrameError as err:
            return foreign(f"does not decode under our DBC ({err.reason}: {err})")
    if n < MIN_FRAMES:
        return foreign(f"only {n} frame(s) in the first {WINDOW_S:g} s: not a gateway's cycle")
    dts = [b.timestamp - a.timestamp for a, b in zip(frames, frames[1:])]
    span = frames[-1].timestamp - frames[0].timestamp
    period = span / (n - 1)                       # robust to a logger's coarse timestamps
    lo, hi = CYCLE_RANGE_BY_FRAME_S.get(name, CYCLE_RANGE_S)
    if not lo <= period <= hi:
        return foreign(f"every {period * 1e3:.1f} ms, a gateway sends every "
                       f"{lo * 1e3:g}-{hi * 1e3:g} ms")
    # coarse timestamps (10 ms loggers) bunch frames; judge regularity only above the resolution
    median = statistics.median(dts)
    if median > 0:
        regular = sum(abs(d - median) <= 0.5 * median + 1e-4 for d in dts) / len(dts)
        if regular < REGULAR_SHARE:
            return foreign(f"irregular: {100 * regular:.0f} % of the spacings within +-50 % of "
                           f"{median * 1e3:.1f} ms")
    counter, modulo, what = (("cycle_counter", 65536, "cycle counter") if name == STATUS_FRAME else
                             (codec.counter_signal(name), 16, "alive counter"))
    if counter is not None:
        counters = [int(f.values[counter]) for f in decoded]
        steps = sum((b - a) % modulo == 1 for a, b in zip(counters, counters[1:])) / (n - 1)
        if steps < COUNTER_SHARE:
            return foreign(f"{counter} counts up by one in only {100 * steps:.0f} % of the frames")
    return OwnFrameVerdict(frame_id, name, True, n,
                           f"{n} frames decode strictly, every {period * 1e3:.2f} ms"
                           + (f", {what} counting" if counter is not None else ""))
