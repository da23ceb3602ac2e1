"""Sensor models: each sensor group has its own sampling rate, transport delay, dynamics
(none / first-order lag / second-order low-pass), and each channel its resolution, noise
and saturation range (the DBC's signal ranges).

Output of a channel at time t: the sample taken at the last sampling instant t_k <= t
(zero-order hold), whose value is the filtered true signal at t_k - delay, plus Gaussian
noise (seeded numpy Generator), plus an optional constant error (hub forces), quantised to
the resolution and saturated at the range. Delays are rounded to the plant step.

The per-step arithmetic runs inside the plant kernel (kernel.py); this module holds the
configuration and turns it into arrays.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from rcp_gateway.wire.codec import WHEELS

KPH = 1.0 / 3.6
DEG = math.pi / 180.0

FILTER_NONE, FILTER_LAG, FILTER_2ND = 0, 1, 2


@dataclass(frozen=True)
class SensorSpec:
    """One sensor group. `delay` is the sensor's own transport delay; `extra_delay` is added
    on top (the thesis' added-sensor-delay study, 0-100 ms)."""
    rate_hz: float
    delay: float = 0.0               # s
    extra_delay: float = 0.0         # s
    filter: str = "none"             # "none", "lag" (first order) or "2nd" (second-order low-pass)
    time_constant: float = 0.0       # s, for "lag"
    bandwidth_hz: float = 0.0        # natural frequency, for "2nd"
    damping: float = 0.7             # damping ratio, for "2nd"

    def __post_init__(self):
        if not self.rate_hz > 0:
            raise ValueError(f"sensor rate_hz must be > 0, got {self.rate_hz!r}")
        if self.delay < 0 or self.extra_delay < 0:
            raise ValueError("sensor delay and extra_delay must be >= 0")
        if self.filter not in ("none", "lag", "2nd"):
            raise ValueError(f"sensor filter must be 'none', 'lag' or '2nd', got {self.filter!r}")
        if self.filter == "lag" and not self.time_constant > 0:
            raise ValueError("sensor filter 'lag' needs time_constant > 0")
        if self.filter == "2nd" and not (self.bandwidth_hz > 0 and self.damping > 0):
            raise ValueError("sensor filter '2nd' needs bandwidth_hz > 0 and damping > 0")


@dataclass(frozen=True)
class SensorConfig:
    """Defaults (our choice unless noted; docs/plant.md, "Sensors"):
    - steering: steering robot / angle sensor, "real time" (thesis): 100 Hz (DBC 10 ms), no delay.
    - imu: yaw-rate + acceleration sensor on the sprung mass, "minor delay" (thesis): 100 Hz,
      20 Hz 2nd-order low-pass (damping 0.7) + 5 ms.
    - wheel_speed: "real time" (thesis): 100 Hz, no delay.
    - hub: load-sensing hub bearings, 300 Hz sampling and 30 ms max response (thesis Table 1.3):
      first-order lag 10 ms (95 % at 30 ms) + zero-order hold at 300 Hz.
    - pressure: 100 Hz, 2 ms first-order lag.
    - ins: GPS/INS reference, 50 Hz, no delay.
    `noise` switches all random noise; `force_error` adds a constant per-channel hub-force error
    drawn uniformly within +-force_error_fraction of full scale (5 %: +-1 kN Fx, +-0.7 kN Fy,
    +-0.5 kN Fz; thesis Table 1.3)."""
    steering: SensorSpec = SensorSpec(rate_hz=100.0)
    imu: SensorSpec = SensorSpec(rate_hz=100.0, delay=0.005, filter="2nd", bandwidth_hz=20.0, damping=0.7)
    wheel_speed: SensorSpec = SensorSpec(rate_hz=100.0)
    hub: SensorSpec = SensorSpec(rate_hz=300.0, filter="lag", time_constant=0.010)
    pressure: SensorSpec = SensorSpec(rate_hz=100.0, filter="lag", time_constant=0.002)
    ins: SensorSpec = SensorSpec(rate_hz=50.0)
    noise: bool = True
    noise_scale: float = 1.0               # multiplies every channel's noise sigma (noise studies)
    force_error: bool = False
    force_error_fraction: float = 0.05

    def __post_init__(self):
        if not (isinstance(self.noise_scale, (int, float)) and 0.0 <= self.noise_scale < math.inf):
            raise ValueError(f"SensorConfig.noise_scale must be a finite number >= 0, got {self.noise_scale!r}")

    def with_extra_delay(self, **delays: float) -> "SensorConfig":
        """Copy with added delays per group, e.g. with_extra_delay(imu=0.05)."""
        changes = {}
        for group, d in delays.items():
            if group not in GROUPS:
                raise ValueError(f"unknown sensor group {group!r}; groups: {', '.join(GROUPS)}")
            changes[group] = dataclasses.replace(getattr(self, group), extra_delay=float(d))
        return dataclasses.replace(self, **changes)


GROUPS = ("steering", "imu", "wheel_speed", "hub", "pressure", "ins")


@dataclass(frozen=True)
class Channel:
    name: str                 # measurements() key
    group: str
    source: str               # truth() key it measures
    resolution: float         # SI (the DBC signal's scaling)
    noise_std: float          # SI, 1 sigma
    lo: float                 # saturation range, SI (the DBC signal's range)
    hi: float
    full_scale_error: float = 0.0  # N, hub channels: 5 % error bound at force_error_fraction=0.05


def _channels() -> tuple:
    ch = [
        Channel("steering_wheel_angle", "steering", "steering_wheel_angle", 0.1 * DEG, 0.05 * DEG, -900 * DEG, 900 * DEG),
        Channel("steering_wheel_rate", "steering", "steering_wheel_rate", 0.5 * DEG, 0.5 * DEG, -2000 * DEG, 2000 * DEG),
        Channel("yaw_rate", "imu", "yaw_rate", 0.01 * DEG, 0.1 * DEG, -300 * DEG, 300 * DEG),
        Channel("lateral_accel", "imu", "lateral_accel", 0.001, 0.02, -30.0, 30.0),
        Channel("longitudinal_accel", "imu", "longitudinal_accel", 0.001, 0.02, -30.0, 30.0),
    ]
    for w in WHEELS:
        ch.append(Channel(f"wheel_speed_{w}", "wheel_speed", f"wheel_speed_{w}", KPH / 32.0, 0.02, 0.0, 2047.96875 * KPH))
    for w in WHEELS:
        ch.append(Channel(f"lateral_force_{w}", "hub", f"lateral_force_{w}", 1.0, 20.0, -10000.0, 10000.0, 700.0))
    for w in WHEELS:
        ch.append(Channel(f"longitudinal_force_{w}", "hub", f"longitudinal_force_{w}", 1.0, 20.0, -10000.0, 10000.0, 1000.0))
    for w in WHEELS:
        ch.append(Channel(f"normal_force_{w}", "hub", f"normal_force_{w}", 1.0, 20.0, 0.0, 10000.0, 500.0))
    for w in WHEELS:
        ch.append(Channel(f"wheel_pressure_{w}_bar", "pressure", f"wheel_pressure_{w}_bar", 0.1, 0.3, 0.0, 250.0))
    ch += [
        Channel("reference_speed", "ins", "speed", 0.01 * KPH, 0.02, 0.0, 300.0 * KPH),
        Channel("reference_sideslip", "ins", "sideslip", 0.01 * DEG, 0.05 * DEG, -90 * DEG, 90 * DEG),
    ]
    return tuple(ch)


CHANNELS = _channels()
MEASUREMENT_NAMES = tuple(c.name for c in CHANNELS)


def _discrete_filter(spec: SensorSpec, dt: float):
    """(type, Ad 2x2, Bd 2) exact zero-order-hold discretisation of the sensor dynamics."""
    if spec.filter == "none":
        return FILTER_NONE, np.eye(2), np.zeros(2)
    if spec.filter == "lag":
        a = np.array([[-1.0 / spec.time_constant, 0.0], [0.0, 0.0]])
        b = np.array([1.0 / spec.time_constant, 0.0])
        kind = FILTER_LAG
    else:
        wn = 2.0 * math.pi * spec.bandwidth_hz
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * spec.damping * wn]])
        b = np.array([0.0, wn * wn])
        kind = FILTER_2ND
    m = [[a[0, 0] * dt, a[0, 1] * dt, b[0] * dt], [a[1, 0] * dt, a[1, 1] * dt, b[1] * dt], [0.0, 0.0, 0.0]]
    e = np.array(_expm3(m))
    return kind, e[:2, :2], e[:2, 2]


def _expm3(m):
    """Matrix exponential of a 3x3 list matrix: scaling and squaring with a Taylor series, in
    plain floats (scipy's expm calls BLAS, whose spinning threads slow the plant on small machines)."""
    norm = max(sum(abs(v) for v in row) for row in m)
    s = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    a = [[v / 2.0 ** s for v in row] for row in m]

    def mul(x, y):
        return [[sum(x[i][k] * y[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    e = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    term = [row[:] for row in e]
    for n in range(1, 20):
        term = [[v / n for v in row] for row in mul(term, a)]
        e = [[e[i][j] + term[i][j] for j in range(3)] for i in range(3)]
    for _ in range(s):
        e = mul(e, e)
    return e


@dataclass
class SensorArrays:
    """Everything the kernel needs, as arrays (one row per channel / group; columns kernel.CI_*, CF_*, GF_*)."""
    ch_int: np.ndarray     # (n, 3) group, truth index, filter kind
    ch_f: np.ndarray       # (n, 11) Ad (2x2 row-major), Bd (2), resolution, noise sigma, constant error, lo, hi
    ch_state: np.ndarray   # (n, 2) filter states
    ch_ring: np.ndarray    # (n, ring) filtered-signal history, one entry per plant step
    held: np.ndarray       # latest sampled outputs
    g_f: np.ndarray        # (groups, 2) sampling period, next sampling time
    g_delay_steps: np.ndarray
    bias_by_name: dict = field(default_factory=dict)


def build_sensor_arrays(cfg: SensorConfig, dt: float, truth_index: dict, truth0: np.ndarray,
                        rng: np.random.Generator) -> SensorArrays:
    n = len(CHANNELS)
    specs = [getattr(cfg, g) for g in GROUPS]
    delays = np.array([int(round((s.delay + s.extra_delay) / dt)) for s in specs], dtype=np.int64)
    ring = 1
    while ring < int(delays.max()) + 2:
        ring *= 2
    ch_group = np.array([GROUPS.index(c.group) for c in CHANNELS], dtype=np.int64)
    ch_src = np.array([truth_index[c.source] for c in CHANNELS], dtype=np.int64)
    kinds, ads, bds = [], [], []
    for c in CHANNELS:
        k, ad, bd = _discrete_filter(getattr(cfg, c.group), dt)
        kinds.append(k)
        ads.append(ad.reshape(4))
        bds.append(bd)
    # constant hub-force errors are drawn first, so the noise stream does not depend on them
    bias = np.zeros(n)
    u = rng.uniform(-1.0, 1.0, size=n)
    if cfg.force_error:
        scale = cfg.force_error_fraction / 0.05
        bias = np.array([u[i] * c.full_scale_error * scale for i, c in enumerate(CHANNELS)])
    v0 = truth0[ch_src]
    state = np.zeros((n, 2))
    state[:, 0] = v0                       # filters start in steady state
    res = np.array([c.resolution for c in CHANNELS])
    lo = np.array([c.lo for c in CHANNELS])
    hi = np.array([c.hi for c in CHANNELS])
    sigma = np.array([c.noise_std * cfg.noise_scale if cfg.noise else 0.0 for c in CHANNELS])
    ch_f = np.column_stack([np.array(ads), np.array(bds), res, sigma, bias, lo, hi])
    periods = np.array([1.0 / s.rate_hz for s in specs])
    arr = SensorArrays(
        ch_int=np.column_stack([ch_group, ch_src, np.array(kinds, dtype=np.int64)]).astype(np.int64),
        ch_f=np.ascontiguousarray(ch_f), ch_state=state,
        ch_ring=np.repeat(v0[:, None], ring, axis=1).copy(),
        held=np.zeros(n),
        g_f=np.column_stack([periods, periods]),     # first sample after t = 0
        g_delay_steps=delays,
        bias_by_name={c.name: float(bias[i]) for i, c in enumerate(CHANNELS)},
    )
    # the sample at t = 0: noise-free truth (plus constant error), quantised and saturated
    held = np.round((v0 + bias) / res) * res
    arr.held[:] = np.clip(held, lo, hi)
    return arr


# -- sensor faults: a sensor that is wrong inside its range (analytical-redundancy tests) ------

SENSOR_FAULT_KINDS = ("stuck", "offset")


@dataclass(frozen=True)
class SensorFault:
    """A sensor that sends valid frames (good CRC, counter, range) of a wrong value, from
    `start` to `end` s: `stuck` holds the value it had at `start` (or `value`, if given);
    `offset` adds `value`. The signal is a measurement's name (MEASUREMENT_NAMES), values SI.

    Spec (`--sensor-fault`, repeatable): KIND:SIGNAL[:VALUE[UNIT]]@T0[-T1], UNIT deg or deg/s
    (x pi/180), e.g. `offset:yaw_rate:5deg/s@2.0`, `stuck:steering_wheel_angle@1.0-3.0`."""
    kind: str
    signal: str
    value: float | None = None
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self):
        if self.kind not in SENSOR_FAULT_KINDS:
            raise ValueError(f"unknown sensor fault {self.kind!r} (known: {', '.join(SENSOR_FAULT_KINDS)})")
        if self.signal not in MEASUREMENT_NAMES:
            raise ValueError(f"sensor fault on {self.signal!r}: not a measurement (known: {', '.join(MEASUREMENT_NAMES)})")
        if self.kind == "offset" and self.value is None:
            raise ValueError("an offset sensor fault needs a value, e.g. offset:yaw_rate:5deg/s@2")
        if self.value is not None and not math.isfinite(self.value):
            raise ValueError(f"sensor fault value must be finite, got {self.value!r}")
        if not (math.isfinite(self.start) and self.start >= 0.0 and self.end > self.start):
            raise ValueError(f"sensor fault window [{self.start}, {self.end}) s must be 0 <= start < end")

    def __str__(self) -> str:
        """The spec this fault parses from (parse_sensor_fault(str(f)) == f, every float exactly)."""
        v = "" if self.value is None else f":{_spec_number(self.value)}"
        end = "" if self.end == math.inf else f"-{_spec_number(self.end, True)}"
        return f"{self.kind}:{self.signal}{v}@{_spec_number(self.start, True)}{end}"


def _spec_number(x: float, window: bool = False) -> str:
    """`:g` where it parses back to the same float, else repr; in the window (T0-T1) without an
    exponent and -0.0 as 0 (rcp_gateway.wire.faults.spec_number, which sim_plant does not import)."""
    s = f"{x:g}"
    if repr(float(s)) != repr(x):
        s = repr(x)
    if window and ("e" in s or s.startswith("-")):
        from decimal import Decimal
        s = "0" if x == 0.0 else format(Decimal(s), "f")
    return s


def parse_sensor_fault(spec: str) -> SensorFault:
    text = spec.strip()
    body, _, when = text.partition("@")
    parts = body.split(":")
    if len(parts) not in (2, 3) or not when:
        raise ValueError(f"sensor fault {spec!r}: expected KIND:SIGNAL[:VALUE]@T0[-T1]")
    value = None
    if len(parts) == 3:
        v = parts[2].strip()
        scale = 1.0
        for unit in ("deg/s", "deg"):
            if v.endswith(unit):
                v, scale = v[:-len(unit)], DEG
                break
        try:
            value = float(v) * scale
        except ValueError:
            raise ValueError(f"sensor fault {spec!r}: value {parts[2]!r} is not a number") from None
    t0, _, t1 = when.partition("-")
    try:
        start, end = float(t0), (float(t1) if t1 else math.inf)
    except ValueError:
        raise ValueError(f"sensor fault {spec!r}: window {when!r} is not T0[-T1] in seconds") from None
    return SensorFault(parts[0].strip(), parts[1].strip(), value, start, end)


class SensorFaults:
    """Applies SensorFaults to the plant node's measurements as they are sent (deterministic)."""

    def __init__(self, faults):
        self.faults = tuple(parse_sensor_fault(f) if isinstance(f, str) else f for f in faults)
        self._held: dict[int, float] = {}
        self.samples: dict[str, int] = {}      # faulted samples per fault (str)

    def apply(self, t: float, measurements: dict) -> dict:
        out = None
        for i, f in enumerate(self.faults):
            if not f.start <= t < f.end:
                continue
            out = dict(measurements) if out is None else out
            if f.kind == "stuck":
                held = self._held.setdefault(i, f.value if f.value is not None else measurements[f.signal])
                out[f.signal] = held
            else:
                out[f.signal] = out[f.signal] + f.value
            self.samples[str(f)] = self.samples.get(str(f), 0) + 1
        return measurements if out is None else out
