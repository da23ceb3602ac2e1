"""Evaluation of a run: FMVSS 126 Sine-with-Dwell criteria, the thesis' indexes, the
SAE 2013-01-0712 criteria and the summed brake input. Pure functions on numpy arrays, SI in.

Sign convention: steering wheel angle, yaw rate and lateral acceleration share one sign
convention (ISO 8855: positive to the left). Results are reported in the criteria's units
(%, m, deg/s, deg, km/h, bar s) with the unit in the key name where it is not SI.

Sources of the rules
--------------------
FMVSS 126 (49 CFR 571.126), pass criteria S5.2.1-S5.2.3 and data processing S7.11.
The CFR pages found with the `pages` search corpus (ecfr.io, law.cornell.edu,
edocket.access.gpo.gov 49cfr571.126) were reachable only at their opening, so the wording
checked is that of GB/T 30677-2014 (ACEA translation, "modified in relation to GTR 8"),
clauses 5.1.2-5.1.6 and 7.10.1-7.10.10, found with the `code` corpus (stored file id
69739314407); GTR 8 and FMVSS 126 carry the same text, and ECE R13-H's "Raw yaw rate
data is filtered with a 12-pole phaseless Butterworth filter and a cut-off frequency of
6 Hz" (pages corpus, odge.de) agrees. The S-numbers below are the CFR's (our mapping of
the GB/T clauses). Criteria also in docs/reference.md section 1 and thesis Table 2.2,
eq. (2-1), (2-2):

* S7.11.1-3: steering wheel angle filtered by a 12-pole phaseless Butterworth, cutoff
  10 Hz; yaw rate and lateral acceleration likewise at 6 Hz; each then zeroed on static
  pre-test data. (Not 2-pole: the text says 12-pole.) Our realisation: a 6th-order
  Butterworth run forward and backward (`scipy.signal.butter(6, ..., output="sos")` +
  `sosfiltfilt`, the second-order-section form of butter + filtfilt, which stays
  well-conditioned at 6 Hz / 1 kHz): 12 poles in all, zero phase. On the ideal SwD
  profile (slope corners at the start and at COS) this filter moves BOS about 6 ms
  earlier and COS about 14 ms later than the analytic times (tests/test_evaluation.py).
  The lateral acceleration is taken as given at the CG (the CFR's roll and sensor
  position corrections are the recorder's business; simulation truth needs none).
* S7.11.4: steering rate = derivative of the filtered angle, then a moving 0.1 s running
  average (ours: centred window).
* S7.11.5: zeroing range = the 1.0 s before the first instant the steering rate exceeds
  75 deg/s, provided it then stays above 75 deg/s for at least 200 ms (else the next such
  instant). Zeroing = subtracting the mean over that range. If the record holds less than
  1.0 s before that instant, what there is is used (our choice).
* S7.11.6: BOS = first instant, after the end of the zeroing range, that the filtered and
  zeroed steering angle reaches 5 deg in the direction of the initial steer; interpolated.
* S7.11.7: COS = the time the steering angle returns to zero at the completion of the
  Sine-with-Dwell steering; interpolated. Ours, precisely: after BOS the steering crosses
  zero once (the reversal), builds the opposite lobe (>= 5 deg) and dwells; COS is the
  first return to zero after that opposite lobe (first sample on the initial-steer side
  of zero, or at zero, after the lobe), linearly interpolated.
* S5.2.1/S5.2.2 and S7.11.8: the ratios use "the first peak value of yaw rate recorded
  after the steering wheel angle changes sign (between first and second peaks)", i.e.
  "the first local yaw rate peak produced by the reversal of the steering wheel" - the
  peak in the reversal direction, not the response to the first half-wave. Yaw rate at
  COS + 1.000 s and COS + 1.750 s by interpolation. Pass: < 35 % and < 20 %. The ratio is
  signed (a yaw rate that has crossed to the other side gives a negative ratio), as the
  text "shall not exceed ... percent of the first peak" reads.
* S5.2.3/S5.2.4 and S7.11.9: lateral velocity = integral of the (filtered, zeroed) CG
  lateral acceleration, zeroed at BOS; lateral displacement = its integral, zeroed at
  BOS; value at BOS + 1.07 s by interpolation; pass >= 1.83 m (GVWR <= 3500 kg).
  (S5.2.3 applies only at amplitudes >= 5 x delta(0.3 g); we always report it.)

The thesis' own indexes (chapter 5) and the SAE 2013-01-0712 criteria are documented on
their functions.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Mapping

import numpy as np
from scipy.integrate import cumulative_trapezoid, trapezoid
from scipy.signal import butter, find_peaks, sosfiltfilt

from rcp_gateway.wire.ids import WHEELS   # (no imports of its own: this stays a leaf)

DEG = math.pi / 180.0
G = 9.80665

# FMVSS 126 constants (S5.2, S7.11)
STEER_CUTOFF_HZ = 10.0
YAW_CUTOFF_HZ = 6.0
LAT_ACCEL_CUTOFF_HZ = 6.0
BUTTER_ORDER = 6                      # x2 passes = the "12-pole phaseless" filter
STEER_RATE_AVG_S = 0.1
STEER_RATE_THRESHOLD = 75.0 * DEG     # rad/s
STEER_RATE_HOLD_S = 0.200
ZEROING_RANGE_S = 1.0
BOS_THRESHOLD = 5.0 * DEG             # rad
YRR_T1_S, YRR_T2_S = 1.0, 1.75
# The body's footprint for 'body_departure_m' (thesis Appendix via shared/docs/reference.md: length
# 4675 mm, width 1890 mm, wheelbase 2705 mm, CG 1199 mm behind the front axle; the split of the
# 1970 mm of overhang is not in the OCR: ours, equal front and rear). Corners (x forward, y left)
# relative to the CG: front 1.199 + 0.985 m, rear -(1.506 + 0.985) m, +-0.945 m.
BODY_CORNERS_M = ((2.184, 0.945), (2.184, -0.945), (-2.491, 0.945), (-2.491, -0.945))
YRR_LIMIT_1_PCT, YRR_LIMIT_2_PCT = 35.0, 20.0
LAT_DISP_T_S = 1.07
LAT_DISP_LIMIT_M = 1.83

# --------------------------------------------------------------------------- helpers

def _series(name: str, values, n: int | None = None) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {a.shape}")
    if n is not None and a.size != n:
        raise ValueError(f"{name} has {a.size} samples but t has {n} (mismatched lengths)")
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ValueError(f"{name} contains {bad} NaN/inf sample(s)")
    return a


def _check_time(t) -> np.ndarray:
    t = _series("t", t)
    if t.size < 3:
        raise ValueError(f"need at least 3 samples, got {t.size}")
    if not np.all(np.diff(t) > 0):
        raise ValueError("t must be strictly increasing")
    return t


def _uniform(t: np.ndarray, *signals: np.ndarray):
    """(t_uniform, dt, signals on it). A non-uniform record is resampled linearly onto
    the grid of its median step (our choice; the CFR assumes uniform sampling)."""
    dts = np.diff(t)
    dt = float(np.median(dts))
    if np.max(np.abs(dts - dt)) <= 1e-6 * dt:
        return t, dt, signals
    n = int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    tu = t[0] + dt * np.arange(n)
    return tu, dt, tuple(np.interp(tu, t, s) for s in signals)


def _lowpass(x: np.ndarray, cutoff_hz: float, fs: float) -> np.ndarray:
    """The "12-pole phaseless Butterworth" of S7.11.1-3 (see the module docstring)."""
    if not cutoff_hz < 0.5 * fs:
        raise ValueError(f"sampling rate {fs:.1f} Hz too low for a {cutoff_hz} Hz filter")
    sos = butter(BUTTER_ORDER, cutoff_hz / (0.5 * fs), output="sos")
    padlen = 3 * (2 * len(sos) + 1)
    if x.size <= padlen:
        raise ValueError(f"record too short to filter ({x.size} samples, need > {padlen})")
    return sosfiltfilt(sos, x)


def _crossing_time(t: np.ndarray, v: np.ndarray, level: float, i: int) -> float:
    """Time where v reaches `level` between samples i-1 and i (v[i-1] < level <= v[i])."""
    if i <= 0:
        return float(t[0])
    v0, v1 = v[i - 1], v[i]
    if v1 == v0:
        return float(t[i])
    return float(t[i - 1] + (level - v0) / (v1 - v0) * (t[i] - t[i - 1]))


def _zeroing_end(t: np.ndarray, dt: float, swa_f: np.ndarray) -> int:
    """Index of the instant that ends the S7.11.5 zeroing range."""
    rate = np.gradient(swa_f, dt)
    n = max(1, int(round(STEER_RATE_AVG_S / dt)))
    rate = np.convolve(rate, np.ones(n) / n, mode="same")
    above = np.abs(rate) > STEER_RATE_THRESHOLD
    hold = max(1, int(math.ceil(STEER_RATE_HOLD_S / dt)))
    i = 0
    while True:
        idx = np.flatnonzero(above[i:])
        if idx.size == 0:
            break
        i0 = i + int(idx[0])
        run_end = i0 + hold
        if run_end <= above.size and np.all(above[i0:run_end]):
            return i0
        # next instant the rate exceeds 75 deg/s: after this run ends
        nxt = np.flatnonzero(~above[i0:])
        if nxt.size == 0:
            break
        i = i0 + int(nxt[0])
    raise ValueError("no beginning of steer (BOS): the steering rate never exceeds 75 deg/s for "
                     "200 ms (S7.11.5), so no zeroing range and no Sine-with-Dwell steer")


@dataclass(frozen=True)
class _SteerEvents:
    zeroing_end_s: float
    bos_s: float
    steering_reversal_s: float
    cos_s: float
    direction: int            # +1: initial steer positive (left), -1: negative (right)
    i_zero: tuple             # (start, end) sample indices of the zeroing range
    amplitude: float          # max |zeroed steering| (rad)


def _steer_events(t: np.ndarray, dt: float, swa_f: np.ndarray) -> tuple[_SteerEvents, np.ndarray]:
    """Zeroing range, BOS, steering reversal and COS from the filtered steering angle.
    Returns the events and the zeroed steering."""
    if np.max(np.abs(swa_f - swa_f[0])) < BOS_THRESHOLD:
        raise ValueError("no beginning of steer (BOS): the steering angle never reaches 5 deg "
                         "(S7.11.6)")
    iz = _zeroing_end(t, dt, swa_f)
    i0 = max(0, iz - int(round(ZEROING_RANGE_S / dt)))
    sl = slice(i0, iz) if iz > i0 else slice(iz, iz + 1)
    swa = swa_f - np.mean(swa_f[sl])
    after = np.flatnonzero(np.abs(swa[iz:]) >= BOS_THRESHOLD)
    if after.size == 0:
        raise ValueError("no beginning of steer (BOS): the zeroed steering angle never reaches "
                         "5 deg after the zeroing range (S7.11.6)")
    ib = iz + int(after[0])
    s = 1 if swa[ib] > 0 else -1
    sv = s * swa                                   # initial-steer direction positive
    bos = _crossing_time(t, sv, BOS_THRESHOLD, ib) if ib > iz else float(t[ib])
    rev = np.flatnonzero(sv[ib:] <= 0.0)
    if rev.size == 0:
        raise ValueError("the steering never reverses after BOS: no completion of steer (COS)")
    ir = ib + int(rev[0])
    reversal = _crossing_time(t, -sv, 0.0, ir)
    lobe = np.flatnonzero(-sv[ir:] >= BOS_THRESHOLD)
    if lobe.size == 0:
        raise ValueError("the steering reversal never reaches 5 deg: no Sine-with-Dwell second "
                         "lobe, no completion of steer (COS)")
    il = ir + int(lobe[0])
    back = np.flatnonzero(sv[il:] >= 0.0)
    if back.size == 0:
        raise ValueError("the steering never returns to zero after the dwell: no completion of "
                         "steer (COS) in the record (S7.11.7)")
    ic = il + int(back[0])
    cos = _crossing_time(t, sv, 0.0, ic)
    ev = _SteerEvents(float(t[iz]), bos, reversal, cos, s, (sl.start, sl.stop),
                      float(np.max(np.abs(swa))))
    return ev, swa


def _cumtrapz(y: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)
    return out


# --------------------------------------------------------------------------- FMVSS 126

@dataclass(frozen=True)
class Fmvss126Result:
    """FMVSS 126 Sine-with-Dwell evaluation (times in s, angles rad, rates rad/s;
    ratios in percent of the first reversal yaw-rate peak)."""
    bos_s: float
    cos_s: float
    zeroing_end_s: float
    steering_reversal_s: float
    initial_steer_direction: int          # +1 left (positive) first, -1 right first
    steering_amplitude: float             # rad, max |zeroed filtered steering|
    first_peak_yaw_rate: float            # rad/s, magnitude, in the reversal direction
    first_peak_time_s: float
    first_peak_is_local: bool             # False: no local peak, max of the window used
    yaw_rate_1_00: float                  # rad/s at COS + 1.0 s, reversal direction positive
    yaw_rate_1_75: float
    yaw_rate_ratio_1_00: float            # %
    yaw_rate_ratio_1_75: float            # %
    lateral_displacement_m: float         # at BOS + 1.07 s, initial-steer direction positive
    pass_yaw_rate_1_00: bool
    pass_yaw_rate_1_75: bool
    pass_lateral_displacement: bool
    passed: bool
    filtered: bool

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pass"] = d.pop("passed")
        d["steering_amplitude_deg"] = d.pop("steering_amplitude") / DEG
        d["first_peak_yaw_rate_dps"] = self.first_peak_yaw_rate / DEG
        d["first_peak_yaw_rate_rad_s"] = d.pop("first_peak_yaw_rate")
        d["yaw_rate_1_00_dps"] = d.pop("yaw_rate_1_00") / DEG
        d["yaw_rate_1_75_dps"] = d.pop("yaw_rate_1_75") / DEG
        return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in d.items()}


def fmvss126(t, steering_wheel_angle, yaw_rate, lateral_accel, *, filter: bool = True) -> Fmvss126Result:
    """FMVSS 126 S5.2 criteria with the S7.11 processing chain (module docstring).

    t [s], steering_wheel_angle [rad], yaw_rate [rad/s], lateral_accel [m/s2] (CG, same
    sign convention as the steering). filter=False skips the Butterworth filters (already
    filtered or ideal data); zeroing, BOS/COS, interpolation and integration stay.
    Raises ValueError: NaN/inf, mismatched lengths, no BOS, no COS, record ending before
    COS + 1.75 s, no yaw-rate response to the steering reversal.
    """
    t = _check_time(t)
    swa = _series("steering_wheel_angle", steering_wheel_angle, t.size)
    r = _series("yaw_rate", yaw_rate, t.size)
    ay = _series("lateral_accel", lateral_accel, t.size)
    t, dt, (swa, r, ay) = _uniform(t, swa, r, ay)
    fs = 1.0 / dt
    if filter:
        swa = _lowpass(swa, STEER_CUTOFF_HZ, fs)
        r = _lowpass(r, YAW_CUTOFF_HZ, fs)
        ay = _lowpass(ay, LAT_ACCEL_CUTOFF_HZ, fs)
    ev, _ = _steer_events(t, dt, swa)
    zr = slice(*ev.i_zero)
    r = r - np.mean(r[zr])
    ay = ay - np.mean(ay[zr])
    s = ev.direction

    t_need = ev.cos_s + YRR_T2_S
    if t[-1] < t_need - 1e-9 * max(1.0, abs(t_need)):
        raise ValueError(f"record ends at {t[-1]:.3f} s, before COS + 1.75 s = {t_need:.3f} s "
                         f"(COS = {ev.cos_s:.3f} s)")

    # first local yaw-rate peak produced by the steering reversal (S7.11.8)
    q = -s * r                                     # reversal direction positive
    i_rev = int(np.searchsorted(t, ev.steering_reversal_s))
    i_end = int(np.searchsorted(t, t_need, side="right"))
    seg = q[i_rev:i_end]
    if seg.size == 0 or np.max(seg) <= 0.0:
        raise ValueError("the yaw rate never responds to the steering reversal (no yaw rate in "
                         "the reversal direction before COS + 1.75 s): no first peak (S7.11.8)")
    peaks, _ = find_peaks(seg, height=0.0, prominence=0.02 * float(np.max(seg)))
    if peaks.size:
        ip, local = i_rev + int(peaks[0]), True
    else:
        ip, local = i_rev + int(np.argmax(seg)), False
    peak = float(q[ip])
    q1 = float(np.interp(ev.cos_s + YRR_T1_S, t, q))
    q2 = float(np.interp(ev.cos_s + YRR_T2_S, t, q))
    ratio1 = 100.0 * q1 / peak
    ratio2 = 100.0 * q2 / peak

    # lateral displacement at BOS + 1.07 s (S7.11.9): double integral from BOS
    n = max(2, int(math.ceil(LAT_DISP_T_S / dt)) + 1)
    tt = np.linspace(ev.bos_s, ev.bos_s + LAT_DISP_T_S, n)
    a = s * np.interp(tt, t, ay)
    h = tt[1] - tt[0]
    disp = float(_cumtrapz(_cumtrapz(a, h), h)[-1])

    p1 = ratio1 < YRR_LIMIT_1_PCT
    p2 = ratio2 < YRR_LIMIT_2_PCT
    p3 = disp >= LAT_DISP_LIMIT_M
    return Fmvss126Result(
        bos_s=ev.bos_s, cos_s=ev.cos_s, zeroing_end_s=ev.zeroing_end_s,
        steering_reversal_s=ev.steering_reversal_s, initial_steer_direction=s,
        steering_amplitude=ev.amplitude, first_peak_yaw_rate=peak,
        first_peak_time_s=float(t[ip]), first_peak_is_local=local,
        yaw_rate_1_00=q1, yaw_rate_1_75=q2, yaw_rate_ratio_1_00=ratio1,
        yaw_rate_ratio_1_75=ratio2, lateral_displacement_m=disp,
        pass_yaw_rate_1_00=bool(p1), pass_yaw_rate_1_75=bool(p2),
        pass_lateral_displacement=bool(p3), passed=bool(p1 and p2 and p3), filtered=bool(filter))


# --------------------------------------------------------------------------- thesis indexes

def thesis_indexes(t, x, y, yaw, yaw_rate, steering_wheel_angle, *, bos=None, cos=None,
                   yaw_rate_ref=None, speed=None, corners=BODY_CORNERS_M) -> dict:
    """The thesis' indexes for a Sine-with-Dwell (or similar steer-reversal) run.

    t [s], x, y [m] (CG, ground frame), yaw [rad], yaw_rate [rad/s], steering [rad];
    optional yaw_rate_ref [rad/s] (the controller's reference), speed [m/s]. bos/cos
    default to the FMVSS 126 events of the steering (filtered as in S7.11); the initial
    steer direction always comes from the steering.

    The OCR of chapter 5 keeps only the table titles and numbers (thesis OCR lines
    1152-1191: Tables 5.1-5.5, "Figure 5.14 ... (5): yaw angle"; lines 1262-1263 of the
    abstract: "a path departure distance and yaw angle are suggested as novel performance
    indexes"); the defining text is illegible. Our definitions, with the evaluation window
    W = [BOS, COS + 1.75 s] (the end of the FMVSS 126 stability window, clipped to the
    record) as "the maneuver":

    - 'peak_yaw_rate_dps': max yaw rate (deg/s) of the response to the first half sine,
      in the initial-steer direction: over [BOS, first time after the steering reversal
      that the yaw rate returns to zero] (thesis Table 4.6 "maximum yaw rate in initial
      half sine input").
    - Yaw angle per lobe (issue 13: one maximum over W fell in different lobes for
      different controllers). 'yaw_angle_lobe1_deg': the heading swing of the first lobe, in
      the initial-steer direction, max of s (yaw - yaw(BOS)) from BOS until the yaw rate
      first returns to zero after the steering reversal (t_lobe); 'yaw_angle_lobe2_deg': the
      swing of the reversal lobe, max of s (yaw(t_lobe) - yaw) from t_lobe to the end of W.
      'yaw_angle_deg' is the reversal lobe's: that is where the Sine with Dwell's
      instability shows (a car that spins swings on past 90 deg there). The thesis' "Max. yaw
      angle" (Table 2.2, OCR lines 734-737) does not say which lobe. 'yaw_angle_max_deg':
      the old index, max |yaw - yaw(BOS)| over W; 'yaw_angle_end_deg': yaw(end of W) -
      yaw(BOS), initial-steer direction positive.
    - 'path_departure_m' (only with yaw_rate_ref): the largest distance, over W, of the CG
      from one fixed geometric path of the driver's intent: from the CG's position and
      heading at BOS, course_ref = yaw(BOS) + integral of yaw_rate_ref, path_ref = integral
      of v(BOS) (cos, sin)(course_ref), at the constant speed at BOS (`speed` if given, else
      |d(x, y)/dt|), extended to the end of the record; distance = nearest distance to that
      path, sampled at 100 Hz. Before BOS no controller acts, so every run of one maneuver
      and one entry speed has the same reference path (with yaw_rate_ref from the steering
      and that speed, as `lockstep.simulate.driver_reference` computes it): a car that brakes
      or spins cannot shorten its own reference. Max over W, not a value at one instant: a
      ranking must not depend on the moment it is read. Without yaw_rate_ref the key is
      omitted (not faked).
    """
    t = _check_time(t)
    n = t.size
    x = _series("x", x, n)
    y = _series("y", y, n)
    psi = np.unwrap(_series("yaw", yaw, n))
    r = _series("yaw_rate", yaw_rate, n)
    swa = _series("steering_wheel_angle", steering_wheel_angle, n)
    extra = []
    if yaw_rate_ref is not None:
        extra.append(_series("yaw_rate_ref", yaw_rate_ref, n))
    if speed is not None:
        extra.append(_series("speed", speed, n))
    tu, dt, sig = _uniform(t, x, y, psi, r, swa, *extra)
    x, y, psi, r, swa = sig[:5]
    rest = list(sig[5:])
    r_ref = rest.pop(0) if yaw_rate_ref is not None else None
    v = rest.pop(0) if speed is not None else None
    t = tu

    ev, _ = _steer_events(t, dt, _lowpass(swa, STEER_CUTOFF_HZ, 1.0 / dt))
    s = ev.direction
    t_bos = ev.bos_s if bos is None else float(bos)
    t_cos = ev.cos_s if cos is None else float(cos)
    if not t[0] <= t_bos < t_cos <= t[-1]:
        raise ValueError(f"need t[0] <= BOS < COS <= t[-1], got BOS={t_bos}, COS={t_cos}")
    t_end = min(t_cos + YRR_T2_S, float(t[-1]))
    i_b = int(np.searchsorted(t, t_bos))
    i_e = int(np.searchsorted(t, t_end, side="right"))
    out: dict = {"bos_s": t_bos, "cos_s": t_cos, "window_end_s": t_end,
                 "initial_steer_direction": s}

    # peak yaw rate of the first half-wave response
    sr = s * r
    i_rev = int(np.searchsorted(t, ev.steering_reversal_s))
    back = np.flatnonzero(sr[i_rev:] <= 0.0)
    i_lobe = i_rev + int(back[0]) if back.size else i_e
    out["peak_yaw_rate_dps"] = float(np.max(sr[i_b:max(i_lobe, i_b + 1)])) / DEG

    # yaw angle, per lobe
    psi_b = float(np.interp(t_bos, t, psi))
    dpsi = psi[i_b:i_e] - psi_b
    out["yaw_angle_max_deg"] = float(np.max(np.abs(dpsi))) / DEG if dpsi.size else 0.0
    out["yaw_angle_end_deg"] = s * (float(np.interp(t_end, t, psi)) - psi_b) / DEG
    i_l = min(max(i_lobe, i_b + 1), i_e)
    out["yaw_angle_lobe1_deg"] = max(0.0, float(np.max(s * (psi[i_b:i_l] - psi_b)))) / DEG
    out["yaw_angle_lobe2_deg"] = (max(0.0, float(np.max(s * (psi[i_l - 1] - psi[i_l - 1:i_e])))) / DEG
                                  if i_e > i_l - 1 else 0.0)
    out["yaw_angle_deg"] = out["yaw_angle_lobe2_deg"]

    # path departure from the fixed reference path
    if r_ref is not None:
        vx, vy = np.gradient(x, dt), np.gradient(y, dt)
        sp = v if v is not None else np.hypot(vx, vy)
        v_bos = float(np.interp(t_bos, t, sp))
        tt = np.concatenate(([t_bos], t[t > t_bos]))
        chi = psi_b + cumulative_trapezoid(np.interp(tt, t, r_ref), tt, initial=0.0)
        xr = float(np.interp(t_bos, t, x)) + cumulative_trapezoid(v_bos * np.cos(chi), tt, initial=0.0)
        yr = float(np.interp(t_bos, t, y)) + cumulative_trapezoid(v_bos * np.sin(chi), tt, initial=0.0)
        step = max(1, int(round(0.01 / dt)))              # 100 Hz is plenty for a distance
        xr, yr = xr[::step], yr[::step]
        tw = np.arange(t_bos, t_end + 1e-9, 0.01)
        xw, yw, pw = np.interp(tw, t, x), np.interp(tw, t, y), np.interp(tw, t, psi)
        # (max of a list in point order: the same pick as max() over one call per point, NaN included)
        out["path_departure_m"] = max(_distances_to_polyline(xw, yw, xr, yr).tolist())
        # The body's footprint: the farthest of its four corners from the same path, less the
        # half width (a car on the path, straight ahead, scores 0). A car that spins swings its
        # ends across the road while its CG may stay near the path. The path is continued
        # backwards, straight along the heading at BOS, so the rear corners behind the start
        # point measure their lateral distance, not the distance to the start point.
        back = np.linspace(-10.0, 0.0, 11)[:-1]
        xb = np.concatenate((float(np.interp(t_bos, t, x)) + back * math.cos(psi_b), xr))
        yb = np.concatenate((float(np.interp(t_bos, t, y)) + back * math.sin(psi_b), yr))
        half_width = max(abs(cy) for _cx, cy in corners)
        c, sn = np.cos(pw)[:, None], np.sin(pw)[:, None]
        cx = np.array([float(k[0]) for k in corners])
        cy = np.array([float(k[1]) for k in corners])
        # every corner of every point, rows in (point, corner) order: px + cx ci - cy si, ...
        bx = (xw[:, None] + cx * c - cy * sn).ravel()
        by = (yw[:, None] + cx * sn + cy * c).ravel()
        out["body_departure_m"] = max(_distances_to_polyline(bx, by, xb, yb).tolist()) - half_width
        out["path_departure_window_s"] = [t_bos, t_end]
    return out


_GRID = 1 << 15      # elements per block of _distances_to_polyline (256 kB temporaries: 3x quicker than 2 MB ones)


def _distances_to_polyline(px: np.ndarray, py: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """_distance_to_polyline of every point (px[i], py[i]), as an array. The same elementwise
    operations, on a (points, segments) grid in blocks of rows instead of one call per
    point (numpy's elementwise arithmetic, hypot and min do not depend on the array's
    shape: the same numbers, bit for bit; tests/test_evaluation.py compares the two)."""
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    if xs.size == 1:
        return np.array([_distance_to_polyline(float(a), float(b), xs, ys) for a, b in zip(px, py)])
    ax, ay_ = xs[:-1], ys[:-1]
    dx, dy = np.diff(xs), np.diff(ys)
    l2 = dx * dx + dy * dy
    segment = l2 > 0
    out = np.empty(px.size)
    rows = max(1, _GRID // ax.size)
    for i in range(0, px.size, rows):
        qx, qy = px[i:i + rows, None], py[i:i + rows, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(segment, ((qx - ax) * dx + (qy - ay_) * dy) / l2, 0.0)
        u = np.clip(u, 0.0, 1.0)
        out[i:i + rows] = np.min(np.hypot(ax + u * dx - qx, ay_ + u * dy - qy), axis=1)
    return out


def _distance_to_polyline(px: float, py: float, xs: np.ndarray, ys: np.ndarray) -> float:
    if xs.size == 1:
        return float(math.hypot(px - xs[0], py - ys[0]))
    ax, ay_ = xs[:-1], ys[:-1]
    dx, dy = np.diff(xs), np.diff(ys)
    l2 = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(l2 > 0, ((px - ax) * dx + (py - ay_) * dy) / l2, 0.0)
    u = np.clip(u, 0.0, 1.0)
    d = np.hypot(ax + u * dx - px, ay_ + u * dy - py)
    return float(np.min(d))


# --------------------------------------------------------------------------- SAE criteria

SAE_KEYS = ("yaw_rate_rmse_dps", "sideslip_rms_deg", "speed_loss_mps", "speed_loss_kmh",
            "tyre_energy_dissipation_kj", "em_energy_kj", "em_consumed_kj", "em_recuperated_kj",
            "dynamic_tyre_load_factor")


def sae_criteria(t, yaw_rate, yaw_rate_ref, sideslip, speed, *, t_start=None, t_end=None,
                 normal_force: Mapping[str, np.ndarray] | None = None,
                 tyre: Mapping[str, tuple] | None = None,
                 em_power: Mapping[str, np.ndarray] | None = None) -> dict:
    """Criteria of Shyrokau et al., SAE 2013-01-0712, eq. (22)-(27), over [t_start, t_end]
    (default: the whole record). Every key of SAE_KEYS is in the result; one whose input is
    None is None there (evaluate_run says why in its 'omitted').

    - eq. (22) 'yaw_rate_rmse_dps' = sqrt(1/T integral (r_ref - r)^2 dt), deg/s
    - eq. (23) 'sideslip_rms_deg' = sqrt(1/T integral beta^2 dt), deg
    - eq. (24) 'speed_loss_kmh' = V(start) - V(end), km/h (also 'speed_loss_mps')
    - eq. (25) 'tyre_energy_dissipation_kj' (tyre {wheel: (Fx, Fy, Vsx, Vsy)}, wheel frame):
      1e-3 * sum_i integral (Fx_i Vsx_i - Fy_i Vsy_i) dt, kJ, with Vsx = omega r_e - v_x and
      Vsy = v_y of the contact point (the plant's truth 'slip_velocity_x/y'). The paper's
      F V products are the power the contact patch dissipates; in our signs (Vsy = v_y and
      Fy ~ -C alpha oppose) that is +Fx Vsx - Fy Vsy. The relaxation-length tyre can return
      a little energy for an instant (the carcass' stored energy); the integral is reported.
    - eq. (26) 'em_energy_kj' (em_power {wheel: electrical power at the battery, W, > 0
      drawn}): 1e-3 * sum_i integral P_em,i dt, kJ, negative = recuperated (the paper's
      sign); 'em_consumed_kj' integrates the positive part, 'em_recuperated_kj' the
      magnitude of the negative part (so em_energy = consumed - recuperated).
    - eq. (27) 'dynamic_tyre_load_factor' (normal_force {wheel: Fz [N]}):
      0.25 * sum_i sqrt(1/T integral (Fz_i - Fz_i,static)^2 dt) / Fz_i,static, with the
      static load = Fz_i at the window start (our choice).
    """
    t = _check_time(t)
    n = t.size
    t0 = float(t[0]) if t_start is None else float(t_start)
    t1 = float(t[-1]) if t_end is None else float(t_end)
    if not t[0] <= t0 < t1 <= t[-1]:
        raise ValueError(f"window [{t0}, {t1}] not inside the record [{t[0]}, {t[-1]}]")
    tt = np.concatenate(([t0], t[(t > t0) & (t < t1)], [t1]))
    T = t1 - t0

    def on(a):
        return np.interp(tt, t, a)

    def mean_sq(a):
        return float(trapezoid(a * a, tt)) / T

    out: dict = {"t_start_s": t0, "t_end_s": t1, **{k: None for k in SAE_KEYS}}
    if yaw_rate is not None and yaw_rate_ref is not None:
        e = on(_series("yaw_rate_ref", yaw_rate_ref, n)) - on(_series("yaw_rate", yaw_rate, n))
        out["yaw_rate_rmse_dps"] = math.sqrt(mean_sq(e)) / DEG
    if sideslip is not None:
        out["sideslip_rms_deg"] = math.sqrt(mean_sq(on(_series("sideslip", sideslip, n)))) / DEG
    if speed is not None:
        v = on(_series("speed", speed, n))
        out["speed_loss_mps"] = float(v[0] - v[-1])
        out["speed_loss_kmh"] = float(v[0] - v[-1]) * 3.6
    if tyre is not None:
        e_tyre = 0.0
        for w in WHEELS:
            fx, fy, vsx, vsy = (on(_series(f"{k}_{w}", a, n)) for k, a in
                                zip(("longitudinal_force", "lateral_force", "slip_velocity_x",
                                     "slip_velocity_y"), tyre[w]))
            e_tyre += float(trapezoid(fx * vsx - fy * vsy, tt))
        out["tyre_energy_dissipation_kj"] = 1e-3 * e_tyre
    if em_power is not None:
        cons = rec = 0.0
        for w in WHEELS:
            pw = on(_series(f"em_power_{w}", em_power[w], n))
            cons += float(trapezoid(np.maximum(pw, 0.0), tt))
            rec += float(trapezoid(np.maximum(-pw, 0.0), tt))
        out["em_consumed_kj"] = 1e-3 * cons
        out["em_recuperated_kj"] = 1e-3 * rec
        out["em_energy_kj"] = 1e-3 * (cons - rec)
    if normal_force is not None:
        terms = []
        for w in WHEELS:
            fz = on(_series(f"normal_force_{w}", normal_force[w], n))
            if fz[0] <= 0:
                raise ValueError(f"normal_force_{w} static load must be > 0, got {fz[0]}")
            terms.append(math.sqrt(mean_sq(fz - fz[0])) / fz[0])
        out["dynamic_tyre_load_factor"] = 0.25 * sum(terms)
    return out


# --------------------------------------------------------------------------- brake input

def brake_input(t, wheel_pressure_bar: Mapping[str, np.ndarray]) -> dict:
    """Summed brake input (thesis Table 3.5): integral over time of each wheel's brake
    pressure, trapezoidal. wheel_pressure_bar: {"fl"|"FL": bar, ...}. The thesis' unit
    is not legible in the OCR (Table 3.5, lines 901-913, gives bare numbers); ours is
    bar s (pressure in bar, time in s), keys '<fl|fr|rl|rr>_bar_s' and 'total_bar_s'."""
    t = _check_time(t)
    p = {str(k).lower(): v for k, v in wheel_pressure_bar.items()}
    missing = [w for w in WHEELS if w not in p]
    if missing:
        raise ValueError(f"wheel pressures missing for {missing}")
    out = {}
    for w in WHEELS:
        out[f"{w}_bar_s"] = float(trapezoid(_series(f"wheel_pressure_{w}_bar", p[w], t.size), t))
    out["total_bar_s"] = float(sum(out[f"{w}_bar_s"] for w in WHEELS))
    return out


# --------------------------------------------------------------------------- one run

def _finite_on(a: np.ndarray, mask: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(a[mask])))


def evaluate_run(history: Mapping[str, np.ndarray], *, maneuver: str, filter: bool = True) -> dict:
    """One JSON-able dict for a run history (keys 't', 'steering_wheel_angle', 'yaw_rate',
    'lateral_accel', 'x', 'y', 'yaw', 'sideslip', 'speed', 'yaw_rate_ref',
    'wheel_pressure_<fl|fr|rl|rr>_bar', 'normal_force_<wheel>', 'longitudinal_force_<wheel>',
    'lateral_force_<wheel>', 'slip_velocity_x/y_<wheel>', 'em_power_<wheel>' as available).

    "sine-with-dwell": 'fmvss126' (required series: t, steering_wheel_angle, yaw_rate,
    lateral_accel; errors propagate), 'thesis_indexes', 'lateral_accel_g' (max/min over the
    record, initial-steer direction positive, thesis Table 4.7), and over [BOS, end] the
    'sae_criteria'. Any maneuver: 'sae_criteria' (whole record) and 'brake_input'. A
    block or key whose inputs are missing is omitted, with the reason in 'omitted'.
    """
    h = {k: np.asarray(v, dtype=float) for k, v in history.items()}
    if "t" not in h:
        raise ValueError("history has no 't'")
    t = h["t"]
    out: dict = {"maneuver": maneuver}
    omitted: dict = {}
    has = lambda *ks: all(k in h for k in ks)  # noqa: E731

    window = None
    if maneuver == "sine-with-dwell":
        need = ("steering_wheel_angle", "yaw_rate", "lateral_accel")
        if not has(*need):
            raise ValueError(f"sine-with-dwell evaluation needs {need}; missing "
                             f"{[k for k in need if k not in h]}")
        fm = fmvss126(t, h["steering_wheel_angle"], h["yaw_rate"], h["lateral_accel"], filter=filter)
        out["fmvss126"] = fm.to_dict()
        window = (fm.bos_s, float(t[-1]))
        s = fm.initial_steer_direction
        if has("x", "y", "yaw"):
            ref = h.get("yaw_rate_ref")
            mask = t >= fm.bos_s
            if ref is not None and not _finite_on(ref, mask):
                omitted["thesis_indexes.path_departure_m"] = "yaw_rate_ref has NaN after BOS"
                ref = None
            elif ref is not None:
                ref = np.where(np.isfinite(ref), ref, 0.0)   # NaN only before BOS: unused
            elif ref is None:
                omitted["thesis_indexes.path_departure_m"] = "no yaw_rate_ref in the history"
            out["thesis_indexes"] = thesis_indexes(
                t, h["x"], h["y"], h["yaw"], h["yaw_rate"], h["steering_wheel_angle"],
                bos=fm.bos_s, cos=fm.cos_s, yaw_rate_ref=ref, speed=h.get("speed"))
        else:
            omitted["thesis_indexes"] = "needs x, y, yaw"
        a = s * h["lateral_accel"] / G
        out["lateral_accel_g"] = {"max_lateral_accel_g": float(np.max(a)),
                                  "min_lateral_accel_g": float(np.min(a))}

    # SAE 2013-01-0712 criteria
    mask = np.ones(t.size, bool) if window is None else t >= window[0]
    ref = h.get("yaw_rate_ref")
    if ref is not None and not _finite_on(ref, mask):
        omitted["sae_criteria.yaw_rate_rmse_dps"] = "yaw_rate_ref has NaN in the window"
        ref = None
    elif ref is not None:
        ref = np.where(np.isfinite(ref), ref, 0.0)
    if ref is None and "sae_criteria.yaw_rate_rmse_dps" not in omitted:
        omitted["sae_criteria.yaw_rate_rmse_dps"] = "no yaw_rate_ref in the history"
    per_wheel = lambda *fmt: {w: tuple(h[f.format(w)] for f in fmt) for w in WHEELS}  # noqa: E731
    all_wheels = lambda *fmt: has(*(f.format(w) for f in fmt for w in WHEELS))  # noqa: E731
    fz = {w: h[f"normal_force_{w}"] for w in WHEELS} if all_wheels("normal_force_{}") else None
    tyre_keys = ("longitudinal_force_{}", "lateral_force_{}", "slip_velocity_x_{}", "slip_velocity_y_{}")
    tyre = per_wheel(*tyre_keys) if all_wheels(*tyre_keys) else None
    em = {w: h[f"em_power_{w}"] for w in WHEELS} if all_wheels("em_power_{}") else None
    out["sae_criteria"] = sae_criteria(
        t, h.get("yaw_rate"), ref, h.get("sideslip"), h.get("speed"),
        t_start=None if window is None else window[0],
        t_end=None if window is None else window[1], normal_force=fz, tyre=tyre, em_power=em)
    for k in ("sideslip", "speed"):
        if k not in h:
            omitted[f"sae_criteria.{k}"] = f"no {k} in the history"
    if fz is None:
        omitted["sae_criteria.dynamic_tyre_load_factor"] = "eq. (27) needs normal_force_<wheel>"
    if tyre is None:
        omitted["sae_criteria.tyre_energy_dissipation_kj"] = (
            "eq. (25) needs longitudinal_force, lateral_force, slip_velocity_x/y per wheel")
    if em is None:
        omitted["sae_criteria.em_energy_kj"] = (
            "eq. (26): no em_power_<wheel> in the history (a car without electric machines)")

    keys = [f"wheel_pressure_{w}_bar" for w in WHEELS]
    if has(*keys):
        out["brake_input"] = brake_input(t, {w: h[k] for w, k in zip(WHEELS, keys)})
    else:
        omitted["brake_input"] = "needs wheel_pressure_<fl|fr|rl|rr>_bar"
    out["omitted"] = omitted
    return out
