"""Vehicle calibration the controller may know, read from the plant's vehicle file.

The gateway reads only what a real ESC carries as calibration data: sections [body],
[steering], [wheel], [brakes], [esc], and the data sheets of the actuators it commands:
[hcu] (dead time, lag, pressure build/release rates, pressure limit) and [motors] (the
electric machines' torque and rate limits, dead time, lag), as `actuators`. It never reads
[tyre] (plant internals) nor plant state: everything dynamic arrives on the bus.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - 3.10
    import tomli as tomllib  # type: ignore[no-redef]

DEFAULT_VEHICLE_FILE = "suv_thesis.toml"

# (section, key, attribute, must be > 0)
_KEYS: tuple[tuple[str, str, str, bool], ...] = (
    ("body", "mass", "mass", True),
    ("body", "yaw_inertia", "yaw_inertia", True),
    ("body", "wheelbase", "wheelbase", True),
    ("body", "cg_to_front_axle", "cg_to_front_axle", True),
    ("body", "cg_height", "cg_height", True),
    ("body", "track_front", "track_front", True),
    ("body", "track_rear", "track_rear", True),
    ("steering", "ratio", "steering_ratio", True),
    ("wheel", "rolling_radius", "rolling_radius", True),
    ("brakes", "torque_per_bar_front", "torque_per_bar_front", True),
    ("brakes", "torque_per_bar_rear", "torque_per_bar_rear", True),
    ("esc", "max_pressure_bar", "max_pressure_bar", True),
    ("esc", "understeer_gradient", "understeer_gradient", False),
    ("esc", "cornering_stiffness_front", "cornering_stiffness_front", True),
    ("esc", "cornering_stiffness_rear", "cornering_stiffness_rear", True),
)


class VehicleFileError(ValueError):
    """The vehicle file lacks a key the controller needs, or a value is not usable."""


FL, FR, RL, RR = range(4)


@dataclass(frozen=True)
class ActuatorModel:
    """One actuator as the allocation sees it: torques at the wheel, N m."""
    kind: str                  # "brake" or "motor"
    wheel: int                 # FL, FR, RL, RR = 0..3
    lower: float               # N m, position limit
    upper: float               # N m
    rate_up: float             # N m/s, largest increase
    rate_down: float           # N m/s, largest decrease (> 0)
    dead_time: float           # s
    lag: float                 # s


def actuator_models(data: dict, source: str = "<vehicle>") -> tuple[ActuatorModel, ...]:
    """The actuators of a parsed vehicle TOML: four friction brakes from [hcu] and [brakes]
    (pressure limits and rates times each axle's torque per bar), then one machine per wheel
    from [motors] if present (an "axle" machine counts as two half machines, as in the
    plant). Raises VehicleFileError naming a missing or unusable key."""
    def get(section, key):
        try:
            v = data[section][key]
        except (KeyError, TypeError):
            raise VehicleFileError(f"{source}: missing [{section}] {key} (actuator model)") from None
        return v

    def num(section, key, positive=True):
        v = get(section, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
            raise VehicleFileError(f"{source}: [{section}] {key} = {v!r} must be a finite number"
                                   + (" > 0" if positive else ""))
        return float(v)
    hcu = {k: num("hcu", k, k not in ("dead_time", "lag")) for k in
           ("dead_time", "lag", "build_rate_bar_per_s", "release_rate_bar_per_s", "max_pressure_bar")}
    gains = [num("brakes", "torque_per_bar_front")] * 2 + [num("brakes", "torque_per_bar_rear")] * 2
    out = [ActuatorModel("brake", w, 0.0, hcu["max_pressure_bar"] * g, hcu["build_rate_bar_per_s"] * g,
                         hcu["release_rate_bar_per_s"] * g, hcu["dead_time"], hcu["lag"])
           for w, g in enumerate(gains)]
    if "motors" in data:
        arrangement, axles = get("motors", "arrangement"), get("motors", "axles")
        wheels = {"front": (FL, FR), "rear": (RL, RR), "all": (FL, FR, RL, RR)}.get(axles)
        if wheels is None:
            raise VehicleFileError(f"{source}: [motors] axles = {axles!r}: use front, rear or all")
        share = 0.5 if arrangement == "axle" else 1.0
        t, r = share * num("motors", "max_torque"), share * num("motors", "rate_limit")
        dead, lag = num("motors", "dead_time", False), num("motors", "lag", False)
        out.extend(ActuatorModel("motor", w, -t, t, r, r, dead, lag) for w in wheels)
    return tuple(out)


@dataclass(frozen=True)
class ControllerVehicleParams:
    """Calibration data of the ESC (SI units; pressures in bar).

    Cornering stiffnesses are per axle (N/rad); the understeer gradient is in rad of
    road-wheel angle per m/s2 of lateral acceleration.
    """
    mass: float
    yaw_inertia: float
    wheelbase: float
    cg_to_front_axle: float
    cg_height: float
    track_front: float
    track_rear: float
    steering_ratio: float
    rolling_radius: float
    torque_per_bar_front: float
    torque_per_bar_rear: float
    max_pressure_bar: float
    understeer_gradient: float
    cornering_stiffness_front: float
    cornering_stiffness_rear: float
    source: str = ""
    # the actuators' models ([hcu] + [brakes], [motors]): the allocation's bounds and rates
    actuators: tuple[ActuatorModel, ...] = ()
    # the HCU's pressure rate limits ([hcu]), bar/s: the brakes-only allocation's rate bounds
    build_rate_bar_per_s: float = math.nan
    release_rate_bar_per_s: float = math.nan

    # The derived values below are asked for several times per controller step; the params are
    # frozen, so each is computed once (the same expression) and kept in the instance.
    @cached_property
    def has_motors(self) -> bool:
        """The car has electric machines the gateway commands (0x3A1)."""
        return any(m.kind == "motor" for m in self.actuators)

    def brake_model(self, wheel: int) -> ActuatorModel | None:
        return next((m for m in self.actuators if m.kind == "brake" and m.wheel == wheel), None)

    @cached_property
    def cg_to_rear_axle(self) -> float:
        return self.wheelbase - self.cg_to_front_axle

    @cached_property
    def torque_per_bar(self) -> tuple[float, float, float, float]:
        """Brake torque gain per wheel, FL FR RL RR, N m/bar."""
        f, r = self.torque_per_bar_front, self.torque_per_bar_rear
        return (f, f, r, r)

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> "ControllerVehicleParams":
        """Load from a vehicle TOML; default: the packaged sim_plant/vehicles/suv_thesis.toml."""
        if path is None:
            res = resources.files("sim_plant.vehicles") / DEFAULT_VEHICLE_FILE
            text = res.read_text(encoding="utf-8")
            name = f"sim_plant.vehicles/{DEFAULT_VEHICLE_FILE}"
        else:
            p = Path(path)
            text = p.read_text(encoding="utf-8")
            name = str(p)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:   # name the file: the parser's message does not
            raise VehicleFileError(f"{name}: not valid TOML: {err}") from None
        return cls.from_mapping(data, source=name)

    @classmethod
    def from_mapping(cls, data: dict, source: str = "<mapping>") -> "ControllerVehicleParams":
        values: dict[str, float] = {}
        missing = []
        for section, key, attr, positive in _KEYS:
            sec = data.get(section)
            if not isinstance(sec, dict) or key not in sec:
                missing.append(f"[{section}] {key}")
                continue
            v = sec[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise VehicleFileError(f"{source}: [{section}] {key} = {v!r} is not a finite number")
            if positive and v <= 0:
                raise VehicleFileError(f"{source}: [{section}] {key} = {v!r} must be > 0")
            values[attr] = float(v)
        if missing:
            raise VehicleFileError(f"{source}: missing key(s) the controller needs: "
                                   + ", ".join(missing))
        if not 0 < values["cg_to_front_axle"] < values["wheelbase"]:
            raise VehicleFileError(f"{source}: [body] cg_to_front_axle must lie inside the wheelbase")
        actuators = actuator_models(data, source)      # checks [hcu]'s rates too
        return cls(**values, source=source, actuators=actuators,
                   build_rate_bar_per_s=float(data["hcu"]["build_rate_bar_per_s"]),
                   release_rate_bar_per_s=float(data["hcu"]["release_rate_bar_per_s"]))
