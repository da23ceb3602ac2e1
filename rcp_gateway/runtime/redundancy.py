"""Analytical redundancy: four estimates of the yaw rate, voted, so one sensor that is stuck
or offset at a plausible level is named.

The jump check (runtime.plausibility) sees a value no car can reach in one step; a sensor that
holds a plausible value, or reads a constant amount off, passes it. A production ESC finds
those by cross-checking its sensors against a vehicle model; so does this check, with four
estimates of the yaw rate r (rad/s, positive left):

    gyro        r_gyro  = yaw_rate                                (IMU)
    accel       r_ay    = ay / vx                                 (IMU lateral acceleration;
                                                                   steady state: ay = vx r)
    steering    r_swa   = vx delta / (L + K vx^2), delta = swa / i_s   (single-track steady
                                                                   state, understeer gradient K)
    wheels      r_whl   = (v_rr - v_rl) / t_r                     (rear axle, not driven nor
                                                                   steered: the classic ESC check)

with vx the mean rear wheel speed. Each is low-passed alike (noise; the same lag keeps them
in step). In quasi-steady driving they agree within the model's accuracy; one that does not,
while the other ones agree with each other, names its sensor (voting). Two or more that
disagree name nobody: a wrong vote would leave the ESC on a bad sensor; then only the other
checks (timeouts, E2E, jumps, ranges) protect.

**When it judges.** Only when the steady-state relations hold: speed above `min_speed`,
|ay| in the linear range, steering and yaw rate nearly constant, no strong longitudinal
acceleration, and all that for `settle_time`. A Sine with Dwell (steering at up to 1200 deg/s,
0.9 g) is never judged: there the car is far from steady state and the ESC is needed most;
a check that judged it would disable the ESC exactly then. The wheel estimate is left out
while a wheel is braked (measured pressure, or a wheel far from the axle's speed: slip),
so a braking ESC does not blind the check on the other three.

**Stuck.** A sensor the ESC acts on can take the car out of the steady state the vote needs
(a yaw rate stuck at 0 in a turn: the ESC brakes for an understeer that is not there, the car
yaws at 15 deg/s while the steering says 7, and no two estimates agree). So a sensor whose
value has not changed by one bit for `stuck_time` while the median of the other estimates
moved by `stuck_motion` is named too, steady or not (a live sensor's noise changes it every
sample).

**What it does.** The culprit must be the same for `detect_time` of judged cycles (cycles
not judged hold the count, a judged cycle without it resets it). Then the fault
`<input>_inconsistent` is raised and LATCHED for the rest of the run (a production ESC stores
a DTC and stays off until the next ignition cycle): a sensor found wrong once is not trusted
again when it happens to agree, e.g. a yaw rate stuck at 0 on the next straight. The fault
concerns every input of the cross-check (interface.INPUT_FAULTS), so every controller goes
to the safe state; the name says which sensor.

Pure and deterministic: `step(now, inputs)` with the snapshot's values (NaN for a stale or
hidden signal: its estimate is left out).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

DEG = math.pi / 180.0

ESTIMATES = ("gyro", "accel", "steering", "wheels")
# the estimate -> the input it stands for -> its fault
FAULT_OF = {"gyro": "yaw_rate_inconsistent", "accel": "lateral_accel_inconsistent",
            "steering": "steering_wheel_angle_inconsistent", "wheels": "wheel_speed_inconsistent"}
INCONSISTENT_FIELD = {"yaw_rate_inconsistent": "yaw_rate", "lateral_accel_inconsistent": "lateral_accel",
                      "steering_wheel_angle_inconsistent": "steering_wheel_angle",
                      "wheel_speed_inconsistent": "wheel_speed"}


@dataclass(frozen=True)
class RedundancyParams:
    """Every parameter of the check. The vehicle's values (None here) come from the ESC's
    calibration (algorithms.vehicle.ControllerVehicleParams, the [body], [steering] and [esc]
    sections of the vehicle file: `for_vehicle`)."""
    wheelbase: float | None = None            # m, L
    track_rear: float | None = None           # m, t_r
    steering_ratio: float | None = None       # steering-wheel / road-wheel angle, i_s
    understeer_gradient: float | None = None  # rad/(m/s2), K: [esc] understeer_gradient, measured on
                                              # the plant by `sim-plant characterize` (SIS 0.05-0.3 g)
    # -- when it judges (quasi-steady) --
    min_speed: float = 8.0                    # m/s: below, ay/vx and the wheel difference over t_r are
                                              # noise over a small number (29 km/h)
    max_lateral_accel: float = 4.0            # m/s2: the single-track steady state is linear to ~0.4 g
                                              # (the SUV's SIS: 0.05-0.3 g linear, 0.45 g still within 10 %)
    max_steering_rate: float = 15.0 * DEG     # rad/s at the steering wheel (SIS: 13.5 deg/s)
    max_yaw_accel: float = 5.0 * DEG          # rad/s2, of the voted yaw rate
    max_longitudinal_accel: float = 3.0       # m/s2: hard braking / accelerating (load transfer, slip)
    settle_time: float = 0.5                  # s the conditions must hold before a cycle is judged
                                              # (the yaw response to a steering change: ~0.2 s + the filter)
    filter_time: float = 0.1                  # s, first-order low-pass of every estimate (wheel-speed
                                              # noise 0.02 m/s per wheel: 1 deg/s raw, ~0.3 filtered)
    # -- wheel estimate left out --
    braked_wheel_bar: float = 2.0             # bar measured at a rear wheel (where the bus has it)
    max_wheel_slip: float = 0.05              # a rear wheel this far (share) from the other: slip
    # -- the vote --
    tolerance: float = 2.0 * DEG              # rad/s: an estimate is off when it is further than
    relative_tolerance: float = 0.2           #   tolerance + relative_tolerance x |voted yaw rate|
                                              #   (+ lateral_accel_tolerance / vx for the accel estimate)
                                              #   from the median of the others. Measured worst on the
                                              #   plant 0.7 deg/s (wheels, noise) up to 10 deg/s of yaw rate
    lateral_accel_tolerance: float = 0.5      # m/s2: what ay reads off vx r on a real road (bank, grade
                                              #   seen through roll, mounting): the Ford logs show 0.1-0.3
                                              #   (1-2 deg/s at 30 km/h); as a yaw rate it shrinks with speed
    detect_time: float = 0.2                  # s of judged cycles with the same culprit
    # -- stuck: bit-identical while the others move (needs no steady state) --
    stuck_time: float = 0.3                   # s a sensor's value has not changed by one bit (a live
                                              # sensor's noise, 0.1 deg/s gyro / 0.02 m/s2 / 0.05 deg,
                                              # changes it every sample; frames every 10-20 ms)
    stuck_motion: float = 3.0 * DEG           # rad/s: ... while the median of the other estimates moved
                                              # this much (a real turn, not noise)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in ("wheelbase", "track_rear", "steering_ratio", "understeer_gradient"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"redundancy parameter {f.name} must be a finite number, got {v!r}")
            if f.name != "understeer_gradient" and not v > 0:
                raise ValueError(f"redundancy parameter {f.name} must be > 0, got {v!r}")

    def for_vehicle(self, vehicle) -> "RedundancyParams":
        """The vehicle's calibration filled in where not given."""
        return replace(self, **{k: getattr(vehicle, k) if getattr(self, k) is None else getattr(self, k)
                                for k in ("wheelbase", "track_rear", "steering_ratio", "understeer_gradient")})

    @property
    def complete(self) -> bool:
        return None not in (self.wheelbase, self.track_rear, self.steering_ratio, self.understeer_gradient)


def estimates(p: RedundancyParams, swa: float, yaw_rate: float, ay: float,
              wheel_speed, wheel_pressure_bar=None) -> tuple[float, dict[str, float]]:
    """(vx, {estimate: yaw rate}) of one sample; an estimate whose inputs are missing is NaN,
    the wheel estimate also while a rear wheel is braked or slips."""
    vx, raw = _estimates(p, swa, yaw_rate, ay, wheel_speed, wheel_pressure_bar)
    return vx, dict(zip(ESTIMATES, raw))


def _estimates(p: RedundancyParams, swa: float, yaw_rate: float, ay: float,
               wheel_speed, wheel_pressure_bar) -> tuple[float, tuple[float, float, float, float]]:
    """estimates() as a tuple in ESTIMATES order (what step() uses every cycle: no dict)."""
    nan = math.nan
    rl, rr = (wheel_speed[2], wheel_speed[3]) if wheel_speed is not None else (nan, nan)
    vx = 0.5 * (rl + rr)
    if not vx >= p.min_speed:           # also NaN
        return vx, (yaw_rate, nan, nan, nan)
    accel = ay / vx
    den = max(p.wheelbase + p.understeer_gradient * vx * vx, 0.1 * p.wheelbase)
    steering = vx * swa / p.steering_ratio / den
    braked = False
    if wheel_pressure_bar is not None:
        for x in (wheel_pressure_bar[2], wheel_pressure_bar[3]):
            if x == x and x > p.braked_wheel_bar:
                braked = True
                break
    wheels = nan
    if not braked and abs(rr - rl) <= p.max_wheel_slip * vx:
        wheels = (rr - rl) / p.track_rear
    return vx, (yaw_rate, accel, steering, wheels)


def vote(p: RedundancyParams, est: dict[str, float], vx: float) -> tuple[float, str | None, float]:
    """(voted yaw rate, culprit or None, worst distance): the median of the estimates there
    are, the one estimate that is off while the others agree, and the largest distance of an
    estimate from the median of the others in units of its tolerance (> 1: off). Fewer than
    three estimates: no vote.

    Four estimates, none NaN (nearly every judged cycle): `_vote4`, the same operations on the
    same numbers as `_vote_general`, without the lists, slices and sorts of each 'others';
    anything else: `_vote_general` (tests/test_perf_runtime.py compares the two)."""
    if len(est) == 4:
        (k0, v0), (k1, v1), (k2, v2), (k3, v3) = est.items()
        if v0 == v0 and v1 == v1 and v2 == v2 and v3 == v3:
            return _vote4(p, vx, k0, v0, k1, v1, k2, v2, k3, v3)
    return _vote_general(p, est, vx)


def _sorted3(x: float, y: float, z: float) -> tuple[float, float, float]:
    """sorted((x, y, z)) of three non-NaN floats: the same stable order (a tie keeps the
    order it came in, so of 0.0 and -0.0 the same one comes first), by the same `<`."""
    if y < x:
        x, y = y, x
    if z < y:
        if z < x:
            return z, x, y
        return x, z, y
    return x, y, z


def _vote4(p: RedundancyParams, vx: float, k0: str, v0: float, k1: str, v1: float,
           k2: str, v2: float, k3: str, v3: float) -> tuple[float, str | None, float]:
    """_vote_general for four estimates that are not NaN, written out (the others of each
    estimate in their order, sorted as sorted() sorts them; the same arithmetic in the same
    order; the culprit's spread test as there)."""
    # _median([v0, v1, v2, v3]): sorted() as an insertion sort by `<` (the same stable order,
    # ties included), the mean of the middle two
    a, b, c, d = v0, v1, v2, v3
    if b < a:
        a, b = b, a
    if c < b:
        if c < a:
            a, b, c = c, a, b
        else:
            b, c = c, b
    if d < c:
        if d < b:
            b, c = (a, b) if d < a else (d, b)
        else:
            c = d
    voted = 0.5 * (b + c)
    tol = p.tolerance + p.relative_tolerance * abs(voted)
    accel_extra = p.lateral_accel_tolerance / vx
    e0 = accel_extra if k0 == "accel" else 0.0
    e1 = accel_extra if k1 == "accel" else 0.0
    e2 = accel_extra if k2 == "accel" else 0.0
    e3 = accel_extra if k3 == "accel" else 0.0
    # the distance of each from the median of the others (the middle of the three, sorted)
    o0 = abs(v0 - _sorted3(v1, v2, v3)[1]) / (tol + e0)
    o1 = abs(v1 - _sorted3(v0, v2, v3)[1]) / (tol + e1)
    o2 = abs(v2 - _sorted3(v0, v1, v3)[1]) / (tol + e2)
    o3 = abs(v3 - _sorted3(v0, v1, v2)[1]) / (tol + e3)
    # (max(worst, off) in that order from 0.0: the same pick)
    worst = 0.0
    if o0 > worst:
        worst = o0
    if o1 > worst:
        worst = o1
    if o2 > worst:
        worst = o2
    if o3 > worst:
        worst = o3
    if not worst > 1.0:         # (NaN too: then no off > 1.0 below either)
        return voted, None, worst
    extra = [e0, e1, e2, e3]
    culprit = None
    found = 0
    for i, off, others in ((0, o0, (v1, v2, v3)), (1, o1, (v0, v2, v3)),
                           (2, o2, (v0, v1, v3)), (3, o3, (v0, v1, v2))):
        if off > 1.0:
            lo, _, hi = _sorted3(*others)
            if hi - lo <= tol + max(extra[:i] + extra[i + 1:]):
                found += 1
                culprit = (k0, k1, k2, k3)[i]
    return voted, (culprit if found == 1 else None), worst


def _vote_general(p: RedundancyParams, est: dict[str, float], vx: float) -> tuple[float, str | None, float]:
    """vote() for any number of estimates, NaN ones left out (the plain formulation)."""
    # (lists, not dicts: this runs every cycle. The same operations on the same numbers in
    # the same order as the plain formulation, so bit for bit the same results.)
    have = [(k, v) for k, v in est.items() if v == v]
    n = len(have)
    if n < 3:
        return math.nan, None, 0.0
    vals = [v for _, v in have]
    voted = _median(vals)
    tol = p.tolerance + p.relative_tolerance * abs(voted)
    accel_extra = p.lateral_accel_tolerance / vx
    extra = [accel_extra if k == "accel" else 0.0 for k, _ in have]
    culprits = []
    worst = 0.0
    m = n - 1                                   # the others of each estimate
    mid = m // 2
    for i in range(n):
        v = vals[i]
        others = sorted(vals[:i] + vals[i + 1:])  # (_median inlined: the same sort, the same pick)
        off = abs(v - (others[mid] if m % 2 else 0.5 * (others[mid - 1] + others[mid]))) / (tol + extra[i])
        if off > worst:                         # (max(worst, off): the same pick)
            worst = off
        # (the spread as largest - smallest of the sorted others: the same comparison as
        # max() - min(), also when 0.0 and -0.0 tie; its tolerance only worked out for an
        # estimate that is off, which is rare)
        if off > 1.0 and others[-1] - others[0] <= tol + max(extra[:i] + extra[i + 1:]):
            culprits.append(have[i][0])
    return voted, (culprits[0] if len(culprits) == 1 else None), worst


def _median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


class RedundancyCheck:
    """State of the cross-check: the filtered estimates, the quasi-steady timer, the debounce
    and the latched faults. `step(now, ...)` once per gateway cycle."""

    def __init__(self, params: RedundancyParams):
        if not params.complete:
            raise ValueError("RedundancyParams needs the vehicle's wheelbase, track_rear, steering_ratio and "
                             "understeer_gradient (RedundancyParams().for_vehicle(vehicle))")
        self.p = params
        self._t: float | None = None
        self._f: dict[str, float] = {}          # filtered estimates
        self._swa: float | None = None          # filtered steering angle, for its rate
        self._voted: float | None = None
        self._steady_since: float | None = None
        self._suspect: str | None = None
        self._suspect_time = 0.0
        self.latched: dict[str, float] = {}     # fault -> time named
        self._held: dict[str, list] = {}        # estimate -> [sensor value, since, start in _raws, others' [index, min, max]]
        # the raw estimates of every cycle since the oldest hold whose others' ranges are not
        # built yet (_stuck: built once the hold is stuck_time old), _raws[0] is cycle _raws_base
        self._raws: list[tuple] = []
        self._raws_base = 0
        self.judged_cycles = 0
        self.worst_healthy = 0.0                # largest vote distance / tolerance without a culprit
        self.cycles = 0
        self._last: tuple | None = None         # the last cycle's figures: `last` builds the dict

    def step(self, now: float, swa: float, yaw_rate: float, ay: float, ax: float,
             wheel_speed, wheel_pressure_bar=None) -> frozenset[str]:
        p = self.p
        nan = math.nan       # a sensor this bus does not have (None): no estimate, as NaN
        if swa is None:
            swa = nan
        if yaw_rate is None:
            yaw_rate = nan
        if ay is None:
            ay = nan
        if ax is None:
            ax = nan
        dt = p.filter_time if self._t is None else now - self._t
        if not dt > 0:                          # the same cycle asked twice: nothing new
            return self.faults()
        self._t = now
        self.cycles += 1
        vx, raw = _estimates(p, swa, yaw_rate, ay, wheel_speed, wheel_pressure_bar)
        a = dt / (p.filter_time + dt)
        f = self._f
        # each estimate's low-pass, in ESTIMATES order (written out: the same dict operations in
        # the same order, so the same key order for the vote)
        x0, x1, x2, x3 = raw
        if x0 != x0:
            f.pop("gyro", None)                 # out: it restarts from its next sample
        else:
            prev = f.get("gyro")
            f["gyro"] = x0 if prev is None else prev + a * (x0 - prev)
        if x1 != x1:
            f.pop("accel", None)
        else:
            prev = f.get("accel")
            f["accel"] = x1 if prev is None else prev + a * (x1 - prev)
        if x2 != x2:
            f.pop("steering", None)
        else:
            prev = f.get("steering")
            f["steering"] = x2 if prev is None else prev + a * (x2 - prev)
        if x3 != x3:
            f.pop("wheels", None)
        else:
            prev = f.get("wheels")
            f["wheels"] = x3 if prev is None else prev + a * (x3 - prev)
        # quasi-steady: the rates of the (filtered) steering angle and voted yaw rate
        swa_rate = yaw_accel = math.inf
        if swa == swa:
            prev = self._swa
            self._swa = swa if prev is None else prev + a * (swa - prev)
            swa_rate = math.inf if prev is None else (self._swa - prev) / dt
        else:
            self._swa = None
        stuck = self._stuck(now, swa, yaw_rate, ay, wheel_speed, raw)
        if vx >= p.min_speed:
            # vote(p, f, vx), its four-estimates case written in
            if len(f) == 4:
                (k0, v0), (k1, v1), (k2, v2), (k3, v3) = f.items()
                if v0 == v0 and v1 == v1 and v2 == v2 and v3 == v3:
                    voted, culprit, worst = _vote4(p, vx, k0, v0, k1, v1, k2, v2, k3, v3)
                else:
                    voted, culprit, worst = _vote_general(p, f, vx)
            else:
                voted, culprit, worst = _vote_general(p, f, vx)
        else:
            voted, culprit, worst = math.nan, None, 0.0
        # the yaw acceleration from the voted yaw rate low-passed once more: the median
        # switches between estimates of different noise, a step each time
        if voted == voted:
            prev = self._voted
            self._voted = voted if prev is None else prev + a * (voted - prev)
            if prev is not None:
                yaw_accel = (self._voted - prev) / dt
        else:
            self._voted = None
        # the linear range judged on the voted yaw rate (vx r), not on the ay sensor, which may
        # be the faulty one (an offset ay would hold the check off)
        steady = (vx >= p.min_speed and abs(vx * voted) <= p.max_lateral_accel and abs(ax) <= p.max_longitudinal_accel
                  and abs(swa_rate) <= p.max_steering_rate and abs(yaw_accel) <= p.max_yaw_accel)
        # (NaN voted / ax: not steady either: abs(nan) <= x is False)
        if not steady:
            self._steady_since = None
        elif self._steady_since is None:
            self._steady_since = now
        judged = steady and now - self._steady_since >= p.settle_time and voted == voted
        if stuck is not None:
            self.latched.setdefault(FAULT_OF[stuck], now)
        if judged:
            self.judged_cycles += 1
            if culprit is None:             # the closest call of a healthy vote (the margin to a false alarm)
                self.worst_healthy = max(self.worst_healthy, worst)
            if culprit is not None and culprit == self._suspect:
                self._suspect_time += dt
            else:
                self._suspect, self._suspect_time = culprit, (dt if culprit is not None else 0.0)
            if self._suspect is not None and self._suspect_time >= p.detect_time - 1e-9:
                self.latched.setdefault(FAULT_OF[self._suspect], now)
        get = f.get
        self._last = (vx, voted, judged, swa_rate, yaw_accel, ax, steady, culprit, worst,
                      get("gyro", nan), get("accel", nan), get("steering", nan), get("wheels", nan))
        return self.faults()

    @property
    def last(self) -> dict:
        """The last cycle's figures (diagnostics, XCP), {} before the first: built when asked,
        not every cycle."""
        if self._last is None:
            return {}
        return dict(zip(_LAST_KEYS, self._last))

    def _stuck(self, now, swa, yaw_rate, ay, wheel_speed, raw) -> str | None:
        """The estimate whose sensor value has not changed by one bit for stuck_time while the
        median of the other estimates moved by stuck_motion (None: none). A stuck sensor that the
        ESC acts on takes the car out of the steady state the vote needs (e.g. a yaw rate stuck
        at 0 in a turn: the ESC brakes for the understeer it sees): this catches it anyway.

        The others' excursions since a hold started ([index in raw, lowest, highest] from the
        raws of its cycles, in order) are only asked once the hold is stuck_time old (now only
        grows: the test below stays true once true), so they are built then, from the raws
        kept since, and updated each cycle after: the same comparisons on the same numbers in
        the same order as updating them from the hold's first cycle (most holds end within two
        cycles: a live sensor changes every sample)."""
        p = self.p
        wheels = (wheel_speed[2], wheel_speed[3]) if wheel_speed is not None else None
        held_of = self._held
        raws = self._raws
        raws.append(raw)
        base = self._raws_base
        idx = base + len(raws) - 1               # this cycle's index
        limit = p.stuck_time - 1e-9
        found = None
        for i, value in enumerate((yaw_rate, ay, swa, wheels)):     # ESTIMATES order, as raw
            k = ESTIMATES[i]
            held = held_of.get(k)
            if value is None or value != value or (value.__class__ is tuple and value[0] != value[0]):
                if held is not None:
                    del held_of[k]
                continue
            if held is None or held[0] != value:
                held_of[k] = [value, now, idx, None]       # changed: a new hold starts
                continue
            ranges = held[3]
            if ranges is None:
                if not now - held[1] >= limit:
                    continue                  # (not asked yet: nothing to build)
                start = held[2] - base
                ranges = held[3] = [[j, x, x] for j, x in enumerate(raws[start]) if j != i and x == x]
                later = raws[start + 1:]
            else:
                later = (raw,)
            for r in ranges:
                j = r[0]
                lo, hi = r[1], r[2]
                for row in later:
                    x = row[j]
                    if x == x:
                        # (min(lo, x) and max(hi, x) as comparisons: the same pick, ties included)
                        if x < lo:
                            lo = x
                        if x > hi:
                            hi = x
                r[1], r[2] = lo, hi
            if len(ranges) >= 2:
                if _median([hi - lo for _, lo, hi in ranges]) >= p.stuck_motion:
                    found = found or k
        if len(raws) >= 32:      # bounded (and freed a few at a time): only holds whose ranges are not built need them
            keep = min((h[2] for h in held_of.values() if h[3] is None), default=idx + 1)
            if keep > base:
                del raws[:keep - base]
                self._raws_base = keep
        return found

    def faults(self) -> frozenset[str]:
        return frozenset(self.latched) if self.latched else _NONE

    def report(self) -> dict:
        return {"cycles": self.cycles, "judged_cycles": self.judged_cycles,
                "worst_healthy_vote": round(self.worst_healthy, 3), "faults": dict(self.latched)}


_LAST_KEYS = ("vx", "voted", "judged", "swa_rate", "yaw_accel", "ax", "steady", "culprit", "worst",
              "gyro", "accel", "steering", "wheels")
_NONE: frozenset[str] = frozenset()
