"""`rcp-gateway replay`: put a recorded CAN log back on a bus with its original timing.

Every format python-can reads (`can.LogReader`: candump `.log`, `.asc`, `.blf`, `.trc`,
`.csv`, also gzip-compressed `.log.gz`...). The options are the ones users know from
can-utils' `canplayer` and python-can's `can.player`:

  --loop N | inf      play the log N times (default 1)
  --speed FACTOR      2 = twice as fast, 0.5 = half speed
  --skip-gaps S       a silence longer than S seconds (log time) is shortened to S
  --filter / --exclude IDS   hex IDs and ranges, `0C0,100-102,0x2A1`
  --remap OLD:NEW     send frames logged with ID OLD as NEW (hex)
  --drop-commands     (default) do not replay the frames the gateway sends (0x3A0, 0x3B0, 0x3B1; 0x3A1 on a car with machines)

Timing is an ABSOLUTE schedule: frame i is due at start + (t_i - t_0 - shortened gaps) / speed
and the player sleeps until that instant (MonotonicClock), so a late frame never delays the
ones after it and sleeps never accumulate error. What the player could not hold is
measured, not hidden: the pacing error (send time minus due time) per frame, reported as
p50/p99/max at the end with the frames sent and the send errors.

Which frames go out and when (`Schedule`) is a pure generator: no bus, no clock. The
player (`play`) only sleeps and sends.

Why --drop-commands is the default: this project replays a recorded drive into a LIVE
gateway (`rcp-gateway run`), which answers with its own 0x3A0 (wheel target pressures) and
0x3B0. Replaying the log's recorded commands as well would put two sources of brake
pressure commands on one bus (a real HCU would act on both, and any comparison of the
two would be meaningless). A faithful copy of the whole log is one flag away:
`--no-drop-commands`.
"""
from __future__ import annotations

import errno
import math
import random
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, NamedTuple

import can

from rcp_gateway.runtime.clock import Clock, MonotonicClock
from rcp_gateway.logs.reader import LogError, LogProblem, read_log
from rcp_gateway.runtime.ratekeeper import percentiles_ms
from rcp_gateway.wire.ids import MAX_STD_ID, parse_id

STOP_POLL_S = 0.05             # a stop request is seen within this, even during a long gap
SEND_RETRY_S = 0.02            # ENOBUFS / full tx queue: retry this long (a 500 kbit/s bus
SEND_BACKOFF_S = 0.0005        # drains ~150 frames meanwhile), then count a send error
MAX_CONSECUTIVE_SEND_ERRORS = 200   # a bus that refuses everything: stop, do not count forever
PACING_SAMPLES = 1_000_000     # exact percentiles up to this many frames, reservoir sample after


# -- parsing the options ----------------------------------------------------------------
@dataclass(frozen=True)
class IdSet:
    """IDs and inclusive ranges, from `0C0,100-102,0x2A1`."""
    ranges: tuple[tuple[int, int], ...]

    @classmethod
    def parse(cls, text: str) -> "IdSet":
        ranges = []
        for part in (p for p in text.split(",") if p.strip()):
            lo, sep, hi = part.partition("-")
            a, b = parse_id(lo), parse_id(hi) if sep else parse_id(lo)
            if b < a:
                raise ValueError(f"bad ID range {part!r}: the end is below the start")
            ranges.append((a, b))
        if not ranges:
            raise ValueError(f"no CAN IDs in {text!r}")
        return cls(tuple(ranges))

    @classmethod
    def of(cls, ids: Iterable[int]) -> "IdSet":
        return cls(tuple((i, i) for i in ids))

    def __contains__(self, can_id: int) -> bool:
        return any(lo <= can_id <= hi for lo, hi in self.ranges)

    def __or__(self, other: "IdSet") -> "IdSet":
        return IdSet(self.ranges + other.ranges)

    def __str__(self) -> str:
        return ",".join(f"{a:03X}" if a == b else f"{a:03X}-{b:03X}" for a, b in self.ranges)


def parse_remap(text: str) -> dict[int, int]:
    """`3A0:3A8` or `3A0:3A8,3B0:3B8` -> {0x3A0: 0x3A8, 0x3B0: 0x3B8}."""
    out: dict[int, int] = {}
    for part in (p for p in text.split(",") if p.strip()):
        old, sep, new = part.partition(":")
        if not sep:
            raise ValueError(f"bad remap {part!r}: expected OLD:NEW in hex, e.g. 3A0:3A8")
        old_id, new_id = parse_id(old), parse_id(new)
        if old_id in out and out[old_id] != new_id:
            raise ValueError(f"remap {old.strip()} given twice ({out[old_id]:X} and {new_id:X})")
        out[old_id] = new_id
    return out


def gateway_command_ids() -> frozenset[int]:
    """IDs of the frames the DBC says the gateway sends (0x3A0, 0x3B0, 0x3B1, 0x3A1): wire.own_frames decides."""
    from rcp_gateway.wire.own_frames import gateway_output_ids
    return gateway_output_ids()


def own_gateway_ids(path, channel: str | None = None) -> tuple[frozenset[int], dict]:
    """The gateway IDs whose frames in this log are our gateway's own (wire.own_frames), and
    the verdict for every gateway ID the log carries. Frames of another car that happen to
    use 0x3A0/0x3B0/0x3B1/0x3A1 are not ours and are replayed."""
    from rcp_gateway.wire.own_frames import judge_gateway_frames
    ids = gateway_command_ids()
    msgs = (m for m in log_messages(path) if channel is None or str(m.channel) == channel)
    verdicts = {i: v for i, v in judge_gateway_frames(msgs).items() if i in ids}
    return frozenset(i for i, v in verdicts.items() if v.ours), verdicts


# -- which frames, at which due times (pure) -----------------------------------------------
@dataclass(frozen=True)
class ReplayPlan:
    speed: float = 1.0
    loops: int | None = 1                 # None: until stopped
    skip_gaps: float | None = None        # seconds of log time; None: keep every gap
    loop_gap: float | None = None         # seconds of log time between loops; None: auto
    include: IdSet | None = None          # None: every ID
    exclude: IdSet | None = None
    remap: dict[int, int] = field(default_factory=dict)
    drop: frozenset[int] = frozenset()    # e.g. gateway_command_ids()

    def __post_init__(self):
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"--speed must be a positive number, got {self.speed}")
        if self.loops is not None and self.loops < 1:
            raise ValueError(f"--loop must be >= 1 or inf, got {self.loops}")
        for name in ("skip_gaps", "loop_gap"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0 seconds, got {v}")


class Scheduled(NamedTuple):
    due: float           # seconds after the replay's start (first frame: 0)
    msg: can.Message     # what to send (remapped, no channel, fresh object)
    log_time: float      # the frame's timestamp in the log
    loop: int            # 0-based
    index: int           # position in the log (0-based, counting every frame read)


class Schedule:
    """Iterate to get `Scheduled` frames in send order. `source()` must return a fresh
    iterable of the log's messages each time it is called (once per loop).

    Rules, in this order: error frames are never sent; --filter keeps only its IDs,
    --exclude and --drop-commands remove theirs (all on the ID in the log); --remap then
    renames. Timing is computed on the frames that are sent: a gap between two sent frames
    longer than skip_gaps (log seconds) is shortened to skip_gaps; a log whose time runs
    backwards (merged files) sends those frames at once, in file order. Loop k+1 starts
    loop_gap after loop k's last frame (default: the smallest gap between two sent frames
    of the first loop, the log's own time grid; 0 if it has none). Everything is divided
    by speed at the end, so due times are exact multiples of the log's offsets."""

    def __init__(self, source: Callable[[], Iterable[can.Message]], plan: ReplayPlan):
        self.source = source
        self.plan = plan
        self.read = 0                  # frames read from the log, every loop
        self.scheduled = 0
        self.filtered = 0              # removed by --filter / --exclude
        self.dropped_commands = 0      # removed by --drop-commands
        self.error_frames = 0
        self.loops_started = 0
        self.loops_completed = 0
        self.log_span_s = 0.0          # first to last sent frame of one loop, log seconds

    def _keep(self, msg: can.Message) -> bool:
        p = self.plan
        if msg.is_error_frame:
            self.error_frames += 1
            return False
        can_id = msg.arbitration_id
        if (p.include is not None and can_id not in p.include) or (p.exclude is not None and can_id in p.exclude):
            self.filtered += 1
            return False
        if can_id in p.drop:
            self.dropped_commands += 1
            return False
        return True

    def _outgoing(self, msg: can.Message) -> can.Message:
        """A fresh frame without the log's channel: python-can's socketcan sends a frame that
        names a channel to THAT interface, and a log's names (can0, a lockstep bus) are not ours."""
        can_id = self.plan.remap.get(msg.arbitration_id, msg.arbitration_id)
        if can_id > MAX_STD_ID and not msg.is_extended_id:
            raise ValueError(f"remap {msg.arbitration_id:03X}:{can_id:X} gives an 11-bit frame a 29-bit ID")
        return can.Message(arbitration_id=can_id, is_extended_id=msg.is_extended_id,
                           is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd,
                           bitrate_switch=msg.bitrate_switch,
                           error_state_indicator=msg.error_state_indicator,
                           dlc=msg.dlc, data=None if msg.is_remote_frame else bytes(msg.data))

    def __iter__(self) -> Iterator[Scheduled]:
        p = self.plan
        loop_start = 0.0              # log seconds (shortened) at which this loop begins
        loop_gap = p.loop_gap
        loop = 0
        while p.loops is None or loop < p.loops:
            self.loops_started += 1
            t0 = prev = None          # the loop's first and the previous sent frame's log time
            removed = 0.0             # log seconds taken out by skip-gaps and backward steps
            offset = 0.0
            min_gap = math.inf
            index = -1
            for index, msg in enumerate(self.source()):
                self.read += 1
                if not self._keep(msg):
                    continue
                t = float(msg.timestamp)
                if t0 is None:
                    t0 = prev = t
                gap = t - prev
                if gap < 0:                                  # time ran backwards: no wait
                    removed += gap
                elif p.skip_gaps is not None and gap > p.skip_gaps:
                    removed += gap - p.skip_gaps
                if gap > 0:
                    min_gap = min(min_gap, gap)
                prev = t
                # absolute: from the loop's first frame, not a sum of gaps
                offset = (t - t0) - removed
                self.scheduled += 1
                yield Scheduled((loop_start + offset) / p.speed, self._outgoing(msg), t, loop, index)
            if index < 0:
                if loop == 0:
                    raise LogError("the log has no CAN frames")
                break                                        # the source ran dry: stop looping
            if t0 is None:                                   # frames, but none survived
                break
            if loop == 0:
                self.log_span_s = offset
                if loop_gap is None:
                    loop_gap = min_gap if math.isfinite(min_gap) else 0.0
            self.loops_completed += 1
            loop_start += offset + loop_gap
            loop += 1

    def counts(self) -> dict:
        return {"frames_read": self.read, "frames_scheduled": self.scheduled, "filtered": self.filtered,
                "dropped_commands": self.dropped_commands, "error_frames_skipped": self.error_frames,
                "loops_completed": self.loops_completed, "log_span_s": self.log_span_s}


# -- reading a log -------------------------------------------------------------------------
class LogSource:
    """The log's frames through the one tolerant reader (rcp_gateway.logs.reader), as the
    Schedule's source: a damaged line is skipped and reported, like compare does, and the
    replay goes on. Called once per loop; the problems are those of the first pass."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.problems: list[LogProblem] = []
        self.problem_count = 0
        self.problems_by_kind: dict[str, int] = {}
        self._passes = 0

    def __call__(self) -> Iterator[can.Message]:
        log = read_log(self.path)
        first = self._passes == 0
        self._passes += 1
        yield from log
        if first:
            self.problems = [p for p in log.problems if p.kind != "empty"]
            self.problem_count = log.problem_count - log.problems_by_kind.get("empty", 0)
            self.problems_by_kind = {k: n for k, n in log.problems_by_kind.items() if k != "empty"}


def log_messages(path: str | Path) -> Iterator[can.Message]:
    """The log's good frames, in file order (LogError if the file cannot be read at all)."""
    return LogSource(path)()


def check_log(path: str | Path) -> None:
    """Fail now (before a bus is opened) if the log is missing, unreadable or empty."""
    gen = log_messages(path)
    try:
        if next(gen, None) is None:
            raise LogError(f"{path}: no CAN frames in it")
    finally:
        gen.close()


# -- pacing statistics ---------------------------------------------------------------------
class PacingStats:
    """Send time minus due time, seconds. Exact min/max/mean; percentiles from every sample
    up to PACING_SAMPLES frames, from a uniform reservoir of that size after (bounded memory
    for an endless --loop inf)."""

    def __init__(self, capacity: int = PACING_SAMPLES, seed: int = 0):
        self.capacity = capacity
        self.samples = array("d")
        self.count = 0
        self.total = 0.0
        self.max = -math.inf
        self.min = math.inf
        self._rng = random.Random(seed)

    def add(self, error_s: float) -> None:
        self.count += 1
        self.total += error_s
        self.max = max(self.max, error_s)
        self.min = min(self.min, error_s)
        if len(self.samples) < self.capacity:
            self.samples.append(error_s)
        else:                                   # Algorithm R
            j = self._rng.randrange(self.count)
            if j < self.capacity:
                self.samples[j] = error_s

    def to_dict(self) -> dict:
        if not self.count:
            return {k: 0.0 for k in ("pacing_p50_ms", "pacing_p99_ms", "pacing_max_ms",
                                     "pacing_min_ms", "pacing_mean_ms")}
        p50, p99 = percentiles_ms(self.samples, (50, 99))
        return {"pacing_p50_ms": p50, "pacing_p99_ms": p99, "pacing_max_ms": self.max * 1e3,
                "pacing_min_ms": self.min * 1e3, "pacing_mean_ms": self.total / self.count * 1e3}


# -- the player ----------------------------------------------------------------------------
@dataclass
class ReplayResult:
    frames_sent: int = 0
    send_errors: int = 0
    send_retries: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    last_send_error: str | None = None
    pacing: PacingStats = field(default_factory=PacingStats)

    def to_dict(self) -> dict:
        return {"frames_sent": self.frames_sent, "send_errors": self.send_errors,
                "send_retries": self.send_retries, "interrupted": self.interrupted,
                "wall_s": self.wall_s, "last_send_error": self.last_send_error,
                **self.pacing.to_dict()}


def _retryable(err: can.CanError) -> bool:
    """A full transmit queue: ENOBUFS from the kernel, or python-can's "Transmit buffer full"."""
    code = getattr(err, "error_code", None)
    return code in (errno.ENOBUFS, errno.EAGAIN) or "buffer full" in str(err).lower()


def _send(bus: can.BusABC, msg: can.Message, result: ReplayResult, clock: Clock) -> bool:
    deadline = None
    while True:
        try:
            bus.send(msg)
            return True
        except can.CanError as err:
            now = clock.now()
            deadline = now + SEND_RETRY_S if deadline is None else deadline
            if _retryable(err) and now < deadline:
                result.send_retries += 1
                clock.sleep_until(now + SEND_BACKOFF_S)
                continue
            result.send_errors += 1
            result.last_send_error = str(err)
            return False


def play(bus: can.BusABC, frames: Iterable[Scheduled], *, clock: Clock | None = None,
         should_stop: Callable[[], bool] = lambda: False,
         result: ReplayResult | None = None) -> ReplayResult:
    """Send each frame at its due time (start + due) on `clock`. The start is the moment the
    first frame is ready, so opening the log does not count as lateness. Pass `result` to keep
    the counts of a replay that raises (a log corrupt halfway, a bus that went away)."""
    clock = clock or MonotonicClock()
    result = ReplayResult() if result is None else result
    start = None
    consecutive_errors = 0
    try:
        for item in frames:
            if start is None:
                start = clock.now()
            due = start + item.due
            while True:              # bounded sleeps: SIGINT/SIGTERM is seen during long gaps
                if should_stop():
                    result.interrupted = True
                    return result
                now = clock.now()
                if now >= due:
                    break
                clock.sleep_until(min(due, now + STOP_POLL_S))
            if _send(bus, item.msg, result, clock):
                result.frames_sent += 1
                consecutive_errors = 0
                result.pacing.add(clock.now() - due)
            else:
                consecutive_errors += 1
                if consecutive_errors >= MAX_CONSECUTIVE_SEND_ERRORS:
                    raise can.CanOperationError(
                        f"{consecutive_errors} sends failed in a row, stopping; last: {result.last_send_error}")
        return result
    finally:
        result.wall_s = clock.now() - start if start is not None else 0.0   # first frame to the end


# -- the command ---------------------------------------------------------------------------
def format_summary(s: dict) -> str:
    return (f"sent {s['frames_sent']} frames in {s['wall_s']:.2f} s ({s['loops_completed']} loop(s) completed"
            + (", interrupted" if s["interrupted"] else "") + f"), send errors {s['send_errors']}"
            + (f" (last: {s['last_send_error']})" if s["send_errors"] else "")
            + f"; skipped: {s['filtered']} filtered, {s['dropped_commands']} gateway commands, "
            f"{s['error_frames_skipped']} error frames\n"
            f"pacing (send - due): p50 {s['pacing_p50_ms']:.3f} ms, p99 {s['pacing_p99_ms']:.3f} ms, "
            f"max {s['pacing_max_ms']:.3f} ms")
