"""The one controller interface the runtime, the evaluation and the tests code against."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Mapping, Protocol, runtime_checkable

from rcp_gateway.frozen import dict_fill_is_init
from rcp_gateway.wire.codec import Algorithm, ControlMode, SteerState


# EscInputs field -> the DBC signal(s) that carry it (per wheel: the pattern, {} = fl/fr/rl/rr).
SCALAR_FIELDS = ("steering_wheel_angle", "steering_wheel_rate", "yaw_rate",
                 "lateral_accel", "longitudinal_accel")
WHEEL_FIELDS = {
    "wheel_speed": "wheel_speed_{}",
    "lateral_force": "lateral_force_{}",
    "longitudinal_force": "longitudinal_force_{}",
    "normal_force": "normal_force_{}",
    "wheel_pressure_bar": "wheel_pressure_{}_bar",
}


@dataclass(frozen=True)
class EscInputs:
    steering_wheel_angle: float            # rad, ISO 8855 (positive = left)
    yaw_rate: float                        # rad/s, positive = left (counter-clockwise)
    lateral_accel: float                   # m/s2, positive = left
    longitudinal_accel: float              # m/s2
    wheel_speed: tuple[float, float, float, float]         # m/s circumferential, FL FR RL RR
    lateral_force: tuple[float, float, float, float] | None     # N, hub bearing, wheel frame; None = not on this bus
    longitudinal_force: tuple[float, float, float, float] | None
    normal_force: tuple[float, float, float, float] | None
    wheel_pressure_bar: tuple[float, float, float, float] | None
    steering_wheel_rate: float | None = None
    faults: frozenset[str] = frozenset()   # input faults found by the runtime, e.g. {"yaw_rate_stale"}


@dataclass(frozen=True)
class EscCommand:
    target_pressure_bar: tuple[float, float, float, float]
    control_mode: ControlMode              # from rcp_gateway.wire.codec
    active: bool                           # an intervention is commanded this cycle
    steer_state: SteerState
    yaw_moment_demand: float               # N m, positive = counter-clockwise
    fault: str | None                      # why the controller is passive (None if healthy)
    diagnostics: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    # N m per wheel FL FR RL RR, + drive / - regenerative: the electric machines' torque
    # targets (0x3A1) on a car that has them; zero otherwise and in every safe state
    motor_torque: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@runtime_checkable
class EscController(Protocol):
    name: str                              # "none" | "yaw-rate" | "lateral-force" | "combined"
    algorithm: Algorithm
    required_inputs: frozenset[str]        # EscInputs field names it cannot work without
    optional_inputs: frozenset[str]        # ... and those it uses when they are there; it reads no other

    def step(self, inputs: EscInputs, dt: float) -> EscCommand: ...

    def reset(self) -> None: ...


ZERO_PRESSURE = (0.0, 0.0, 0.0, 0.0)
ZERO_TORQUE = (0.0, 0.0, 0.0, 0.0)


def passive_command(fault: str | None = None,
                    diagnostics: Mapping[str, float] | None = None) -> EscCommand:
    """The safe state: no target pressure, HCU passes the driver's pressure through."""
    return command(ZERO_PRESSURE, _PASSIVE, False, _NEUTRAL, 0.0, fault,
                   MappingProxyType(dict(diagnostics or {})))


# EscCommand is a frozen dataclass: its __init__ sets its 8 fields one by one through
# object.__setattr__ (1.4 us, the controllers build one every step). command() fills the
# instance's __dict__ in one go instead (0.6 us): the same immutable value (equal, printed
# alike, the fields in the same order; tests/test_perf_ctrl.py), as runtime.snapshot does for
# EscInputs. Only while the class has no __post_init__, no __slots__ and these fields (nothing
# else its __init__ would do); otherwise its __init__.
_COMMAND_FIELDS = ("target_pressure_bar", "control_mode", "active", "steer_state",
                   "yaw_moment_demand", "fault", "diagnostics", "motor_torque")
_PLAIN_COMMAND_INIT = dict_fill_is_init(EscCommand, _COMMAND_FIELDS)
_MOTOR_DEFAULT = fields(EscCommand)[-1].default     # the very tuple EscCommand(...) gives it
_new = object.__new__


def command(target_pressure_bar, control_mode, active, steer_state, yaw_moment_demand, fault,
            diagnostics, motor_torque=_MOTOR_DEFAULT) -> EscCommand:
    """EscCommand(...) with these fields, positional as the constructor takes them."""
    if not _PLAIN_COMMAND_INIT:
        return EscCommand(target_pressure_bar, control_mode, active, steer_state,
                          yaw_moment_demand, fault, diagnostics, motor_torque)
    c = _new(EscCommand)
    c.__dict__.update({"target_pressure_bar": target_pressure_bar, "control_mode": control_mode,
                       "active": active, "steer_state": steer_state,
                       "yaw_moment_demand": yaw_moment_demand, "fault": fault,
                       "diagnostics": diagnostics, "motor_torque": motor_torque})
    return c


_PASSIVE, _NEUTRAL = ControlMode.PASSIVE, SteerState.NEUTRAL
PASSIVE_COMMAND = passive_command()

# -- input validation -----------------------------------------------------------------------

INPUT_FIELDS = tuple(f.name for f in fields(EscInputs) if f.name != "faults")

# Physical plausibility (not the DBC range: a value the DBC allows can still be impossible).
PHYSICAL_RANGE: dict[str, tuple[float, float]] = {
    "steering_wheel_angle": (-math.radians(900.0), math.radians(900.0)),
    "steering_wheel_rate": (-math.radians(2000.0), math.radians(2000.0)),
    "yaw_rate": (-math.radians(300.0), math.radians(300.0)),   # a spinning car exceeds 100 deg/s
    "lateral_accel": (-20.0, 20.0),          # 2 g: beyond any tyre
    "longitudinal_accel": (-20.0, 20.0),
    "wheel_speed": (-0.5, 100.0),            # m/s; small negative: sensor offset at standstill
    "lateral_force": (-15000.0, 15000.0),    # N; hub bearing sensors span -4..10 kN
    "longitudinal_force": (-15000.0, 15000.0),
    "normal_force": (-1000.0, 20000.0),      # wheel lift reads ~0 +- noise
    "wheel_pressure_bar": (-5.0, 300.0),
}

@dataclass(frozen=True)
class InputFault:
    inputs: frozenset[str]     # the EscInputs fields it makes unusable
    status_bit: str            # the GW_Status bit that reports it (codec FAULT_NAMES)


IMPLAUSIBLE_BIT = "fault_implausible"
E2E_BIT = "fault_e2e"
INCONSISTENT_BIT = "fault_inconsistent"
# The inputs of the analytical-redundancy cross-check (runtime.redundancy): a sensor it names
# makes the whole set untrusted, so every controller goes to the safe state (the name says which)
_CROSS_CHECKED = frozenset({"yaw_rate", "lateral_accel", "steering_wheel_angle", "wheel_speed"})
# The one table of named input faults: name -> inputs affected -> status bit. The stale names
# are the ones codec.INPUT_FRAMES gives each input frame, the implausible ones plausibility's
# rules (a test checks both against this table).
INPUT_FAULTS: Mapping[str, InputFault] = MappingProxyType({
    "steering_stale": InputFault(frozenset({"steering_wheel_angle", "steering_wheel_rate"}), "fault_steering_stale"),
    "yaw_rate_stale": InputFault(frozenset({"yaw_rate", "lateral_accel", "longitudinal_accel"}),  # one IMU frame
                                 "fault_yaw_rate_stale"),
    "wheel_speed_stale": InputFault(frozenset({"wheel_speed"}), "fault_wheel_speed_stale"),
    "hub_force_stale": InputFault(frozenset({"lateral_force", "longitudinal_force", "normal_force"}),
                                  "fault_hub_force_stale"),
    "pressure_stale": InputFault(frozenset({"wheel_pressure_bar"}), "fault_pressure_stale"),
    "invalid_input": InputFault(frozenset(INPUT_FIELDS), "fault_invalid_input"),
    "bus_error": InputFault(frozenset(INPUT_FIELDS), "fault_bus_error"),
    "yaw_rate_implausible": InputFault(frozenset({"yaw_rate"}), IMPLAUSIBLE_BIT),
    "steering_wheel_angle_implausible": InputFault(frozenset({"steering_wheel_angle"}), IMPLAUSIBLE_BIT),
    "wheel_speed_implausible": InputFault(frozenset({"wheel_speed"}), IMPLAUSIBLE_BIT),
    # a protected frame that failed its end-to-end check (runtime.e2e): what its staleness concerns
    "steering_e2e": InputFault(frozenset({"steering_wheel_angle", "steering_wheel_rate"}), E2E_BIT),
    "yaw_rate_e2e": InputFault(frozenset({"yaw_rate", "lateral_accel", "longitudinal_accel"}), E2E_BIT),
    "pressure_e2e": InputFault(frozenset({"wheel_pressure_bar"}), E2E_BIT),
    "wheel_speed_e2e": InputFault(frozenset({"wheel_speed"}), E2E_BIT),
    "hub_force_e2e": InputFault(frozenset({"lateral_force", "longitudinal_force", "normal_force"}), E2E_BIT),
    # a sensor the cross-check found off (runtime.redundancy.FAULT_OF)
    "yaw_rate_inconsistent": InputFault(_CROSS_CHECKED, INCONSISTENT_BIT),
    "lateral_accel_inconsistent": InputFault(_CROSS_CHECKED, INCONSISTENT_BIT),
    "steering_wheel_angle_inconsistent": InputFault(_CROSS_CHECKED, INCONSISTENT_BIT),
    "wheel_speed_inconsistent": InputFault(_CROSS_CHECKED, INCONSISTENT_BIT),
})


def fields_concerned(fault: str) -> frozenset[str]:
    """Inputs a runtime fault concerns (INPUT_FAULTS). Accepts 'yaw_rate_stale' and its status
    bit's name 'fault_yaw_rate_stale'. Unknown faults concern no input. Two dict look-ups: as
    cheap as a cache of the old prefix matching."""
    spec = INPUT_FAULTS.get(fault) or INPUT_FAULTS.get(fault[6:] if fault.startswith("fault_") else fault)
    return spec.inputs if spec else frozenset()


def _bad_value(name: str, value) -> str | None:
    lo, hi = PHYSICAL_RANGE[name]
    vals = value if isinstance(value, tuple) else (value,)
    if isinstance(value, tuple) and len(value) != 4:
        return f"invalid_{name}"
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"invalid_{name}"
        if not math.isfinite(v):
            return f"invalid_{name}"
        if not lo <= v <= hi:
            return f"range_{name}"
    return None


def declared_inputs(controller) -> frozenset[str]:
    """Every EscInputs field a controller may read: required and optional."""
    return frozenset(controller.required_inputs) | frozenset(getattr(controller, "optional_inputs", ()))


def screen_inputs(inputs: EscInputs, required: frozenset[str],
                  dt: float, optional: frozenset[str] | None = None) -> tuple[str | None, frozenset[str]]:
    """(fault, usable optional inputs). A fault is a short name; None means healthy.

    Required inputs: missing, flagged by the runtime, NaN/inf or outside the physical range
    -> fault. NaN/inf in an optional input that is present -> fault too (a broken pipeline
    upstream). An optional input that is flagged or out of range is only dropped.
    optional: the controller's optional inputs; every other field is not looked at (None:
    every other field is optional).
    """
    # (a float inside (0, 0.1] is finite: the full check only for anything else)
    if dt.__class__ is not float or not 0.0 < dt <= 0.1:
        if not isinstance(dt, (int, float)) or not math.isfinite(dt) or not 0.0 < dt <= 0.1:
            return "bad_dt", frozenset()
    flagged: frozenset[str] | set[str] = _NONE_FLAGGED
    if inputs.faults:
        flagged = set()
        for fault in inputs.faults:
            flagged |= fields_concerned(fault)
    try:
        screen = _SCREENERS[required, optional]
    except KeyError:
        screen = _SCREENERS[required, optional] = _compile_screener(_make_plan(required, optional))
    except TypeError:       # an unhashable pair (plain sets): the general loop, planned on each call
        return _screen_planned(inputs, flagged, _make_plan(required, optional))
    return screen(inputs, flagged)


def _screen_planned(inputs, flagged, plan) -> tuple[str | None, frozenset[str]]:
    """screen_inputs' checks of the fields in `plan` (the general loop; _compile_screener
    writes the same checks out per plan)."""
    usable = []
    for name, lo, hi, is_required in plan:
        value = getattr(inputs, name)
        if is_required:
            if name in flagged:
                return f"stale_{name}", frozenset()
            if value is None:
                return f"missing_{name}", frozenset()
            # (a float inside its range: _plainly_good's first case, without the call)
            bad = (None if value.__class__ is float and lo <= value <= hi or _plainly_good(value, lo, hi)
                   else _bad_value(name, value))
            if bad:
                return bad, frozenset()
        elif value is not None:
            bad = (None if value.__class__ is float and lo <= value <= hi or _plainly_good(value, lo, hi)
                   else _bad_value(name, value))
            if bad is not None and bad.startswith("invalid_") and name not in flagged:
                return bad, frozenset()
            if bad is None and name not in flagged:
                usable.append(name)
    return None, frozenset(usable)


_NONE_FLAGGED: frozenset[str] = frozenset()
_PLANS: dict = {}
_SCREENERS: dict = {}


def _screening_plan(required, optional) -> tuple:
    """The fields screen_inputs looks at for this (required, optional) pair, in INPUT_FIELDS
    order (the order decides which fault is named first), each with its range and whether it
    is required. Decided once per pair, not every cycle (a controller's sets are constants);
    a pair that cannot be a dict key (plain sets) is planned on each call."""
    try:
        return _PLANS[required, optional]
    except KeyError:
        pass
    except TypeError:       # unhashable: plan without keeping it
        return _make_plan(required, optional)
    plan = _PLANS[required, optional] = _make_plan(required, optional)
    return plan


def _make_plan(required, optional) -> tuple:
    return tuple((name, lo, hi, name in required) for name, lo, hi in _SCREENED
                 if optional is None or name in required or name in optional)


_SCREENED = tuple((name, *PHYSICAL_RANGE[name]) for name in INPUT_FIELDS)


def _compile_screener(plan: tuple):
    """_screen_planned(inputs, flagged, plan) for one plan, written out as straight-line code
    (once per (required, optional) pair: a controller's sets are constants): the same checks
    in the same order, the same names, the same results and errors (tests/test_perf_ctrl.py
    holds it to the loop). _plainly_good's case for the value's type is written out, its other
    case stays the call (a scalar field given a tuple, a wheel field given a float). The usable
    set comes from a table of every subset of the optional fields, each built in the plan's
    order as the loop builds it (equal, and iterated in the same order)."""
    names = [name for name, _, _, _ in plan]
    if len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
        return lambda inputs, flagged: _screen_planned(inputs, flagged, plan)
    env = {"_bad_value": _bad_value, "_plainly_good": _plainly_good, "frozenset": frozenset}
    optional = [name for name, _, _, req in plan if not req]
    if len(optional) > 8:                # (no table of 2^n sets for so many: the loop)
        return lambda inputs, flagged: _screen_planned(inputs, flagged, plan)
    env["_USABLE"] = tuple(frozenset(n for j, n in enumerate(optional) if mask >> j & 1)
                           for mask in range(1 << len(optional)))
    code = ["def screen(inputs, flagged):", "    usable = 0"]
    for i, (name, lo, hi, req) in enumerate(plan):
        env[f"lo{i}"], env[f"hi{i}"] = lo, hi
        if name in WHEEL_FIELDS:
            good = [f"    if value.__class__ is tuple and len(value) == 4:",
                    f"        a, b, c, d = value",
                    f"        good = (a.__class__ is float and b.__class__ is float and c.__class__ is float",
                    f"                and d.__class__ is float and lo{i} <= a <= hi{i} and lo{i} <= b <= hi{i}",
                    f"                and lo{i} <= c <= hi{i} and lo{i} <= d <= hi{i})",
                    f"    else:",
                    f"        good = _plainly_good(value, lo{i}, hi{i})"]
        else:
            good = [f"    good = (lo{i} <= value <= hi{i} if value.__class__ is float else",
                    f"            _plainly_good(value, lo{i}, hi{i}))"]
        code.append(f"    value = inputs.{name}")
        if req:
            code += [f"    if {name!r} in flagged:",
                     f"        return {'stale_' + name!r}, frozenset()",
                     f"    if value is None:",
                     f"        return {'missing_' + name!r}, frozenset()"]
            code += good
            code += [f"    if not good:",
                     f"        bad = _bad_value({name!r}, value)",
                     f"        if bad:",
                     f"            return bad, frozenset()"]
        else:
            bit = 1 << optional.index(name)
            code += [f"    if value is not None:"]
            code += ["    " + line for line in good]
            code += [f"        if good:",
                     f"            if {name!r} not in flagged:",
                     f"                usable |= {bit}",
                     f"        else:",
                     f"            bad = _bad_value({name!r}, value)",
                     f"            if bad is not None and bad.startswith('invalid_') and {name!r} not in flagged:",
                     f"                return bad, frozenset()",
                     f"            if bad is None and {name!r} not in flagged:",
                     f"                usable |= {bit}"]
    code.append("    return None, _USABLE[usable]")
    exec(compile("\n".join(code), f"<screen_inputs plan {names}>", "exec"), env)
    return env["screen"]


def _plainly_good(value, lo: float, hi: float) -> bool:
    """The common case, decided without _bad_value's per-element type checks: floats (or a
    tuple of four) inside the range (a NaN or inf is never inside it). False means "ask
    _bad_value", which names what is wrong."""
    if value.__class__ is float:
        return lo <= value <= hi
    if value.__class__ is tuple and len(value) == 4:
        a, b, c, d = value
        return (a.__class__ is float and b.__class__ is float and c.__class__ is float
                and d.__class__ is float and lo <= a <= hi and lo <= b <= hi and lo <= c <= hi
                and lo <= d <= hi)
    return False
