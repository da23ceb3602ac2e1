"""What `rcp-gateway monitor` knows about the bus: a pure state fed frame by frame.

`MonitorState.update(msg)` takes every python-can message the monitor receives (live or from
a log), decodes it through the codec (the one place that knows our DBC) or through an input
source (a foreign car's signal map, `inputs.signal_map.MappedSource`), and keeps per frame:
its count, its last values, its arrival times (rate) and its rejections. `view(now)` turns
that into what the screen shows, at the time `now` of the traffic (the bus's receive stamps
live, the log's time in a replay): nothing here reads a clock, so a test feeds a recorded
run and asks for the view at any instant.

Staleness uses the gateway's own rule (runtime.gateway.GatewayConfig.timeout_factor): a
frame is stale when its age exceeds timeout_factor times its DBC cycle time, as the gateway
would then treat that input. A frame never seen is "absent", which is not the same thing:
a bus without hub-bearing sensors is not a bus whose sensors failed.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Callable, Mapping

import can

from rcp_gateway.wire.codec import (COMMAND_FRAME, FAULT_NAMES, MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME,
                                    STATUS_FRAME, Algorithm, Codec, ControlMode, Frame, FrameError,
                                    SteerState)
from rcp_gateway.wire.ids import WHEELS

DEG = math.pi / 180.0
KMH = 1.0 / 3.6
RATE_WINDOW_S = 1.0            # frame rates: frames received in the last second of traffic
LATENESS_WINDOW = 1000         # status frames kept for the lateness percentiles (5 s at 200 Hz)
# The gateway's timeout rule (GatewayConfig.timeout_factor, its default): stale after this
# many cycle times. Kept as a number here: the monitor is a node of its own, like the plant.
TIMEOUT_FACTOR = 4.0
_DEFAULT_CYCLE_S = 0.1         # a frame without a DBC cycle time (not ours): stale after 0.4 s

# Where the view's quantities come from: (frame, signal) in our DBC's names
YAW_RATE = ("IMU_YawRateAccel", "yaw_rate")
LATERAL_ACCEL = ("IMU_YawRateAccel", "lateral_accel")
STEERING = ("SAS_Steering", "steering_wheel_angle")
SPEED_INS = ("INS_Reference", "reference_speed")
SIDESLIP_INS = ("INS_Reference", "reference_sideslip")
# signals the gateway puts on the wire for the monitor (GW_Reference, 0x3B1; frame found through
# the codec), each with its valid bit: a value sent with its bit 0 shows as "invalid"
YAW_RATE_REF = "yaw_rate_ref"
SIDESLIP_ESTIMATE = "sideslip_estimate"
SPEED_ESTIMATE = "speed_estimate"
VALID_BIT = {YAW_RATE_REF: "reference_valid", SPEED_ESTIMATE: "reference_valid",
             SIDESLIP_ESTIMATE: "sideslip_estimate_valid"}


@dataclass
class FrameStats:
    """One CAN ID as the monitor saw it."""
    frame_id: int
    name: str                        # DBC name, or "0x6F0" for an ID the DBC does not have
    cycle_s: float | None            # DBC cycle time (None: not one of our DBC's frames)
    count: int = 0                   # frames decoded (or, for an unknown ID, received)
    rejected: Counter = field(default_factory=Counter)   # by the codec's reason
    last_t: float | None = None      # receive time of the last frame (decoded or not)
    values: dict = field(default_factory=dict)            # last decoded values (SI, code names)
    times: deque = field(default_factory=lambda: deque(maxlen=4096))

    def rate_hz(self, now: float, window: float = RATE_WINDOW_S) -> float:
        """Frames per second over the last `window` s before `now` (the whole span while the
        monitor has seen less than that)."""
        if not self.times:
            return 0.0
        n = 0
        for t in reversed(self.times):
            if t <= now - window:
                break
            if t <= now:
                n += 1
        span = min(window, now - self.times[0]) if len(self.times) < self.times.maxlen else window
        if span <= 0.0:
            return 0.0
        return n / span

    def age_s(self, now: float) -> float | None:
        return None if self.last_t is None else max(0.0, now - self.last_t)

    def stale(self, now: float, factor: float = TIMEOUT_FACTOR) -> bool:
        age = self.age_s(now)
        return age is None or age > factor * (self.cycle_s or _DEFAULT_CYCLE_S)


@dataclass(frozen=True)
class Value:
    """A number on the screen and whether it can be believed: `state` is "ok", "stale" (the
    frame stopped coming: the last value, shown as such), "absent" (never on the wire) or
    "invalid" (the sender says the value is not valid: its valid bit 0; no value)."""
    value: float | None
    state: str
    source: str = ""                 # "IMU_YawRateAccel.yaw_rate"

    @property
    def ok(self) -> bool:
        return self.state == "ok"


ABSENT = Value(None, "absent")


@dataclass(frozen=True)
class FrameRow:
    frame_id: int
    name: str
    count: int
    rate_hz: float
    expected_hz: float | None
    age_s: float | None
    state: str                       # "ok", "stale", "absent" (the DBC has it, none came), "foreign"
    rejected: int
    rejected_by_reason: Mapping[str, int]


@dataclass(frozen=True)
class MonitorView:
    """Everything the screen shows at one instant of the traffic."""
    now: float
    frames: tuple[FrameRow, ...]
    signals: tuple[tuple[str, str, float | int, str], ...]   # (frame, signal, value, state)
    yaw_rate: Value                  # rad/s, the gyro's
    yaw_rate_ref: Value              # rad/s, the gateway's reference (GW_Reference, 0x3B1)
    sideslip: Value                  # rad, the GPS/INS reference (INS_Reference)
    sideslip_estimate: Value         # rad, the gateway's estimate (GW_Reference, 0x3B1)
    speed: Value                     # m/s over ground (INS)
    speed_estimate: Value            # m/s, the gateway's estimate (GW_Reference, 0x3B1)
    steering_wheel_angle: Value      # rad
    lateral_accel: Value             # m/s^2
    target_pressure_bar: tuple[Value, ...]      # FL, FR, RL, RR (0x3A0)
    measured_pressure_bar: tuple[Value, ...]    # FL, FR, RL, RR (0x110)
    motor_target_torque: tuple[Value, ...]      # N m (0x3A1), absent on a car without machines
    motor_torque: tuple[Value, ...]             # N m (0x120)
    control_mode: str | None         # "Passive", "PressureControl" (0x3A0), None: no command seen
    algorithm: str | None            # GW_Algorithm's name
    esc_active: bool | None          # GW_EscActive (None: no status frame)
    steer_state: str | None
    status_state: str                # the status frame's freshness: ok / stale / absent
    faults: tuple[str, ...]          # fault bits set in the last status frame (code names)
    faults_seen: Mapping[str, int]   # status frames with each fault bit set, since the start
    interventions: int               # rising edges of GW_EscActive seen
    intervention_frames: int         # status frames with GW_EscActive = 1
    lateness_ms: float | None        # GW_CycleLateness of the last status frame
    lateness_p99_ms: float | None    # over the last LATENESS_WINDOW status frames
    lateness_max_ms: float | None    # since the start (the DBC saturates it at 25.5 ms)
    status_missed: int               # status frames missing by the cycle counter's gaps
    rejected: Mapping[str, int]      # every rejection by reason
    frames_total: int


class MonitorState:
    """The bus as seen so far. `update(msg)` for every message, `view(now)` for the screen.

    decode: a source's `frames(msg) -> list[Frame]` (a foreign car's signal map) instead of
    our codec; its frames are then our DBC's input frames, filled from the car's."""

    def __init__(self, codec: Codec | None = None, *, timeout_factor: float = TIMEOUT_FACTOR,
                 decode: Callable[[can.Message], list[Frame]] | None = None):
        self.codec = codec or Codec()
        self.timeout_factor = timeout_factor
        self._decode = decode
        self.by_id: dict[int, FrameStats] = {}
        self._by_name: dict[str, FrameStats] = {}
        # every DBC frame has a row from the start: one that never comes shows as absent
        for name in self.codec.frame_names:
            fid = self.codec.frame_id(name)
            stats = FrameStats(fid, name, self.codec.cycle_time(name) or None)
            self.by_id[fid] = stats
            self._by_name[name] = stats
        self._signal_frame = {s: n for n in self.codec.frame_names for s in self.codec.signal_names(n)}
        self.foreign: dict[tuple[int, bool], FrameStats] = {}   # IDs not decoded: (id, extended)
        self.rejected: Counter = Counter()
        self.frames_total = 0
        self.faults_seen: Counter = Counter()
        self.interventions = 0
        self.intervention_frames = 0
        self.status_missed = 0
        self.lateness_ms: deque = deque(maxlen=LATENESS_WINDOW)
        self.lateness_max_ms: float | None = None
        self._last_counter: int | None = None
        self._was_active = False

    # -- feeding ------------------------------------------------------------------------------
    def update(self, msg: can.Message) -> None:
        """One received message (any: bad frames and unknown IDs are counted, never fatal)."""
        self.frames_total += 1
        t = float(msg.timestamp)
        if self._decode is not None:
            try:
                frames = self._decode(msg)
            except FrameError as err:
                self.rejected[err.reason] += 1
                self._foreign(msg, t).rejected[err.reason] += 1
                return
            if not frames:
                self._foreign(msg, t)
            for frame in frames:
                self._decoded(self._by_name[frame.name], frame.values, t)
            return
        try:
            frame = self.codec.decode(msg)
        except FrameError as err:
            self.rejected[err.reason] += 1
            stats = None if msg.is_extended_id else self.by_id.get(msg.arbitration_id)
            if stats is None:
                self._foreign(msg, t).rejected[err.reason] += 1
            else:
                # counted on its frame; not an arrival: the gateway would not take it either,
                # so the frame goes stale as the gateway's input would
                stats.rejected[err.reason] += 1
            return
        self._decoded(self._by_name[frame.name], frame.values, t)

    def _foreign(self, msg: can.Message, t: float) -> FrameStats:
        """An ID our DBC (or the map) does not give: counted and timed, not decoded."""
        fid = msg.arbitration_id
        key = (fid, bool(msg.is_extended_id))
        stats = self.foreign.get(key)
        if stats is None:
            stats = self.foreign[key] = FrameStats(fid, f"0x{fid:08X}" if msg.is_extended_id else f"0x{fid:03X}",
                                                   None)
        stats.count += 1
        stats.times.append(t)
        stats.last_t = t
        return stats

    def _decoded(self, stats: FrameStats, values: Mapping, t: float) -> None:
        stats.count += 1
        stats.times.append(t)
        stats.last_t = t
        stats.values = dict(values)
        if stats.name == STATUS_FRAME:
            self._status(values)

    def _status(self, v: Mapping) -> None:
        counter = int(v["cycle_counter"])
        if self._last_counter is not None:
            gap = (counter - self._last_counter) % 65536
            if gap > 1:
                self.status_missed += gap - 1       # (0: a repeat; not a loss)
        self._last_counter = counter
        for name in FAULT_NAMES:
            if v.get(name):
                self.faults_seen[name] += 1
        active = bool(v["esc_active"])
        if active:
            self.intervention_frames += 1
            if not self._was_active:
                self.interventions += 1
        self._was_active = active
        late = float(v["cycle_lateness"]) * 1e3
        self.lateness_ms.append(late)
        self.lateness_max_ms = late if self.lateness_max_ms is None else max(self.lateness_max_ms, late)

    # -- reading ------------------------------------------------------------------------------
    def frame(self, name: str) -> FrameStats:
        return self._by_name[name]

    def value(self, frame: str, signal: str, now: float) -> Value:
        stats = self._by_name.get(frame)
        if stats is None or signal not in stats.values:
            return ABSENT
        return Value(float(stats.values[signal]), "stale" if stats.stale(now, self.timeout_factor) else "ok",
                     f"{frame}.{signal}")

    def signal(self, signal: str, now: float) -> Value:
        """A signal by its code name, from whichever of our frames carries it (ABSENT if none)."""
        frame = self._signal_frame.get(signal)
        if frame is None:
            return ABSENT
        value = self.value(frame, signal, now)
        bit = VALID_BIT.get(signal)
        if bit is not None and value.value is not None and not self._by_name[frame].values.get(bit, 1):
            return Value(None, "invalid", value.source)
        return value

    def _frame_state(self, stats: FrameStats, now: float) -> str:
        if stats.cycle_s is None:
            return "foreign"
        if stats.last_t is None:
            return "absent"
        return "stale" if stats.stale(now, self.timeout_factor) else "ok"

    def view(self, now: float) -> MonitorView:
        rows = []
        signals = []
        for s in sorted((*self.by_id.values(), *self.foreign.values()),
                        key=lambda s: (s.frame_id, s.cycle_s is None)):
            state = self._frame_state(s, now)
            rows.append(FrameRow(s.frame_id, s.name, s.count, s.rate_hz(now),
                                 None if s.cycle_s is None else 1.0 / s.cycle_s, s.age_s(now), state,
                                 sum(s.rejected.values()), dict(s.rejected)))
            for sig, val in s.values.items():
                signals.append((s.name, sig, val, state))
        status = self._by_name[STATUS_FRAME]
        st = status.values
        command = self._by_name[COMMAND_FRAME].values
        status_state = self._frame_state(status, now)
        lat = sorted(self.lateness_ms)
        return MonitorView(
            now=now, frames=tuple(rows), signals=tuple(signals),
            yaw_rate=self.value(*YAW_RATE, now), yaw_rate_ref=self.signal(YAW_RATE_REF, now),
            sideslip=self.value(*SIDESLIP_INS, now), sideslip_estimate=self.signal(SIDESLIP_ESTIMATE, now),
            speed=self.value(*SPEED_INS, now), speed_estimate=self.signal(SPEED_ESTIMATE, now),
            steering_wheel_angle=self.value(*STEERING, now),
            lateral_accel=self.value(*LATERAL_ACCEL, now),
            target_pressure_bar=tuple(self.value(COMMAND_FRAME, f"target_pressure_{w}_bar", now) for w in WHEELS),
            measured_pressure_bar=tuple(self.value("HCU_WheelPressure", f"wheel_pressure_{w}_bar", now)
                                        for w in WHEELS),
            motor_target_torque=tuple(self.value(MOTOR_COMMAND_FRAME, f"motor_target_torque_{w}", now)
                                      for w in WHEELS),
            motor_torque=tuple(self.value(MOTOR_STATUS_FRAME, f"motor_torque_{w}", now) for w in WHEELS),
            control_mode=_enum_name(ControlMode, command.get("control_mode")),
            algorithm=_enum_name(Algorithm, st.get("algorithm")),
            esc_active=None if not st else bool(st["esc_active"]),
            steer_state=_enum_name(SteerState, st.get("steer_state")),
            status_state=status_state,
            faults=tuple(n for n in FAULT_NAMES if st.get(n)),
            faults_seen=dict(self.faults_seen),
            interventions=self.interventions, intervention_frames=self.intervention_frames,
            lateness_ms=None if not st else float(st["cycle_lateness"]) * 1e3,
            lateness_p99_ms=lat[min(len(lat) - 1, math.ceil(0.99 * len(lat)) - 1)] if lat else None,
            lateness_max_ms=self.lateness_max_ms,
            status_missed=self.status_missed,
            rejected=dict(self.rejected), frames_total=self.frames_total)


def _enum_name(enum, value) -> str | None:
    if value is None:
        return None
    try:
        name = enum(int(value)).name
    except ValueError:
        return str(value)       # a value the DBC has and this code does not (yet): its number
    return "".join(p.capitalize() for p in name.split("_"))


def view_to_dict(view: MonitorView) -> dict:
    """The view as JSON (`monitor --json`): the numbers with their state."""
    def val(v: Value):
        return {"value": v.value, "state": v.state}
    return {
        "now": view.now, "frames_total": view.frames_total,
        "frames": [{"id": f"0x{r.frame_id:03X}", "name": r.name, "count": r.count, "rate_hz": r.rate_hz,
                    "expected_hz": r.expected_hz, "age_s": r.age_s, "state": r.state, "rejected": r.rejected,
                    "rejected_by_reason": dict(r.rejected_by_reason)} for r in view.frames],
        "signals": {f"{f}.{s}": {"value": v, "state": st} for f, s, v, st in view.signals},
        "yaw_rate": val(view.yaw_rate), "yaw_rate_ref": val(view.yaw_rate_ref),
        "sideslip": val(view.sideslip), "sideslip_estimate": val(view.sideslip_estimate),
        "speed": val(view.speed), "speed_estimate": val(view.speed_estimate),
        "steering_wheel_angle": val(view.steering_wheel_angle),
        "lateral_accel": val(view.lateral_accel),
        "target_pressure_bar": dict(zip(WHEELS, map(val, view.target_pressure_bar))),
        "measured_pressure_bar": dict(zip(WHEELS, map(val, view.measured_pressure_bar))),
        "motor_target_torque": dict(zip(WHEELS, map(val, view.motor_target_torque))),
        "motor_torque": dict(zip(WHEELS, map(val, view.motor_torque))),
        "control_mode": view.control_mode, "algorithm": view.algorithm, "esc_active": view.esc_active,
        "steer_state": view.steer_state, "status_state": view.status_state, "faults": list(view.faults),
        "faults_seen": dict(view.faults_seen), "interventions": view.interventions,
        "intervention_frames": view.intervention_frames, "lateness_ms": view.lateness_ms,
        "lateness_p99_ms": view.lateness_p99_ms, "lateness_max_ms": view.lateness_max_ms,
        "status_missed": view.status_missed, "rejected": dict(view.rejected),
    }
