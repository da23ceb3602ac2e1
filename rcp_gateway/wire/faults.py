"""Fault injection on the bus: a python-can bus that drops, delays, duplicates, reorders and
corrupts chosen frames in chosen time windows, silences a sender, or floods the bus.

`FaultyBus(bus, faults, clock=...)` wraps any `can.BusABC` and is one itself, so it goes
wherever a bus goes: the lockstep `simulate()` (time = simulated time, every random choice
from a seeded generator, so a faulted run is as reproducible as a clean one),
`rcp-gateway run` and `sim-plant run` (time = the process's own clock).

Faults act on the frames that cross the wrapper in the chosen direction(s): "tx" (what this
node sends, i.e. what goes on the wire: use it when the wrapper sits at the sender),
"rx" (what this node receives) or "both". Injected frames (flood) model a foreign node: they
go on the wire *and* into this node's own receive stream, since a node does not normally
receive its own frames. A delayed frame leaves at the first bus call (or `pump()`) at or
after its due time, so its resolution is the user's polling period (1 ms in lockstep).

Spec syntax (CLI `--fault SPEC`, repeatable; times in seconds of the user's clock):

    KIND:IDS[:PARAM...][@T0[-T1]]      IDS (hex, as candump): 0D0 | 0x0D0,0C0 | *   no @: the whole run

    drop:0x0D0@2.0-2.5            lose every 0x0D0 in [2.0, 2.5) s     (p=0.3: each with probability 0.3)
    stop:0x0D0@2.0                the sender of 0x0D0 falls silent from 2.0 s on
    delay:0x0D0:15ms@2.0-2.5      deliver 15 ms late (also 0.015 or 0.015s)
    duplicate:0x0D0@2.0-2.5       every frame twice                   (p=...: some frames)
    reorder:0x0D0@2.0-2.5         swap consecutive frames of the ID (one held back one cycle)
    corrupt:0x0D0@2.0-2.5         flip one random payload bit         (bits=3: three bits;
                                  bit=60: that bit, DBC numbering; dlc: a wrong DLC)
    flood:0x000:2000/s@1.0-1.5    a foreign node sends 0x000 at 2000 frames/s (8 zero bytes;
                                  data=HEX for another payload, e.g. a rogue 0x3A0 command)
"""
from __future__ import annotations

import heapq
import math
import random
import re
import time
from collections import deque
from dataclasses import dataclass
from decimal import Decimal
from typing import Callable, Iterable, Sequence

import can

from rcp_gateway.wire.bus import BusWrapper
from rcp_gateway.wire.ids import parse_id

KINDS = ("drop", "stop", "delay", "duplicate", "reorder", "corrupt", "flood")
_ALIASES = {"dup": "duplicate"}
DIRECTIONS = ("tx", "rx", "both")
_MAX_ID = 0x7FF                      # classic CAN, 11-bit IDs (the DBC's)
_POLL_S = 1e-3                       # blocking recv() wakes this often while something is time-triggered


@dataclass(frozen=True)
class Fault:
    """One fault: what (kind), on which frames (ids, None = every ID), when ([start, end) s)."""
    kind: str
    ids: frozenset[int] | None = None
    start: float = 0.0
    end: float = math.inf
    probability: float = 1.0         # drop / duplicate / corrupt: share of the matching frames
    delay: float = 0.0               # delay: s
    corrupt: str = "bits"            # corrupt: "bits" (random flips), "bit" (one given bit), "dlc"
    bits: int = 1                    # corrupt bits: number of flips
    bit: int = 0                     # corrupt bit: bit index, DBC numbering (byte * 8 + bit, Intel)
    rate: float = 0.0                # flood: frames/s
    data: bytes = bytes(8)           # flood: payload

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r} (known: {', '.join(KINDS)})")
        if self.ids is not None:
            object.__setattr__(self, "ids", frozenset(self.ids))
            bad = [i for i in self.ids if not 0 <= i <= _MAX_ID]
            if bad or not self.ids:
                raise ValueError(f"{self.kind}: IDs must be 11-bit (0x000-0x7FF), got {sorted(self.ids)}")
        if not (math.isfinite(self.start) and self.start >= 0.0 and self.end > self.start):
            raise ValueError(f"{self.kind}: window [{self.start}, {self.end}) s must be 0 <= start < end")
        if not 0.0 < self.probability <= 1.0:
            raise ValueError(f"{self.kind}: probability {self.probability} outside (0, 1]")
        if self.kind == "delay" and not (math.isfinite(self.delay) and 0.0 < self.delay <= 10.0):
            raise ValueError(f"delay: {self.delay} s outside (0, 10] s")
        if self.kind == "corrupt":
            if self.corrupt not in ("bits", "bit", "dlc"):
                raise ValueError(f"corrupt: mode {self.corrupt!r} (known: bits=N, bit=N, dlc)")
            if not 1 <= self.bits <= 64 or not 0 <= self.bit <= 63:
                raise ValueError("corrupt: bits=N needs 1 <= N <= 64, bit=N needs 0 <= N <= 63")
        if self.kind == "flood":
            if self.ids is None or len(self.ids) != 1:
                raise ValueError("flood: needs exactly one ID (e.g. flood:0x000:2000/s)")
            if not (math.isfinite(self.rate) and 0.0 < self.rate <= 20_000.0):
                raise ValueError(f"flood: rate {self.rate} frames/s outside (0, 20000] "
                                 f"(500 kbit/s carries about 3700 frames/s)")
            if len(self.data) > 8:
                raise ValueError(f"flood: payload of {len(self.data)} bytes (classic CAN: at most 8)")

    def active(self, t: float) -> bool:
        return self.start <= t < self.end

    def matches(self, msg: can.Message) -> bool:
        return (not msg.is_extended_id and not msg.is_error_frame
                and (self.ids is None or msg.arbitration_id in self.ids))

    def __str__(self) -> str:
        """The spec this fault parses from (round trip: parse_fault(str(f)) == f, every float
        exactly: `spec_number`)."""
        ids = "*" if self.ids is None else ",".join(f"0x{i:03X}" for i in sorted(self.ids))
        params = []
        if self.probability != 1.0:
            params.append(f"p={spec_number(self.probability)}")
        if self.kind == "delay":
            params.append(f"{spec_number(self.delay)}s")
        if self.kind == "corrupt":
            params.append({"bits": f"bits={self.bits}", "bit": f"bit={self.bit}", "dlc": "dlc"}[self.corrupt])
        if self.kind == "flood":
            params.append(f"{spec_number(self.rate)}/s")
            if self.data != bytes(8):
                params.append(f"data={self.data.hex()}")
        window = "" if (self.start, self.end) == (0.0, math.inf) else \
            f"@{spec_number(self.start, True)}" + ("" if self.end == math.inf else f"-{spec_number(self.end, True)}")
        return ":".join([self.kind, ids, *params]) + window


def spec_number(x: float, window: bool = False) -> str:
    """x as a fault spec writes it: `:g` (2, 2.5, 0.015) where that parses back to the same
    float, else the shortest that does (repr: 0.08726646259971647, 0.0123456789); in a window
    (window=True: T0-T1, where "-" separates) without an exponent (1e-05 -> 0.00001) and
    -0.0 as 0."""
    s = f"{x:g}"
    if repr(float(s)) != repr(x):
        s = repr(x)
    if window and ("e" in s or s.startswith("-")):
        s = "0" if x == 0.0 else format(Decimal(s), "f")
    return s


def _seconds(text: str) -> float:
    m = re.fullmatch(r"([0-9.eE+-]+)\s*(ms|s)?", text.strip())
    if not m:
        raise ValueError(f"not a time: {text!r} (e.g. 0.015, 15ms)")
    return float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)


def parse_fault(spec: str) -> Fault:
    """A Fault from its textual spec (module docstring). ValueError with the reason if malformed."""
    text = spec.strip()
    body, _, window = text.partition("@")
    parts = body.split(":")
    if len(parts) < 2:
        raise ValueError(f"fault {spec!r}: expected KIND:IDS[:PARAM...][@T0[-T1]], e.g. drop:0x0D0@2.0-2.5")
    kind = _ALIASES.get(parts[0].strip().lower(), parts[0].strip().lower())
    kw: dict = {}
    try:
        ids_text = parts[1].strip()
        if ids_text != "*":
            kw["ids"] = frozenset(parse_id(x) for x in ids_text.split(","))
        if kind == "corrupt":
            kw["corrupt"] = "bits"
        for p in (x.strip() for x in parts[2:]):
            key, eq, value = p.partition("=")
            if key == "p" and eq:
                kw["probability"] = float(value)
            elif key == "data" and eq:
                kw["data"] = bytes.fromhex(value)
            elif kind == "corrupt" and key in ("bits", "bit") and eq:
                kw["corrupt"], kw[key] = key, int(value, 0)
            elif kind == "corrupt" and p == "dlc":
                kw["corrupt"] = "dlc"
            elif kind == "flood" and p.endswith("/s"):
                kw["rate"] = float(p[:-2])
            elif kind == "delay" and not eq:
                kw["delay"] = _seconds(p)
            else:
                raise ValueError(f"parameter {p!r} does not apply to {kind}")
        if window:
            t0, dash, t1 = window.partition("-")
            kw["start"] = float(t0)
            if dash and t1.strip():
                kw["end"] = float(t1)
        if kind == "stop" and "end" in kw:
            raise ValueError("stop has no end (use drop:IDS@T0-T1 for a gap)")
        if kind == "delay" and "delay" not in kw:
            raise ValueError("delay needs a time, e.g. delay:0x0D0:15ms")
        if kind == "flood" and "rate" not in kw:
            raise ValueError("flood needs a rate, e.g. flood:0x000:2000/s")
        return Fault(kind, **kw)
    except ValueError as err:
        raise ValueError(f"fault {spec!r}: {err}") from None


def parse_faults(specs: Iterable[str]) -> tuple[Fault, ...]:
    return tuple(parse_fault(s) for s in specs)


@dataclass
class FaultStats:
    """Frames each fault acted on (index = position in the fault list), and injection totals."""
    frames: list[int]
    injected: int = 0
    send_errors: int = 0             # copies, delayed and injected frames the inner bus refused
    wire_frames: int = 0             # frames this wrapper put on the wire (inner.send went through)
    held: int = 0                    # frames still delayed / held back when asked

    def to_dict(self, faults: Sequence[Fault]) -> dict:
        return {"faults": [{"spec": str(f), "frames": n} for f, n in zip(faults, self.frames)],
                "injected": self.injected, "send_errors": self.send_errors,
                "wire_frames": self.wire_frames, "held": self.held}


# processing order of the kinds on one frame: losses first, then damage, then copies, then holds
_ORDER = {"drop": 0, "stop": 0, "corrupt": 1, "duplicate": 2, "delay": 3, "reorder": 4}


class FaultyBus(BusWrapper):
    """A bus that applies `faults` to the frames crossing it; see the module docstring.

    clock: an object with now() (a runtime Clock) or a callable returning seconds; fault
    windows are in its time. Default: seconds since construction, monotonic.
    seed: any int/str; with the same seed, frames and clock the same frames are faulted.
    inject: generate the flood faults' frames here (in a lockstep with several wrapped
    nodes, only one of them should, or the flood would be doubled).
    """

    def __init__(self, bus: can.BusABC, faults: Sequence[Fault], clock=None, *, seed=0,
                 direction: str = "both", inject: bool = True, **kwargs):
        if direction not in DIRECTIONS:
            raise ValueError(f"direction {direction!r} (known: {', '.join(DIRECTIONS)})")
        self.inner = bus
        self.faults = tuple(faults)
        if clock is None:
            t0 = time.monotonic()
            self._now: Callable[[], float] = lambda: time.monotonic() - t0
        else:
            self._now = clock.now if hasattr(clock, "now") else clock
        self.direction = direction
        self.inject = inject
        self.stats = FaultStats([0] * len(self.faults))
        # str seeds hash through sha512 in random.Random: reproducible across processes
        self._rng = random.Random(f"rcp-faults:{seed}")
        self._chain = sorted((i for i, f in enumerate(self.faults) if f.kind != "flood"),
                             key=lambda i: _ORDER[self.faults[i].kind])
        self._floods = [i for i, f in enumerate(self.faults) if f.kind == "flood"]
        now = self._now()   # a flood attached late (a reconnect) starts now, without a burst of the past
        self._flood_k = {i: max(0, math.ceil((now - self.faults[i].start) * self.faults[i].rate - 1e-9))
                         for i in self._floods}             # next frame index of each flood
        self._held: dict[tuple[int, str, int], can.Message] = {}   # reorder: (fault, dir, id) -> frame
        self._pending: list[tuple[float, int, str, can.Message]] = []  # delayed: (due, seq, dir, msg)
        self._seq = 0
        self._rx_ready: deque[can.Message] = deque()
        super().__init__(bus, "faulty", **kwargs)

    # -- the fault chain ------------------------------------------------------------------
    def _apply(self, msg: can.Message, now: float, way: str) -> list[can.Message]:
        """The frames to deliver now in place of msg (held ones are queued for later)."""
        frames = [msg]
        for i in self._chain:
            f = self.faults[i]
            if not frames:
                break
            if not f.active(now):
                continue
            out = []
            for m in frames:
                if not f.matches(m) or (f.probability < 1.0 and self._rng.random() >= f.probability):
                    out.append(m)
                    continue
                self.stats.frames[i] += 1
                if f.kind in ("drop", "stop"):
                    pass
                elif f.kind == "corrupt":
                    out.append(self._corrupt(m, f))
                elif f.kind == "duplicate":
                    out += [m, _copy(m)]
                elif f.kind == "delay":
                    self._hold_until(now + f.delay, way, _copy(m, m.timestamp + f.delay))
                else:  # reorder: hold one frame of the ID, let the next one overtake it
                    key = (i, way, m.arbitration_id)
                    held = self._held.pop(key, None)
                    if held is None:
                        self._held[key] = m
                    else:   # the held one goes on the wire now, after the newer frame
                        out += [m, _copy(held, m.timestamp)]
            frames = out
        return frames

    def _corrupt(self, m: can.Message, f: Fault) -> can.Message:
        data = bytearray(m.data)
        if f.corrupt == "dlc":
            dlc = self._rng.choice([n for n in range(9) if n != len(data)])
            data = data[:dlc] + bytearray(self._rng.getrandbits(8) for _ in range(dlc - len(data)))
        elif data:
            n_bits = 8 * len(data)
            positions = [f.bit] if f.corrupt == "bit" else self._rng.sample(range(n_bits), min(f.bits, n_bits))
            for b in positions:
                if b < n_bits:
                    data[b // 8] ^= 1 << (b % 8)
        return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                           data=bytes(data), dlc=len(data), timestamp=m.timestamp, channel=m.channel)

    def _hold_until(self, due: float, way: str, msg: can.Message) -> None:
        heapq.heappush(self._pending, (due, self._seq, way, msg))
        self._seq += 1

    def _deliver(self, msg: can.Message, way: str) -> None:
        if way == "rx":
            self._rx_ready.append(msg)
            return
        try:
            self.inner.send(msg, timeout=0.0)
            self.stats.wire_frames += 1
        except can.CanError:
            self.stats.send_errors += 1

    # -- time-triggered work ----------------------------------------------------------------
    def pump(self) -> None:
        """Release what is due (delayed frames, reorder holds of ended windows, flood frames).
        Called by every send/recv; a lockstep calls it at every tick for exact timing."""
        now = self._now()
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, _, way, msg = heapq.heappop(self._pending)
            self._deliver(msg, way)
        for key in [k for k in self._held if not self.faults[k[0]].active(now)]:
            self._deliver(self._held.pop(key), key[1])
        if self.inject:
            for i in self._floods:
                f = self.faults[i]
                (frame_id,) = f.ids
                while True:
                    due = f.start + self._flood_k[i] / f.rate
                    if due > now + 1e-9 or due >= f.end:
                        break
                    self._flood_k[i] += 1
                    msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=f.data,
                                      timestamp=due)
                    self.stats.frames[i] += 1
                    self.stats.injected += 1
                    self._deliver(msg, "tx")           # the other nodes see it on the wire
                    self._rx_ready.append(_copy(msg))  # and so does this one
        self.stats.held = len(self._pending) + len(self._held)

    def _time_triggered(self) -> bool:
        now = self._now()
        return bool(self._pending or self._held
                    or (self.inject and any(self.faults[i].end > now for i in self._floods)))

    # -- can.BusABC -------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.pump()
        if self.direction == "rx":
            self.inner.send(msg, timeout)
            self.stats.wire_frames += 1
            return
        out = self._apply(msg, self._now(), "tx")
        for j, m in enumerate(out):
            if j == 0:
                self.inner.send(m, timeout)   # the caller's frame: its errors are the caller's
                self.stats.wire_frames += 1
            else:
                self._deliver(m, "tx")

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self.pump()
            if self._rx_ready:
                return self._rx_ready.popleft(), False
            busy = self._time_triggered()
            if deadline is None:
                wait = _POLL_S if busy else None
            else:
                remaining = max(deadline - time.monotonic(), 0.0)
                wait = min(remaining, _POLL_S) if busy else remaining
            msg = self.inner.recv(timeout=wait)
            if msg is not None:
                if self.direction == "tx":
                    self._rx_ready.append(msg)
                else:
                    self._rx_ready.extend(self._apply(msg, self._now(), "rx"))
                continue
            if deadline is not None and time.monotonic() >= deadline:
                self.pump()
                return (self._rx_ready.popleft() if self._rx_ready else None), False

    def summary(self) -> dict:
        return self.stats.to_dict(self.faults)


def _copy(m: can.Message, timestamp: float | None = None) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, data=bytes(m.data), dlc=m.dlc,
                       timestamp=m.timestamp if timestamp is None else timestamp, channel=m.channel)


def format_fault_summary(summary: dict) -> str:
    """One line per fault: spec and frames it acted on."""
    lines = [f"fault {d['spec']}: {d['frames']} frames" for d in summary["faults"]]
    if summary.get("send_errors"):
        lines.append(f"faults: {summary['send_errors']} injected/copied frames refused by the bus")
    return "\n".join(lines)
