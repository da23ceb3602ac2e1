"""Our DBC's frames <-> typed values in SI units (the DBC itself is read by `wire.dbc`).

Every frame on the bus goes through `Codec.decode` (bytes -> SI values) or
`Codec.encode` (SI values -> bytes). Both are strict: a frame or a value that the
DBC does not allow raises a `FrameError` with a specific `reason`, and the codec
counts it. Nothing here does I/O; `wire.bus` opens buses, this module only turns
bytes into numbers and back (cantools' split of database and I/O).

End-to-end protection (AUTOSAR E2E style): a frame whose DBC has a signal `<X>_CRC` carries a
CRC-8/SAE-J1850 (crccheck's `Crc8SaeJ1850`, AUTOSAR's Crc_CalculateCRC8) over its data ID
(the frame ID, two bytes low first) and every other payload byte; `encode` fills it in,
`decode` checks it before anything else and rejects a mismatch as `bad_crc`. Its alive
counter `<X>_Counter` is decoded as a value; the sequence is judged by the receiver
(`runtime.e2e`), which knows the previous frame.

Units: the DBC speaks the units of the field (deg, km/h, bar); the code speaks SI
(rad, m/s, N). The conversion happens here, with the one unit table and the one range
tolerance of `wire.dbc` (which also loads the DBC). Pressures stay in bar, as the DBC says
bar, and carry `_bar` in their names.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import can
import cantools
from crccheck.crc import Crc8SaeJ1850

from rcp_gateway.frozen import dict_fill_is_init
from rcp_gateway.wire.dbc import FrameError, load_dbc, si_factor, signal_limits
from rcp_gateway.wire.ids import WHEELS
from rcp_gateway.wire.layout import MessageLayout, compile_layout

# DBC signal name -> name in the code. The only table that ties the two.
SIGNAL_NAMES: dict[str, str] = {
    "SAS_Angle": "steering_wheel_angle",
    "SAS_Rate": "steering_wheel_rate",
    "SAS_Counter": "sas_counter",
    "SAS_CRC": "sas_crc",
    "IMU_YawRate": "yaw_rate",
    "IMU_LatAccel": "lateral_accel",
    "IMU_LongAccel": "longitudinal_accel",
    "IMU_Counter": "imu_counter",
    "IMU_CRC": "imu_crc",
    "INS_SpeedOverGround": "reference_speed",
    "INS_SideSlip": "reference_sideslip",
    "INS_Counter": "ins_counter",
    "INS_CRC": "ins_crc",
    "HCU_Counter": "hcu_counter",
    "HCU_CRC": "hcu_crc",
    "MCU_Counter": "mcu_counter",
    "MCU_CRC": "mcu_crc",
    "MOT_Counter": "mot_counter",
    "MOT_CRC": "mot_crc",
    "GW_Fault_E2E": "fault_e2e",
    "GW_Fault_Inconsistent": "fault_inconsistent",
    "Control_Mode": "control_mode",
    "GW_Algorithm": "algorithm",
    "GW_EscActive": "esc_active",
    "GW_SteerState": "steer_state",
    "GW_CycleCounter": "cycle_counter",
    "GW_YawMomentDemand": "yaw_moment_demand",
    "GW_CycleLateness": "cycle_lateness",
    "GW_YawRateRef": "yaw_rate_ref",
    "GW_SideSlipEst": "sideslip_estimate",
    "GW_SpeedEst": "speed_estimate",
    "GW_RefValid": "reference_valid",
    "GW_SideSlipEstValid": "sideslip_estimate_valid",
}
for _w in WHEELS:
    _W = _w.upper()
    SIGNAL_NAMES.update({
        f"HUB_{_W}_Fy": f"lateral_force_{_w}",
        f"HUB_{_W}_Fx": f"longitudinal_force_{_w}",
        f"HUB_{_W}_Fz": f"normal_force_{_w}",
        f"HCU_{_W}_Prs": f"wheel_pressure_{_w}_bar",
        f"WHEEL_{_W}_SPD": f"wheel_speed_{_w}",
        f"{_W}_TgPrs": f"target_pressure_{_w}_bar",
        f"MOT_{_W}_TqTgt": f"motor_target_torque_{_w}",
        f"MCU_{_W}_Tq": f"motor_torque_{_w}",
    })
for _fault in ("SteeringStale", "YawRateStale", "WheelSpeedStale", "HubForceStale",
               "PressureStale", "InvalidInput", "Overrun", "BusError", "Implausible"):
    # GW_Fault_SteeringStale -> fault_steering_stale
    _snake = "".join("_" + c.lower() if c.isupper() else c for c in _fault).lstrip("_")
    SIGNAL_NAMES[f"GW_Fault_{_fault}"] = f"fault_{_snake}"

FAULT_NAMES = tuple(n for n in SIGNAL_NAMES.values() if n.startswith("fault_"))


class ControlMode(IntEnum):
    """Control Mode of 0x3A0 (DBC value table)."""
    PASSIVE = 0            # HCU ignores the target pressures: driver pressure only
    PRESSURE_CONTROL = 1   # HCU follows the four target pressures


class Algorithm(IntEnum):
    """GW_Algorithm of the status frame (DBC value table)."""
    NONE = 0
    YAW_RATE = 1
    LATERAL_FORCE = 2
    COMBINED = 3           # yaw-rate channel + force channel
    EXTERNAL = 4           # any plugin algorithm (algorithms.registry, docs/own-algorithm.md)


class SteerState(IntEnum):
    NEUTRAL = 0
    OVERSTEER = 1
    UNDERSTEER = 2


# Frames that carry the controllers' inputs, and the fault each raises when it goes stale
# (the status frame has a fault_<name> bit for each).
INPUT_FRAMES: dict[str, str] = {
    "SAS_Steering": "steering_stale",
    "IMU_YawRateAccel": "yaw_rate_stale",
    "WHL_SPD": "wheel_speed_stale",
    "HUB_LateralForce": "hub_force_stale",
    "HUB_LongitudinalForce": "hub_force_stale",
    "HUB_VerticalForce": "hub_force_stale",
    "HCU_WheelPressure": "pressure_stale",
}

# A protected input frame whose CRC or counter sequence failed raises this fault (runtime.e2e)
E2E_FAULTS: dict[str, str] = {f: fault.replace("_stale", "_e2e") for f, fault in INPUT_FRAMES.items()}

# Frame names, for the code above that sends or filters them.
COMMAND_FRAME = "ESC_TgPrs"          # 0x3A0
WHEEL_SPEED_FRAME = "WHL_SPD"        # 0x2A1
STATUS_FRAME = "GW_Status"           # 0x3B0
REFERENCE_FRAME = "GW_Reference"     # 0x3B1, every 20 ms, for the monitor (display only)
MOTOR_COMMAND_FRAME = "GW_MotorTorque"    # 0x3A1, cars with electric machines only
MOTOR_STATUS_FRAME = "MCU_MotorTorque"    # 0x120, cars with electric machines only


@dataclass(frozen=True)
class Frame:
    """A decoded frame: DBC message name, ID and its values in SI units."""
    name: str
    frame_id: int
    values: Mapping[str, float | int]
    timestamp: float = 0.0


_new = object.__new__
# (rcp_gateway.frozen) the decoded Frame, made per frame on the bus, by filling its __dict__
_PLAIN_FRAME = dict_fill_is_init(Frame, ("name", "frame_id", "values", "timestamp"))


def _frame(name: str, frame_id: int, values, timestamp: float) -> Frame:
    """Frame(name, frame_id, values, timestamp), its fields put straight into the instance's
    dict: a frozen dataclass' __init__ sets each through object.__setattr__, about 4x the time
    (a decoded frame per frame on the bus). The same object: equality, hash, repr, frozen."""
    if not _PLAIN_FRAME:
        return Frame(name, frame_id, values, timestamp)
    frame = _new(Frame)
    d = frame.__dict__
    d["name"] = name
    d["frame_id"] = frame_id
    d["values"] = values
    d["timestamp"] = timestamp
    return frame


def _data_frame_checked():
    """_data_frame(frame_id, data, timestamp): can.Message(arbitration_id=frame_id,
    is_extended_id=False, data=data, timestamp=timestamp) with its fields set directly
    (python-can's constructor parses and checks arguments that are known here: about half
    its time). Used only if it gives what the constructor gives, field for field, in this
    version of python-can; else the constructor itself."""
    message = can.Message

    def constructed(frame_id: int, data: bytes, timestamp: float) -> can.Message:
        return message(arbitration_id=frame_id, is_extended_id=False, data=data, timestamp=timestamp)

    def direct(frame_id: int, data: bytes, timestamp: float) -> can.Message:
        msg = _new(message)
        msg.timestamp = timestamp
        msg.arbitration_id = frame_id
        msg.is_extended_id = False
        msg.is_remote_frame = False
        msg.is_error_frame = False
        msg.channel = None
        msg.is_fd = False
        msg.is_rx = True
        msg.bitrate_switch = False
        msg.error_state_indicator = False
        msg.data = bytearray(data)
        msg.dlc = len(data)
        return msg

    fields = [f for f in getattr(message, "__slots__", ()) if f != "__weakref__"]
    a, b = constructed(0x123, b"\x01\x02", 1.5), direct(0x123, b"\x01\x02", 1.5)
    try:
        same = bool(fields) and all(type(getattr(a, f)) is type(getattr(b, f)) and getattr(a, f) == getattr(b, f)
                                    for f in fields)
    except AttributeError:     # a field the constructor sets and `direct` does not
        same = False
    return direct if same else constructed


_data_frame = _data_frame_checked()


@dataclass
class CodecStats:
    decoded: Counter = field(default_factory=Counter)   # by frame name
    encoded: Counter = field(default_factory=Counter)   # by frame name
    rejected: Counter = field(default_factory=Counter)  # by reason

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass(frozen=True)
class _SignalSpec:
    dbc_name: str
    name: str
    to_si: float | None     # None: integer-valued (enum, counter, flag)
    minimum: float          # DBC units
    maximum: float
    low: float              # the accepted interval (wire.dbc.signal_limits: half a bit of tolerance)
    high: float


@dataclass(frozen=True)
class _MessageSpec:
    message: cantools.database.can.Message
    signals: tuple[_SignalSpec, ...]
    reserved_mask: int      # little-endian int of the payload: bits no signal covers
    layout: MessageLayout | None = None   # compiled shifts and masks (None: cantools decodes)
    crc_byte: int | None = None      # E2E: index of the CRC byte (None: not protected)
    crc_signal: str | None = None    # E2E: DBC name of the CRC signal
    counter: str | None = None       # E2E: code name of the alive counter
    fast_decode: object = None   # layout's straight-line decode/encode in SI (None: general path only)
    fast_encode: object = None
    crc_seed: int | None = None      # E2E: the CRC register after the data ID (_e2e_crc_from)
    # the cantools message's name, ID and length, copied: each is a property there, read per frame
    name: str = ""
    frame_id: int = 0
    length: int = 0
    # the straight-line code fused with the checks, the CRC and the Frame / can.Message around
    # it (MessageLayout.compile_frames; None: the steps one by one)
    fast_frame: object = None
    fast_message: object = None
    fast_message_from: object = None


def default_dbc_path() -> Path:
    """The project's DBC: from the installed package data, else from the checkout."""
    try:
        packaged = resources.files("rcp_gateway._dbc").joinpath("rcp_gateway.dbc")
        if packaged.is_file():
            return Path(str(packaged))
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parents[2] / "dbc" / "rcp_gateway.dbc"


def _used_bits(message: cantools.database.can.Message) -> int:
    """Little-endian bit mask of the payload bits that some signal covers."""
    used = 0
    for sig in message.signals:
        raw_all_ones = -1 if sig.is_signed else (1 << sig.length) - 1
        data = {s.name: 0 for s in message.signals}
        data[sig.name] = raw_all_ones
        used |= int.from_bytes(message.encode(data, scaling=False, strict=False), "little")
    return used


_COMPILED: dict[tuple, tuple] = {}     # (path, mtime, size) -> Codec._compile(path)
_MESSAGE_AT: dict[tuple, tuple] = {}   # (id(spec), positions) -> (spec, Codec.message_at_function's function)


class Codec:
    """Strict encoder/decoder for every frame of the DBC, with counters of what it rejected."""

    def __init__(self, dbc_path: str | Path | None = None):
        path = Path(dbc_path) if dbc_path else default_dbc_path()
        self.dbc_path = path
        self.stats = CodecStats()
        # Loading and compiling a DBC takes 20-50 ms, and a lockstep run builds two codecs:
        # the result (read-only: cantools' database, frozen specs, generated functions) is
        # kept per file and version; each codec gets its own counters and lookup dicts.
        try:
            stat = path.stat()
        except OSError:
            compiled = self._compile(path)     # says what is wrong with the path, as before
        else:
            key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
            compiled = _COMPILED.get(key)
            if compiled is None:
                compiled = _COMPILED[key] = self._compile(path)
        self.db, by_id, by_name = compiled
        self._by_id: dict[int, _MessageSpec] = dict(by_id)
        self._by_name: dict[str, _MessageSpec] = dict(by_name)

    @staticmethod
    def _compile(path: Path) -> tuple:
        db = load_dbc(path, strict=True)
        by_id: dict[int, _MessageSpec] = {}
        by_name: dict[str, _MessageSpec] = {}
        for message in db.messages:
            specs = []
            crc_byte = counter = crc_signal = None
            for sig in message.signals:
                if sig.name.endswith("_CRC"):
                    # E2E: an 8-bit CRC on a byte boundary; it is checked, not decoded as a value
                    if sig.length != 8 or sig.start % 8 or sig.byte_order != "little_endian" or sig.is_signed:
                        raise ValueError(f"{path}: {sig.name} must be an unsigned 8-bit field on a byte boundary")
                    crc_byte, crc_signal = sig.start // 8, sig.name
                    continue
                if sig.name not in SIGNAL_NAMES:
                    raise ValueError(f"{path}: signal {sig.name} has no name in the code "
                                     f"(add it to SIGNAL_NAMES)")
                try:
                    to_si = si_factor(sig.unit)
                except KeyError:
                    raise ValueError(f"{path}: signal {sig.name} has unknown unit {sig.unit!r}") from None
                specs.append(_SignalSpec(sig.name, SIGNAL_NAMES[sig.name], to_si,
                                         float(sig.minimum), float(sig.maximum), *signal_limits(sig)))
                if sig.name.endswith("_Counter"):
                    counter = SIGNAL_NAMES[sig.name]
            if crc_byte is not None and counter is None:
                raise ValueError(f"{path}: {message.name} has a CRC but no alive counter")
            full = (1 << (8 * message.length)) - 1
            if crc_signal is not None and message.signals[-1].name != crc_signal:
                # the layout decodes every DBC signal in order; `signals` leaves the CRC out
                raise ValueError(f"{path}: {message.name}: the CRC must be the message's last signal")
            layout = compile_layout(message)
            fast = (None, None)
            fused = (None, None, None)
            reserved = full & ~_used_bits(message)
            counter = counter if crc_byte is not None else None
            if layout is not None and crc_byte is None:
                fast = layout.compile_si(specs)
                fused = layout.compile_frames(specs, name=message.name, frame_id=message.frame_id, zero=None,
                                              reserved_mask=reserved, crc=None, make_frame=(_new, Frame),
                                              make_message=_data_frame, counter=None)
            elif layout is not None:
                fast = _with_crc(layout, specs, crc_signal, crc_byte, message.frame_id)
                crc_spec = _SignalSpec(crc_signal, _CRC_KEY, None, 0.0, 255.0, 0.0, 255.0)
                fused = layout.compile_frames((*specs, crc_spec), name=message.name, frame_id=message.frame_id,
                                              zero=crc_signal, reserved_mask=reserved,
                                              crc=_crc_tables(message.frame_id, message.length, crc_byte),
                                              make_frame=(_new, Frame), make_message=_data_frame, counter=counter)
            if not _PLAIN_FRAME:       # the fused decoder fills Frame's __dict__ as _frame does
                fused = (None, *fused[1:])
            spec = _MessageSpec(message, tuple(specs), reserved, layout,
                                crc_byte, crc_signal, counter, *fast,
                                _crc_seed(message.frame_id) if crc_byte is not None else None,
                                message.name, message.frame_id, message.length, *fused)
            by_id[message.frame_id] = spec
            by_name[message.name] = spec
        return db, by_id, by_name

    # -- lookup ---------------------------------------------------------------
    def frame_id(self, name: str) -> int:
        return self._spec_by_name(name).message.frame_id

    def frame_name(self, frame_id: int) -> str:
        return self._by_id[frame_id].name

    def cycle_time(self, name: str) -> float:
        """GenMsgCycleTime of a frame, in seconds."""
        return self._spec_by_name(name).message.cycle_time / 1000.0

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Names in the code of a frame's signals."""
        return tuple(s.name for s in self._spec_by_name(name).signals)

    def signal_range(self, signal: str) -> tuple[float, float]:
        """Physical range of a signal (code name), in the code's units."""
        for spec in self._by_name.values():
            for s in spec.signals:
                if s.name == signal:
                    k = s.to_si or 1.0
                    return s.minimum * k, s.maximum * k
        raise KeyError(signal)

    def is_protected(self, name: str) -> bool:
        """Does the frame carry an E2E CRC and alive counter?"""
        return self._spec_by_name(name).crc_byte is not None

    def counter_signal(self, name: str) -> str | None:
        """Code name of an E2E-protected frame's alive counter (None: not protected)."""
        return self._spec_by_name(name).counter

    def crc(self, frame_id: int, data: bytes) -> int:
        """The E2E CRC of a payload of a protected frame (the CRC byte itself excluded)."""
        spec = self._by_id[frame_id]
        return _e2e_crc(frame_id, data, spec.crc_byte)

    @property
    def frame_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def frames_sent_by(self, node: str) -> tuple[str, ...]:
        """Frames whose DBC sender is `node` (e.g. "GW")."""
        return tuple(n for n, s in self._by_name.items() if node in s.message.senders)

    def frames_not_sent_by(self, node: str) -> tuple[str, ...]:
        return tuple(n for n, s in self._by_name.items() if node not in s.message.senders)

    def _spec_by_name(self, name: str) -> _MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no frame {name!r} in {self.dbc_path.name}") from None

    # -- decode ---------------------------------------------------------------
    def decode(self, msg: can.Message) -> Frame:
        """Decode a python-can message. Raises FrameError (and counts it) if the DBC forbids it."""
        spec = self._by_id.get(msg.arbitration_id)
        if (spec is not None and spec.fast_frame is not None
                and not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd)
                and (frame := spec.fast_frame(msg.data, msg.timestamp)) is not None):
            self.stats.decoded[spec.name] += 1     # (None: something to reject, said below)
            return frame
        if msg.is_error_frame or msg.is_remote_frame:
            self._reject("not_a_data_frame",
                         f"0x{msg.arbitration_id:X}: {'error' if msg.is_error_frame else 'remote'} frame")
        if msg.is_extended_id:
            self._reject("unknown_id", f"extended ID 0x{msg.arbitration_id:08X} is not in the DBC")
        if msg.is_fd:
            # The DBC's bus is classic CAN: an FD frame, even one of 8 bytes, is another
            # node's (or a misconfigured one's), not the sensor the ID names.
            self._reject("not_classic_can", f"0x{msg.arbitration_id:X}: CAN FD frame on a classic CAN bus")
        return self.decode_raw(msg.arbitration_id, bytes(msg.data), msg.timestamp)

    def decode_raw(self, frame_id: int, data: bytes, timestamp: float = 0.0) -> Frame:
        spec = self._by_id.get(frame_id)
        if spec is not None and spec.fast_frame is not None and (frame := spec.fast_frame(data, timestamp)) is not None:
            self.stats.decoded[spec.name] += 1
            return frame
        if spec is None:
            self._reject("unknown_id", f"ID 0x{frame_id:X} is not in the DBC")
        message = spec.message
        if len(data) != spec.length:
            self._reject("wrong_dlc", f"{message.name} (0x{frame_id:X}): DLC {len(data)}, "
                                      f"DBC says {message.length}")
        if spec.crc_byte is not None and data[spec.crc_byte] != _e2e_crc_from(spec.crc_seed, data, spec.crc_byte):
            # integrity first: a damaged frame is named as such, whatever else its bits say
            self._reject("bad_crc", f"{message.name} (0x{frame_id:X}): CRC 0x{data[spec.crc_byte]:02X}, "
                                    f"payload {data.hex()} gives 0x{_e2e_crc(frame_id, data, spec.crc_byte):02X}")
        if spec.reserved_mask and int.from_bytes(data, "little") & spec.reserved_mask:
            self._reject("reserved_bits", f"{message.name} (0x{frame_id:X}): reserved bits set "
                                          f"in {data.hex()}")
        if spec.fast_decode is not None and (values := spec.fast_decode(data)) is not None:
            self.stats.decoded[spec.name] += 1   # (None: a value out of range, said below)
            return _frame(spec.name, frame_id, values, timestamp)
        if spec.layout is not None:
            dbc_values = spec.layout.decode(data)     # same numbers as cantools', without its generality
        else:
            raw = message.decode(data, decode_choices=False)
            dbc_values = [raw[s.dbc_name] for s in spec.signals]
        values: dict[str, float | int] = {}
        for s, v in zip(spec.signals, dbc_values):
            if not (s.low <= v <= s.high):
                self._reject("out_of_range", f"{message.name}.{s.dbc_name} = {v} outside "
                                             f"[{s.minimum}, {s.maximum}]")
            values[s.name] = int(v) if s.to_si is None else v * s.to_si
        self.stats.decoded[message.name] += 1
        return Frame(message.name, frame_id, values, timestamp)

    # -- encode ---------------------------------------------------------------
    def encode(self, name: str, values: Mapping[str, float]) -> bytes:
        """SI values (code names) -> payload. Every signal of the frame must be given."""
        return self._encode(self._spec_by_name(name), name, values)

    def _encode(self, spec: _MessageSpec, name: str, values: Mapping[str, float]) -> bytes:
        if spec.fast_encode is not None and (data := spec.fast_encode(values)) is not None:
            self.stats.encoded[name] += 1           # (None: something to reject, said below)
            return data
        dbc_values = {}
        for s in spec.signals:
            if s.name not in values:
                self._reject("missing_signal", f"{name}: no value for {s.name}")
            v = values[s.name]
            if s.to_si is not None:
                v = float(v)
                if not math.isfinite(v):
                    self._reject("not_a_number", f"{name}.{s.name} = {v}")
                v = v / s.to_si
            else:
                if isinstance(v, float) and not math.isfinite(v):
                    self._reject("not_a_number", f"{name}.{s.name} = {v}")
                v = int(v)
            # Checked here, not left to cantools: an unchecked value would overflow into
            # the neighbouring signal's bits (strict=False) or fail with a vaguer message.
            if not (s.low <= v <= s.high):
                self._reject("out_of_range", f"{name}.{s.name} = {values[s.name]} outside "
                                             f"[{s.minimum}, {s.maximum}] {spec.message.get_signal_by_name(s.dbc_name).unit}")
            dbc_values[s.dbc_name] = min(max(v, s.minimum), s.maximum)
        if len(values) != len(spec.signals):   # every signal is in values: more keys are unknown ones
            unknown = set(values) - {s.name for s in spec.signals}
            raise KeyError(f"{name} has no signal(s) {sorted(unknown)}")
        # Every signal is present and in range (checked above, with clearer errors than
        # cantools'), so cantools' own strict pass would only repeat the work.
        if spec.crc_byte is not None:
            dbc_values[spec.crc_signal] = 0
        if spec.layout is not None:
            data = spec.layout.encode(dbc_values)
        else:
            data = spec.message.encode(dbc_values, strict=False)
        if spec.crc_byte is not None:
            buf = bytearray(data)
            buf[spec.crc_byte] = _e2e_crc(spec.message.frame_id, data, spec.crc_byte)
            data = bytes(buf)
        self.stats.encoded[name] += 1
        return data

    def message(self, name: str, values: Mapping[str, float], timestamp: float = 0.0) -> can.Message:
        """Encode into a python-can Message ready to send."""
        spec = self._by_name.get(name) or self._spec_by_name(name)
        if spec.fast_message is not None and (msg := spec.fast_message(values, timestamp)) is not None:
            self.stats.encoded[name] += 1
            return msg
        return _data_frame(spec.frame_id, self._encode(spec, name, values), timestamp)

    def message_from(self, name: str, source: Mapping[str, float], count: int,
                     timestamp: float = 0.0) -> can.Message | None:
        """message(name, values, timestamp) of the values {signal: count if it is the frame's
        alive counter (counter_signal) else source[signal]}, without building that dict (a
        node that sends its measurements). None: this took no decision, ask message() with
        that dict (a value to reject, a missing one, or no compiled layout)."""
        spec = self._by_name.get(name) or self._spec_by_name(name)
        if spec.fast_message_from is not None and (msg := spec.fast_message_from(source, count, timestamp)) is not None:
            self.stats.encoded[name] += 1
            return msg
        return None

    def message_from_function(self, name: str):
        """The fused function behind message_from(name, ...), or None where message_from(name,
        ...) always returns None (no compiled layout): fn(source, count, timestamp) returns what
        message_from returns, but does NOT count it; the caller adds 1 to stats.encoded[name]
        for every Message it returns (a node that sends a frame hundreds of times a second,
        without message_from's look-ups per frame)."""
        return self._spec_by_name(name).fast_message_from

    def message_at_function(self, name: str, positions: Mapping[str, int]):
        """message_from_function(name) for a source that is a sequence (a node's measurements
        as an array's list, no dict per send): fn(source, count, timestamp) returns
        message_from(name, {s: source[positions[s]] for every signal s but the alive counter},
        count, timestamp), the same lines with the same operations, and does NOT count it
        (the caller adds 1 to stats.encoded[name] per Message). None: no such function (no
        compiled layout, or a signal without a position): keep message_from. Generated once
        per frame and positions (kept with the compiled DBC)."""
        spec = self._spec_by_name(name)
        if spec.layout is None or spec.fast_message_from is None:
            return None
        try:
            wanted = tuple((s.name, int(positions[s.name])) for s in spec.signals if s.name != spec.counter)
        except KeyError:
            return None
        key = (id(spec), wanted)
        got = _MESSAGE_AT.get(key)
        if got is None:
            if spec.crc_byte is None:
                signals, zero, crc = spec.signals, None, None
            else:
                signals = (*spec.signals, _SignalSpec(spec.crc_signal, _CRC_KEY, None, 0.0, 255.0, 0.0, 255.0))
                zero, crc = spec.crc_signal, _crc_tables(spec.frame_id, spec.length, spec.crc_byte)
            fn = spec.layout.compile_message_at(signals, frame_id=spec.frame_id, zero=zero, crc=crc,
                                                make_message=_data_frame, counter=spec.counter,
                                                positions=dict(wanted))
            got = _MESSAGE_AT[key] = (spec, fn)     # (the spec kept: its id stays its own)
        return got[1]

    def frame_function(self, frame_id: int):
        """The fused decode behind decode() for the data frames of one ID, or None (no compiled
        layout): fn(msg.data, msg.timestamp) returns decode(msg)'s Frame for a classic data frame
        (not error, remote, extended or FD), or None where decode(msg) must decide (it then
        rejects or decodes on its general path); it does NOT count: the caller adds 1 to
        stats.decoded[frame name] for every Frame it returns."""
        spec = self._by_id.get(frame_id)
        return None if spec is None else spec.fast_frame

    def command_message(self, target_pressure_bar: Sequence[float], control_mode: int,
                        timestamp: float = 0.0) -> can.Message:
        """0x3A0 from four target pressures (FL, FR, RL, RR) in bar and a Control Mode."""
        values = dict(zip(_TARGET_NAMES, target_pressure_bar, strict=True))
        values["control_mode"] = int(control_mode)
        return self.message(COMMAND_FRAME, values, timestamp)

    def _reject(self, reason: str, message: str):
        self.stats.rejected[reason] += 1
        raise FrameError(reason, message)


class _Crc8SaeJ1850Register(Crc8SaeJ1850):
    """The same polynomial, from a zero register and without the final XOR: its CRC of one
    byte is the register's update for that byte, i.e. one entry of the byte-wise table."""
    _initvalue = 0x00
    _xor_output = 0x00


# crccheck computes bit by bit (about 18 us for a frame's 9 bytes); the byte-wise table made
# from it gives the same CRC in about 1 us (tests/test_wire_codec.py compares both on random data).
_CRC_TABLE = tuple(_Crc8SaeJ1850Register.calc(bytes((i,))) for i in range(256))
_CRC_INIT, _CRC_XOR = Crc8SaeJ1850._initvalue, Crc8SaeJ1850._xor_output


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final XOR 0xFF, no reflection) of `data`."""
    table, crc = _CRC_TABLE, _CRC_INIT
    for b in data:
        crc = table[crc ^ b]
    return crc ^ _CRC_XOR


def _e2e_crc(frame_id: int, data: bytes, crc_byte: int) -> int:
    """CRC-8/SAE-J1850 over the data ID (frame ID, 2 bytes, low first) and the payload without its CRC byte."""
    return crc8_sae_j1850(frame_id.to_bytes(2, "little") + data[:crc_byte] + data[crc_byte + 1:])


def _crc_seed(frame_id: int) -> int:
    """The CRC register after the data ID of a frame (the same for every frame of that ID)."""
    table, crc = _CRC_TABLE, _CRC_INIT
    for b in frame_id.to_bytes(2, "little"):
        crc = table[crc ^ b]
    return crc


def _e2e_crc_from(seed: int, data: bytes, crc_byte: int) -> int:
    """_e2e_crc(frame_id, data, crc_byte) from seed = _crc_seed(frame_id): the same table walk,
    the data ID's two steps done once per frame ID instead of once per frame."""
    table, crc = _CRC_TABLE, seed
    for b in data[:crc_byte] + data[crc_byte + 1:]:
        crc = table[crc ^ b]
    return crc ^ _CRC_XOR


def _crc_tables(frame_id: int, length: int, crc_byte: int) -> tuple:
    """(crc_byte, K, ((index, table), ...)) with _e2e_crc(frame_id, data, crc_byte) ==
    K ^ table[data[index]] ^ ... over every index but crc_byte, for any payload of `length`.
    The table walk from a register is linear over GF(2) in the register and the bytes, so the
    CRC is the walk of the seed over zeros (K, with the final XOR) XOR each byte's walk alone,
    from a zero register, followed by the zeros after it (its table)."""
    index = tuple(i for i in range(length) if i != crc_byte)
    n = len(index)

    def walk(crc: int, data) -> int:
        for b in data:
            crc = _CRC_TABLE[crc ^ b]
        return crc
    k = walk(_crc_seed(frame_id), bytes(n)) ^ _CRC_XOR
    tables = tuple((i, tuple(walk(0, bytes(j) + bytes((b,)) + bytes(n - 1 - j)) for b in range(256)))
                   for j, i in enumerate(index))
    return crc_byte, k, tables


_CRC_KEY = "__e2e_crc__"


def _with_crc(layout: MessageLayout, specs, crc_signal: str, crc_byte: int, frame_id: int) -> tuple:
    """The layout's straight-line (decode, encode) for a frame that carries an E2E CRC. The CRC
    is checked before decoding (Codec.decode_raw), so decode drops its field; encode writes 0
    into it and then the CRC of the rest, as the general path does."""
    crc_spec = _SignalSpec(crc_signal, _CRC_KEY, None, 0.0, 255.0, 0.0, 255.0)
    # the CRC field: 0 on encode, left out of decode (it is the last signal, so the values'
    # order is the same as decoding it and deleting it)
    decode, encode = layout.compile_si((*specs, crc_spec), zero=crc_signal)
    seed = _crc_seed(frame_id)

    def encode_protected(values):
        if _CRC_KEY in values:
            return None                       # not a signal of ours: the general path says so
        data = encode(values)
        if data is None:
            return None
        crc = _e2e_crc_from(seed, data, crc_byte)
        return data[:crc_byte] + bytes((crc,)) + data[crc_byte + 1:]
    return decode, encode_protected


_TARGET_NAMES = tuple(f"target_pressure_{w}_bar" for w in WHEELS)


def iter_decoded(codec: Codec, messages: Iterable[can.Message]):
    """Decode a stream, yielding (message, Frame or FrameError). Bad frames are counted, not fatal."""
    for msg in messages:
        try:
            yield msg, codec.decode(msg)
        except FrameError as err:
            yield msg, err
