"""The ESC controllers: none, yaw-rate (conventional), lateral-force (the thesis'), combined.

All active controllers share one skeleton (_EscBase): input screening (declared inputs
only) -> speed and reference -> the controller's law (_law) -> entry/exit state machine ->
yaw-moment demand -> control allocation -> rate-limited pressures. They differ only in
their law and in what they read:

* `YawRateEsc`: production signals only. PI on the yaw-rate error; the allocation's tyre
  bounds from normal loads estimated from the accelerations (quasi-static load transfer).
* `LateralForceEsc`: P feedback of the measured front-axle lateral force against the force
  the driver's intended motion needs. No yaw-rate signal at all.
* `CombinedEsc`: the yaw-rate channel plus an axle-force channel (the project's first
  "lateral-force" ESC, kept under the name that says what it is).

Laws, gains and where each number comes from: docs/algorithms.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from types import MappingProxyType
from typing import NamedTuple

from rcp_gateway.wire.codec import Algorithm, ControlMode, SteerState

from .allocation import (AllocationConfig, BlendedAllocator, BlendingConfig, ControlAllocator,
                         effectiveness)
from .interface import (PASSIVE_COMMAND, ZERO_TORQUE, EscCommand, EscInputs, command,
                        passive_command, screen_inputs)
from .reference import (G, ForceReference, ReferenceConfig, ReferenceModel, SideslipEstimator,
                        SpeedEstimator)
from .vehicle import ControllerVehicleParams

DEG = math.pi / 180.0
_PASSIVE, _PRESSURE_CONTROL = ControlMode.PASSIVE, ControlMode.PRESSURE_CONTROL
_NEUTRAL, _UNDERSTEER = SteerState.NEUTRAL, SteerState.UNDERSTEER
_tuple_new = tuple.__new__       # what Law(...) does, without its Python-level __new__


@dataclass(frozen=True)
class EntryGains:
    """Entry/exit timing every active controller has. SI: s, m/s, N m."""
    confirm_time: float = 0.010          # s the entry condition must hold (two cycles at 200 Hz)
    min_on_time: float = 0.20            # s an intervention lasts at least (no chatter)
    min_speed: float = 5.0               # m/s: no intervention below (18 km/h)
    max_yaw_moment: float = 15000.0      # N m: demand clamp (beyond any brake can give)
    understeer_factor: float = 1.5       # understeer thresholds are this much wider
    friction: float = 1.0                # mu assumed by the reference and the tyre bound
    turn_in_guard: float = 1.0           # no entry within this many yaw response times after a
                                         # steer from straight driving (0: off; see docs)
    straight_band: float = 5.0 * DEG     # rad, steering wheel: "straight" (FMVSS 126's BOS threshold)
    straight_hold: float = 0.5           # s the steering must stay in the band to count as straight


@dataclass(frozen=True)
class YawRateGains(EntryGains):
    """Gains of the yaw-rate channel (yaw-rate and combined ESC). SI: rad/s, N m, s."""
    response_time: float = 0.15          # s: kp = Izz / response_time unless kp is given
    kp: float | None = None              # N m per rad/s of yaw-rate error (beyond the deadband)
    integral_time: float = 0.5           # s: ki = kp / integral_time (0 = P only)
    tracking_time: float = 0.1           # s: back-calculation time constant (anti-windup)
    error_base: float = 3.0 * DEG        # rad/s: entry threshold at and above speed_knee
    error_ref_fraction: float = 0.10     # + this share of |yaw_rate_ref| (reference-model error)
    speed_knee: float = 15.0             # m/s: below, the threshold keeps vx * error constant
    exit_fraction: float = 0.5           # exit threshold = exit_fraction * entry threshold
    sideslip_gain: float = 0.0           # N m per rad of sideslip beyond sideslip_threshold
    sideslip_threshold: float = 5.0 * DEG
    yaw_rate_sensor_lag: float = 0.020   # s: the gyro's response (filter + delay + sampling), the
                                         # reference is compared through the same lag

    def kp_for(self, vehicle: ControllerVehicleParams) -> float:
        return self.kp if self.kp is not None else vehicle.yaw_inertia / self.response_time


@dataclass(frozen=True)
class ForceGains:
    """The hub-bearing force measurement as the force laws see it."""
    force_error_per_wheel: float = 700.0 # N: hub-bearing Fy accuracy, +-5 % FS (thesis Table 1.4)
    force_deadband_factor: float = 1.0   # axle deadband = factor * 2 * force_error_per_wheel
    force_filter_time: float = 0.010     # s: first-order filter on the measured forces
    force_sensor_lag: float = 0.010      # s: hub-bearing response as a first-order lag (30 ms to 95 %)
    force_exit_fraction: float = 0.5


@dataclass(frozen=True)
class LateralForceGains(ForceGains, EntryGains):
    """The thesis' controller: one P gain on the front-axle lateral-force error."""
    force_gain: float = 1.0              # K, dimensionless: the one P gain (scaled by study equal-brake)
    front_force_weight: float = 2.0      # the front axle's error counts as w_f a e_f ...
    rear_force_weight: float = 1.0       # ... the rear's as b e_r (yaw-moment levers)
    exit_on_expected: bool = False       # also exit when the unexplained errors are quiet
    turn_in_guard: float = 0.0           # off: its entry gate carries the car's transient; with the
                                         # guard it no longer passes at 270 deg (docs/algorithms.md)
    expected_front_limit: float = 0.85   # the entry model's axle force limits, shares of mu g x axle load
    expected_rear_limit: float = math.inf    # the intended motion's rear never slides (inf: linear);
                                             # at 0.95 the model car slid with the real one (docs)
    # m: the entry model's effective axle relaxation lengths, sigma C_eff / C_tyre (docs/algorithms.md):
    # 565 mm (thesis CarSim tyre sheet) x 87.8 / 138.5 kN/rad front, x 127.2 / 130.8 rear ([esc]
    # stiffness referred to the kinematic steer over the tyre-level one, `sim-plant characterize`,
    # docs/plant.md). 0: the reference's tyre-lagged steering and no rear relaxation (the old model).
    expected_front_relaxation: float = 0.358
    expected_rear_relaxation: float = 0.549
    front_excess_at_bound: bool = True       # a front excess enters only beyond the front bound or
                                             # against the rear (docs/algorithms.md); False: always
    expected_steer_scale: bool = True        # the entry model's steering scaled by K_us(calibrated)/K_us(model)


@dataclass(frozen=True)
class CombinedGains(ForceGains, YawRateGains):
    """Yaw-rate channel (inherited) plus the axle-force channels."""
    moment_gain: float = 0.8             # dimensionless: share of the tyre-moment deficit to fill


class NoEsc:
    """No ESC: always passive (the baseline of every comparison)."""
    name = "none"
    algorithm = Algorithm.NONE
    required_inputs: frozenset[str] = frozenset()
    optional_inputs: frozenset[str] = frozenset()

    def step(self, inputs: EscInputs, dt: float) -> EscCommand:
        return PASSIVE_COMMAND

    def reset(self) -> None:
        pass


def _dz(x: float, width: float) -> float:
    """Deadzone: 0 inside +-width, continuous outside."""
    if x > width:
        return x - width
    if x < -width:
        return x + width
    return 0.0


class Law(NamedTuple):
    """What a controller's law says this cycle (the skeleton does the rest)."""
    moment: float                  # N m, unsaturated yaw-moment demand while intervening
    want: bool                     # entry condition
    quiet: bool                    # exit condition (after the minimum on-time)
    trigger: float                 # what an entry now would be started by (1 yaw rate, 2 forces)
    turn: float                    # sign source of the turn the car is in (steer-state decision)
    small: float                   # |turn| below this: the intended turn (r_ref) decides
    normal_force: tuple | None     # N per wheel for the tyre bound (measured or estimated)
    lateral_force: tuple | None    # N per wheel for the friction circle
    urgency: float                 # rad/s: yaw-rate error for the allocation's brake weight
    diagnostics: dict


class _EscBase:
    name = "base"
    algorithm = Algorithm.NONE
    required_inputs: frozenset[str] = frozenset()
    optional_inputs: frozenset[str] = frozenset()
    gains_type: type = EntryGains

    def __init__(self, vehicle: ControllerVehicleParams, gains=None, allocation: str = "qp",
                 allocation_config: AllocationConfig | None = None,
                 blending_config: BlendingConfig | None = None, **gain_overrides):
        names = {f.name for f in fields(self.gains_type)}
        unknown = set(gain_overrides) - names
        if unknown:
            raise TypeError(f"{self.name}: unknown option(s) {sorted(unknown)}; gains are "
                            f"{sorted(names)}")
        g = gains if gains is not None else self.gains_type()
        self.gains = replace(g, **gain_overrides)
        self.vehicle = vehicle
        acfg = allocation_config or AllocationConfig()
        self.allocator = ControlAllocator(vehicle, replace(acfg, method=allocation,
                                                           friction=self.gains.friction))
        # A car with electric machines: brakes + machines blended (SAE 2013-01-0712, issue 16);
        # built at the first step, whose dt is the sample time its actuator models run at.
        self.blending_config = blending_config or BlendingConfig()
        self.blender: BlendedAllocator | None = None
        self._release_plan: tuple | None = None    # (blender.actuators, wheel of each or None)
        a, b = vehicle.cg_to_front_axle, vehicle.cg_to_rear_axle   # yaw_response_time's denominator
        self._yaw_den = a * a * vehicle.cornering_stiffness_front + b * b * vehicle.cornering_stiffness_rear
        rcfg = ReferenceConfig(friction=self.gains.friction)
        self._speed = SpeedEstimator(rcfg)
        self._ref = ReferenceModel(vehicle, rcfg)
        self._setup_law()
        self.reset()

    def _setup_law(self) -> None:
        pass

    # -- state ----------------------------------------------------------------
    def reset(self) -> None:
        self.allocator.reset()
        if self.blender is not None:
            self.blender.reset()
            self._blend_state = self.blender.initial_state()
        self._motor = ZERO_TORQUE
        self._speed.reset()
        self._ref.reset()
        self._active = False
        self._confirm = 0.0
        self._on_time = 0.0
        self._pressure = _RELEASED
        self._trigger = 0.0
        self._straight = 0.0              # s the steering has been inside the straight band
        self._since_turn_in = math.inf    # s since it left the band after straight driving
        self._reset_law()

    def _reset_law(self) -> None:
        pass

    # -- calibration while running (rcp_gateway.xcp) ---------------------------------------
    def calibration(self) -> dict:
        """The calibration dataclasses of this controller by group: what retune() accepts."""
        return {"gains": self.gains, "allocation": self.allocator.cfg}

    def _blender(self, dt: float) -> BlendedAllocator | None:
        if self.blender is None and self.vehicle.has_motors:
            self.blender = BlendedAllocator(self.vehicle, None, dt, self.blending_config)
            self._blend_state = self.blender.initial_state()
        return self.blender

    def retune(self, gains=None, allocation=None) -> None:
        """Replace the gains and/or the allocation config between two steps: a calibration
        write. The intervention state, the integral, the pressures, the speed and reference
        estimators and the solver's warm start are kept; the law's derived values (kp, ki,
        force filters: _setup_law) are rebuilt from the new gains, so those filters restart."""
        if gains is not None:
            if not isinstance(gains, self.gains_type):
                raise TypeError(f"{self.name}: gains must be {self.gains_type.__name__}, got {type(gains).__name__}")
            self.gains = gains
            for part in (self._speed, self._ref):
                part.cfg = replace(part.cfg, friction=gains.friction)
            self._setup_law()
        acfg = allocation if allocation is not None else self.allocator.cfg
        self.allocator.cfg = self.allocator.resolved(
            replace(acfg, method=self.allocator.cfg.method, friction=self.gains.friction))

    def _on_entry_or_exit(self) -> None:
        """Called when an intervention starts or ends (integral reset)."""

    def _after_allocation(self, demand: float, unsat: float, dt: float) -> None:
        """Called after each allocation while intervening (anti-windup)."""

    # -- helpers ----------------------------------------------------------------
    def yaw_response_time(self, vx: float) -> float:
        """Time constant of the single-track yaw response, Izz vx / (a^2 Cf + b^2 Cr) (s): how
        long the car needs to answer a steer (0.15 s at 80 km/h for the thesis SUV)."""
        v = self.vehicle
        a, b = v.cg_to_front_axle, v.cg_to_rear_axle
        return v.yaw_inertia * vx / (a * a * v.cornering_stiffness_front + b * b * v.cornering_stiffness_rear)

    def _turn_in(self, steering: float, vx: float, dt: float) -> bool:
        """True while a steer from straight driving is younger than the car's yaw response:
        then any model error is the model's missing lag, not instability (docs/algorithms.md)."""
        g = self.gains
        if abs(steering) < g.straight_band:
            self._straight += dt
            if self._straight >= g.straight_hold - 1e-12:
                self._since_turn_in = 0.0       # armed: the next steer out of the band is a turn-in
            return False
        self._straight = 0.0
        self._since_turn_in += dt
        return self._since_turn_in < g.turn_in_guard * self.yaw_response_time(vx)

    @staticmethod
    def _classify(demand: float, turn: float, r_ref: float, small: float) -> SteerState:
        """Demand against the car's turn -> oversteer (it rotates too much); along it ->
        understeer (too little). With the car not yet turning, the intended turn decides."""
        if demand == 0.0:
            return SteerState.NEUTRAL
        turn = turn if abs(turn) > small else r_ref
        if turn == 0.0:
            return SteerState.OVERSTEER
        return SteerState.UNDERSTEER if demand * turn > 0 else SteerState.OVERSTEER

    def _moment_capacity(self, sign: float, delta: float, steer_state: SteerState,
                         fz, fy) -> float:
        """Largest |Mz| the brakes can give in direction `sign` (position limits, tyre bound,
        no rate limit): the saturation the back-calculation unwinds against."""
        up = self.allocator._static_upper(steer_state, fz, fy)  # static_upper()'s list, not its array
        eff = _yaw_row(self.vehicle, delta)        # effectiveness(self.vehicle, delta)[2].tolist()
        # Plain floats (numpy's scalars cost more than the work): sum(max(0, sign e) u) summed
        # left to right from 0.0, as sum() did over the numpy scalars: the same roundings.
        cap = 0.0
        for e, u in zip(eff, up):
            se = sign * e
            cap += (se if se > 0.0 else 0.0) * u           # max(0.0, se) * u
        return float(cap)

    # -- the step -----------------------------------------------------------------
    def step(self, inputs: EscInputs, dt: float) -> EscCommand:
        fault, usable = screen_inputs(inputs, self.required_inputs, dt, self.optional_inputs)
        if fault is not None:
            # Passive at once (the HCU then passes driver pressure); start clean afterwards.
            self.reset()
            return passive_command(fault)
        g, v = self.gains, self.vehicle
        vx = self._speed.update(inputs.wheel_speed, dt)
        steering = inputs.steering_wheel_angle
        delta = steering / v.steering_ratio
        ref = self._ref.update(delta, vx, dt)
        law = self._law(inputs, usable, delta, vx, ref, dt)

        speed_ok = vx >= g.min_speed
        # _turn_in(steering, vx, dt) written out (yaw_response_time's denominator kept)
        if abs(steering) < g.straight_band:
            self._straight += dt
            if self._straight >= g.straight_hold - 1e-12:
                self._since_turn_in = 0.0       # armed: the next steer out of the band is a turn-in
            turn_in = False
        else:
            self._straight = 0.0
            self._since_turn_in += dt
            turn_in = self._since_turn_in < g.turn_in_guard * (v.yaw_inertia * vx / self._yaw_den)
        want = speed_ok and law.want and not turn_in
        if not self._active:
            self._confirm = self._confirm + dt if want else 0.0
            if self._confirm >= g.confirm_time - 1e-12:
                self._trigger = law.trigger       # for the intervention record
                self._active = True
                self._on_time = 0.0
                self._on_entry_or_exit()
        else:
            self._on_time += dt
            if not speed_ok or (law.quiet and self._on_time >= g.min_on_time - 1e-12):
                self._trigger = 0.0
                self._active = False
                self._confirm = 0.0
                self._on_entry_or_exit()

        demand = 0.0
        realised = 0.0
        steer_state = SteerState.NEUTRAL
        iters = 0
        blender = self._blender(dt) if self.vehicle.has_motors else None
        motor = ZERO_TORQUE
        if self._active:
            unsat = law.moment
            steer_state = self._classify(unsat, law.turn, ref.yaw_rate_ref, law.small)
            fz, fy = law.normal_force, law.lateral_force
            if unsat != 0.0:
                sign = math.copysign(1.0, unsat)
                cap = (blender.moment_capacity(sign, delta) if blender is not None else
                       self._moment_capacity(sign, delta, steer_state, fz, fy))
                cap = min(cap, g.max_yaw_moment)
                demand = min(max(unsat, -cap), cap)
            if blender is not None:
                # brakes + machines over one QP, bounds around each actuator's predicted state
                res, self._blend_state = blender.step(self._blend_state, demand, delta, law.urgency)
                pressure = tuple(t / k for t, k in zip(res.brake_torque, v.torque_per_bar))
                motor = res.motor_torque
                realised = res.realised[2]
            else:
                res = self.allocator.allocate(demand, delta, self._pressure, dt, steer_state,
                                              yaw_rate_error=law.urgency, normal_force=fz,
                                              lateral_force=fy)
                pressure = res.pressure_bar
                realised = res.yaw_moment
                iters = res.iterations
            self._after_allocation(demand, unsat, dt)
        else:
            rel = self.allocator.cfg.release_rate_bar_per_s * dt
            pressure = self._pressure
            if pressure is _RELEASED and not rel < 0.0 and not v.max_pressure_bar < 0.0:
                # Released already: 0.0 - rel is no more than 0 (or NaN), max(0.0, .) 0.0, and
                # _clamp4 keeps 0.0 below a p_max that is not negative: the same four zeros
                pressure = _RELEASED
            else:
                p0, p1, p2, p3 = pressure
                p0, p1, p2, p3 = p0 - rel, p1 - rel, p2 - rel, p3 - rel
                # max(0.0, p) written out (what builtin max does: the later one only if greater)
                pressure = (p0 if p0 > 0.0 else 0.0, p1 if p1 > 0.0 else 0.0,
                            p2 if p2 > 0.0 else 0.0, p3 if p3 > 0.0 else 0.0)
        if pressure is not _RELEASED:
            pressure = _clamp4(pressure, v.max_pressure_bar)
            if pressure == _RELEASED and _positive_zeros(pressure):
                pressure = _RELEASED
        self._pressure = pressure
        if blender is not None and not self._active:
            # no intervention: the machines go to zero torque at once (their own rate limit
            # ramps them), the brakes release; the allocator's model follows what was sent
            # (each brake's wheel decided once per set of actuators: None for a machine)
            plan = self._release_plan
            if plan is None or plan[0] is not blender.actuators:
                plan = self._release_plan = (blender.actuators, tuple(
                    m.wheel if m.kind == "brake" else None for m in blender.actuators))
            tpb = v.torque_per_bar
            self._blend_state = blender.advance(self._blend_state, [
                pressure[w] * tpb[w] if w is not None else 0.0 for w in plan[1]])
        self._motor = motor
        p0, p1, p2, p3 = pressure
        m0, m1, m2, m3 = motor
        commanding = (p0 > 0.0 or p1 > 0.0 or p2 > 0.0 or p3 > 0.0
                      or m0 != 0.0 or m1 != 0.0 or m2 != 0.0 or m3 != 0.0)
        diag = {
            "speed": vx, "road_wheel_angle": delta,
            "yaw_rate_ref": ref.yaw_rate_ref, "yaw_rate_ref_linear": ref.yaw_rate_linear,
            "yaw_rate_limit": ref.yaw_rate_limit, "yaw_accel_ref": ref.yaw_accel_ref,
            "sideslip_ref": ref.sideslip_ref, "sideslip_limit": ref.sideslip_limit,
            "yaw_moment_realised": realised,
            "intervention": 1.0 if self._active else 0.0, "allocation_iterations": float(iters),
            "turn_in_guard": 1.0 if turn_in else 0.0,
            "trigger": self._trigger,
            **law.diagnostics,           # diag.update(law.diagnostics), without the call
        }
        if not commanding and not self._active:
            return command((0.0, 0.0, 0.0, 0.0), _PASSIVE, False, _NEUTRAL, 0.0, None,
                           MappingProxyType(diag))
        return command(pressure, _PRESSURE_CONTROL, True, steer_state, demand, None,
                       MappingProxyType(diag), motor)

    def _law(self, inputs, usable, delta, vx, ref, dt) -> Law:
        raise NotImplementedError


_RELEASED = (0.0, 0.0, 0.0, 0.0)     # the pressures of a controller that has released (this object)


def _positive_zeros(p) -> bool:
    """All four are +0.0 (== 0.0 holds for -0.0 too)."""
    return all(math.copysign(1.0, x) > 0.0 for x in p)


_yaw_row_constants: tuple | None = None


def _yaw_row(vehicle: ControllerVehicleParams, steer_angle: float) -> tuple[float, float, float, float]:
    """effectiveness(vehicle, steer_angle)[2].tolist(): the yaw moment per bar at each wheel, the
    same expressions as allocation._effectiveness's third row (rear steer angle 0.0), in plain
    floats without building the 3x4 array (the allocation builds its own; tests/test_perf_ctrl.py
    holds this to effectiveness() bit for bit). The sign of a zero angle cannot show here (it
    only meets the front lever's a * sin, added to a track term that is not zero)."""
    global _yaw_row_constants
    c = _yaw_row_constants
    if c is None or c[0] is not vehicle:
        v = vehicle
        a, b = v.cg_to_front_axle, v.cg_to_rear_axle
        hf, hr = 0.5 * v.track_front, 0.5 * v.track_rear
        gf = v.torque_per_bar_front / v.rolling_radius
        gr = v.torque_per_bar_rear / v.rolling_radius
        cr, sr = math.cos(0.0), math.sin(0.0)
        c = _yaw_row_constants = (v, a, hf, gf, -gf, gr * (hr * cr + b * sr), -gr * (hr * cr - b * sr))
    _, a, hf, gf, ngf, rear_left, rear_right = c
    cf, sf = math.cos(steer_angle), math.sin(steer_angle)
    return (gf * (hf * cf - a * sf), ngf * (hf * cf + a * sf), rear_left, rear_right)


def _clamp4(pressure, pmax: float) -> tuple[float, float, float, float]:
    """min(max(float(p), 0.0), pmax) of each of the four pressures, written out: builtin max and
    min keep the first argument unless the second is greater / smaller, so do these (NaN, -0.0
    and all); a plain float comes out whatever came in (numpy scalars from the allocation)."""
    p0, p1, p2, p3 = pressure
    p0, p1, p2, p3 = float(p0), float(p1), float(p2), float(p3)
    p0 = 0.0 if 0.0 > p0 else p0
    p1 = 0.0 if 0.0 > p1 else p1
    p2 = 0.0 if 0.0 > p2 else p2
    p3 = 0.0 if 0.0 > p3 else p3
    return (pmax if pmax < p0 else p0, pmax if pmax < p1 else p1,
            pmax if pmax < p2 else p2, pmax if pmax < p3 else p3)


def _first_order(state: float, target: float, dt: float, tau: float) -> float:
    """One step of a first-order lag (tau <= 0: no lag)."""
    return state + (dt / (tau + dt)) * (target - state) if tau > 0 else target


def estimated_normal_loads(vehicle: ControllerVehicleParams, longitudinal_accel: float,
                           lateral_accel: float) -> tuple[float, float, float, float]:
    """Wheel normal loads FL FR RL RR (N) from the accelerations: quasi-static load transfer.

    Static axle loads from the CG position; longitudinal transfer m ax h / L (braking, ax < 0,
    loads the front); lateral transfer m ay h / track per axle, split between the axles in
    the ratio of their static loads (ours: the calibration has no roll-stiffness split).
    A wheel never carries less than zero.
    """
    c = _load_constants
    if c is None or c[0] is not vehicle:
        c = _load_constants_of(vehicle)
    _, m, h, L, static_front, static_rear, b_L, a_L, track_front, track_rear = c
    mah_L = m * longitudinal_accel * h / L
    front = static_front - mah_L
    rear = static_rear + mah_L
    lat = m * lateral_accel * h                     # > 0 in a left turn: the right wheels gain
    d_f = lat * b_L / track_front
    d_r = lat * a_L / track_rear
    fl, fr, rl, rr = 0.5 * front - d_f, 0.5 * front + d_f, 0.5 * rear - d_r, 0.5 * rear + d_r
    # max(x, 0.0) written out (the second only if greater, as builtin max)
    return (0.0 if 0.0 > fl else fl, 0.0 if 0.0 > fr else fr,
            0.0 if 0.0 > rl else rl, 0.0 if 0.0 > rr else rr)


_load_constants: tuple | None = None


def _load_constants_of(vehicle: ControllerVehicleParams) -> tuple:
    """estimated_normal_loads()' terms of the vehicle alone (kept for the last vehicle, a frozen
    one): the static axle loads m G b / L and m G a / L, b / L and a / L, the same expressions."""
    global _load_constants
    v = vehicle
    m, h, L = v.mass, v.cg_height, v.wheelbase
    a, b = v.cg_to_front_axle, v.cg_to_rear_axle
    _load_constants = (v, m, h, L, m * G * b / L, m * G * a / L, b / L, a / L,
                       v.track_front, v.track_rear)
    return _load_constants


class _YawRateChannel(_EscBase):
    """PI on the yaw-rate error beyond a deadband, with back-calculation anti-windup."""
    gains_type = YawRateGains

    def _setup_law(self) -> None:
        self.kp = self.gains.kp_for(self.vehicle)
        self.ki = self.kp / self.gains.integral_time if self.gains.integral_time > 0 else 0.0
        self._beta = SideslipEstimator(ReferenceConfig(friction=self.gains.friction))

    def _reset_law(self) -> None:
        self._beta.reset()
        self._integral = 0.0
        self._r_ref_seen: float | None = None   # reference through the gyro's lag
        self._e_dz = 0.0

    def _on_entry_or_exit(self) -> None:
        self._integral = 0.0

    def _after_allocation(self, demand: float, unsat: float, dt: float) -> None:
        # PI with back-calculation: the integral unwinds by the saturation it caused.
        self._integral += dt * (self.ki * self._e_dz + (demand - unsat) / self.gains.tracking_time)

    def _thresholds(self, vx: float, r_ref: float, understeer: bool) -> tuple[float, float]:
        g = self.gains
        # max(1.0, g.speed_knee / max(vx, 0.1)), as builtin max decides (the second only if greater)
        knee = g.speed_knee / (0.1 if 0.1 > vx else vx)
        enter = g.error_base * (knee if knee > 1.0 else 1.0) + g.error_ref_fraction * abs(r_ref)
        if understeer:
            enter *= g.understeer_factor
        return enter, g.exit_fraction * enter

    def _yaw_channel(self, inputs, usable, vx, ref, dt):
        """(moment, wants entry, is quiet, yaw-rate error, diagnostics)."""
        g = self.gains
        r = inputs.yaw_rate
        # Compare like with like: the gyro reports the body's yaw rate through its filter and
        # delay, so the reference passes the same lag (else every quick steer is an error).
        # (_first_order written out)
        seen, target = self._r_ref_seen, ref.yaw_rate_ref
        if seen is None:
            r_ref = target
        else:
            tau = g.yaw_rate_sensor_lag
            r_ref = seen + (dt / (tau + dt)) * (target - seen) if tau > 0 else target
        self._r_ref_seen = r_ref
        e = r_ref - r
        beta = (self._beta.update(inputs.lateral_accel, r, vx, dt)
                if "lateral_accel" in usable else 0.0)
        # _classify(e, r, r_ref, g.error_base) == UNDERSTEER: e != 0 and, the turn being r
        # unless |r| <= error_base (then r_ref), turn != 0 and e * turn > 0; e * turn > 0 alone
        # says the same (it is false for e == 0 or turn == 0, NaN and inf included)
        turn = r if abs(r) > g.error_base else r_ref
        # _thresholds(vx, r_ref, understeer) written out
        knee = g.speed_knee / (0.1 if 0.1 > vx else vx)
        enter = g.error_base * (knee if knee > 1.0 else 1.0) + g.error_ref_fraction * abs(r_ref)
        if e * turn > 0:
            enter *= g.understeer_factor
        exit_ = g.exit_fraction * enter
        # _dz(e, exit_) and _dz(beta, threshold) written out
        e_dz = e - exit_ if e > exit_ else (e + exit_ if e < -exit_ else 0.0)
        self._e_dz = e_dz
        # Sideslip beyond the threshold (off by default): beta < 0 in a sliding left turn (the
        # rear swings out), which needs a clockwise (negative) moment: same sign as beta.
        w = g.sideslip_threshold
        m = self.kp * e_dz + g.sideslip_gain * (beta - w if beta > w else (beta + w if beta < -w else 0.0))
        diag = {"yaw_rate_error": e, "yaw_rate_ref_seen": r_ref, "sideslip_estimate": beta,
                "entry_threshold": enter, "exit_threshold": exit_,
                "yaw_moment_yaw_rate": m, "integral": self._integral}
        return m, abs(e) > enter, abs(e) < exit_, e, diag


class YawRateEsc(_YawRateChannel):
    """Conventional production ESC: PI on the yaw-rate error against the bicycle-model
    reference; only production signals. The allocation's tyre bound comes from normal loads
    estimated from the accelerations and the assumed friction (no hub-bearing forces)."""
    name = "yaw-rate"
    algorithm = Algorithm.YAW_RATE
    required_inputs = frozenset({"steering_wheel_angle", "yaw_rate", "wheel_speed"})
    optional_inputs = frozenset({"lateral_accel", "longitudinal_accel"})

    def _reset_law(self) -> None:
        super()._reset_law()
        self._vx_prev: float | None = None

    def _law(self, inputs, usable, delta, vx, ref, dt) -> Law:
        m, want, quiet, e, diag = self._yaw_channel(inputs, usable, vx, ref, dt)
        # Accelerometer if on the bus; else quasi-static stand-ins from what every ESC has:
        # ax from the speed estimate's rate, ay = vx r.
        dvx = 0.0 if self._vx_prev is None else (vx - self._vx_prev) / dt
        self._vx_prev = vx
        ax = inputs.longitudinal_accel if "longitudinal_accel" in usable else dvx
        ay = inputs.lateral_accel if "lateral_accel" in usable else vx * inputs.yaw_rate
        fz = estimated_normal_loads(self.vehicle, ax, ay)
        # Each tyre's side force in use, quasi-statically: its share of the load times ay/g.
        f0, f1, f2, f3 = fz
        fy = (f0 * ay / G, f1 * ay / G, f2 * ay / G, f3 * ay / G)
        diag["normal_force_estimate_fl"] = f0
        diag["normal_force_estimate_fr"] = f1
        diag["normal_force_estimate_rl"] = f2
        diag["normal_force_estimate_rr"] = f3
        return _tuple_new(Law, (m + self._integral, want, quiet, 1.0, inputs.yaw_rate,
                                self.gains.error_base, fz, fy, e, diag))


class _Lagged:
    """A required-force pair through the measurement's lags (hub sensor, then our filter):
    compare like with like, or every quick steer would look like a shortfall."""

    def __init__(self, gains: ForceGains):
        self.g = gains
        self.q: list[float] | None = None

    def reset(self) -> None:
        self.q = None

    def update(self, f_req: float, r_req: float, dt: float) -> tuple[float, float]:
        q = self.q
        if q is None:
            self.q = [f_req, r_req, f_req, r_req]
            return f_req, r_req
        # _first_order written out: its gain dt / (tau + dt) once per lag (the same value); the
        # new values kept in locals as well as in q (what the two stages and the return read)
        g = self.g
        tau = g.force_sensor_lag
        if tau > 0:
            k = dt / (tau + dt)
            q0 = q[0] = q[0] + k * (f_req - q[0])
            q1 = q[1] = q[1] + k * (r_req - q[1])
        else:
            q[0], q[1] = q0, q1 = f_req, r_req
        tau = g.force_filter_time
        if tau > 0:
            k = dt / (tau + dt)
            q2 = q[2] = q[2] + k * (q0 - q[2])
            q3 = q[3] = q[3] + k * (q1 - q[3])
            return q2, q3
        q[2], q[3] = q0, q1
        return q0, q1


class _ForceMeasurement:
    """Axle lateral forces from the hub bearings (vehicle frame, filtered)."""

    def __init__(self, vehicle: ControllerVehicleParams, gains: ForceGains):
        self.v, self.g = vehicle, gains
        self.reset()

    def reset(self) -> None:
        self.front: float | None = None
        self.rear = 0.0

    def update(self, inputs, usable, delta, dt) -> tuple[float, float]:
        fy = inputs.lateral_force
        fx = inputs.longitudinal_force if "longitudinal_force" in usable else (0.0,) * 4
        c, s = math.cos(delta), math.sin(delta)
        # Wheel frame -> vehicle frame: the front wheels are turned by delta.
        front = (fy[0] + fy[1]) * c + (fx[0] + fx[1]) * s
        rear = fy[2] + fy[3]
        last = self.front
        if last is not None:
            tau = self.g.force_filter_time       # _first_order written out, one gain for both
            if tau > 0:
                k = dt / (tau + dt)
                front = last + k * (front - last)
                rear = self.rear + k * (rear - self.rear)
        self.front, self.rear = front, rear
        return front, rear

    @property
    def band(self) -> float:
        return self.g.force_deadband_factor * 2.0 * self.g.force_error_per_wheel


def single_track_balance(vehicle: ControllerVehicleParams, vx: float, ref) -> tuple[float, float]:
    """Axle forces the reference motion needs with zero sideslip (reference.md sec. 5)."""
    v = vehicle
    m, iz, a, b, L = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    return ((m * b * vx * ref.yaw_rate_ref + iz * ref.yaw_accel_ref) / L,
            (m * a * vx * ref.yaw_rate_ref - iz * ref.yaw_accel_ref) / L)


def quasi_static_share(vehicle: ControllerVehicleParams, vx: float, ref) -> tuple[float, float]:
    """The axles' shares of the reference's centripetal force m vx r_ref (static axle loads)."""
    v = vehicle
    c = v.mass * vx * ref.yaw_rate_ref / v.wheelbase
    return c * v.cg_to_rear_axle, c * v.cg_to_front_axle


def _hub_bounds(inputs, usable):
    """Tyre-bound inputs from the hub bearings (None when not usable: no tyre bound)."""
    fz = inputs.normal_force if "normal_force" in usable else None
    return fz, inputs.lateral_force


class LateralForceEsc(_EscBase):
    """The thesis' wheel-lateral-force ESC: one loop, front-axle lateral force against the force
    the driver's intended motion needs (docs/algorithms.md, "Lateral-force ESC").

        e_f = Fyf_req - Fyf               (vehicle frame, through matched lags)
        M   = K a dz(e_f, band_exit)      while intervening

    e_f > 0 in a left turn: the front delivers less than the motion needs (understeer: brake
    the inner rear); e_f < 0: the front pushes more than the motion needs, the rear cannot
    hold it and the car over-rotates or slides (oversteer: brake the outer front, which also
    takes side force off that wheel). Reads no yaw rate and no acceleration.
    """
    name = "lateral-force"
    algorithm = Algorithm.LATERAL_FORCE
    required_inputs = frozenset({"steering_wheel_angle", "wheel_speed", "lateral_force"})
    optional_inputs = frozenset({"normal_force", "longitudinal_force"})
    gains_type = LateralForceGains

    def _setup_law(self) -> None:
        self._forces = _ForceMeasurement(self.vehicle, self.gains)
        self._required = _Lagged(self.gains)
        g = self.gains
        self._model = ForceReference(self.vehicle, self._ref.cfg, g.expected_front_limit,
                                     g.expected_rear_limit, g.expected_front_relaxation,
                                     g.expected_rear_relaxation, g.expected_steer_scale)
        self._expected = _Lagged(self.gains)

    def _reset_law(self) -> None:
        self._forces.reset()
        self._required.reset()
        self._model.reset()
        self._expected.reset()

    def _law(self, inputs, usable, delta, vx, ref, dt) -> Law:
        g, v = self.gains, self.vehicle
        fm = self._forces
        front, rear = fm.update(inputs, usable, delta, dt)
        fy, fg = inputs.lateral_force, fm.g
        c = v.mass * vx * ref.yaw_rate_ref / v.wheelbase    # quasi_static_share(v, vx, ref)
        f_req, r_req = c * v.cg_to_rear_axle, c * v.cg_to_front_axle
        fq, rq = self._required.update(f_req, r_req, dt)
        ef, er = fq - front, rq - rear
        # Entry: only what the intended motion's own transient does not explain (see docs).
        f_exp, r_exp = self._model.update(self._ref.delta_lagged if g.expected_front_relaxation <= 0
                                          else delta, vx, dt)
        fx_, rx_ = self._expected.update(f_exp, r_exp, dt)
        gf, gr = fx_ - front, rx_ - rear
        band = fg.force_deadband_factor * 2.0 * fg.force_error_per_wheel    # fm.band
        exit_band = g.force_exit_fraction * band
        # The front's turn: the sign of its force (the direction the tyres turn the car).
        # (_classify(gf, front, r_ref, band) == UNDERSTEER: gf * turn > 0, see _yaw_channel)
        understeer = gf * (front if abs(front) > band else ref.yaw_rate_ref) > 0
        enter = band * (g.understeer_factor if understeer else 1.0)
        a, b = v.cg_to_front_axle, v.cg_to_rear_axle
        # (_dz(ef, exit_band) and _dz(er, exit_band) written out)
        dz_f = ef - exit_band if ef > exit_band else (ef + exit_band if ef < -exit_band else 0.0)
        dz_r = er - exit_band if er > exit_band else (er + exit_band if er < -exit_band else 0.0)
        moment = g.force_gain * (g.front_force_weight * a * dz_f - g.rear_force_weight * b * dz_r)
        want_f = abs(gf) > enter
        if want_f and g.front_excess_at_bound and gf * front < 0.0:
            # The front delivers more than the stable car would. That is no instability while
            # the rear holds against it below the intended motion's own front bound (a turn-in:
            # the model's stiffness is the car's steady one, the car's roll-free axle is stiffer,
            # docs/algorithms.md); it is one beyond that bound (the driver asks more than a stable
            # car at the limit gives), or when the rear pushes the other way (a steering
            # reversal: both axles then turn the car the same way and nothing holds it).
            bound = g.expected_front_limit * self._ref.cfg.friction * G * v.mass * v.cg_to_rear_axle / v.wheelbase
            want_f = abs(front) > bound or (rear * front < 0.0 and abs(rear) > band)
        want = want_f or abs(gr) > band
        quiet = (abs(ef) < exit_band and abs(er) < exit_band) or (
            g.exit_on_expected and abs(gf) < exit_band and abs(gr) < exit_band)
        fz = inputs.normal_force if "normal_force" in usable else None   # _hub_bounds
        diag = {"front_force": front, "rear_force": rear,
                "front_force_required": f_req, "rear_force_required": r_req,
                "front_force_error": ef, "rear_force_error": er,
                "front_force_expected": f_exp, "rear_force_expected": r_exp,
                "front_force_unexplained": gf, "rear_force_unexplained": gr,
                "force_entry_threshold": enter, "force_exit_threshold": exit_band,
                "yaw_moment_force": moment}
        return _tuple_new(Law, (moment, want, quiet, 2.0, front, band, fz, fy, 0.0, diag))


class CombinedEsc(_YawRateChannel):
    """Yaw-rate channel plus axle lateral-force channels (the hybrid).

    The hub-bearing forces give the axle forces Fyf, Fyr as the tyres build them; the
    driver's intended motion needs Fyf_req, Fyr_req (reference.md sec. 5). A rear shortfall
    (oversteer) or front shortfall (understeer) beyond the sensors' error band demands the
    missing/excess tyre moment at once, before the body has rotated far enough for the
    yaw-rate error to cross its threshold; the yaw-rate PI does the rest.
    """
    name = "combined"
    algorithm = Algorithm.COMBINED
    required_inputs = frozenset({"steering_wheel_angle", "yaw_rate", "wheel_speed", "lateral_force"})
    optional_inputs = frozenset({"normal_force", "longitudinal_force", "lateral_accel"})
    gains_type = CombinedGains

    def _setup_law(self) -> None:
        super()._setup_law()
        self._forces = _ForceMeasurement(self.vehicle, self.gains)
        self._required = _Lagged(self.gains)

    def _reset_law(self) -> None:
        super()._reset_law()
        self._forces.reset()
        self._required.reset()

    def _law(self, inputs, usable, delta, vx, ref, dt) -> Law:
        g, v = self.gains, self.vehicle
        m_yaw, y_enter, y_quiet, e, diag = self._yaw_channel(inputs, usable, vx, ref, dt)
        fm = self._forces
        front, rear = fm.update(inputs, usable, delta, dt)
        # single_track_balance(v, vx, ref) written out
        m, iz, a, b, L = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
        r_ref, dr_ref = ref.yaw_rate_ref, ref.yaw_accel_ref
        f_req = (m * b * vx * r_ref + iz * dr_ref) / L
        r_req = (m * a * vx * r_ref - iz * dr_ref) / L
        fq, rq = self._required.update(f_req, r_req, dt)
        ef, er = fq - front, rq - rear
        fg = fm.g
        band = fg.force_deadband_factor * 2.0 * fg.force_error_per_wheel    # fm.band
        exit_band = g.force_exit_fraction * band
        # Missing front force is missing CCW moment a*ef; missing rear force is excess CCW
        # moment b*er. The brakes fill moment_gain of the net moment beyond the error band.
        # (_dz written out)
        m_enter = (a * (ef - band if ef > band else (ef + band if ef < -band else 0.0))
                   - b * (er - band if er > band else (er + band if er < -band else 0.0)))
        m_force = g.moment_gain * (
            a * (ef - exit_band if ef > exit_band else (ef + exit_band if ef < -exit_band else 0.0))
            - b * (er - exit_band if er > exit_band else (er + exit_band if er < -exit_band else 0.0)))
        f_enter = m_enter != 0.0
        f_quiet = abs(ef) < exit_band and abs(er) < exit_band
        fz = inputs.normal_force if "normal_force" in usable else None   # _hub_bounds
        fy = inputs.lateral_force
        # diag.update({...}) as one store each (the same keys, values and order, no second dict)
        diag["front_force"] = front
        diag["rear_force"] = rear
        diag["front_force_required"] = f_req
        diag["rear_force_required"] = r_req
        diag["front_force_error"] = ef
        diag["rear_force_error"] = er
        diag["tyre_yaw_moment"] = a * front - b * rear
        diag["required_yaw_moment"] = a * f_req - b * r_req
        diag["force_deadband"] = band
        diag["yaw_moment_force"] = m_force
        diag["yaw_moment_force_entry"] = m_enter
        return _tuple_new(Law, (m_yaw + m_force + self._integral, y_enter or f_enter,
                                y_quiet and f_quiet, 1.0 if y_enter else 2.0, inputs.yaw_rate,
                                g.error_base, fz, fy, e, diag))
