"""The memory model behind XCP: the gateway's parameters and signals at fixed addresses.

Calibration characteristics: every numeric field of the active controller's calibration
dataclasses (today its gains and its allocation config, and on a car with electric machines
its blended allocation's config, read through `calibration_groups`). New fields show up without touching this module; their unit and
limits come from the field's own metadata (`field(metadata={"unit": ..., "min": ...,
"max": ...})`), else from `DECLARED` below, else from a generic rule that is reported as
such in the A2L and `Registry.undeclared`.

Measurements: every controller input (EscInputs), the command (EscCommand), the
controller's internal state as it publishes it in `EscCommand.diagnostics` (reference yaw
rate, yaw-rate error, thresholds, intervention state, ...), and the gateway's cycle
counter and lateness. The diagnostics' names are found by stepping a fresh controller of
the same algorithm once on a plausible straight-driving input (`probe_diagnostics`).

Every slot is 4 bytes, little endian: FLOAT32_IEEE for reals (NaN = absent input, or for
an optional gain "not set: derived"), ULONG for counters and flags, SLONG for integers.
A download must cover whole slots (one DOWNLOAD carries up to 6 bytes, so one slot is
always written in one packet: no characteristic is ever half-written). Writes are checked
(range, finite, the dataclass' own validation) when they arrive, staged, and applied by
`apply()` at the next cycle boundary, before the controller steps; each applied change is
logged with time, cycle, old and new value.
"""
from __future__ import annotations

import math
import struct
import typing
from dataclasses import dataclass, fields, is_dataclass, replace

from rcp_gateway.algorithms.interface import INPUT_FIELDS, EscInputs
from rcp_gateway.algorithms.registry import make_controller
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.wire.ids import WHEELS

from .protocol import (ERR_ACCESS_DENIED, ERR_OUT_OF_RANGE, ERR_WRITE_PROTECTED, XcpMemoryError)

CAL_BASE = 0x0001_0000        # calibration characteristics (read/write)
MEAS_BASE = 0x0002_0000       # measurements (read only)
SLOT = 4

# -- declarations: unit, lower, upper limit, description ------------------------------------
# The project's limits: the range inside which the control law stays defined and the car
# stays controllable, not the range of good tuning. Field metadata, where a dataclass has
# it, wins over this table.
DECLARED: dict[str, tuple[str, float, float, str]] = {
    # yaw-rate channel (YawRateGains, inherited by the other ESCs)
    "response_time": ("s", 0.02, 2.0, "kp = Izz / response_time unless kp is set"),
    "kp": ("N.m/(rad/s)", 0.0, 1.0e6, "yaw-rate error gain; NaN = derived from response_time"),
    "integral_time": ("s", 0.0, 10.0, "ki = kp / integral_time (0 = P only)"),
    "tracking_time": ("s", 0.005, 5.0, "back-calculation anti-windup time constant"),
    "max_yaw_moment": ("N.m", 0.0, 30000.0, "yaw-moment demand clamp"),
    "error_base": ("rad/s", 0.0, 0.5, "entry threshold at and above speed_knee"),
    "error_ref_fraction": ("-", 0.0, 1.0, "entry threshold share of |yaw_rate_ref|"),
    "speed_knee": ("m/s", 0.5, 60.0, "below: threshold keeps vx * error constant"),
    "understeer_factor": ("-", 1.0, 5.0, "understeer thresholds are this much wider"),
    "exit_fraction": ("-", 0.0, 1.0, "exit threshold = exit_fraction * entry threshold"),
    "confirm_time": ("s", 0.0, 1.0, "time the entry condition must hold"),
    "min_on_time": ("s", 0.0, 5.0, "shortest intervention"),
    "min_speed": ("m/s", 0.0, 30.0, "no intervention below"),
    "sideslip_gain": ("N.m/rad", 0.0, 1.0e6, "sideslip feedback beyond sideslip_threshold"),
    "sideslip_threshold": ("rad", 0.0, 0.5, "sideslip deadband"),
    "friction": ("-", 0.05, 1.5, "road friction assumed by reference and tyre bound"),
    # force channels (LateralForceGains)
    "moment_gain": ("-", 0.0, 2.0, "share of the tyre-moment deficit filled"),
    "force_error_per_wheel": ("N", 0.0, 5000.0, "hub-bearing Fy accuracy per wheel"),
    "force_deadband_factor": ("-", 0.0, 10.0, "axle deadband = factor * 2 * force_error_per_wheel"),
    "force_filter_time": ("s", 0.0, 1.0, "first-order filter on the measured forces"),
    "force_sensor_lag": ("s", 0.0, 1.0, "hub-bearing response as a first-order lag"),
    "force_exit_fraction": ("-", 0.0, 1.0, "force exit band share of the entry band"),
    # allocation (AllocationConfig)
    "build_rate_bar_per_s": ("bar/s", 0.0, 2000.0, "pressure build rate limit (default: the HCU model's)"),
    "release_rate_bar_per_s": ("bar/s", 1.0, 5000.0, "pressure release rate limit (default: the HCU model's)"),
    "utilisation_weight": ("-", 0.0, 100.0, "W_u growth with the tyre's utilisation"),
    "fixed_brake_weight": ("-", 0.0, 10.0, "W_u when the weights are fixed (dynamic 0)"),
    "dynamic": ("-", 0.0, 1.0, "1: SAE dynamic weight schedule, 0: fixed"),
    "zeta": ("-", 0.0, 100.0, "weight of the actuation term"),
    "weight_fx": ("-", 0.0, 1000.0, "W_v weight of the Fx error"),
    "weight_fy": ("-", 0.0, 1000.0, "W_v weight of the Fy error"),
    "weight_mz": ("-", 0.0, 1000.0, "W_v weight of the Mz error"),
    "force_norm": ("N", 1.0, 1.0e5, "scaling of force errors"),
    "moment_norm": ("N.m", 1.0, 1.0e5, "scaling of moment errors"),
    "brake_weight_calm": ("-", 0.0, 10.0, "W_u at zero yaw-rate error"),
    "brake_weight_urgent": ("-", 0.0, 10.0, "W_u at weight_full_error"),
    "weight_full_error": ("rad/s", 0.0, 1.0, "yaw-rate error of the urgent weight"),
    "understeer_front_factor": ("-", 0.0, 10.0, "understeer: front brake weight factor"),
    "rear_in_oversteer": ("-", 0.0, 1.0, "1: rear brakes allowed in oversteer"),
    "tyre_margin": ("-", 0.0, 1.0, "share of the remaining tyre capacity used"),
    # blended allocation, brakes + electric machines (BlendingConfig; its other fields share
    # the names, units and limits above)
    "motor_weight": ("-", 0.0, 10.0, "W_u of an electric machine (SAE: constant)"),
    "fixed_motor_weight": ("-", 0.0, 10.0, "machine W_u when the weights are fixed (dynamic 0)"),
}
# Fields that are configuration, not calibration: not offered (a change would not act, or
# would change the solver rather than the control law).
EXCLUDED = {
    ("allocation", "friction"): "set from gains.friction by the controller",
    ("allocation", "method"): "not numeric: chosen when the controller is built",
    ("allocation", "eps"): "solver tolerance, not a control-law parameter",
    ("allocation", "max_iter"): "solver iteration limit, not a control-law parameter",
    ("blending", "eps"): "solver tolerance, not a control-law parameter",
    ("blending", "max_iter"): "solver iteration limit, not a control-law parameter",
}

MEASUREMENT_UNITS: dict[str, str] = {
    "steering_wheel_angle": "rad", "yaw_rate": "rad/s", "lateral_accel": "m/s2",
    "longitudinal_accel": "m/s2", "wheel_speed": "m/s", "lateral_force": "N",
    "longitudinal_force": "N", "normal_force": "N", "wheel_pressure_bar": "bar",
    "steering_wheel_rate": "rad/s",
    "speed": "m/s", "road_wheel_angle": "rad", "yaw_rate_ref": "rad/s", "yaw_rate_error": "rad/s",
    "yaw_rate_ref_linear": "rad/s", "yaw_rate_limit": "rad/s", "yaw_accel_ref": "rad/s2",
    "sideslip_estimate": "rad", "sideslip_ref": "rad", "sideslip_limit": "rad",
    "entry_threshold": "rad/s", "exit_threshold": "rad/s", "yaw_moment_yaw_rate": "N.m",
    "yaw_moment_force": "N.m", "integral": "N.m", "yaw_moment_realised": "N.m",
    "front_force": "N", "rear_force": "N", "front_force_required": "N", "rear_force_required": "N",
    "front_force_error": "N", "rear_force_error": "N", "tyre_yaw_moment": "N.m",
    "required_yaw_moment": "N.m", "force_deadband": "N", "yaw_moment_force_entry": "N.m",
    "yaw_moment_demand": "N.m", "lateness": "s", "time": "s",
}


@dataclass(frozen=True)
class Characteristic:
    name: str               # "<group>.<field>", e.g. "gains.kp"
    group: str
    field: str
    kind: str               # "float" | "int" | "bool"
    optional: bool          # None allowed: NaN on the wire
    unit: str
    lower: float
    upper: float
    default: float | None
    description: str
    address: int
    declared: bool          # limits from metadata or DECLARED (False: generic rule)


@dataclass(frozen=True)
class Measurement:
    name: str
    kind: str               # "float" | "ulong"
    unit: str
    description: str
    address: int


def calibration_groups(controller) -> dict[str, object]:
    """The controller's calibration dataclasses by group name. A controller may publish its
    own with a `calibration()` method; otherwise its `gains` and its allocator's config. On a
    car with electric machines also "blending": the config of the blended allocation (brakes
    + machines) the ESC steps there (its `blending_config`, the blender's once built)."""
    own = getattr(controller, "calibration", None)
    if callable(own):
        groups = dict(own())
    else:
        groups = {}
        gains = getattr(controller, "gains", None)
        if is_dataclass(gains):
            groups["gains"] = gains
        alloc = getattr(getattr(controller, "allocator", None), "cfg", None)
        if is_dataclass(alloc):
            groups["allocation"] = alloc
    blend = _blending_config(controller)
    if blend is not None and "blending" not in groups:
        groups["blending"] = blend
    return groups


def _blending_config(controller):
    """The blended allocation's config of a controller on a car with machines, else None."""
    cfg = getattr(controller, "blending_config", None)
    vehicle = getattr(controller, "vehicle", None)
    if not is_dataclass(cfg) or not getattr(vehicle, "has_motors", False):
        return None
    blender = getattr(controller, "blender", None)
    return blender.cfg if blender is not None else cfg


def retune(controller, built: dict[str, object]) -> None:
    """Give the controller new calibration dataclasses by group (between two steps). The
    controller's own retune() takes its groups; "blending", which the ESCs do not publish
    themselves, is set here on the controller's config and its blender (the state and the
    solver's warm start kept, as retune() keeps the brakes-only allocator's)."""
    built = dict(built)
    blend = built.pop("blending", None) if "blending" not in _retune_params(controller) else None
    if built or blend is None:
        controller.retune(**built)
    if blend is not None:
        controller.blending_config = blend
        if getattr(controller, "blender", None) is not None:
            controller.blender.cfg = blend


def _retune_params(controller) -> tuple[str, ...]:
    import inspect
    try:
        return tuple(inspect.signature(controller.retune).parameters)
    except (TypeError, ValueError):
        return ()


def _field_kind(hint) -> tuple[str | None, bool]:
    """(kind, optional) of a dataclass field's type, or (None, False) if not numeric."""
    args = typing.get_args(hint)
    optional = type(None) in args
    base = [a for a in args if a is not type(None)] if args else [hint]
    if len(base) != 1:
        return None, False
    t = base[0]
    if t is bool:
        return "bool", optional
    if t is int:
        return "int", optional
    if t is float:
        return "float", optional
    return None, False


def _generic_limits(default) -> tuple[float, float]:
    """Limits of a field nobody declared: a tenth to ten times its default, sign kept (never 0
    for a nonzero default: a time constant or a norm set to 0 would divide by zero)."""
    d = 0.0 if default is None else float(default)
    if d > 0:
        return 0.1 * d, 10.0 * d
    if d < 0:
        return 10.0 * d, 0.1 * d
    return 0.0, 1.0


def characteristics_of(groups: dict[str, object]) -> list[Characteristic]:
    out = []
    for group, obj in groups.items():
        hints = typing.get_type_hints(type(obj))
        for f in fields(obj):
            if (group, f.name) in EXCLUDED or f.name.startswith("_"):
                continue
            kind, optional = _field_kind(hints.get(f.name))
            if kind is None:
                continue
            default = getattr(obj, f.name)
            md = f.metadata or {}
            if "min" in md and "max" in md:
                unit, lo, hi, desc, declared = (md.get("unit", "-"), float(md["min"]), float(md["max"]),
                                                md.get("doc", ""), True)
            elif f.name in DECLARED:
                unit, lo, hi, desc = DECLARED[f.name]
                declared = True
            else:
                lo, hi = _generic_limits(default)
                unit, desc, declared = md.get("unit", "-"), "limits not declared: 0.1..10x default", False
            if kind == "bool":
                lo, hi, declared = 0.0, 1.0, True     # a flag's limits need no declaration
            out.append(Characteristic(f"{group}.{f.name}", group, f.name, kind, optional, unit, lo, hi,
                                      None if default is None else float(default), desc,
                                      CAL_BASE + SLOT * len(out), declared))
    return out


def probe_inputs() -> EscInputs:
    """A plausible healthy input (straight at 20 m/s, every sensor present) for discovery."""
    return EscInputs(steering_wheel_angle=0.0, yaw_rate=0.0, lateral_accel=0.0, longitudinal_accel=0.0,
                     wheel_speed=(20.0,) * 4, lateral_force=(0.0,) * 4, longitudinal_force=(0.0,) * 4,
                     normal_force=(5000.0,) * 4, wheel_pressure_bar=(0.0,) * 4, steering_wheel_rate=0.0)


def probe_diagnostics(algorithm: str, vehicle: ControllerVehicleParams | None = None) -> tuple[str, ...]:
    """The names a controller of this algorithm publishes in EscCommand.diagnostics."""
    ctrl = make_controller(algorithm, vehicle)
    keys: list[str] = []
    for _ in range(3):
        cmd = ctrl.step(probe_inputs(), 0.005)
        keys += [k for k in cmd.diagnostics if k not in keys]
    return tuple(keys)


def _input_slots() -> list[tuple[str, str, int | None]]:
    """(measurement name, EscInputs field, index or None)."""
    hints = typing.get_type_hints(EscInputs)
    out = []
    for name in INPUT_FIELDS:
        if "tuple" in str(hints[name]):
            out += [(f"input.{name}_{w}", name, i) for i, w in enumerate(WHEELS)]
        else:
            out.append((f"input.{name}", name, None))
    return out


class Registry:
    """The memory an XcpSlave reads and writes. One per gateway run, over its active controller."""

    def __init__(self, controller, *, vehicle: ControllerVehicleParams | None = None,
                 diagnostics: tuple[str, ...] | None = None):
        self.controller = controller
        self.algorithm = controller.name
        self.characteristics = characteristics_of(calibration_groups(controller))
        self.by_name = {c.name: c for c in self.characteristics}
        self.retunable = callable(getattr(controller, "retune", None))
        if diagnostics is None:
            diagnostics = (probe_diagnostics(self.algorithm, vehicle or getattr(controller, "vehicle", None))
                           if self.algorithm != "none" else ())
        self._inputs = _input_slots()
        names = ([("gateway.cycle_counter", "ulong", "-", "gateway cycles since start"),
                  ("gateway.time", "float", "s", "gateway clock at the cycle"),
                  ("gateway.lateness", "float", "s", "cycle lateness against the schedule")]
                 + [(n, "float", MEASUREMENT_UNITS.get(f, "-"), f"controller input {f}" + ("" if i is None else f" {WHEELS[i]}"))
                    for n, f, i in self._inputs]
                 + [(f"output.target_pressure_{w}_bar", "float", "bar", f"commanded target pressure {w}") for w in WHEELS]
                 + [("output.control_mode", "ulong", "-", "0 passive, 1 pressure control"),
                    ("output.active", "ulong", "-", "1 while an intervention is commanded"),
                    ("output.steer_state", "ulong", "-", "0 neutral, 1 oversteer, 2 understeer"),
                    ("output.yaw_moment_demand", "float", "N.m", "yaw-moment demand"),
                    ("output.fault", "ulong", "-", "1 while the command is the safe state for a fault")]
                 + [(f"state.{k}", "float", MEASUREMENT_UNITS.get(k, "-"), f"controller state {k}") for k in diagnostics])
        self.measurements = [Measurement(n, k, u, d, MEAS_BASE + SLOT * i) for i, (n, k, u, d) in enumerate(names)]
        self._diag_keys = tuple(diagnostics)
        self._meas_struct = struct.Struct("<" + "".join("I" if m.kind == "ulong" else "f" for m in self.measurements))
        self._meas_image = bytearray(self._meas_struct.size)
        self._nan = float("nan")
        self.pending: dict[str, float | None] = {}
        self.changes: list[dict] = []       # applied: t, cycle, name, old, new
        self.rejected: list[dict] = []      # refused writes: t, address, size, reason
        self.lock_reason: str | None = None # set by the service while a safety fault is active
        # With trial_writes (set by the XCP service), a checked write waits in under_trial
        # until a spare controller has run it through xcp/trial.py; only then is it pending.
        self.trial_writes = False
        self.under_trial: dict[str, float | None] = {}
        self._vehicle = vehicle or getattr(controller, "vehicle", None)
        self.now = 0.0
        self.cycle = 0

    # -- address space ------------------------------------------------------------------------
    @property
    def cal_end(self) -> int:
        return CAL_BASE + SLOT * len(self.characteristics)

    @property
    def meas_end(self) -> int:
        return MEAS_BASE + SLOT * len(self.measurements)

    def current(self, c: Characteristic):
        """The value in force (pending changes included: what the master wrote reads back)."""
        if c.name in self.pending:
            return self.pending[c.name]
        return getattr(calibration_groups(self.controller)[c.group], c.field)

    def _pack(self, c: Characteristic, value) -> bytes:
        if c.kind == "float":
            return struct.pack("<f", self._nan if value is None else float(value))
        return struct.pack("<i" if c.kind == "int" else "<I", int(value))

    def read(self, address: int, size: int) -> bytes:
        if size <= 0:
            raise XcpMemoryError(ERR_OUT_OF_RANGE, "empty read")
        end = address + size
        if CAL_BASE <= address and end <= self.cal_end:
            first = (address - CAL_BASE) // SLOT
            last = (end - 1 - CAL_BASE) // SLOT
            blob = b"".join(self._pack(c, self.current(c)) for c in self.characteristics[first:last + 1])
            off = address - (CAL_BASE + SLOT * first)
            return blob[off:off + size]
        if MEAS_BASE <= address and end <= self.meas_end:
            return bytes(self._meas_image[address - MEAS_BASE:end - MEAS_BASE])
        raise XcpMemoryError(ERR_OUT_OF_RANGE, f"0x{address:08X}+{size} is outside the memory model")

    def check_daq(self, address: int, size: int) -> None:
        if not (MEAS_BASE <= address and address + size <= self.meas_end):
            if CAL_BASE <= address and address + size <= self.cal_end:
                return      # a characteristic may be measured too
            raise XcpMemoryError(ERR_OUT_OF_RANGE, f"0x{address:08X}+{size} is not measurable")

    def view(self, address: int, size: int):
        """(buffer, start) of a measurement range: the image sample() rewrites in place."""
        if MEAS_BASE <= address and address + size <= self.meas_end:
            return self._meas_image, address - MEAS_BASE
        return None

    def write(self, address: int, data: bytes) -> None:
        """A download: checked now, staged, applied by apply(). Raises (nothing staged) if refused."""
        try:
            self._stage_bytes(address, bytes(data))
        except XcpMemoryError as err:
            self.rejected.append({"t": self.now, "cycle": self.cycle, "address": address, "size": len(data),
                                  "reason": err.reason or str(err)})
            raise

    def _stage_bytes(self, address: int, data: bytes) -> None:
        end = address + len(data)
        if not (CAL_BASE <= address and end <= self.cal_end):
            if MEAS_BASE <= address < self.meas_end or address >= 0xFFFF0000:
                raise XcpMemoryError(ERR_WRITE_PROTECTED, f"0x{address:08X} is read-only (measurement)")
            raise XcpMemoryError(ERR_OUT_OF_RANGE, f"0x{address:08X}+{len(data)} is outside the calibration memory")
        if (address - CAL_BASE) % SLOT or len(data) % SLOT:
            raise XcpMemoryError(ERR_OUT_OF_RANGE, "a download must cover whole 4-byte characteristics")
        first = (address - CAL_BASE) // SLOT
        staged = {}
        for k in range(len(data) // SLOT):
            c = self.characteristics[first + k]
            raw = data[SLOT * k:SLOT * (k + 1)]
            if c.kind == "float":
                value = struct.unpack("<f", raw)[0]
                value = None if (math.isnan(value) and c.optional) else value
            else:
                value = struct.unpack("<i" if c.kind == "int" else "<I", raw)[0]
            staged[c.name] = value
        self.stage(staged)

    def stage(self, values: dict[str, float | None]) -> None:
        """Python API of a calibration write (same checks as a download). Raises XcpMemoryError."""
        if self.lock_reason is not None:
            raise XcpMemoryError(ERR_ACCESS_DENIED, f"calibration refused while the fault {self.lock_reason!r} is active")
        if not self.retunable:
            raise XcpMemoryError(ERR_WRITE_PROTECTED, f"controller {self.algorithm!r} cannot be retuned while running")
        checked = {}
        for name, value in values.items():
            c = self.by_name.get(name)
            if c is None:
                raise XcpMemoryError(ERR_OUT_OF_RANGE, f"no characteristic {name!r}")
            if value is None:
                if not c.optional:
                    raise XcpMemoryError(ERR_OUT_OF_RANGE, f"{name}: NaN/None not allowed")
            else:
                value = float(value)
                if not math.isfinite(value) or not c.lower <= value <= c.upper:
                    raise XcpMemoryError(ERR_OUT_OF_RANGE, f"{name} = {value!r} outside [{c.lower:g}, {c.upper:g}]")
                if c.kind in ("int", "bool"):
                    if value != int(value):
                        raise XcpMemoryError(ERR_OUT_OF_RANGE, f"{name} = {value!r} is not an integer")
                    value = bool(value) if c.kind == "bool" else int(value)
            checked[name] = value
        self._build({**self.pending, **self.under_trial, **checked})      # the dataclasses' own validation
        (self.under_trial if self.trial_writes else self.pending).update(checked)

    def candidate_controller(self):
        """A spare controller of the running one's algorithm and vehicle, with the current
        calibration plus everything pending and under trial (for xcp/trial.py)."""
        spare = make_controller(self.algorithm, self._vehicle)
        current = {c.name: getattr(calibration_groups(self.controller)[c.group], c.field)
                   for c in self.characteristics}
        built = self._build({**current, **self.pending, **self.under_trial})
        retune(spare, built)
        return spare

    def end_trial(self, tried: dict[str, float | None], reason: str | None) -> None:
        """The trial of `tried` (what under_trial held when the spare was built) ended:
        pending if it passed (reason None), else refused and logged with the reason. A value
        staged meanwhile (Python API) stays under trial for the next one."""
        for name, value in tried.items():
            if self.under_trial.get(name, object()) == value:
                del self.under_trial[name]
        if reason is None:
            self.pending.update(tried)
        else:
            self.rejected.append({"t": self.now, "cycle": self.cycle, "names": sorted(tried),
                                  "values": dict(tried), "reason": reason})

    def _build(self, changes: dict) -> dict[str, object]:
        groups = calibration_groups(self.controller)
        by_group: dict[str, dict] = {}
        for name, value in changes.items():
            c = self.by_name[name]
            by_group.setdefault(c.group, {})[c.field] = value
        try:
            return {g: replace(groups[g], **kw) for g, kw in by_group.items()}
        except (ValueError, TypeError) as err:
            raise XcpMemoryError(ERR_OUT_OF_RANGE, f"rejected by the configuration check: {err}") from err

    # -- cycle boundary ---------------------------------------------------------------------
    def apply(self, now: float, cycle: int) -> list[dict]:
        """Apply the staged changes (call between two controller steps). Returns the log entries."""
        self.now, self.cycle = now, cycle
        if not self.pending:
            return []
        changes, self.pending = self.pending, {}
        old = {n: getattr(calibration_groups(self.controller)[self.by_name[n].group], self.by_name[n].field)
               for n in changes}
        built = self._build(changes)
        retune(self.controller, built)
        entries = [{"t": now, "cycle": cycle, "name": n, "old": old[n], "new": v} for n, v in changes.items()]
        self.changes += entries
        return entries

    def sample(self, gateway_cycle: int, now: float, lateness: float, inputs, command) -> None:
        """Write this cycle's measurements into the measurement image (DAQ and UPLOAD read it)."""
        nan = self._nan
        vals: list = [gateway_cycle & 0xFFFFFFFF, now, lateness]
        for _, f, i in self._inputs:
            v = getattr(inputs, f, None)
            if i is not None:
                v = None if v is None else v[i]
            vals.append(nan if v is None else v)
        vals += command.target_pressure_bar
        vals += (int(command.control_mode), int(command.active), int(command.steer_state),
                 command.yaw_moment_demand, int(command.fault is not None))
        diag = command.diagnostics
        vals += [diag.get(k, nan) for k in self._diag_keys]
        try:
            self._meas_struct.pack_into(self._meas_image, 0, *vals)
        except (struct.error, OverflowError):
            for m, v in zip(self.measurements, vals):    # a value that does not pack: NaN / 0, the rest kept
                fmt = "<I" if m.kind == "ulong" else "<f"
                try:
                    struct.pack_into(fmt, self._meas_image, m.address - MEAS_BASE, v)
                except (struct.error, OverflowError, TypeError):
                    struct.pack_into(fmt, self._meas_image, m.address - MEAS_BASE, 0 if m.kind == "ulong" else nan)

    def undeclared(self) -> list[str]:
        return [c.name for c in self.characteristics if not c.declared]
