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
from sim_plant.command_source import CONDITION, CommandSourceMonitor
from sim_plant.hydraulics import MODE_PASSIVE
from sim_plant.plant import Plant
from sim_plant.sensors import SensorFaults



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
        self.frames = frames
        self._signals = {f: codec.signal_names(f) for f in self.frames}
        self._cycle = {f: codec.cycle_time(f) for f in self.frames}
        self._k = {f: 0 for f in self.frames}           # absolute schedule: start + k * cycle
        self._due = {f: start + self._k[f] * self._cycle[f] for f in self.frames}   # that time, for the k now
        # per frame: (signal, is its alive counter), so a send only looks values up
        self._plan = {f: tuple((sig, sig.endswith("_counter")) for sig in self._signals[f]) for f in self.frames}
        self._start = start
        self._next_due = start                           # earliest start + k * cycle of any frame
        self._alive = Counter()                          # 4-bit alive counters per frame
        self._command_id = codec.frame_id(COMMAND_FRAME)
        self._status_id = codec.frame_id(STATUS_FRAME)
        # 0x3A1 only where there are machines to obey it
        self._motor_id = codec.frame_id(MOTOR_COMMAND_FRAME) if has_motors else None
        self.counters = NodeCounters()
        self.command_source = CommandSourceMonitor(codec.cycle_time(COMMAND_FRAME))
        self.last_status: dict | None = None
        self.last_command_t: float | None = None

    def tick(self, t: float) -> None:
        self._receive(t)
        self._check_command_source(t)
        if self.defer_steps and self._next_due > t + 1e-9:
            self._owed = t      # nothing due to send (_send_due would return at once): step later
            return
        self.plant.advance_to(t)
        self._owed = None
        self._send_due(t)

    def catch_up(self) -> None:
        """Run the deferred steps (defer_steps): the plant then is where tick() left it."""
        if self._owed is not None:
            self.plant.advance_to(self._owed)
            self._owed = None

    def _receive(self, t: float) -> None:
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError:
                self.counters.receive_errors += 1
                return
            if msg is None:
                return
            if msg.arbitration_id == self._motor_id and not msg.is_extended_id:
                self._receive_motor_command(msg, t)
                continue
            if msg.arbitration_id not in (self._command_id, self._status_id) or msg.is_extended_id:
                continue   # other nodes' sensor frames: not for the HCU
            try:
                frame = self.codec.decode(msg)
            except FrameError:
                if msg.arbitration_id == self._command_id:
                    self.counters.commands_rejected += 1   # invalid command: HCU timeout keeps running
                continue
            src, was_ambiguous = self.command_source, self.command_source.ambiguous
            if frame.frame_id == self._command_id:
                v = frame.values
                target = tuple(v[f"target_pressure_{w}_bar"] for w in WHEELS)
                src.command((*target, v["control_mode"]), t)
                if src.check(t):
                    self.counters.commands_ignored += 1
                else:
                    self.catch_up()   # the steps of the ticks before ran with the command before
                    self.plant.command(target, v["control_mode"], t)
                self.counters.commands_received += 1
                self.last_command_t = t
            else:
                self.counters.status_received += 1
                self.last_status = dict(frame.values)
                src.status(int(frame.values["cycle_counter"]), t)
                src.check(t)
            if src.ambiguous and not was_ambiguous:
                self.catch_up()
                self.plant.command((0.0, 0.0, 0.0, 0.0), MODE_PASSIVE, t)   # release: see the docstring
                self.counters.conditions[CONDITION] += 1

    def _receive_motor_command(self, msg, t: float) -> None:
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.counters.motor_commands_rejected += 1     # the machines' timeout keeps running
            return
        v = frame.values
        self.catch_up()
        self.plant.command_motors(tuple(v[f"motor_target_torque_{w}"] for w in WHEELS), t)
        self.counters.motor_commands_received += 1

    def _check_command_source(self, t: float) -> None:
        """Every tick: the window moves on even when no command comes (an episode can end)."""
        src = self.command_source
        src.check(t)
        self.counters.command_conflict_cycles = src.conflict_cycles
        self.counters.commands_duplicate = src.duplicates
        if src.episodes:
            self.counters.command_source_episodes = [e.to_dict() for e in src.episodes]

    def _send_due(self, t: float) -> None:
        eps = 1e-9
        if self._next_due > t + eps:
            return          # (most ticks: every frame's due time is the one below, unchanged)
        measurements = None
        due = self._due
        for name in self.frames:
            if due[name] > t + eps:
                continue
            # a frame is sent once per tick even if ticks are coarser than its cycle
            while self._start + self._k[name] * self._cycle[name] <= t + eps:
                self._k[name] += 1
            due[name] = self._start + self._k[name] * self._cycle[name]
            if measurements is None:
                measurements = self.plant.measurements()
                if self._motor_id is not None:    # the machines' own torque estimate: the true torque
                    measurements.update(zip((f"motor_torque_{w}" for w in WHEELS), self.plant.motor_torque))
                if self.sensor_faults is not None:
                    measurements = self.sensor_faults.apply(t, measurements)
            alive = self._alive[name] % 16
            values = {sig: alive if counter else measurements[sig] for sig, counter in self._plan[name]}
            self._alive[name] += 1
            try:
                msg = self.codec.message(name, values, timestamp=t)
            except FrameError:
                self.counters.encode_errors[name] += 1
                continue
            try:
                self.bus.send(msg, timeout=0.0)
                self.counters.frames_sent += 1
            except can.CanError:
                self.counters.send_errors += 1
        self._next_due = min((due[f] for f in self.frames), default=math.inf)
