"""The gateway: one fixed-rate loop between the bus and the ESC controllers.

Each cycle drains what arrived and hands every message to its one input source
(`inputs.sources.InputSource`: our own bus by default, `NativeSource`, whose decoder is the
codec; a foreign car's bus through a signal map), the one decode path into the gateway, builds the controllers' inputs from the
sensor snapshot, steps the active controller (and any shadow controllers, which
command nothing), and sends 0x3A0 (with 0x3A1, the machines' torque targets, on a car
with electric machines) and the status frame. The loop does not know the
transport (any python-can bus) nor the clock (real or lockstep): both are handed in.

Safe state (documented in docs/reliability.md): Control Mode passive, all target
pressures zero (and zero machine torque). It is commanded whenever an input the active controller needs is
stale, when the controller reports a fault, raises, or returns a command outside its
limits. Nothing here lets an exception out of a cycle.
"""
from __future__ import annotations

import errno
import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import can

from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.registry import check_algorithm
from rcp_gateway.algorithms.interface import (IMPLAUSIBLE_BIT, INCONSISTENT_BIT, INPUT_FAULTS, EscCommand, EscController,
                                             fields_concerned, passive_command)
from rcp_gateway.algorithms.interventions import InterventionCounter
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.inputs.sources import InputSource, NativeSource
from rcp_gateway.runtime.bushealth import BUS_OFF, ERROR_PASSIVE, BusHealth
from rcp_gateway.runtime.clock import Clock
from rcp_gateway.runtime.plausibility import PlausibilityLimits
from rcp_gateway.runtime.ratekeeper import Ratekeeper, SampleWindow, percentiles_ms
from rcp_gateway.runtime.redundancy import RedundancyParams
from rcp_gateway.runtime.snapshot import SensorSnapshot
from rcp_gateway.wire.codec import (COMMAND_FRAME, FAULT_NAMES, MOTOR_COMMAND_FRAME, REFERENCE_FRAME, STATUS_FRAME,
                                    WHEELS, Codec, ControlMode, FrameError)
from rcp_gateway.wire.own_frames import send_interval_cycles

RATE_RANGE_HZ = (50.0, 1000.0)
BUS_DOWN_FAULT = "bus_down"
RX_OVERFLOW_FAULT = "rx_overflow"
# faults of the bus, not of an input: told by GW_Fault_BusError
BUS_FAULTS = (BUS_DOWN_FAULT, RX_OVERFLOW_FAULT, ERROR_PASSIVE, BUS_OFF)
# The most frames a classic CAN bus can carry: 1 Mbit/s over the shortest frame (47 bits,
# DLC 0, no stuffing). A cycle drains at most this many per period: anything beyond is a
# backlog (a stall), and the data behind it is newer than what was drained.
MAX_BUS_FRAMES_PER_S = 1_000_000 / 47
# A send or receive failing with one of these means the link is gone (interface down or
# deleted, socket closed), not a full queue: retrying within the cycle cannot help.
LINK_DOWN_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF})


_FAULT_BITS = frozenset(FAULT_NAMES)
# GW_Status' values in their order (the fault bits last, as FAULT_NAMES), all 0: the template
# _status_message fills each cycle
_STATUS_TEMPLATE = dict.fromkeys(("algorithm", "esc_active", "steer_state", "cycle_counter", "yaw_moment_demand",
                                  "cycle_lateness", *FAULT_NAMES), 0)




def _status_row_of(template: dict):
    """row(algorithm, esc_active, steer_state, cycle_counter, yaw_moment_demand, cycle_lateness,
    fault_invalid_input, fault_overrun, fault_bus_error): the values of the template's copy with
    those set and every other fault bit 0 (_status_message without input faults: nearly every
    cycle), as one tuple in the template's order (tests/test_perf_runtime5.py)."""
    given = ("algorithm", "esc_active", "steer_state", "cycle_counter", "yaw_moment_demand", "cycle_lateness",
             "fault_invalid_input", "fault_overrun", "fault_bus_error")
    if not set(given) <= set(template):
        raise ValueError(f"status template {list(template)} lacks {sorted(set(given) - set(template))}")
    items = ", ".join(k if k in given else repr(v) for k, v in template.items())
    namespace: dict = {}
    exec(compile(f"def row({', '.join(given)}):\n    return ({items},)\n", "<status row>", "exec"), namespace)
    return namespace["row"]


_STATUS_ROW = _status_row_of(_STATUS_TEMPLATE)
# GW_Reference (0x3B1, for the monitor, display only): every 20 ms (its DBC cycle time), rounded
# to whole cycles (wire.own_frames.send_interval_cycles); (signal, the active command's
# diagnostic it carries), by validity group
_REFERENCE_SIGNALS = (("yaw_rate_ref", "yaw_rate_ref"), ("speed_estimate", "speed"))   # GW_RefValid
_SIDESLIP_SIGNALS = (("sideslip_estimate", "sideslip_estimate"),)                      # GW_SideSlipEstValid

# command faults that do not set GW_Fault_InvalidInput (no fault; the bus faults: fault_bus_error)
_NOT_INVALID_INPUT = (None, *BUS_FAULTS)


# python-can's udp_multicast bus hands every frame this node sent back to its own receiver (the
# multicast loopback; it has no receive_own_messages=False and marks nothing: is_rx True, the
# sender's address dropped). The gateway remembers what it sent for this long (gateway clock) and
# at most this many frames, and takes a received copy of one of them (ID and payload) for its
# own echo, once each: only other copies count as another node sending our frames.
ECHO_WINDOW_S = 0.5
ECHO_MAX_FRAMES = 1024


def echoes_own_frames(bus) -> bool:
    """Does this bus (or the bus inside its wrappers: wire.bus.BusWrapper's `inner`) hand the
    frames it sent back to its receiver, unmarked? python-can's udp_multicast does."""
    try:
        from can.interfaces.udp_multicast import UdpMulticastBus
    except Exception:          # (its msgpack missing, or python-can without it): no such bus here
        return False
    seen = 0
    while bus is not None and seen < 16:
        if isinstance(bus, UdpMulticastBus):
            return True
        bus, seen = getattr(bus, "inner", None), seen + 1
    return False


class SentFrames:
    """The frames this node sent recently (ID, payload), for telling its own echoes from another
    node's frames: `take(msg, now)` is True, once, for a copy of one of them sent within
    ECHO_WINDOW_S (the oldest such one is used up)."""

    def __init__(self, window_s: float = ECHO_WINDOW_S, max_frames: int = ECHO_MAX_FRAMES):
        self.window_s, self.max_frames = window_s, max_frames
        self._sent: deque = deque()         # (time sent, ID, payload), oldest first

    def __len__(self) -> int:
        return len(self._sent)

    def sent(self, msg: can.Message, t: float) -> None:
        sent = self._sent
        sent.append((t, msg.arbitration_id, bytes(msg.data)))
        if len(sent) > self.max_frames:
            sent.popleft()

    def take(self, msg: can.Message, now: float) -> bool:
        sent = self._sent
        oldest = now - self.window_s
        while sent and not sent[0][0] >= oldest:      # expired (a NaN time too)
            sent.popleft()
        frame_id, data = msg.arbitration_id, bytes(msg.data)
        for i, (t, fid, d) in enumerate(sent):
            if fid == frame_id and d == data and t >= oldest:     # (a time out of order: too)
                del sent[i]
                return True
        return False

    def clear(self) -> None:
        self._sent.clear()


def is_link_down(err: can.CanError) -> bool:
    return getattr(err, "error_code", None) in LINK_DOWN_ERRNOS


def _clamp(value: float, limits: tuple[float, float]) -> float:
    return min(max(value, limits[0]), limits[1])


@dataclass(frozen=True)
class GatewayConfig:
    rate_hz: float = 200.0
    algorithm: str = "yaw-rate"
    shadows: tuple[str, ...] = ()
    timeout_factor: float = 4.0        # input stale after this many of its frame's cycle times
    expected_frames: tuple[str, ...] | None = None   # None: every input frame of the DBC
    send_retries: int = 3              # ENOBUFS and the like: retried within the cycle
    record_history: bool = True
    frame_timeouts: dict[str, float] | None = None   # per input frame timeout, s (None: timeout_factor)
    missing_inputs: frozenset[str] = frozenset()     # EscInputs fields this bus never has (None, not NaN)
    transmit: bool = True              # False: listen-only (offline comparison; a car's bus in shadow mode)
    plausibility: PlausibilityLimits | None = PlausibilityLimits()   # jump check of the inputs (None: off)
    max_frames_per_cycle: int | None = None   # drain bound (None: what 1 Mbit/s carries in one period)
    # analytical redundancy (runtime.redundancy; the vehicle's values from its calibration; None: off)
    redundancy: RedundancyParams | None = RedundancyParams()

    def __post_init__(self):
        lo, hi = RATE_RANGE_HZ
        if not lo <= self.rate_hz <= hi:
            raise ValueError(f"gateway rate {self.rate_hz} Hz outside {lo:.0f}-{hi:.0f} Hz")
        for name in (self.algorithm, *self.shadows):
            check_algorithm(name)          # a ValueError (AlgorithmError) with one line
        if self.algorithm in self.shadows or len(set(self.shadows)) != len(self.shadows):
            raise ValueError("a shadow algorithm must differ from the active one and from each other")
        if not 1.0 <= self.timeout_factor <= 100.0:
            raise ValueError(f"timeout_factor {self.timeout_factor} outside 1-100 cycle times")
        if not 0 <= self.send_retries <= 10:
            raise ValueError(f"send_retries {self.send_retries} outside 0-10")
        if self.plausibility is not None and not isinstance(self.plausibility, PlausibilityLimits):
            raise ValueError(f"plausibility must be PlausibilityLimits or None, got {self.plausibility!r}")
        if self.redundancy is not None and not isinstance(self.redundancy, RedundancyParams):
            raise ValueError(f"redundancy must be RedundancyParams or None, got {self.redundancy!r}")
        if self.max_frames_per_cycle is not None and not (
                isinstance(self.max_frames_per_cycle, int) and 1 <= self.max_frames_per_cycle <= 1_000_000):
            raise ValueError(f"max_frames_per_cycle {self.max_frames_per_cycle!r} outside 1-1000000")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def drain_limit(self) -> int:
        if self.max_frames_per_cycle is not None:
            return self.max_frames_per_cycle
        return math.ceil(MAX_BUS_FRAMES_PER_S * self.period)


@dataclass
class GatewayCounters:
    cycles: int = 0
    frames_received: int = 0
    frames_rejected: int = 0
    frames_foreign_command: int = 0   # 0x3A0 / status frames sent by another node
    frames_sent: int = 0
    send_errors: int = 0
    send_retries: int = 0
    controller_exceptions: int = 0
    passive_cycles: int = 0
    bus_down: int = 0                 # times the link was lost (see Gateway.bus_down)
    bus_reopens: int = 0              # buses handed over by a reconnect (Gateway.replace_bus)
    rx_overflows: int = 0             # cycles that left frames queued (drain bound reached)
    faults: Counter = field(default_factory=Counter)   # cycles per fault name
    rejected_by_frame: Counter = field(default_factory=Counter)   # "0x0D0:bad_crc" -> frames

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["faults"] = dict(self.faults)
        d["rejected_by_frame"] = dict(self.rejected_by_frame)
        return d


class Gateway:
    def __init__(self, bus: can.BusABC, codec: Codec, config: GatewayConfig, clock: Clock,
                 vehicle=None, controller: EscController | None = None,
                 source: InputSource | None = None, xcp=None):
        """codec: encodes what the gateway sends. source: decodes what it receives (default
        NativeSource(codec): our own bus). xcp: an rcp_gateway.xcp.XcpService (calibration and
        measurement), called in every cycle."""
        self.bus, self.codec, self.config, self.clock = bus, codec, config, clock
        self.xcp = xcp
        self.source = source if source is not None else NativeSource(codec)
        self._frames_of, self._is_output = self.source.frames, self.source.is_output
        self._channel = None if self.source.channel is None else str(self.source.channel)
        self._frame_names = {codec.frame_id(n): n for n in codec.frame_names}
        # the status frame's saturating signals, clamped to the DBC's ranges (the codec would reject)
        self._yaw_moment_range = codec.signal_range("yaw_moment_demand")
        self._lateness_range = codec.signal_range("cycle_lateness")
        self._status_template = dict(_STATUS_TEMPLATE)
        # the codec's encoders of 0x3A0 and 0x3B0 from a tuple (message_at_function: the lines of
        # message(), without its dict; None: no compiled layout, message() does it all)
        self._command_at = codec.message_at_function(
            COMMAND_FRAME, {**{f"target_pressure_{w}_bar": i for i, w in enumerate(WHEELS)}, "control_mode": 4})
        self._status_at = codec.message_at_function(STATUS_FRAME, {k: i for i, k in enumerate(_STATUS_TEMPLATE)})
        # 0x3B1 every round(0.020 x rate) cycles (at least every cycle), from the first cycle on;
        # its values saturated at the DBC's ranges (the codec would reject)
        self._reference_every = send_interval_cycles(codec, REFERENCE_FRAME, config.rate_hz)
        self._reference_due = 0
        self._reference_ranges = {s: codec.signal_range(s) for s, _ in (*_REFERENCE_SIGNALS, *_SIDESLIP_SIGNALS)}
        vehicle = vehicle or ControllerVehicleParams.from_toml()
        self.max_pressure_bar = vehicle.max_pressure_bar
        # A limit the command frame cannot carry would be clipped by the encoder, not obeyed.
        dbc_max = codec.signal_range("target_pressure_fl_bar")[1]
        if not self.max_pressure_bar <= dbc_max:
            raise ValueError(f"{vehicle.source or 'vehicle'}: [esc] max_pressure_bar = {self.max_pressure_bar:g} bar "
                             f"is above the {COMMAND_FRAME} range of {dbc_max:g} bar")
        # A car with electric machines: 0x3A1 with their torque targets every cycle (zero in
        # every safe state, like 0x3A0's release); the limit the command may reach
        self.motor_frame = vehicle.has_motors
        self.max_motor_torque = max((max(-m.lower, m.upper) for m in vehicle.actuators if m.kind == "motor"),
                                    default=0.0)
        if self.motor_frame:
            self._motor_names = tuple(f"motor_target_torque_{w}" for w in WHEELS)
            self._motor_counter = codec.counter_signal(MOTOR_COMMAND_FRAME)
            lo, hi = codec.signal_range(self._motor_names[0])
            if not (-lo >= self.max_motor_torque and hi >= self.max_motor_torque):
                raise ValueError(f"{vehicle.source or 'vehicle'}: [motors] max_torque {self.max_motor_torque:g} N m "
                                 f"is outside the {MOTOR_COMMAND_FRAME} range {lo:g}..{hi:g} N m")
        self._motor_sent = 0
        self.controller = controller or make_controller(config.algorithm, vehicle)
        self.shadows = [make_controller(name, vehicle) for name in config.shadows]
        self.snapshot = SensorSnapshot(codec, config.expected_frames, config.timeout_factor,
                                       timeout_margin=config.period, frame_timeouts=config.frame_timeouts,
                                       missing_inputs=config.missing_inputs, plausibility=config.plausibility,
                                       redundancy=(config.redundancy.for_vehicle(vehicle)
                                                   if config.redundancy is not None else None))
        self.interventions = {c.name: InterventionCounter() for c in (self.controller, *self.shadows)}
        self.fault_cycles = {c.name: Counter() for c in (self.controller, *self.shadows)}   # shadows too
        self.counters = GatewayCounters()
        self.compute_time = SampleWindow()   # bounded: a gateway runs for days
        self.last_command: EscCommand = passive_command("starting")
        self.history: list[tuple] = []
        self._last_t: float | None = None
        self._drained_at: float | None = None   # last drain that emptied the queue (arrival bound)
        self._overflow = False
        self._drain_limit = config.drain_limit
        self._period = config.period         # (a property of the frozen config: worked out once)
        self._bus_time = getattr(clock, "bus_time", None)
        self.bus_health = BusHealth()          # error frames, error passive, bus off
        self._ratekeeper: Ratekeeper | None = None
        self._overrun_seen = 0
        self._bus_error = False
        # Link lost: safe state, nothing sent but one probe per replace_bus(), until a frame
        # goes out again (or, listen-only, one comes in).
        self.bus_down = False
        self.bus_down_reason: str | None = None
        self._probe = False
        self.realtime: str | None = None   # what the real-time process set-up did (runtime.realtime)
        # the wait for the first complete set of inputs (runtime.coverage.InputWait), set by a live
        # run (`rcp-gateway run`, also --listen-only) so that coverage leaves it out; None: none
        self.input_wait = None
        # a bus that hands our own frames back (udp_multicast): what we sent, to know the echoes
        self._sent_frames: SentFrames | None = SentFrames() if echoes_own_frames(bus) else None
        self.own_echoes = 0                # our own frames received back (not another node's)

    # -- one cycle ------------------------------------------------------------
    def cycle(self, now: float, lateness: float = 0.0) -> EscCommand:
        self._drain(now)
        bus_fault = self.bus_health.poll(self.bus, now)
        inputs = self.snapshot.inputs(now)
        period = self._period
        if self._last_t is None:
            dt = period
        else:
            # min(max(now - last, 0.25 period), 4 period) written out: builtin max keeps its
            # first argument unless the second is greater, min unless it is smaller (NaN too)
            dt, lo, hi = now - self._last_t, 0.25 * period, 4 * period
            if lo > dt:
                dt = lo
            if hi < dt:
                dt = hi
        self._last_t = now
        if self.xcp is not None:   # XCP commands, then calibration applied at this boundary
            self.xcp.before_step(self, now)

        shadows = self.shadows
        t0 = time.perf_counter()
        command = self._step_safely(self.controller, inputs, dt)
        shadow_commands = [self._step_safely(c, inputs, dt) for c in shadows] if shadows else []
        self.compute_time.append(time.perf_counter() - t0)
        if self.bus_down:   # nothing we command reaches the HCU: say so, in the safe state
            command = passive_command(BUS_DOWN_FAULT)
        elif self._overflow:   # the newest frames are still queued: what we hold is old
            command = passive_command(RX_OVERFLOW_FAULT)
        elif bus_fault:        # error passive / bus off: what we send may not reach the HCU
            command = passive_command(bus_fault)

        interventions, fault_cycles = self.interventions, self.fault_cycles
        if not shadows:        # (the loop below for the active controller alone: the same calls)
            name = self.controller.name
            diag = command.diagnostics
            trigger, engaged = diag.get("trigger", 0.0), diag.get("intervention")
            interventions[name].update(now, command.target_pressure_bar, trigger,
                                       None if engaged is None else engaged > 0.5)
            if command.fault:
                fault_cycles[name][command.fault] += 1
        else:
            for ctrl, cmd in zip((self.controller, *shadows), (command, *shadow_commands)):
                # (engaged_of(cmd) written in; the arguments by position: the same call)
                diag = cmd.diagnostics
                trigger, engaged = diag.get("trigger", 0.0), diag.get("intervention")
                interventions[ctrl.name].update(now, cmd.target_pressure_bar, trigger,
                                                None if engaged is None else engaged > 0.5)
                if cmd.fault:
                    fault_cycles[ctrl.name][cmd.fault] += 1
        self.last_command = command
        self.counters.cycles += 1
        if command.control_mode == ControlMode.PASSIVE:
            self.counters.passive_cycles += 1
        if command.fault:
            self.counters.faults[command.fault] += 1

        if self.config.transmit and (not self.bus_down or self._probe):
            self._probe = False      # while down: this passive command is the probe
            self.send(self._command_message(command, now))
            if not self.bus_down and self.motor_frame:
                self.send(self._motor_message(command, now))
            if not self.bus_down:
                self.send(self._status_message(command, inputs.faults, lateness, now))
                due = self._reference_due
                self._reference_due = due + 1 if due + 1 < self._reference_every else 0
                if due == 0:
                    self.send(self._reference_message(command, now))
        if self.config.record_history:
            self.history.append((now, command, tuple(shadow_commands), inputs))
        if self.xcp is not None:   # this cycle's measurements, DAQ event
            self.xcp.after_step(self, now, lateness, inputs, command)
        return command

    def _drain(self, now: float) -> None:
        lower = self._drained_at
        self._overflow = False
        # (what every frame needs, looked up once per cycle: ~8.5 frames a cycle)
        recv, xcp, counters, channel = self.bus.recv, self.xcp, self.counters, self._channel
        frames_of, update, bus_time = self._frames_of, self.snapshot.update, self._bus_time
        lo = -math.inf if lower is None else lower       # (_arrival's bound, once per drain)
        for _ in range(self._drain_limit):
            try:
                msg = recv(timeout=0.0)
            except can.CanError as err:
                self._bus_error = True
                if is_link_down(err):
                    self._link_lost(err)
                return
            if msg is None:
                self._drained_at = now
                return
            if self.bus_down and not self.config.transmit:
                self._link_back()          # listen-only: a frame that comes in is the probe
            if xcp is not None and xcp.take(msg):
                continue               # XCP master -> slave: not a DBC frame
            counters.frames_received += 1
            # t = self._arrival(msg, lower, now), written in (the same tests in the same order)
            ts = msg.timestamp
            t = bus_time(ts) if bus_time is not None else ts
            if not t >= lo:          # also NaN
                t = lo
            elif not t <= now:
                t = now
            if msg.is_error_frame:             # the controller reports a bus error (still rejected below)
                self.bus_health.error_frame(msg, t)
                self._bus_error = True
            if channel is not None and str(msg.channel) != channel:
                continue               # another channel of a multi-channel interface: not the source's bus
            try:
                frames = frames_of(msg)
            except FrameError as err:
                counters.frames_rejected += 1          # counted by reason by the source (codec.stats)
                counters.rejected_by_frame[f"0x{msg.arbitration_id:03X}:{err.reason}"] += 1
                if err.reason == "bad_crc" and msg.arbitration_id in self._frame_names:
                    self.snapshot.integrity_error(self._frame_names[msg.arbitration_id], t)
                continue
            if not frames:
                if self._is_output(msg):
                    sent = self._sent_frames
                    if sent is not None and sent.take(msg, now):
                        self.own_echoes += 1           # our own frame, handed back by the bus
                    else:
                        counters.frames_foreign_command += 1   # another node sends our frames
                continue       # (error and remote frames are not our frames: the codec rejects them)
            for frame in frames:
                update(frame, t)
        # bound reached: frames are left for the next cycle, and this one commands nothing
        self._overflow = True
        self.counters.rx_overflows += 1

    def _arrival(self, msg: can.Message, lower: float | None, now: float) -> float:
        """When the frame arrived, on the gateway's clock: its bus timestamp (kernel or bus
        time, mapped by the clock's bus_time() where the domains differ), bounded by the
        last drain that emptied the queue (it came after that) and by now. A missing or
        absurd stamp gives the oldest time possible, never a fresh one."""
        ts = msg.timestamp
        t = self._bus_time(ts) if self._bus_time is not None else ts
        lo = -math.inf if lower is None else lower
        if not t >= lo:          # also NaN
            return lo
        return t if t <= now else now

    def _step_safely(self, controller: EscController, inputs, dt: float) -> EscCommand:
        faults = inputs.faults
        stale = {f for f in faults if fields_concerned(f) & controller.required_inputs} if faults else None
        try:
            command = controller.step(inputs, dt)
        except Exception as err:  # a controller bug must not take the loop down
            self.counters.controller_exceptions += 1
            return passive_command(f"controller_exception:{type(err).__name__}")
        # Belt and braces: the runtime, not only the controller, enforces the safe state.
        if stale:
            # an implausible jump or an inconsistent sensor is named as such, not as the
            # controller's stale_<field>
            implausible = sorted(f for f in stale if f in INPUT_FAULTS
                                 and INPUT_FAULTS[f].status_bit in (IMPLAUSIBLE_BIT, INCONSISTENT_BIT))
            return passive_command(implausible[0] if implausible else command.fault or sorted(stale)[0])
        # (loops, not all() over a generator: the same tests in the same order, every cycle;
        # a 4-tuple's written out, the same tests in the same order). What the frames cannot
        # carry is invalid too, and must not raise out of the cycle when they are built: not
        # four wheels, a value that is not a number, a yaw moment that is not a number or NaN.
        pmax, isfinite = self.max_pressure_bar, math.isfinite
        try:
            tp = command.target_pressure_bar
            if tp.__class__ is tuple and len(tp) == 4:
                p0, p1, p2, p3 = tp
                if not (isfinite(p0) and 0.0 <= p0 <= pmax and isfinite(p1) and 0.0 <= p1 <= pmax
                        and isfinite(p2) and 0.0 <= p2 <= pmax and isfinite(p3) and 0.0 <= p3 <= pmax):
                    return passive_command("controller_output_invalid")
            else:
                if len(tp) != 4:
                    return passive_command("controller_output_invalid")
                for p in tp:
                    if not (isfinite(p) and 0.0 <= p <= pmax):
                        return passive_command("controller_output_invalid")
            tmax = self.max_motor_torque
            mt = command.motor_torque
            if mt.__class__ is tuple and len(mt) == 4:
                t0, t1, t2, t3 = mt
                if not (isfinite(t0) and -tmax <= t0 <= tmax and isfinite(t1) and -tmax <= t1 <= tmax
                        and isfinite(t2) and -tmax <= t2 <= tmax and isfinite(t3) and -tmax <= t3 <= tmax):
                    return passive_command("controller_output_invalid")   # also: torque on a car without machines
            else:
                if len(mt) != 4:
                    return passive_command("controller_output_invalid")
                for t in mt:
                    if not (isfinite(t) and -tmax <= t <= tmax):
                        return passive_command("controller_output_invalid")   # also: torque on a car without machines
            ym = command.yaw_moment_demand     # (clamped to the status frame's range when sent)
            if not (ym.__class__ is float or isinstance(ym, (int, float))) or ym != ym:
                return passive_command("controller_output_invalid")
        except (TypeError, ValueError, OverflowError):
            return passive_command("controller_output_invalid")
        return command

    def _command_message(self, command: EscCommand, now: float) -> can.Message:
        """codec.command_message(command.target_pressure_bar, command.control_mode, now): a 4-tuple
        of pressures through the codec's tuple encoder (the same lines as message()'s, counted
        as there); anything else, or what that encoder leaves to message() (a value to reject),
        through command_message itself."""
        tp, mode = command.target_pressure_bar, command.control_mode
        fn = self._command_at
        if fn is not None and tp.__class__ is tuple and len(tp) == 4:
            msg = fn((*tp, int(mode)), 0, now)
            if msg is not None:
                self.codec.stats.encoded[COMMAND_FRAME] += 1
                return msg
        return self.codec.command_message(tp, mode, now)

    def _motor_message(self, command: EscCommand, now: float) -> can.Message:
        """0x3A1: the machines' torque targets; zero whenever the command is passive (any fault,
        stale input, passive ESC), the same safe state as the HCU's release."""
        torque = command.motor_torque if command.control_mode != ControlMode.PASSIVE else (0.0,) * 4
        values = dict(zip(self._motor_names, torque))
        if self._motor_counter is not None:
            values[self._motor_counter] = self._motor_sent % 16
        self._motor_sent += 1
        return self.codec.message(MOTOR_COMMAND_FRAME, values, now)

    def _status_message(self, command: EscCommand, input_faults, lateness: float, now: float) -> can.Message:
        overrun = self._ratekeeper is not None and self._ratekeeper.overruns > self._overrun_seen
        if self._ratekeeper is not None:
            self._overrun_seen = self._ratekeeper.overruns
        if not input_faults:
            # no input fault (nearly every cycle): the values below, worked out in the same order,
            # the dict built in one display (the same keys in the same order, the same values)
            invalid = int(command.fault not in _NOT_INVALID_INPUT)
            bus_error = int(self._bus_error or self._overflow or self.bus_health.state is not None)
            self._bus_error = False
            algorithm, active = int(self.controller.algorithm), int(command.active)
            steer, counter = int(command.steer_state), self.counters.cycles % 65536
            lo, hi = self._yaw_moment_range      # (the clamps as below)
            x = command.yaw_moment_demand
            x = lo if lo > x else x
            yaw_moment = hi if hi < x else x
            lo, hi = self._lateness_range
            x = lo if lo > lateness else lateness
            values = _STATUS_ROW(algorithm, active, steer, counter, yaw_moment, hi if hi < x else x, invalid,
                                 int(overrun), bus_error)
            fn = self._status_at
            if fn is not None and (msg := fn(values, 0, now)) is not None:
                self.codec.stats.encoded[STATUS_FRAME] += 1        # (counted as message() counts)
                return msg
            return self.codec.message(STATUS_FRAME, dict(zip(_STATUS_TEMPLATE, values)), now)
        # every signal of the frame, in the order it always had, the fault bits 0 (a copy of
        # the template made once: cheaper than building the dict each cycle)
        values = self._status_template.copy()
        unnamed = False
        for f in input_faults:
            spec = INPUT_FAULTS.get(f)
            bit = spec.status_bit if spec else None
            if bit in _FAULT_BITS:
                values[bit] = 1
            else:
                unnamed = True    # a fault without a bit of its own must not crash the cycle
        values["fault_invalid_input"] = int((command.fault not in _NOT_INVALID_INPUT
                                             and not input_faults) or unnamed)   # those: fault_bus_error
        values["fault_overrun"] = int(overrun)
        values["fault_bus_error"] = int(self._bus_error or self._overflow or self.bus_health.state is not None)
        self._bus_error = False
        values["algorithm"] = int(self.controller.algorithm)
        values["esc_active"] = int(command.active)
        values["steer_state"] = int(command.steer_state)
        values["cycle_counter"] = self.counters.cycles % 65536
        # _clamp(x, (lo, hi)) written out: max(x, lo) keeps x unless lo > x, min(m, hi) keeps m
        # unless hi < m (NaN stays NaN, as there)
        lo, hi = self._yaw_moment_range
        x = command.yaw_moment_demand
        x = lo if lo > x else x
        values["yaw_moment_demand"] = hi if hi < x else x
        lo, hi = self._lateness_range
        x = lo if lo > lateness else lateness
        values["cycle_lateness"] = hi if hi < x else x
        return self.codec.message(STATUS_FRAME, values, now)

    def _reference_message(self, command: EscCommand, now: float) -> can.Message:
        """0x3B1 (GW_Reference, display only): the active command's yaw-rate reference, speed and
        sideslip estimate (its diagnostics), saturated at the DBC's ranges. A group is valid only
        outside a safe state (no fault) with every diagnostic of it there and finite; an invalid
        group sends 0 and its valid bit 0."""
        diag = command.diagnostics
        values: dict = {}
        for valid, group in (("reference_valid", _REFERENCE_SIGNALS), ("sideslip_estimate_valid", _SIDESLIP_SIGNALS)):
            got = [] if command.fault else [diag.get(key) for _, key in group]
            ok = bool(got) and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                   for x in got)
            for (signal, _), x in zip(group, got if ok else [0.0] * len(group)):
                lo, hi = self._reference_ranges[signal]
                values[signal] = min(max(float(x), lo), hi)
            values[valid] = int(ok)
        return self.codec.message(REFERENCE_FRAME, values, now)

    def send(self, msg: can.Message) -> None:
        for attempt in range(self.config.send_retries + 1):
            try:
                self.bus.send(msg, timeout=0.0)
            except can.CanError as err:
                if is_link_down(err):
                    self._link_lost(err)
                    break
                # ENOBUFS: the kernel queue is full for a moment; retry within this cycle
                if attempt < self.config.send_retries:
                    self.counters.send_retries += 1
                    time.sleep(50e-6)
                continue
            self.counters.frames_sent += 1
            if self._sent_frames is not None:
                self._sent_frames.sent(msg, self._last_t if self._last_t is not None else self.clock.now())
            if self.bus_down:
                self._link_back()
            return
        self.counters.send_errors += 1
        self._bus_error = True

    # -- link loss ------------------------------------------------------------
    def _link_lost(self, err: can.CanError) -> None:
        if not self.bus_down:
            self.bus_down = True
            self.counters.bus_down += 1
        self.bus_down_reason = str(err)

    def _link_back(self) -> None:
        # The inputs are as stale as the outage was long: the snapshot's timeouts keep the
        # gateway passive until fresh frames arrive, as at start-up.
        self.bus_down = False

    def replace_bus(self, bus: can.BusABC) -> can.BusABC:
        """Hand over a reopened bus (the real-time loop's reconnect); returns the old one to
        close. While the link is down the next cycle probes the new bus with its passive command."""
        old, self.bus = self.bus, bus
        self.counters.bus_reopens += 1
        self._sent_frames = SentFrames() if echoes_own_frames(bus) else None
        self._probe = True
        return old

    def discard_pending(self, limit: int = 100_000) -> int:
        """Drop what the bus queued before the loop started: the snapshot would stamp it with
        the first cycle's time, and it may be much older (start-up takes a while)."""
        n = 0
        try:
            while n < limit and self.bus.recv(timeout=0.0) is not None:
                n += 1
        except can.CanError:
            pass
        return n

    # -- the loop -------------------------------------------------------------
    def run(self, duration: float | None = None, should_stop=lambda: False, on_cycle=None) -> None:
        """Run cycles on the clock's absolute schedule until `duration` or `should_stop()`."""
        rk = self._ratekeeper = Ratekeeper(self.config.rate_hz, self.clock)
        end = None if duration is None else self.clock.now() + duration
        while not should_stop():
            lateness = rk.wait()
            now = self.clock.now()
            if end is not None and now > end + 1e-9:
                break
            self.cycle(now, lateness)
            if on_cycle is not None:
                on_cycle(self)
        self.finish()

    def finish(self) -> None:
        """End of the run: close the intervention episodes still open."""
        for counter in self.interventions.values():
            counter.finish()

    def timing(self) -> dict:
        """Loop timing and counters, for the live display and the report at exit."""
        d = {"rate_hz": self.config.rate_hz}
        if self._ratekeeper is not None:
            d.update(self._ratekeeper.stats().to_dict())
        c50, c99 = percentiles_ms(self.compute_time)
        d.update(compute_p50_ms=c50, compute_p99_ms=c99,
                 compute_max_ms=self.compute_time.max * 1e3)
        d.update(self.counters.to_dict())
        if self._sent_frames is not None:
            d["frames_own_echo"] = self.own_echoes     # (a bus that echoes: udp_multicast)
        d["rejected_by_reason"] = dict(self.codec.stats.rejected)
        d["e2e"] = dict(self.snapshot.e2e.counts)
        if self.snapshot.redundancy is not None:
            d["redundancy"] = self.snapshot.redundancy.report()
        d["bus_errors"] = {"error_frames": self.bus_health.error_frames, "by_class": dict(self.bus_health.by_class),
                           "episodes": dict(self.bus_health.episodes), "state": self.bus_health.state}
        return d
