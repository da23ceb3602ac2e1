"""Offline comparison: a recorded log through the real gateway, every algorithm in shadow mode.

    result = compare_log("run.blf", ("yaw-rate", "lateral-force"))
    result.algorithms["lateral-force"].interventions

The log's frames go through the gateway's own code: `Gateway.run` on its `Ratekeeper`
schedule (default 200 Hz), the same `SensorSnapshot` timeouts and safe-state rules, the
same `InterventionCounter`. Only the bus and the clock differ, as in lockstep:

- the bus is the log (`LogBus`, a python-can bus whose recv() hands out the frames the
  clock has reached and whose send() drops; the gateway is listen-only anyway);
- the clock is the log's timestamps (`LogClock`): sleeping until a deadline delivers every
  frame stamped at or before it (within TIME_TOLERANCE_S, since text formats round to
  1 us), so time runs as fast as the machine allows.

The active controller is "none" and every requested algorithm is a shadow: none of them
commands anything, all see the same inputs.

Time, decided here:
- file order is arrival order: a frame stamped earlier than its predecessor is delivered
  with it (its time is the running maximum), and logs.py reports it;
- a single timestamp more than MAX_GAP_S ahead of both neighbours is an outlier and is
  delivered with its predecessor (else every later frame would pile up behind it);
- a real gap (more than MAX_GAP_S without frames) is run for MAX_GAP_S (every input goes
  stale, the controllers go passive, open interventions close), then the schedule jumps to
  the next frame, as a late wake-up of the live loop would (the Ratekeeper skips the
  missed deadlines);
- schedule: if the log carries our gateway's status frame (0x3B0, sent once per cycle) in
  its first second, the cycles are aligned to it and end at its last one, so a log
  recorded from a live or lockstep run is compared on that run's own cycle times. Else the
  first cycle is at the first frame and the last at the last deadline before the last
  frame (a frame is seen at the next cycle; there is none after the log).

A log recorded with `run --time-scale N` (every clock N times slower, for a slow machine)
has its timestamps on the wall clock: compare runs it on the plant's time, t0 + (t - t0) / N
(t0 its first timestamp), so the gateway's 200 Hz and the ESCs' dt are the car's, as they
were live. N comes from the recording's sidecar (`run.log.json`, configuration.time_scale),
or from the caller (`compare --time-scale N`, which wins); `time_scale` and
`time_scale_from` say which was used. Every time in the result (cycles, episodes, duration)
is then the plant's; start_s/end_s stay the file's.

Coverage leaves out the wait for the first complete set of inputs, as a live run does
(runtime.coverage.InputWait: every frame the source expects received once; a car's ECUs do
not all start sending in the same cycle): those cycles at the log's start count neither as
cycles nor as missing inputs, so a recording gives the same coverage offline as live. A gap
after that counts as missing. A log that never carries a complete set is counted from its
first frame, as before (its `input_wait` says "complete": false). The gateway's cycles, the
interventions and their episodes are those of the whole log.

The log's own gateway frames (0x3A0, 0x3B0, 0x3B1, 0x3A1) are counted, never used as inputs. An algorithm that
needs an input the log never carried (the source's missing_inputs, or no frame filling it
in the whole log) is reported "not applicable" with the missing inputs, not run on NaNs
or zeros. If the steering shows a Sine with Dwell, the FMVSS 126 quantities that can be
computed from logged signals are added (`evaluation`); they describe the vehicle's
logged response (under whatever controlled it live), not the offline algorithms.
"""
from __future__ import annotations

import json
import math
import operator
import sys
import time
from array import array
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import can

from rcp_gateway.evaluation.text import number, plural
from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.registry import check_algorithm
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.coverage import (COVERED, COVERED_THRESHOLD, NOT_APPLICABLE, PARTIAL, UNCOVERED, InputWait,
                                          coverage_summary, describe_input_wait, format_count, format_safe_state,
                                          not_applicable_summary, total_by_status)
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.logs.reader import TIME_GAP_S, LogRead, read_log
from rcp_gateway.inputs.sources import InputSource, NativeSource, input_frames
from rcp_gateway.wire.codec import MOTOR_COMMAND_FRAME, STATUS_FRAME, WHEELS, FrameError
from rcp_gateway.wire.own_frames import judge_gateway_frames

DEFAULT_ALGORITHMS = ("yaw-rate", "lateral-force")
TIME_TOLERANCE_S = 5e-6       # frames this close after a deadline count as arrived by it
MAX_GAP_S = TIME_GAP_S        # longer without frames: a gap (see the module docstring)
STATUS_SEARCH_S = 1.0         # how far into the log to look for the gateway's status frame
EVALUATION_MAX_S = 300.0      # longer logs are not one Sine with Dwell: no evaluation
REJECTION_EXAMPLES = 5

# signals sampled once per cycle for the Sine-with-Dwell evaluation: history key -> code name
_EVAL_SIGNALS = {"steering_wheel_angle": "steering_wheel_angle", "yaw_rate": "yaw_rate",
                 "lateral_accel": "lateral_accel", "speed": "reference_speed",
                 "sideslip": "reference_sideslip",
                 **{f"wheel_pressure_{w}_bar": f"wheel_pressure_{w}_bar" for w in WHEELS},
                 **{f"normal_force_{w}": f"normal_force_{w}" for w in WHEELS},
                 **{f"wheel_speed_{w}": f"wheel_speed_{w}" for w in WHEELS}}   # speed for the detection only
_EVAL_REQUIRED = ("steering_wheel_angle", "yaw_rate", "lateral_accel")


class LogBus(can.BusABC):
    """The log as a python-can bus: recv() returns the frames the clock has delivered, send() drops."""

    def __init__(self, channel: str = "log"):
        self._queue: deque[can.Message] = deque()
        self.dropped_sends = 0
        super().__init__(channel=channel)
        self.channel_info = f"log {channel}"

    def push(self, msg: can.Message) -> None:
        self._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # never blocks: the clock, not the bus, decides what has arrived
        return self._queue.popleft() if self._queue else None

    def _recv_internal(self, timeout):
        return self.recv(), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.dropped_sends += 1


def effective_times(messages: Iterable[can.Message]) -> Iterator[tuple[can.Message, float]]:
    """(message, time it is taken to arrive): the time rules of the module docstring."""
    it = iter(messages)
    prev: float | None = None
    cur = next(it, None)
    while cur is not None:
        nxt = next(it, None)
        t = cur.timestamp
        if prev is not None:
            if t < prev:
                t = prev
            elif t - prev > MAX_GAP_S and nxt is not None and nxt.timestamp < t - MAX_GAP_S:
                t = prev                       # a lone outlier, not a gap
        yield cur, t
        prev = t
        cur = nxt


TIME_SCALE_RANGE = (1.0, 100.0)     # what `run --time-scale` accepts


def recorded_time_scale(path: str | Path) -> tuple[float, str]:
    """(time scale, where it came from) of a recording: its sidecar's configuration.time_scale
    ("sidecar"), or 1.0 with the reason there is none ("no sidecar", "sidecar: no time_scale",
    "sidecar unreadable: ..."). A sidecar that cannot be read costs the comparison nothing but
    the scale, and says so."""
    side = Path(str(path) + ".json")
    if not side.is_file():
        return 1.0, "no sidecar"
    try:
        data = json.loads(side.read_text())
        scale = data["configuration"]["time_scale"]
    except (OSError, UnicodeDecodeError, ValueError) as err:
        return 1.0, f"sidecar unreadable: {err}"
    except (KeyError, TypeError):
        return 1.0, "sidecar: no time_scale"
    try:
        return check_time_scale(scale), "sidecar"
    except ValueError:
        lo, hi = TIME_SCALE_RANGE
        return 1.0, f"sidecar: time_scale {scale!r} outside {lo:g}-{hi:g}, not used"


def check_time_scale(scale: float) -> float:
    lo, hi = TIME_SCALE_RANGE
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not lo <= scale <= hi:
        raise ValueError(f"time scale {scale!r} outside {lo:g}-{hi:g}")
    return float(scale)


def on_plant_time(messages: Iterable[can.Message], scale: float) -> Iterator[can.Message]:
    """The messages with their timestamps t0 + (t - t0) / scale, t0 the first one's: a
    time-scaled recording on the plant's clock (each message re-stamped as it passes: a
    LogRead is read once and makes its own messages)."""
    t0 = None
    for msg in messages:
        if t0 is None:
            t0 = msg.timestamp
        msg.timestamp = t0 + (msg.timestamp - t0) / scale
        yield msg


def counted_times(messages: Iterable[can.Message], channel: str | None, other: Counter, frames_by_id: Counter,
                  outputs: Counter, output_ids) -> Iterator[tuple[can.Message, float]]:
    """effective_times() of the messages on `channel` (None: all), counting as they pass: the
    frames of another channel by channel (`other`, not passed on), every frame by ID
    (`frames_by_id`), the data frames with the gateway's own IDs (`outputs`, only those of
    `output_ids`, the ones reported). One generator with one frame of look-ahead, where the
    count and effective_times were two (tests/test_perf_runtime.py: the same pairs, the same
    counts): the time rules are effective_times', the same comparisons in the same order."""
    prev = cur = None
    for msg in messages:
        if channel is not None and str(msg.channel) != channel:
            other[str(msg.channel)] += 1      # another tool's frames in a multi-channel log
            continue
        fid = msg.arbitration_id
        frames_by_id[fid] += 1
        if fid in output_ids and not (msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id):
            outputs[fid] += 1    # (a remote 0x3A0 is no command: was counted as one)
        if cur is not None:
            t = cur.timestamp
            if prev is not None:
                if t < prev:
                    t = prev
                elif t - prev > MAX_GAP_S and msg.timestamp < t - MAX_GAP_S:
                    t = prev                       # a lone outlier, not a gap
            yield cur, t
            prev = t
        cur = msg
    if cur is not None:
        t = cur.timestamp
        if prev is not None and t < prev:
            t = prev
        yield cur, t


class LogClock:
    """Simulated time on the log's timestamps. sleep_until(t) delivers, through `bus`, every
    frame taken to arrive at or before t; it never sleeps."""

    def __init__(self, timed: Iterator[tuple[can.Message, float]], bus: LogBus, period: float,
                 status_id: int | None):
        self._it = timed
        self.bus = bus
        self.period = period
        self.status_id = status_id
        self._ahead: deque[tuple[can.Message, float]] = deque()
        self.exhausted = False
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.first_status_t: float | None = None
        self.last_status_t: float | None = None
        self.last_delivered_t: float | None = None
        self.gaps_skipped = 0
        self.frames_read = 0
        self._fill_first()
        self.aligned = self.first_status_t is not None
        if self.first_t is None:
            self.start = 0.0
        elif self.aligned:
            # grid of the live gateway's cycles, extended back to the first frame
            n = math.ceil((self.first_status_t - self.first_t) / period - 1e-9)
            self.start = self.first_status_t - n * period
        else:
            self.start = self.first_t
        self._now = self.start
        self._started = False

    def _pull(self) -> bool:
        try:
            msg, t = next(self._it)
        except StopIteration:
            self.exhausted = True
            return False
        self._ahead.append((msg, t))
        self.frames_read += 1
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        if self.status_id is not None and msg.arbitration_id == self.status_id and not msg.is_extended_id:
            if self.first_status_t is None:
                self.first_status_t = t
            self.last_status_t = t
        return True

    def _fill_first(self) -> None:
        if not self._pull():
            return
        while self.first_status_t is None and self._ahead[-1][1] <= self.first_t + STATUS_SEARCH_S:
            if not self._pull():
                break

    def _fill(self, until: float) -> None:
        """Pull until a frame later than `until` is ahead (or the log ends): _pull() written
        out as one loop, since this runs for every frame of the log. _fill_first has pulled
        the first frame (first_t); last_t and frames_read are brought up to date at the end."""
        ahead = self._ahead
        if self.exhausted or (ahead and ahead[-1][1] > until):
            return
        status_id = self.status_id
        n = 0
        for msg, t in self._it:
            ahead.append((msg, t))
            n += 1
            if status_id is not None and msg.arbitration_id == status_id and not msg.is_extended_id:
                if self.first_status_t is None:
                    self.first_status_t = t
                self.last_status_t = t
            if t > until:
                break
        else:
            self.exhausted = True
        if n:
            self.frames_read += n
            self.last_t = ahead[-1][1]

    def now(self) -> float:
        return self._now

    def sleep_until(self, t: float) -> None:
        # read ahead one period, so that finished() knows whether another cycle is due
        self._started = True
        self._fill(t + self.period + TIME_TOLERANCE_S)
        ahead = self._ahead
        # (LogBus.push is its queue's append: called directly, a method call less per frame)
        push = self.bus._queue.append if type(self.bus).push is LogBus.push else self.bus.push
        due = t + TIME_TOLERANCE_S
        if ahead and ahead[0][1] <= due:
            while ahead and ahead[0][1] <= due:
                msg, last = ahead.popleft()
                push(msg)
            self.last_delivered_t = last
        self._now = max(self._now, t)
        if ahead and self.last_delivered_t is not None:
            nxt = ahead[0][1]
            if nxt - t > MAX_GAP_S and t - self.last_delivered_t >= MAX_GAP_S:
                # gap: skip to one period before the next frame (the Ratekeeper skips the
                # deadlines in between, as after a late wake-up)
                self._now = nxt - self.period
                self.gaps_skipped += 1

    def finished(self) -> bool:
        """No further cycle: the log is exhausted and the next deadline is past its end."""
        if not self.exhausted:
            return False
        if self.first_t is None:
            return True
        end = self.last_status_t if self.aligned else self.last_t
        if not self._started:
            return self.start > end + TIME_TOLERANCE_S
        k = math.floor((self._now - self.start) / self.period + 1e-9) + 1
        return self.start + k * self.period > end + TIME_TOLERANCE_S


@dataclass
class AlgorithmResult:
    name: str
    applicable: bool
    interventions: int | None = None
    episodes: list[dict] = field(default_factory=list)
    missing_inputs: tuple[str, ...] = ()
    fault_cycles: dict[str, int] = field(default_factory=dict)   # cycles in the safe state, by fault
    coverage: dict | None = None          # runtime.coverage summary (None: not applicable)
    never_received: tuple[str, ...] = ()  # inputs the source provides but the log never filled
    intervention_counts: dict | None = None   # episodes, activations, pressure_cycles (interventions.py)

    @property
    def status(self) -> str:
        return self.coverage["status"] if self.coverage else NOT_APPLICABLE

    def to_dict(self) -> dict:
        cov = self.coverage or not_applicable_summary(self.missing_inputs)
        d = {"applicable": self.applicable, "interventions": self.interventions,
             "intervention_counts": self.intervention_counts, "episodes": self.episodes, "fault_cycles": self.fault_cycles,
             "coverage": cov["coverage"], "status": cov["status"],
             "coverage_threshold": cov["threshold"], "covered_cycles": cov["covered_cycles"],
             "cycles": cov["cycles"],
             "safe_state_s": cov["safe_state_s"]}
        if not self.applicable:
            d["missing_inputs"] = list(self.missing_inputs)
            d["reason"] = "not applicable: the log does not carry " + ", ".join(self.missing_inputs)
        if self.never_received:
            d["never_received"] = list(self.never_received)
        return d


@dataclass
class LogComparison:
    path: str
    format: str
    source: str
    rate_hz: float
    frames: int = 0
    duration_s: float = 0.0
    start_s: float | None = None
    end_s: float | None = None
    cycles: int = 0
    first_cycle_s: float | None = None
    aligned_to_status: bool = False
    gaps_skipped: int = 0
    frames_by_id: dict[str, int] = field(default_factory=dict)
    output_frames: dict[str, int] = field(default_factory=dict)
    decoded: dict[str, int] = field(default_factory=dict)
    ignored_frames: int = 0
    rejected: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    rejected_examples: list[str] = field(default_factory=list)
    log_problems: int = 0
    log_problems_by_kind: dict[str, int] = field(default_factory=dict)
    problems: list[dict] = field(default_factory=list)
    algorithms: dict[str, AlgorithmResult] = field(default_factory=dict)
    evaluation: dict | None = None
    source_report: dict = field(default_factory=dict)   # signal-mapped source: stats and learnt offsets
    gateway_id_verdicts: list[dict] = field(default_factory=list)   # wire.own_frames, per gateway ID seen
    source_channel: str | None = None                  # only this channel's frames were used (None: all)
    other_channel_frames: dict[str, int] = field(default_factory=dict)   # frames skipped, by channel
    foreign_on_gateway_ids: dict[str, int] = field(default_factory=dict)   # frames of another sender there
    wall_s: float = 0.0
    time_scale: float = 1.0          # the recording's (`run --time-scale`): times are the plant's
    time_scale_from: str = "no sidecar"   # "sidecar", "given", or why there was none
    input_wait: dict | None = None   # InputWait.to_dict(): the cycles coverage leaves out at the start
    #                                  (None, not in the dict, live: listen_only's JSON has it at the top)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        if d["input_wait"] is None:
            del d["input_wait"]
        d["algorithms"] = {k: v.to_dict() for k, v in self.algorithms.items()}
        d["frames_per_s"] = self.frames / self.wall_s if self.wall_s > 0 else None
        return d


def _required_inputs(names: Sequence[str], vehicle) -> dict[str, frozenset[str]]:
    return {n: make_controller(n, vehicle).required_inputs for n in names}


@dataclass
class ShadowSetup:
    """The listen-only gateway that runs every algorithm in shadow mode on a source's inputs:
    the same for an offline log (compare) and a live foreign bus (run --listen-only)."""
    algorithms: tuple[str, ...]
    required: dict[str, frozenset[str]]
    runnable: tuple[str, ...]
    config: GatewayConfig
    inputs_declared: bool     # the source's InputSource.inputs_declared


def shadow_setup(source: InputSource, algorithms: Sequence[str], rate_hz: float,
                 vehicle: ControllerVehicleParams) -> ShadowSetup:
    algorithms = tuple(dict.fromkeys(algorithms))
    for name in algorithms:
        check_algorithm(name)
    required = _required_inputs(algorithms, vehicle)
    runnable = tuple(n for n in algorithms if not (required[n] & source.missing_inputs))
    shadows = tuple(n for n in runnable if n != "none")
    config = GatewayConfig(rate_hz=rate_hz, algorithm="none", shadows=shadows,
                           expected_frames=tuple(source.expected_frames),
                           frame_timeouts=dict(source.frame_timeouts) if source.frame_timeouts else None,
                           missing_inputs=frozenset(source.missing_inputs),
                           record_history=False, transmit=False)
    return ShadowSetup(algorithms, required, runnable, config, source.inputs_declared)


class CountingSource:
    """An InputSource around another, with the counts compare reports: native frames
    delivered by name, rejections by reason (with the first examples), frames that filled
    nothing (the gateway's own outputs among them), and the latest value of every signal (for
    the evaluation). channel: only this channel's frames (None: the source's own channel).
    before(msg): called with every message of that channel before it is decoded."""

    def __init__(self, source: InputSource, channel: str | None = None, before=None):
        self.source = source
        self.name, self.codec = source.name, source.codec
        self.expected_frames, self.frame_timeouts = source.expected_frames, source.frame_timeouts
        self.missing_inputs, self.inputs_declared = source.missing_inputs, source.inputs_declared
        self.output_ids = source.output_ids
        channel = channel if channel is not None else source.channel
        self.channel = None if channel is None else str(channel)
        self._before = before
        self.rejected: Counter = Counter()
        self.examples: list[str] = []
        self.delivered: Counter = Counter()
        self.latest: dict[str, float] = {}
        self.ignored = 0

    def reset(self) -> None:
        self.source.reset()

    def report(self) -> dict:
        return self.source.report()

    def is_output(self, msg: can.Message) -> bool:
        return self.source.is_output(msg)

    def frames(self, msg: can.Message):
        if self._before is not None:
            self._before(msg)
        try:
            frames = self.source.frames(msg)
        except FrameError as err:
            self.rejected[err.reason] += 1
            if len(self.examples) < REJECTION_EXAMPLES:
                self.examples.append(f"t={msg.timestamp:.6f} ID 0x{msg.arbitration_id:X}: {err}")
            raise
        if not frames:
            self.ignored += 1
        delivered, update = self.delivered, self.latest.update
        for fr in frames:
            delivered[fr.name] += 1
            update(fr.values)
        return frames


def shadow_results(setup: ShadowSetup, source: InputSource, decoder: CountingSource, *,
                   cycles: int, interventions, fault_cycles,
                   wait: InputWait | None = None) -> dict[str, AlgorithmResult]:
    """Per algorithm, in the requested order: not applicable (the source lacks an input it
    needs; in a log of our own bus also an input no frame ever filled), or its count with
    its coverage. cycles/interventions/fault_cycles: the gateway's (or a snapshot of them).
    wait: coverage and fault_cycles leave out the cycles before the first complete set of
    inputs (InputWait.counted) if one came; without one (or a wait never complete) every
    cycle counts."""
    out: dict[str, AlgorithmResult] = {}
    fills = input_frames(source.codec)
    carried = {f for f in decoder.delivered if f in setup.config.expected_frames}
    period = setup.config.period
    for n in setup.algorithms:
        if n not in setup.runnable:
            out[n] = AlgorithmResult(n, False, missing_inputs=tuple(sorted(setup.required[n] & source.missing_inputs)))
            continue
        # An input no frame ever filled. In a log of our own bus (no declaration of what the
        # car has) the algorithm that needs it is not applicable. A signal map declares what
        # the car sends: an input it maps that never came is the log's loss, so the algorithm
        # stays applicable and its coverage (0 %) says so.
        missing = tuple(sorted(i for i in setup.required[n] if not (fills.get(i, frozenset()) & carried)))
        if missing and not setup.inputs_declared:
            out[n] = AlgorithmResult(n, False, missing_inputs=missing)
            continue
        counter = interventions[n]
        counted, faults = cycles, fault_cycles[n]
        if wait is not None and wait.complete and wait.cycles:
            counted, faults = wait.counted(n, cycles, faults)
            faults = Counter(faults)
        out[n] = AlgorithmResult(
            n, True, counter.count, [e.to_dict() for e in counter.episodes],
            fault_cycles=dict(faults.most_common()),
            coverage=coverage_summary(counted, faults, period), never_received=missing,
            intervention_counts=counter.counts())
    return out


def compare_log(path: str | Path, algorithms: Sequence[str] = DEFAULT_ALGORITHMS, *,
                rate_hz: float = 200.0, source: InputSource | None = None,
                vehicle: ControllerVehicleParams | None = None, progress=None,
                log: LogRead | None = None, source_channel: str | None = None,
                time_scale: float | None = None) -> LogComparison:
    """Compare the algorithms on one log. progress: callable(LogComparison-in-progress
    fields: path, log seconds done, frames) or None. source_channel: only this channel's
    frames (default: the source's `channel`, a map's, else all). time_scale: the recording's
    (see the module docstring; None: its sidecar's, else 1). Raises LogError if the log
    cannot be read, ValueError for a time scale outside 1-100."""
    if time_scale is None:
        time_scale, scale_from = recorded_time_scale(path)
    else:
        time_scale, scale_from = check_time_scale(time_scale), "given"
    vehicle = vehicle or ControllerVehicleParams.from_toml()
    source = source or NativeSource()
    setup = shadow_setup(source, algorithms, rate_hz, vehicle)
    log = log or read_log(path)
    codec = source.codec
    source.reset()              # a source with state (held values, offset estimates) starts afresh per log
    out = LogComparison(str(path), log.format.lstrip(".") + (".gz" if log.gzipped else ""),
                        source.name, rate_hz)
    out.time_scale, out.time_scale_from = time_scale, scale_from

    def timed(messages):
        return on_plant_time(messages, time_scale) if time_scale != 1.0 else messages
    config = setup.config
    frames_by_id: Counter = Counter()
    decoder = CountingSource(source, source_channel)
    latest = decoder.latest

    channel = decoder.channel
    other = Counter()

    def on_channel(messages):
        for msg in messages:
            if channel is not None and str(msg.channel) != channel:
                other[str(msg.channel)] += 1      # another tool's frames in a multi-channel log
                continue
            yield msg

    outputs: Counter = Counter()        # data frames with the gateway's own IDs
    output_ids = source.output_ids      # (only those are reported: only those are counted)

    # the log's gateway frames are our gateway's only if they behave like ours (wire.own_frames)
    verdicts = {i: v for i, v in judge_gateway_frames(on_channel(timed(read_log(log.path))), codec).items()
                if i in source.output_ids} if source.output_ids else {}
    ours = {i for i, v in verdicts.items() if v.ours}
    status_id = codec.frame_id(STATUS_FRAME)
    bus = LogBus()
    clock = LogClock(counted_times(timed(log), channel, other, frames_by_id, outputs, output_ids), bus, config.period,
                     status_id if status_id in ours else None)
    gateway = Gateway(bus, codec, config, clock, vehicle=vehicle, source=decoder)

    eval_t = array("d")
    eval_rows = array("d")        # per cycle the _EVAL_SIGNALS' latest values in their order, NaN if none yet
    eval_state = {"on": True}
    # every sampled signal NaN until its first frame (what latest.get(sig, nan) gave): then one
    # itemgetter call samples them all per cycle, one extend stores them
    for sig in _EVAL_SIGNALS.values():
        latest.setdefault(sig, math.nan)
    sample = operator.itemgetter(*_EVAL_SIGNALS.values())
    wall0 = time.perf_counter()
    last_report = [wall0]
    wait = InputWait()        # the wait for the first complete set of inputs, left out of coverage

    def on_cycle(gw: Gateway) -> None:
        if not wait.complete:
            wait.observe(gw)
        now = clock.now()
        if eval_state["on"]:
            if clock.first_t is not None and now - clock.first_t > EVALUATION_MAX_S:
                eval_state["on"] = False
                del eval_t[:]
                del eval_rows[:]
            else:
                eval_t.append(now)
                eval_rows.extend(sample(latest))
        if progress is not None:
            w = time.perf_counter()
            if w - last_report[0] >= 0.5:
                last_report[0] = w
                progress(str(path), now - (clock.first_t or 0.0), clock.frames_read, w - wall0)

    try:
        if clock.first_t is not None:
            gateway.run(should_stop=clock.finished, on_cycle=on_cycle)
    finally:
        bus.shutdown()
    out.wall_s = time.perf_counter() - wall0
    if progress is not None:
        progress(str(path), None, clock.frames_read, out.wall_s)

    out.frames = log.frames
    out.start_s, out.end_s = log.first_timestamp, log.last_timestamp
    out.duration_s = (out.end_s - out.start_s) / time_scale if out.start_s is not None else 0.0
    out.cycles = gateway.counters.cycles
    out.first_cycle_s = clock.start if clock.first_t is not None else None
    out.aligned_to_status = clock.aligned
    out.gaps_skipped = clock.gaps_skipped
    out.frames_by_id = {f"0x{i:03X}": n for i, n in sorted(frames_by_id.items())}
    if source.output_ids:
        for fid in sorted(source.output_ids):
            name = codec.frame_name(fid)
            if fid in verdicts and not verdicts[fid].ours:
                out.foreign_on_gateway_ids[f"0x{fid:03X}"] = frames_by_id.get(fid, 0)
            elif outputs.get(fid, 0) or name != MOTOR_COMMAND_FRAME:   # 0x3A1: only a motor car's gateway sends it
                out.output_frames[name] = outputs.get(fid, 0)
        out.gateway_id_verdicts = [v.to_dict() for v in verdicts.values()]
    out.decoded = dict(sorted(decoder.delivered.items()))
    out.ignored_frames = decoder.ignored
    out.rejected = sum(decoder.rejected.values())
    out.rejected_by_reason = dict(sorted(decoder.rejected.items()))
    out.rejected_examples = decoder.examples
    out.log_problems = log.problem_count
    out.log_problems_by_kind = dict(log.problems_by_kind)
    out.problems = [p.to_dict() for p in log.problems]
    out.algorithms = shadow_results(setup, source, decoder, cycles=gateway.counters.cycles,
                                    interventions=gateway.interventions, fault_cycles=gateway.fault_cycles,
                                    wait=wait)
    out.input_wait = wait.to_dict()
    out.source_report = source.report()
    out.source_channel = channel
    out.other_channel_frames = dict(sorted(other.items()))
    out.evaluation = _evaluate(eval_t, _columns(eval_rows, tuple(_EVAL_SIGNALS))) if eval_state["on"] else {
        "sine_with_dwell": False, "reason": f"log longer than {EVALUATION_MAX_S:.0f} s: not one maneuver"}
    return out


def _columns(rows: array, keys: tuple[str, ...]) -> dict[str, array]:
    """The per-cycle rows (len(keys) values each, in keys' order) as one array per key."""
    import numpy as np
    flat = np.frombuffer(rows, dtype=float).reshape(-1, len(keys)) if len(rows) else np.zeros((0, len(keys)))
    return {k: array("d", np.ascontiguousarray(flat[:, j]).tobytes()) for j, k in enumerate(keys)}


def _evaluate(t: array, cols: dict[str, array]) -> dict:
    """FMVSS 126 quantities from the logged signals, sampled at the cycle (latest value)."""
    import numpy as np

    from rcp_gateway.evaluation.metrics import evaluate_run
    from rcp_gateway.evaluation.maneuver import sine_with_dwell_reason, vehicle_speed
    if len(t) < 3:
        return {"sine_with_dwell": False, "reason": "too few cycles"}
    h = {k: np.frombuffer(v, dtype=float) for k, v in cols.items()}
    tt = np.frombuffer(t, dtype=float)
    ok = np.all([np.isfinite(h[k]) for k in _EVAL_REQUIRED], axis=0)
    if not ok.any():
        return {"sine_with_dwell": False,
                "reason": "the log does not carry steering, yaw rate and lateral acceleration"}
    i0 = int(np.argmax(ok))
    if not ok[i0:].all():
        return {"sine_with_dwell": False,
                "reason": "steering, yaw rate or lateral acceleration missing during the log"}
    wheels = [h.pop(f"wheel_speed_{w}")[i0:] for w in WHEELS]
    speed = vehicle_speed(*wheels) if all(np.all(np.isfinite(v)) for v in wheels) else None
    hist = {"t": tt[i0:]}
    for k, v in h.items():
        if np.all(np.isfinite(v[i0:])):
            hist[k] = v[i0:]
    # only a Sine with Dwell at the test speed is evaluated as one (maneuver_detect)
    reason, facts = sine_with_dwell_reason(hist["t"], hist["steering_wheel_angle"], speed)
    if reason is not None:
        return {"sine_with_dwell": False, "reason": reason, "detection": facts}
    try:
        ev = evaluate_run(hist, maneuver="sine-with-dwell")
    except ValueError as err:
        return {"sine_with_dwell": False, "reason": str(err)}
    ev["sine_with_dwell"] = True
    ev["detection"] = facts
    ev["from_bus"] = sorted(k for k in hist if k != "t")
    ev["note"] = ("the logged vehicle response (under whatever controlled it live), signals "
                  "sampled at the gateway cycle; thesis indexes need the path (x, y, yaw), "
                  "not on the bus")
    return ev


def compare_logs(paths: Sequence[str | Path], algorithms: Sequence[str] = DEFAULT_ALGORITHMS, *,
                 rate_hz: float = 200.0, source: InputSource | None = None,
                 vehicle: ControllerVehicleParams | None = None, progress=None,
                 time_scale: float | None = None) -> dict:
    """Every log, then the total per algorithm (None where no log made it applicable).
    time_scale: every log's (None: each log's sidecar's, else 1)."""
    vehicle = vehicle or ControllerVehicleParams.from_toml()
    results = [compare_log(p, algorithms, rate_hz=rate_hz, source=source, vehicle=vehicle,
                           progress=progress, time_scale=time_scale) for p in paths]
    return summarize([r.to_dict() for r in results], algorithms, rate_hz, source)


def summarize(logs: Sequence[dict], algorithms: Sequence[str], rate_hz: float,
              source: InputSource | None) -> dict:
    """compare_logs' result from the per-log results (LogComparison.to_dict(), or
    {"path", "error"} for a log that could not be compared): `total` counts only the logs on
    which the algorithm was covered (None if none was); `totals` keeps every status apart."""
    good = [lg for lg in logs if "error" not in lg]
    total: dict[str, int | None] = {}
    totals: dict[str, dict] = {}
    for name in dict.fromkeys(algorithms):
        entries = [lg["algorithms"][name] for lg in good]
        vals = [a["interventions"] for a in entries if a["status"] == COVERED]
        total[name] = sum(vals) if vals else None
        totals[name] = total_by_status((a["interventions"], _cov(a)) for a in entries)
    name = source.name if source is not None else NativeSource.name
    return {"logs": list(logs), "total": total, "totals": totals,
            "failed": [{"path": lg["path"], "error": lg["error"]} for lg in logs if "error" in lg],
            "algorithms": list(dict.fromkeys(algorithms)), "rate_hz": rate_hz, "source": name}


def stderr_log_progress(stream=sys.stderr):
    """A progress line on `stream` (carriage return, one line per log)."""
    def report(path: str, log_s, frames: int, wall: float) -> None:
        if log_s is None:
            line = f"{path}: {frames} frames in {wall:.1f} s ({frames / wall if wall else 0:.0f} frames/s)"
            stream.write(f"\r{line:<100}\n")
        else:
            stream.write(f"\r{path}: {log_s:9.1f} s of log, {frames} frames, "
                         f"{frames / wall if wall else 0:.0f} frames/s")
        stream.flush()
    return report


def format_log_comparison(data: dict) -> str:
    """The table per log and the total (data: compare_logs' result)."""
    lines = []
    names = data["algorithms"]
    width = max([len(n) for n in names] + [9])
    for lg in data["logs"]:
        if "error" in lg:
            lines.append(f"{lg['path']}  NOT COMPARED: {lg['error']}")
            continue
        lines.append(f"{lg['path']}  ({lg['format']}, {lg['source']})")
        lines.append(f"  {lg['frames']} frames, {lg['duration_s']:.3f} s, {lg['cycles']} cycles at "
                     f"{lg['rate_hz']:g} Hz{' (aligned to the log GW_Status)' if lg['aligned_to_status'] else ''}; "
                     f"rejected {lg['rejected']}"
                     + (f" ({', '.join(f'{k} {v}' for k, v in lg['rejected_by_reason'].items())})"
                        if lg['rejected'] else "")
                     + f"; log problems {lg['log_problems']}")
        if lg.get("time_scale", 1.0) != 1.0:
            lines.append(f"  recorded at time scale {lg['time_scale']:g} ({lg['time_scale_from']}): "
                         f"compared on the plant's time")
        if lg.get("source_channel") is not None:
            lines.append(f"  channel {lg['source_channel']} only; skipped "
                         + (", ".join(f"{v} frames of {k}" for k, v in lg["other_channel_frames"].items())
                            or "nothing (every frame was on it)"))
        wait = lg.get("input_wait")
        if wait and wait["cycles"]:
            lines.append(f"  coverage: {describe_input_wait(wait, log=True)}")
        lines.extend(_source_lines(lg))
        for p in lg["problems"][:5]:
            lines.append(f"    {p['text']}")
        if lg["log_problems"] > 5:
            lines.append(f"    ... {lg['log_problems'] - 5} more (see --json)")
        if lg["output_frames"]:
            lines.append("  gateway outputs in the log (counted, not inputs): "
                         + ", ".join(f"{k} {v}" for k, v in lg["output_frames"].items()))
        for v in lg.get("gateway_id_verdicts", []):
            if not v["ours"]:
                lines.append(f"  {v['id']}: {lg['foreign_on_gateway_ids'].get(v['id'], 0)} frames of another "
                             f"sender on the gateway's {v['name']} ID, not used ({v['reason']})")
        lines.append(f"  {'algorithm':<{width}}  interventions  episodes: start s, duration s, wheels, peak bar")
        for name in names:
            a = lg["algorithms"][name]
            if not a["applicable"]:
                lines.append(f"  {name:<{width}}  not applicable: missing {', '.join(a['missing_inputs'])}")
                continue
            eps = "; ".join(f"{e['start']:.3f} +{e['duration']:.3f} {','.join(e['wheels'])} "
                            f"{e['peak_pressure_bar']:.1f}" for e in a["episodes"][:4])
            more = f"; ... {len(a['episodes']) - 4} more" if len(a["episodes"]) > 4 else ""
            cov = _cov(a)
            if a["status"] == COVERED:
                lines.append(f"  {name:<{width}}  {a['interventions']:>13}  {eps}{more}")
            else:
                lines.append(f"  {name:<{width}}  {format_count(a['interventions'], cov)}"
                             + (f"  {eps}{more}" if eps else ""))
            lines.append(f"  {'':<{width}}  coverage {100.0 * a['coverage']:.1f} % of cycles ({a['status']})"
                         + (f"; safe state: {format_safe_state(cov)}" if a["safe_state_s"] else "")
                         + (f"; never received: {', '.join(a['never_received'])}"
                            if a.get("never_received") else ""))
            c = a.get("intervention_counts")
            if c:
                lines.append(f"  {'':<{width}}  activations {c['activations']}, pressure cycles {c['pressure_cycles']}")
        ev = lg.get("evaluation") or {}
        if ev.get("sine_with_dwell"):
            fm = ev["fmvss126"]
            lines.append(f"  Sine with Dwell in the log (vehicle response, from the logged steering, "
                         f"yaw rate and lateral acceleration): YRR@1.0 s {number(fm['yaw_rate_ratio_1_00'], '.1f')} %, "
                         f"@1.75 s {number(fm['yaw_rate_ratio_1_75'], '.1f')} %, lateral displacement "
                         f"{number(fm['lateral_displacement_m'], '.2f')} m -> {'pass' if fm['pass'] else 'FAIL'}")
    failed = data.get("failed") or []
    lines.append(f"total over {len(data['logs']) - len(failed)} log(s)"
                 + (f" ({len(failed)} more could not be compared)" if failed else "")
                 + ", counted only where covered "
                 f"(>= {100.0 * COVERED_THRESHOLD:.0f} % of cycles):")
    for n in names:
        t = data["totals"][n]
        parts = []
        for status in (COVERED, PARTIAL, UNCOVERED):
            if t[status]["logs"]:
                parts.append(f"{status} {plural(t[status]['interventions'], 'intervention')} in "
                             f"{plural(t[status]['logs'], 'log')}")
        if t[NOT_APPLICABLE]["logs"]:
            parts.append(f"not applicable in {plural(t[NOT_APPLICABLE]['logs'], 'log')}")
        cov = "" if t["coverage"] is None else f"; coverage {100.0 * t['coverage']:.1f} % of all cycles"
        clean = data["total"][n]
        lines.append(f"  {n:<{width}}  {'n/a' if clean is None else clean}  ({'; '.join(parts)}{cov})")
    return "\n".join(lines)


_SI_UNIT = {"steering_wheel_angle": ("deg", 180.0 / math.pi), "yaw_rate": ("deg/s", 180.0 / math.pi),
            "lateral_accel": ("m/s2", 1.0)}


def _source_lines(lg: dict) -> list[str]:
    """What the source decoded and ignored, and the offsets it learnt (signal maps)."""
    lines = [f"  decoded {sum(lg['decoded'].values())} native frames ("
             + ", ".join(f"{k} {v}" for k, v in lg["decoded"].items())
             + f"); {lg['ignored_frames']} frames gave none (not mapped, or a value held for another)"]
    rep = lg.get("source_report") or {}
    st = rep.get("stats")
    if st:
        extra = []
        if st["suppressed"]:
            extra.append("suppressed (a member stale) " + ", ".join(f"{k} {v}" for k, v in st["suppressed"].items()))
        if st["invalid"]:
            extra.append("invalid by quality flag " + ", ".join(f"{k} {v}" for k, v in st["invalid"].items()))
        lines.append("  source: foreign messages decoded " + ", ".join(f"{k} {v}" for k, v in st["messages"].items())
                     + ("; " + "; ".join(extra) if extra else ""))
    t0 = lg.get("start_s") or 0.0
    for name, o in (rep.get("offsets") or {}).items():
        unit, f = _SI_UNIT.get(name, ("SI", 1.0))
        if o["kind"] == "fixed":
            lines.append(f"  offset {name}: {o['offset'] * f:+.4g} {unit} (fixed, from the map)")
            continue
        where = []
        for mode in ("standstill", "straight"):
            span = o["learnt"][mode]
            if span:
                where.append(f"{mode} {o['learning_s'][mode]:.1f} s between {span['from'] - t0:.1f} and "
                             f"{span['to'] - t0:.1f} s")
        lines.append(f"  offset {name}: {o['offset'] * f:+.4g} {unit} (estimated; "
                     + ("; ".join(where) if where else "not learnt: no standstill or straight driving") + ")")
    return lines


def _cov(a: dict) -> dict:
    """The coverage summary of one algorithm's entry in a log's JSON."""
    return {"coverage": a["coverage"], "status": a["status"], "threshold": a["coverage_threshold"],
            "safe_state_s": a["safe_state_s"], "covered_cycles": a["covered_cycles"],
            "cycles": a["cycles"]}
