"""Driver-intended motion: vehicle speed, reference yaw rate, sideslip estimate.

Pure, deterministic, plain floats (no numpy on the per-cycle path: determinism and speed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .vehicle import ControllerVehicleParams

G = 9.80665


@dataclass(frozen=True)
class ReferenceConfig:
    friction: float = 1.0            # mu assumed by the reference (dry asphalt); no mu estimator yet
    yaw_limit_factor: float = 0.85   # r_max = 0.85 mu g / vx (Rajamani ch. 8)
    sideslip_limit_factor: float = 0.02  # beta_max = atan(0.02 mu g) (Rajamani ch. 8)
    min_speed: float = 1.0           # m/s, below this the bicycle model is not integrated
    max_decel: float = 13.0          # m/s2, speed-estimate rate limit (>1.3 g: no tyre does more)
    max_accel: float = 6.0           # m/s2, (FWD SUV: < 0.4 g; margin for estimate catch-up)
    sideslip_leak_time: float = 2.0  # s, washout of the integrated sideslip (sensor bias, bank)
    limit_knee: float = 0.7          # the friction bound bends in smoothly above this share of it
    tyre_relaxation_length: float = 0.5  # m: the tyres build side force over this distance (ours: a
                                     # round figure of the order of the thesis' CarSim sheet, 565 mm);
                                     # the reference sees the steering through tau = length / vx


class SpeedEstimator:
    """Vehicle speed from the four wheel speeds: median (mean of the middle two), rate limited.

    The median ignores one locked wheel (ESC braking it) and one spinning wheel (FWD traction)
    at once; the rate limit holds the estimate when more wheels slip together.
    """

    def __init__(self, cfg: ReferenceConfig):
        self.cfg = cfg
        self.speed: float | None = None

    def reset(self) -> None:
        self.speed = None

    def update(self, wheel_speed: tuple[float, float, float, float], dt: float) -> float:
        s = sorted(wheel_speed)
        raw = 0.5 * (s[1] + s[2])
        if self.speed is None:
            self.speed = raw
        else:
            lo = self.speed - self.cfg.max_decel * dt
            hi = self.speed + self.cfg.max_accel * dt
            # min(max(raw, lo), hi), as builtin max/min decide (the second only if greater/smaller)
            v = lo if lo > raw else raw
            self.speed = hi if hi < v else v
        return self.speed


class ReferenceState(NamedTuple):
    """One step's reference (a named tuple: built every cycle, and cheaper than a frozen
    dataclass to build; read-only all the same)."""
    yaw_rate_ref: float       # rad/s, bounded
    yaw_accel_ref: float      # rad/s2, d(yaw_rate_ref)/dt
    yaw_rate_linear: float    # rad/s, before the friction bound
    yaw_rate_limit: float     # rad/s, 0.85 mu g / vx
    sideslip_ref: float       # rad, linear-model sideslip
    sideslip_limit: float     # rad
    steady_state_yaw_rate: float  # rad/s, vx delta / (L + K_us vx^2)


class ReferenceModel:
    """Linear single-track model (states vy, r) driven by the road-wheel angle.

    Its steady-state gain is rescaled to r = vx delta / (L + K_us vx^2) with the calibrated
    understeer gradient, so the stationary reference follows the ESC calibration while the
    transient (yaw response lag) comes from the model: a step-steer reference without the
    lag would show a yaw-rate error in every quick but harmless steering input.
    Discretised with the trapezoidal rule (stable at any dt and speed).
    """

    def __init__(self, vehicle: ControllerVehicleParams, cfg: ReferenceConfig):
        self.v = vehicle
        self.cfg = cfg
        self._vy = 0.0
        self._r = 0.0
        self._prev_ref: float | None = None
        self._init = False
        self._delta: float | None = None
        self._at_speed: tuple | None = None   # (vx, cfg, vehicle, terms...): see _speed_terms
        self._consts: tuple | None = None     # (cfg, vehicle, constants...): see _constants

    def reset(self) -> None:
        self._vy = 0.0
        self._r = 0.0
        self._prev_ref = None
        self._init = False
        self._delta = None

    @property
    def delta_lagged(self) -> float:
        """The road-wheel angle as the tyres answer it (after the last update)."""
        return 0.0 if self._delta is None else self._delta

    def _matrices(self, vx: float):
        v = self.v
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        cf, cr = v.cornering_stiffness_front, v.cornering_stiffness_rear
        a11 = -(cf + cr) / (m * vx)
        a12 = (b * cr - a * cf) / (m * vx) - vx
        a21 = (b * cr - a * cf) / (iz * vx)
        a22 = -(a * a * cf + b * b * cr) / (iz * vx)
        b1 = cf / m
        b2 = a * cf / iz
        return a11, a12, a21, a22, b1, b2

    def model_understeer_gradient(self) -> float:
        v = self.v
        return v.mass / v.wheelbase * (v.cg_to_rear_axle / v.cornering_stiffness_front
                                       - v.cg_to_front_axle / v.cornering_stiffness_rear)

    def steady_state(self, delta: float, vx: float) -> float:
        den = self.v.wheelbase + self.v.understeer_gradient * vx * vx
        # A negative gradient (oversteering calibration) has a critical speed: keep finite.
        den = max(den, 0.1 * self.v.wheelbase)
        return vx * delta / den

    def _constants(self) -> tuple:
        """What _speed_terms() computes from the config and the vehicle alone (kept while
        both are the same objects): the same expressions as the per-speed ones had, split
        where they only combined constants (a left-to-right product or quotient of constants
        first, then the speed: the same operations in the same order)."""
        cfg, v = self.cfg, self.v
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        cf, cr = v.cornering_stiffness_front, v.cornering_stiffness_rear
        L = v.wheelbase
        mu_g = cfg.friction * G
        return (cfg, v, L, 0.1 * L, v.understeer_gradient, self.model_understeer_gradient(),
                cfg.yaw_limit_factor * mu_g,                  # r_limit's numerator
                math.atan(cfg.sideslip_limit_factor * mu_g),  # beta_limit
                cfg.min_speed, cfg.tyre_relaxation_length, cfg.limit_knee,
                -(cf + cr), b * cr - a * cf, -(a * a * cf + b * b * cr),   # _matrices' numerators
                m, iz, cf / m, a * cf / iz)

    def _speed_terms(self, vx: float) -> tuple:
        """What update() computes from the speed, the config and the vehicle alone: kept while
        these stay the same (the speed estimate moves in steps of the wheel speeds' resolution
        and holds for several cycles; the evaluation's reference runs at one speed). The same
        expressions as before, evaluated once instead of every cycle: bit for bit the same.
        (vx, cfg, vehicle, r_limit, beta_limit, ss_den, tyre_tau, scale, matrices, {dt: step
        coefficients}, soft limit's knee k and width w, min_speed, wheelbase)."""
        c = self._consts
        if c is None or c[0] is not self.cfg or c[1] is not self.v:
            c = self._consts = self._constants()
        (cfg, v, L, L01, k_us, k_model, r_num, beta_limit, min_speed, length, knee,
         n11, n12, n22, m, iz, b1, b2) = c
        vxc = min_speed if min_speed > vx else vx        # max(vx, cfg.min_speed)
        r_limit = r_num / vxc
        t = L + k_us * vx * vx
        ss_den = L01 if L01 > t else t                   # steady_state()'s denominator, max(t, 0.1 L)
        tyre_tau = length / vxc          # the tyre lag's time constant, length / vx
        k = knee * r_limit               # _soft_limit's knee and width for this limit
        w = r_limit - k
        if vx < min_speed:
            return (vx, cfg, v, r_limit, beta_limit, ss_den, tyre_tau, None, None, None, k, w,
                    min_speed, L)
        scale = (L + k_model * vx * vx) / ss_den
        mvx, izvx = m * vx, iz * vx
        matrices = (n11 / mvx, n12 / mvx - vx, n12 / izvx, n22 / izvx, b1, b2)   # _matrices(vx)
        return (vx, cfg, v, r_limit, beta_limit, ss_den, tyre_tau, scale, matrices, {}, k, w,
                min_speed, L)

    def _step_terms(self, matrices: tuple, dt: float) -> tuple:
        """The trapezoidal step's coefficients for these matrices and dt (kept like the speed
        terms, per dt: dt is one of a few values cycle after cycle)."""
        a11, a12, a21, a22, b1, b2 = matrices
        h = 0.5 * dt
        m11, m12, m21, m22 = 1 - h * a11, -h * a12, -h * a21, 1 - h * a22
        det = m11 * m22 - m12 * m21
        return (1 + h * a11, h * a12, dt * b1, h * a21, 1 + h * a22, dt * b2,
                m11, m12, m21, m22, det)

    def update(self, delta: float, vx: float, dt: float) -> ReferenceState:
        # (vx != kept vx is also true for NaN: then nothing is kept. A signed zero cannot
        # matter: the terms of vx = +-0 are the same, and vx * delta is computed here.)
        at = self._at_speed
        if at is None or vx != at[0] or self.cfg is not at[1] or self.v is not at[2]:
            at = self._at_speed = self._speed_terms(vx)
        (_, _, _, r_limit, beta_limit, ss_den, tyre_tau, scale, matrices, steps, k, w,
         min_speed, L) = at
        r_ss = vx * delta / ss_den            # steady_state(delta, vx)
        # The steering as the tyres answer it: a first-order lag of length/vx (the single-track
        # model has no tyre dynamics, the car has).
        d = self._delta
        if d is None:
            d = delta
        else:
            d = d + dt / (tyre_tau + dt) * (delta - d)
        self._delta = delta = d
        if vx < min_speed:
            # Standstill/creep: kinematic steering, no dynamics worth modelling.
            self._vy, self._r = 0.0, vx * delta / L
            r_lin = r_ss
            beta_lin = 0.0
        else:
            if not self._init:
                # Start in steady state for the current input: no start-up transient.
                a11, a12, a21, a22, b1, b2 = matrices
                det = a11 * a22 - a12 * a21
                vy = self._vy = -(a22 * b1 - a12 * b2) * delta / det
                r = self._r = -(-a21 * b1 + a11 * b2) * delta / det
            else:
                # (I - hA) x+ = (I + hA) x + dt B u, h = dt / 2; the coefficients kept per dt
                # for the same matrices (dt > 0 only: -0.0 and 0.0 are one key, NaN none)
                terms = steps.get(dt) if dt > 0.0 else None
                if terms is None:
                    terms = self._step_terms(matrices, dt)
                    if dt > 0.0 and len(steps) < 64:
                        steps[dt] = terms
                c11, c12, d1, c21, c22, d2, m11, m12, m21, m22, det = terms
                vy, r = self._vy, self._r
                r1 = c11 * vy + c12 * r + d1 * delta
                r2 = c21 * vy + c22 * r + d2 * delta
                vy = self._vy = (m22 * r1 - m12 * r2) / det
                r = self._r = (-m21 * r1 + m11 * r2) / det
            r_lin = r * scale
            beta_lin = math.atan2(vy * scale, vx)
        self._init = True
        # _soft_limit(r_lin, r_limit, cfg.limit_knee) written out, its k and w kept per speed
        ax = abs(r_lin)
        r_ref = r_lin if ax <= k else math.copysign(k + w * math.tanh((ax - k) / w), r_lin)
        prev = self._prev_ref
        dr = 0.0 if prev is None or dt <= 0 else (r_ref - prev) / dt
        self._prev_ref = r_ref
        return _tuple_new(ReferenceState, (r_ref, dr, r_lin, r_limit, beta_lin, beta_limit, r_ss))


_tuple_new = tuple.__new__       # what ReferenceState(...) does, without its Python-level __new__


class ForceReference:
    """The axle side forces of the intended motion: a single-track car with the calibration's
    axle cornering stiffnesses whose axle forces saturate (F = F_max tanh(C alpha' / F_max)),
    each axle's slip angle alpha' relaxed like a tyre's (sigma dalpha'/dt + vx alpha' = vx alpha).

    Its front axle saturates first (front_limit <= rear_limit, shares of mu g m per axle load),
    so it is a stable car at the limit: the motion a driver may intend at the friction bound,
    not a spin. In the linear range it is the linear model with the tyres' relaxation, so its
    forces carry the car's own transient (the front builds with the steering, the rear with the
    yaw and sideslip response). The relaxation lengths are the axles' effective ones
    (docs/algorithms.md: a compliant axle answers faster than its tyre). `steer_scale`: the
    steering scaled by the ratio of the calibrated to the model's understeer gradient
    (compliance steer: a car whose gradient is larger than its axle stiffnesses say turns its
    wheels less than the steering asks). Semi-implicit Euler at the controller's step.
    """

    def __init__(self, vehicle: ControllerVehicleParams, cfg: ReferenceConfig,
                 front_limit: float = 0.85, rear_limit: float = 0.95,
                 front_relaxation: float = 0.0, rear_relaxation: float = 0.0,
                 steer_scale: bool = True):
        self.v, self.cfg = vehicle, cfg
        self.front_limit, self.rear_limit = front_limit, rear_limit
        self.front_relaxation, self.rear_relaxation = front_relaxation, rear_relaxation
        self.steer_scale = steer_scale
        self._kept: tuple | None = None        # (key, terms): see _terms
        self._consts: tuple | None = None      # (cfg, vehicle, limits, constants): see _terms
        self.reset()

    def reset(self) -> None:
        self._vy = 0.0
        self._r = 0.0
        self._af: float | None = None
        self._ar = 0.0
        self.front = 0.0
        self.rear = 0.0

    @staticmethod
    def _relax(state: float, target: float, vx: float, dt: float, length: float) -> float:
        if length <= 0.0:
            return target
        k = vx * dt / length                       # backward Euler: stable at any step
        return (state + k * target) / (1.0 + k)

    def _terms(self, vx: float) -> tuple:
        """What update() computes from the speed, the config, the vehicle and the limits alone
        (the same expressions; kept while those stay the same, as ReferenceModel's). All but
        the steering scale are of the config, the vehicle and the limits alone: those are kept
        while they are the same objects (_constants), the scale is computed for this speed."""
        v, cfg = self.v, self.cfg
        c = self._consts
        if (c is None or c[0] is not cfg or c[1] is not v or c[2] is not self.front_limit
                or c[3] is not self.rear_limit or c[4] is not self.steer_scale):
            c = self._consts = self._constants()
        _, _, _, _, steer_scale, L, L01, k_us, k_model, ff_max, fr_max, rear_linear = c
        scale = 1.0
        if steer_scale:
            t = L + k_us * vx * vx
            scale = (L + k_model * vx * vx) / (L01 if L01 > t else t)     # max(t, 0.1 L)
        return scale, ff_max, fr_max, rear_linear

    def _constants(self) -> tuple:
        v, cfg = self.v, self.cfg
        m, a, b, L = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
        k_model = (m / L * (b / v.cornering_stiffness_front - a / v.cornering_stiffness_rear)
                   if self.steer_scale else None)
        mu_g_m = cfg.friction * G * m
        ff_max = self.front_limit * mu_g_m * b / L
        fr_max = self.rear_limit * mu_g_m * a / L
        return (cfg, v, self.front_limit, self.rear_limit, self.steer_scale, L, 0.1 * L,
                v.understeer_gradient, k_model, ff_max, fr_max, math.isinf(fr_max))

    def update(self, delta: float, vx: float, dt: float) -> tuple[float, float]:
        """(front, rear) axle force, N, vehicle frame, for the road-wheel angle `delta` (already
        tyre-lagged when the relaxation lengths are 0)."""
        v = self.v
        if vx < 5.0:                 # no dynamics worth modelling (the ESCs are off below 5 m/s)
            self.reset()
            return 0.0, 0.0
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        kept = self._kept
        if kept is not None:
            # kept[0] != (vx, cfg, v, limits, steer_scale), the tuples' comparison written out:
            # each element the same object or equal (in this order), without building the key
            k_vx, k_cfg, k_v, k_fl, k_rl, k_ss = kept[0]
            cfg, fl, rl, ss = self.cfg, self.front_limit, self.rear_limit, self.steer_scale
            if ((k_vx is vx or k_vx == vx) and (k_cfg is cfg or k_cfg == cfg)
                    and (k_v is v or k_v == v) and (k_fl is fl or k_fl == fl)
                    and (k_rl is rl or k_rl == rl) and (k_ss is ss or k_ss == ss)):
                scale, ff_max, fr_max, rear_linear = kept[1]
            else:
                kept = None
        if kept is None:
            key = (vx, self.cfg, v, self.front_limit, self.rear_limit, self.steer_scale)
            kept = self._kept = (key, self._terms(vx))
            scale, ff_max, fr_max, rear_linear = kept[1]
        vy, r = self._vy, self._r
        af = delta * scale - (vy + a * r) / vx
        ar = -(vy - b * r) / vx
        af0 = self._af
        if af0 is None:
            af0, ar0 = af, ar
        else:
            ar0 = self._ar
        # _relax written out (a call each costs more than its arithmetic)
        length = self.front_relaxation
        if length <= 0.0:
            af0 = af
        else:
            k = vx * dt / length
            af0 = (af0 + k * af) / (1.0 + k)
        length = self.rear_relaxation
        if length <= 0.0:
            ar0 = ar
        else:
            k = vx * dt / length
            ar0 = (ar0 + k * ar) / (1.0 + k)
        self._af, self._ar = af0, ar0
        ff = ff_max * math.tanh(v.cornering_stiffness_front * af0 / ff_max)
        fr = (v.cornering_stiffness_rear * ar0 if rear_linear else
              fr_max * math.tanh(v.cornering_stiffness_rear * ar0 / fr_max))
        self._vy = vy + dt * ((ff + fr) / m - vx * r)
        self._r = r + dt * (a * ff - b * fr) / iz
        self.front, self.rear = ff, fr
        return ff, fr


def _soft_limit(x: float, limit: float, knee: float) -> float:
    """Identity up to knee*limit, then a tanh bend to the limit (C1). A hard clip would make
    d(r_ref)/dt jump, and with it the axle forces the force ESC compares against."""
    k = knee * limit
    ax = abs(x)
    if ax <= k:
        return x
    w = limit - k
    return math.copysign(k + w * math.tanh((ax - k) / w), x)


class SideslipEstimator:
    """Kinematic sideslip: d(beta)/dt = a_y / vx - r, with a washout against drift.

    Integration of a_y/vx - r drifts with sensor bias and road bank; the leak keeps it
    bounded at the cost of underestimating slow, sustained slides.
    """

    def __init__(self, cfg: ReferenceConfig):
        self.cfg = cfg
        self.beta = 0.0

    def reset(self) -> None:
        self.beta = 0.0

    def update(self, lateral_accel: float, yaw_rate: float, vx: float, dt: float) -> float:
        if vx < 5.0:
            self.beta = 0.0
            return 0.0
        d = lateral_accel / vx - yaw_rate - self.beta / self.cfg.sideslip_leak_time
        b = self.beta + d * dt
        b = -0.5 if -0.5 > b else b           # min(max(b, -0.5), 0.5) as builtin max/min decide
        self.beta = 0.5 if 0.5 < b else b
        return self.beta
