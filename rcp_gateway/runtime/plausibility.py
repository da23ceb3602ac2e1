"""Physical plausibility of consecutive samples: a value the DBC allows can still be a jump
no car can make.

The codec knows only the DBC's ranges; the controllers only each cycle's value. This check
sits between them, in the sensor snapshot: it compares each new sample of a checked signal
with the previous sample of the same signal and flags it when the change exceeds
`rate limit x time between the samples + tolerance`. The tolerance covers sensor noise and
quantisation; the rate limits are what the physics of a passenger car allows, with margin
(numbers and sources in `PlausibilityLimits` and docs/algorithms.md, "Plausibility").

A flagged signal raises the named fault `<field>_implausible` (e.g. `yaw_rate_implausible`)
and is handed to the controllers as NaN until it has been plausible again, sample after
sample, for `recovery_time`. Consecutive samples are compared with each other, not with
the last good one, so a signal that steps to a new level and stays there consistently is
accepted again after the recovery time (a wrong but steady level is the model-based check's:
runtime.redundancy, yaw rate against steering, lateral acceleration and the wheel speeds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from rcp_gateway.wire.codec import WHEELS

DEG = math.pi / 180.0


@dataclass(frozen=True)
class PlausibilityLimits:
    # Yaw acceleration. The tyres' largest yaw moment is about mu g m x the lever of a wheel
    # about the CG: 1.2 x 9.81 x 1815 kg x 1.72 m = 36.8 kN m for the thesis SUV; / Izz 3360
    # kg m2 = 11 rad/s2 = 630 deg/s2 (a passenger car's Izz/m of ~1.5-2.5 m2 gives the same
    # order). The closed-loop Sine with Dwell peaks at ~390 deg/s2 as measured (noise
    # included). 1000 deg/s2: 1.6x the tyre bound. 100 deg/s in one 10 ms cycle is 10 000.
    yaw_accel: float = 1000.0 * DEG              # rad/s2
    yaw_rate_tolerance: float = 2.0 * DEG        # rad/s: 14 sigma of a difference of two samples
                                                 # at the gyro's 0.1 deg/s noise; 200 LSB
    # Steering wheel rate: the SAS_Rate range of the DBC and the controllers' physical range,
    # 2000 deg/s (a driver reaches ~1000-1500 deg/s; the 270 deg Sine with Dwell, 1188 deg/s;
    # the worst-case search is bounded at 1200 deg/s). A rate the rate sensor cannot report
    # is not a steering motion.
    steering_rate: float = 2000.0 * DEG          # rad/s
    steering_tolerance: float = 1.0 * DEG        # rad: 10 LSB (0.1 deg), 14 sigma of the 0.05 deg noise
    # Wheel circumferential acceleration, either sign. Braking: the largest brake torque over
    # the wheel's inertia on a frictionless road, 30 N m/bar x 200 bar (the HCU's maximum) /
    # 1.2 kg m2 x 0.35 m = 1750 m/s2; spin-up: the road's force mu Fz r^2 / I = 1.2 x 10 kN x
    # 0.35^2 / 1.2 = 1230 m/s2. 2000 m/s2 is above both; the closed loop on mu 0.3, where
    # the ESC nearly locks the front wheels, measured 310 m/s2.
    wheel_accel: float = 2000.0                  # m/s2
    wheel_speed_tolerance: float = 0.5           # m/s: 18 LSB (1/32 km/h), 18 sigma of the 0.02 m/s noise
    # A flagged signal must be plausible again for this long, sample after sample, before the
    # ESC may use it (ours: 50 samples at 100 Hz; one spike costs the ESC half a second).
    recovery_time: float = 0.5                   # s

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"plausibility limit {f.name} must be a positive number, got {v!r}")

    def rule(self, signal: str) -> tuple[str, float, float] | None:
        """(fault, rate limit, tolerance) for a signal (code name), None if it is not checked."""
        if signal == "yaw_rate":
            return "yaw_rate_implausible", self.yaw_accel, self.yaw_rate_tolerance
        if signal == "steering_wheel_angle":
            return "steering_wheel_angle_implausible", self.steering_rate, self.steering_tolerance
        if signal.startswith("wheel_speed_") and signal[len("wheel_speed_"):] in WHEELS:
            return "wheel_speed_implausible", self.wheel_accel, self.wheel_speed_tolerance
        return None


class PlausibilityCheck:
    """Per-signal jump check. `check()` each sample as it arrives, `faults(now)` each cycle."""

    def __init__(self, limits: PlausibilityLimits):
        self.limits = limits
        self._last: dict[str, tuple[float, float]] = {}     # signal -> (value, sample time)
        self._bad_at: dict[str, float] = {}                 # signal -> receive time of its last bad sample
        self._fault_of: dict[str, str] = {}
        self.rejected: dict[str, int] = {}                  # implausible samples per fault name
        self._rules: dict[str, tuple | None] = {}           # limits.rule(signal), asked once per signal

    def check(self, signal: str, value: float, stamp: float, now: float, min_dt: float) -> bool:
        """Is `value` plausible after the previous sample of `signal`?
        stamp: the sample's time (the frame's timestamp), for the time between samples;
        now: the receive time on the gateway's clock, for the recovery; min_dt: the frame's
        nominal cycle time. Samples closer than that (delivered in a burst) are taken as one
        cycle apart: they were sampled at the sender's rate, only queued together."""
        try:
            rule = self._rules[signal]
        except KeyError:
            rule = self._rules[signal] = self.limits.rule(signal)
        if rule is None:
            return True
        fault, rate, tol = rule
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            self._last.pop(signal, None)   # NaN/inf: the controllers' screening owns it
            return True
        prev = self._last.get(signal)
        self._last[signal] = (float(value), stamp)
        if prev is None:
            return True
        dt = stamp - prev[1]
        dt = dt if math.isfinite(dt) and dt > min_dt else min_dt
        if abs(value - prev[0]) <= rate * dt + tol:
            return True
        self._bad_at[signal] = now
        self._fault_of[signal] = fault
        self.rejected[fault] = self.rejected.get(fault, 0) + 1
        return False

    def check_frame(self, signals, values, stamp: float, now: float, min_dt: float) -> None:
        """check(sig, values[sig], stamp, now, min_dt) for each of `signals` in their order (the
        signals of one frame that have a rule): the same tests and arithmetic, the lookups made
        once per frame instead of once per signal."""
        rules, last, isfinite = self._rules, self._last, math.isfinite
        for signal in signals:
            value = values[signal]
            try:
                rule = rules[signal]
            except KeyError:
                rule = rules[signal] = self.limits.rule(signal)
            if rule is None:
                continue
            if not ((value.__class__ is float or isinstance(value, (int, float))) and isfinite(value)):
                last.pop(signal, None)   # NaN/inf: the controllers' screening owns it
                continue
            prev = last.get(signal)
            last[signal] = (float(value), stamp)
            if prev is None:
                continue
            dt = stamp - prev[1]
            dt = dt if isfinite(dt) and dt > min_dt else min_dt
            fault, rate, tol = rule
            if abs(value - prev[0]) <= rate * dt + tol:
                continue
            self._bad_at[signal] = now
            self._fault_of[signal] = fault
            self.rejected[fault] = self.rejected.get(fault, 0) + 1

    def implausible_signals(self, now: float) -> frozenset[str]:
        """Signals whose last bad sample is younger than the recovery time."""
        if not self._bad_at:
            return _NONE
        hold = self.limits.recovery_time
        return frozenset(s for s, t in self._bad_at.items() if now - t < hold)

    def faults(self, now: float) -> frozenset[str]:
        if not self._bad_at:
            return _NONE
        return frozenset(self._fault_of[s] for s in self.implausible_signals(now))


_NONE: frozenset[str] = frozenset()
