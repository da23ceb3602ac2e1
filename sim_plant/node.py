"""The plant on the bus: the HCU and the vehicle's sensors as CAN nodes.

Each tick it takes the valid 0x3A0 commands that arrived, advances the vehicle and
HCU to the tick's time, and sends every sensor frame that is due at its own cycle time.
It speaks only through the codec; the plant itself never sees a frame.

A second sender of 0x3A0 (sim_plant.command_source: commands at 1.5x the expected rate, or
two different commands within one gateway cycle) makes the command source ambiguous. The
HCU then releases to driver pressure (passive) and ignores every 0x3A0, from either sender,
until the source is unambiguous again for a whole 100 ms window. Why: with two senders it
cannot know which one is the gateway, and obeying the wrong one can brake a wheel nobody
meant to brake (a yaw moment in the wrong direction). Releasing is the state it already
takes when the gateway falls silent or commands passive, which the car is built to tolerate
(the driver's brakes work as without ESC): a needless release costs one intervention, a
wrong command can cost the car.

A car with electric machines ([motors]) also takes the motor torque command 0x3A1 (each valid
one resets the machines' command timeout, after which they go to zero torque: motors.py) and
sends the measured machine torques 0x120; a car without machines neither takes nor sends them.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import can

from rcp_gateway.wire.codec import (COMMAND_FRAME, MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME, STATUS_FRAME, WHEELS,
                                    Codec, FrameError)
from rcp_gateway.wire.ids import GATEWAY_NODE
from rcp_gateway.wire.inprocess import InProcessBus
from sim_plant.command_source import CONDITION, CommandSourceMonitor
from sim_plant.hydraulics import MODE_PASSIVE
from sim_plant.plant import Plant
from sim_plant.sensors import MEASUREMENT_NAMES, SensorFaults



class _Unknown:
    """The schedule entry of a frame the node was not built with: looking at it raises the
    KeyError that a lookup of its name raises."""
    def __init__(self, name: str):
        self.name = name

    def __getitem__(self, index):
        raise KeyError(self.name)


@dataclass
class NodeCounters:
    commands_received: int = 0
    commands_rejected: int = 0
    status_received: int = 0
    frames_sent: int = 0
    send_errors: int = 0
    receive_errors: int = 0   # e.g. ENETDOWN once when the interface goes down: the car drives on
    encode_errors: Counter = field(default_factory=Counter)   # by frame: a sensor value the DBC refuses
    commands_duplicate: int = 0       # exact repeats within a quarter cycle (a frame received twice)
    command_conflict_cycles: int = 0  # gateway cycles that carried two different commands
    commands_ignored: int = 0         # valid commands not obeyed: the command source was ambiguous
    motor_commands_received: int = 0  # valid 0x3A1 (cars with electric machines)
    motor_commands_rejected: int = 0  # 0x3A1 the DBC refuses (CRC, range, ...): the machines' timeout runs on
    conditions: Counter = field(default_factory=Counter)   # named condition -> episodes
    command_source_episodes: list = field(default_factory=list)   # {start, end, reason}, s

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["encode_errors"] = dict(self.encode_errors)
        d["conditions"] = dict(self.conditions)
        d["command_source_episodes"] = [dict(e) for e in self.command_source_episodes]
        return d


class PlantNode:
    def __init__(self, bus: can.BusABC, codec: Codec, plant: Plant, frames: tuple[str, ...] | None = None,
                 start: float = 0.0, sensor_faults=(), defer_steps: bool = False):
        """sensor_faults: sensors.SensorFault (or specs): sensors wrong inside their range.
        defer_steps: a tick with nothing to send and no command leaves the plant where it
        is; its step runs in one compiled call with the later ones, before the next command
        or frame needs the plant (the same steps in the same order: the same bits). For a
        caller that reads the plant only through the bus, catch_up() at the end, and the
        truth through Plant.record_truth (lockstep runs without tick hooks)."""
        self.bus, self.codec, self.plant = bus, codec, plant
        self.defer_steps = defer_steps
        self._owed: float | None = None                  # deferred: the plant is due at this tick's time
        self.sensor_faults = SensorFaults(sensor_faults) if sensor_faults else None
        has_motors = plant.vehicle.motors is not None
        if frames is None:
            frames = tuple(f for f in codec.frames_not_sent_by(GATEWAY_NODE)
                           if has_motors or f != MOTOR_STATUS_FRAME)
        self._signals = {f: codec.signal_names(f) for f in frames}
        self._cycle = {f: codec.cycle_time(f) for f in frames}
        # per frame: (signal, is its alive counter), so a send only looks values up
        self._plan = {f: tuple((sig, sig.endswith("_counter")) for sig in self._signals[f]) for f in frames}
        # The schedule, per frame: [due, k, name, cycle, plan, fast, encode, encode_at]: its absolute
        # schedule start + k * cycle and that time for the k now; fast: the codec may encode it
        # from the measurements and the alive count (Codec.message_from: the alive counter this
        # node fills in is the one the codec knows as the frame's); encode: then message_from's
        # function (Codec.message_from_function; None: message_from would say None); encode_at:
        # the same from Plant.measurement_values() (Codec.message_at_function; None: encode)
        # the frames whose every signal (but the alive counter) is a measurement may be encoded
        # from the plant's list of them (Codec.message_at_function), where measurements() is
        # the plain dict of that list: no dict per send
        positions = ({n: i for i, n in enumerate(MEASUREMENT_NAMES)}
                     if type(plant).measurements is Plant.measurements else None)
        self._entries = {}
        for f in frames:
            counters = tuple(sig for sig, counter in self._plan[f] if counter)
            known = codec.counter_signal(f)
            fast = counters == ((known,) if known is not None else ())
            self._entries[f] = [start + 0 * self._cycle[f], 0, f, self._cycle[f], self._plan[f], fast,
                                codec.message_from_function(f) if fast else None,
                                codec.message_at_function(f, positions) if fast and positions else None]
        self.frames = frames
        self._start = start
        self._next_due = start                           # earliest start + k * cycle of any frame
        self._alive = Counter()                          # 4-bit alive counters per frame
        # idle(): only on a bus whose frames arrive by send() in this thread (lockstep)
        self._queue = bus._queue if type(bus) is InProcessBus else None
        self._command_id = codec.frame_id(COMMAND_FRAME)
        self._status_id = codec.frame_id(STATUS_FRAME)
        # 0x3A1 only where there are machines to obey it
        self._motor_id = codec.frame_id(MOTOR_COMMAND_FRAME) if has_motors else None
        # decode()'s fused function for the two frames the HCU takes (None: decode() alone)
        self._fast_command = (codec.frame_function(self._command_id), COMMAND_FRAME)
        self._fast_status = (codec.frame_function(self._status_id), STATUS_FRAME)
        self.counters = NodeCounters()
        self.command_source = CommandSourceMonitor(codec.cycle_time(COMMAND_FRAME))
        self.last_status: dict | None = None
        self.last_command_t: float | None = None
        self._targets = tuple(f"target_pressure_{w}_bar" for w in WHEELS)
        self._motor_targets = tuple(f"motor_target_torque_{w}" for w in WHEELS)
        self._motor_torques = tuple(f"motor_torque_{w}" for w in WHEELS)

    @property
    def frames(self) -> tuple[str, ...]:
        """The frames this node sends (a test may narrow them between ticks)."""
        return self._frames

    @frames.setter
    def frames(self, frames) -> None:
        self._frames = frames
        # the schedule's entries in this order (a frame the node was not built with fails
        # when it is looked up, as a KeyError of its name)
        self._schedule = [self._entries.get(f) or _Unknown(f) for f in frames]

    def tick(self, t: float) -> None:
        self._receive(t)
        # _check_command_source(t), written out (every non-idle tick)
        src = self.command_source
        src.check(t)
        counters = self.counters
        counters.command_conflict_cycles = src.conflict_cycles
        counters.commands_duplicate = src.duplicates
        if src.episodes:
            counters.command_source_episodes = [e.to_dict() for e in src.episodes]
        if self.defer_steps and self._next_due > t + 1e-9:
            self._owed = t      # nothing due to send (_send_due would return at once): step later
            return
        self.plant.advance_to(t)
        self._owed = None
        self._send_due(t)

    def idle(self, t: float) -> bool:
        """tick(t) where it has nothing to do: no frame has arrived (the in-process bus' queue
        is empty and the bus open, so recv() returns None), the command-source check returns
        at once (nothing arrived since it last ran and no time leaves its window: the counters
        it copies are unchanged) and no frame is due; the step is deferred (defer_steps).
        Then it does what tick(t) does there, owes the step, and returns True; otherwise it
        does nothing and returns False (SimulatedClock.on_tick's idle)."""
        queue = self._queue
        if (queue is None or queue or not self.defer_steps or not self._next_due > t + 1e-9
                or not self.bus._open or not self.command_source.quiet(t)):
            return False
        self._owed = t
        return True

    def catch_up(self) -> None:
        """Run the deferred steps (defer_steps): the plant then is where tick() left it."""
        if self._owed is not None:
            self.plant.advance_to(self._owed)
            self._owed = None

    def _decode(self, msg, fast):
        """self.codec.decode(msg) of a standard-ID 0x3A0 or 0x3B0 (fast: the codec's
        frame_function of its ID and the frame's name): the fused function where it decides,
        counted as decode() counts it, else decode() itself (which rejects or decodes, counting
        either)."""
        function, name = fast
        if function is not None and not (msg.is_error_frame or msg.is_remote_frame or msg.is_fd):
            frame = function(msg.data, msg.timestamp)
            if frame is not None:
                self.codec.stats.decoded[name] += 1
                return frame
        return self.codec.decode(msg)

    def _receive(self, t: float) -> None:
        recv, command_id, status_id, motor_id = self.bus.recv, self._command_id, self._status_id, self._motor_id
        counters = self.counters
        while True:
            try:
                msg = recv(timeout=0.0)
            except can.CanError:
                counters.receive_errors += 1
                return
            if msg is None:
                return
            frame_id = msg.arbitration_id
            if frame_id == motor_id and not msg.is_extended_id:
                self._receive_motor_command(msg, t)
                continue
            if (frame_id != command_id and frame_id != status_id) or msg.is_extended_id:
                continue   # other nodes' sensor frames: not for the HCU
            try:
                frame = self._decode(msg, self._fast_command if frame_id == command_id else self._fast_status)
            except FrameError:
                if frame_id == command_id:
                    counters.commands_rejected += 1   # invalid command: HCU timeout keeps running
                continue
            src = self.command_source
            episodes = src.episodes
            was_ambiguous = bool(episodes) and episodes[-1].end is None    # src.ambiguous
            if frame_id == command_id:      # (decode keeps the ID: frame.frame_id)
                v = frame.values
                k0, k1, k2, k3 = self._targets
                content = (v[k0], v[k1], v[k2], v[k3], v["control_mode"])
                src.command(content, t)
                if src.check(t):
                    counters.commands_ignored += 1
                else:
                    self.catch_up()   # the steps of the ticks before ran with the command before
                    self.plant.command(content[:4], content[4], t)
                counters.commands_received += 1
                self.last_command_t = t
            else:
                counters.status_received += 1
                values = frame.values
                self.last_status = dict(values)
                src.status(int(values["cycle_counter"]), t)
                src.check(t)
            episodes = src.episodes
            if not was_ambiguous and episodes and episodes[-1].end is None:    # src.ambiguous now
                self.catch_up()
                self.plant.command((0.0, 0.0, 0.0, 0.0), MODE_PASSIVE, t)   # release: see the docstring
                counters.conditions[CONDITION] += 1

    def _receive_motor_command(self, msg, t: float) -> None:
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.counters.motor_commands_rejected += 1     # the machines' timeout keeps running
            return
        v = frame.values
        self.catch_up()
        self.plant.command_motors(tuple(v[k] for k in self._motor_targets), t)
        self.counters.motor_commands_received += 1

    def _check_command_source(self, t: float) -> None:
        """Every tick: the window moves on even when no command comes (an episode can end)."""
        src = self.command_source
        src.check(t)
        self.counters.command_conflict_cycles = src.conflict_cycles
        self.counters.commands_duplicate = src.duplicates
        if src.episodes:
            self.counters.command_source_episodes = [e.to_dict() for e in src.episodes]

    def _measurements(self, t: float) -> dict:
        """The values the frames of tick t are encoded from: the plant's measurements, the
        machines' torques, the sensor faults (once per tick: SensorFaults counts its samples)."""
        measurements = self.plant.measurements()
        if self._motor_id is not None:    # the machines' own torque estimate: the true torque
            measurements.update(zip(self._motor_torques, self.plant.motor_torque))
        if self.sensor_faults is not None:
            measurements = self.sensor_faults.apply(t, measurements)
        return measurements

    def _send_due(self, t: float) -> None:
        limit = t + 1e-9
        if self._next_due > limit:
            return          # (most ticks: every frame's due time is the one below, unchanged)
        measurements = None           # self._measurements(t), when a frame needs the dict
        held = None                   # plant.measurement_values(), for encode_at
        plain = self.sensor_faults is None     # (faults: every frame from the faulted dict)
        start, codec, send, counters, alive_of = self._start, self.codec, self.bus.send, self.counters, self._alive
        encoded = codec.stats.encoded
        next_due = math.inf           # min(entry[0] for entry in self._schedule) once they are moved on
        for entry in self._schedule:
            due = entry[0]
            if due > limit:
                if due < next_due:
                    next_due = due
                continue
            _, k, name, cycle, plan, fast, encode, encode_at = entry
            # a frame is sent once per tick even if ticks are coarser than its cycle
            while start + k * cycle <= limit:
                k += 1
            due = entry[0] = start + k * cycle
            entry[1] = k
            if due < next_due:
                next_due = due
            alive = alive_of[name] % 16
            if encode_at is not None and plain:
                if held is None:
                    held = self.plant.measurement_values()
                msg = encode_at(held, alive, t)              # Codec.message_from of the dict of held
            else:
                if measurements is None:
                    measurements = self._measurements(t)
                msg = encode(measurements, alive, t) if encode is not None else None   # Codec.message_from
            if msg is None:       # (the general path: it also says what it refuses)
                if measurements is None:
                    measurements = self._measurements(t)
                values = {sig: alive if counter else measurements[sig] for sig, counter in plan}
                alive_of[name] += 1
                try:
                    msg = codec.message(name, values, timestamp=t)
                except FrameError:
                    counters.encode_errors[name] += 1
                    continue
            else:
                encoded[name] += 1
                alive_of[name] += 1
            try:
                send(msg, timeout=0.0)
                counters.frames_sent += 1
            except can.CanError:
                counters.send_errors += 1
        self._next_due = next_due
