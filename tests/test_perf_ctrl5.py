"""The controllers' fast paths of issue 14's fifth round against the code they replace, bit for bit:

- _Lagged.update and _ForceMeasurement.update (their values kept in locals) against the methods
  as they read before (copied below: the same list, the same returns);
- LateralForceEsc._law and CombinedEsc._law (diagnostics stored one by one) against the laws as
  they read before, with the old methods above, over replays with gains that take the other
  branches (no filter, no lag, no relaxation, exit on expected);
- the step's diagnostics merged in the dict display (**law.diagnostics) against diag.update;
- ForceReference's kept terms compared element by element, against the key tuple's != (equal
  but not identical configs and limits, NaN speeds).
"""
from __future__ import annotations

import dataclasses
import math
import random
import struct

import pytest

from rcp_gateway.algorithms import ControllerVehicleParams, make_controller
from rcp_gateway.algorithms import controllers as C
from rcp_gateway.algorithms.controllers import G, Law, _tuple_new
from rcp_gateway.algorithms.interface import EscInputs
from rcp_gateway.algorithms.reference import ForceReference, ReferenceConfig


def bits(x):
    return struct.pack("<d", x) if isinstance(x, float) else x


def deep(x):
    """Every float by its bits, tuples/lists/dicts element by element (keys in their order)."""
    if isinstance(x, dict) or hasattr(x, "items"):
        return [(k, deep(v)) for k, v in x.items()]
    if isinstance(x, (tuple, list)):
        return (type(x).__name__, [deep(v) for v in x])
    return (type(x).__name__, bits(x))


@pytest.fixture(scope="module")
def vehicle():
    return ControllerVehicleParams.from_toml()


# -- the two filters as they read before -----------------------------------------------------

def old_lagged_update(self, f_req, r_req, dt):
    g, q = self.g, self.q
    if q is None:
        self.q = q = [f_req, r_req, f_req, r_req]
    else:
        tau = g.force_sensor_lag
        if tau > 0:
            k = dt / (tau + dt)
            q[0] = q[0] + k * (f_req - q[0])
            q[1] = q[1] + k * (r_req - q[1])
        else:
            q[0], q[1] = f_req, r_req
        tau = g.force_filter_time
        if tau > 0:
            k = dt / (tau + dt)
            q[2] = q[2] + k * (q[0] - q[2])
            q[3] = q[3] + k * (q[1] - q[3])
        else:
            q[2], q[3] = q[0], q[1]
    return q[2], q[3]


def old_force_measurement_update(self, inputs, usable, delta, dt):
    fy = inputs.lateral_force
    fx = inputs.longitudinal_force if "longitudinal_force" in usable else (0.0,) * 4
    c, s = math.cos(delta), math.sin(delta)
    front = (fy[0] + fy[1]) * c + (fx[0] + fx[1]) * s
    rear = fy[2] + fy[3]
    if self.front is None:
        self.front, self.rear = front, rear
    else:
        tau = self.g.force_filter_time
        if tau > 0:
            k = dt / (tau + dt)
            self.front = self.front + k * (front - self.front)
            self.rear = self.rear + k * (rear - self.rear)
        else:
            self.front, self.rear = front, rear
    return self.front, self.rear


@pytest.mark.parametrize("lag", [0.010, 0.0, -0.01, 1e-9])
@pytest.mark.parametrize("filt", [0.010, 0.0, -0.5])
def test_lagged_is_the_old_method(lag, filt):
    rnd = random.Random(repr((lag, filt)))
    g = dataclasses.replace(C.ForceGains(), force_sensor_lag=lag, force_filter_time=filt)
    fast, ref = C._Lagged(g), C._Lagged(g)
    for i in range(400):
        if i % 97 == 0:
            fast.reset(); ref.reset()
        f = rnd.choice([0.0, -0.0, math.nan, math.inf, rnd.uniform(-9e3, 9e3)])
        r = rnd.uniform(-9e3, 9e3)
        dt = rnd.choice([0.005, 0.001, 0.0049])
        a, b = fast.update(f, r, dt), old_lagged_update(ref, f, r, dt)
        assert deep(a) == deep(b)
        assert deep(fast.q) == deep(ref.q)


def _old_filters(monkeypatch):
    monkeypatch.setattr(C._Lagged, "update", old_lagged_update)
    monkeypatch.setattr(C._ForceMeasurement, "update", old_force_measurement_update)


# -- the laws as they read before -------------------------------------------------------------

def old_lateral_force_law(self, inputs, usable, delta, vx, ref, dt):
    g, v = self.gains, self.vehicle
    fm = self._forces
    front, rear = fm.update(inputs, usable, delta, dt)
    c = v.mass * vx * ref.yaw_rate_ref / v.wheelbase
    f_req, r_req = c * v.cg_to_rear_axle, c * v.cg_to_front_axle
    fq, rq = self._required.update(f_req, r_req, dt)
    ef, er = fq - front, rq - rear
    f_exp, r_exp = self._model.update(self._ref.delta_lagged if g.expected_front_relaxation <= 0
                                      else delta, vx, dt)
    fx_, rx_ = self._expected.update(f_exp, r_exp, dt)
    gf, gr = fx_ - front, rx_ - rear
    fg = fm.g
    band = fg.force_deadband_factor * 2.0 * fg.force_error_per_wheel
    exit_band = g.force_exit_fraction * band
    understeer = gf * (front if abs(front) > band else ref.yaw_rate_ref) > 0
    enter = band * (g.understeer_factor if understeer else 1.0)
    a, b = v.cg_to_front_axle, v.cg_to_rear_axle
    dz_f = ef - exit_band if ef > exit_band else (ef + exit_band if ef < -exit_band else 0.0)
    dz_r = er - exit_band if er > exit_band else (er + exit_band if er < -exit_band else 0.0)
    moment = g.force_gain * (g.front_force_weight * a * dz_f - g.rear_force_weight * b * dz_r)
    want_f = abs(gf) > enter
    if want_f and g.front_excess_at_bound and gf * front < 0.0:
        bound = g.expected_front_limit * self._ref.cfg.friction * G * v.mass * v.cg_to_rear_axle / v.wheelbase
        want_f = abs(front) > bound or (rear * front < 0.0 and abs(rear) > band)
    want = want_f or abs(gr) > band
    quiet = (abs(ef) < exit_band and abs(er) < exit_band) or (
        g.exit_on_expected and abs(gf) < exit_band and abs(gr) < exit_band)
    fz = inputs.normal_force if "normal_force" in usable else None
    diag = {"front_force": front, "rear_force": rear,
            "front_force_required": f_req, "rear_force_required": r_req,
            "front_force_error": ef, "rear_force_error": er,
            "front_force_expected": f_exp, "rear_force_expected": r_exp,
            "front_force_unexplained": gf, "rear_force_unexplained": gr,
            "force_entry_threshold": enter, "force_exit_threshold": exit_band,
            "yaw_moment_force": moment}
    return _tuple_new(Law, (moment, want, quiet, 2.0, front, band, fz, inputs.lateral_force,
                            0.0, diag))


def old_combined_law(self, inputs, usable, delta, vx, ref, dt):
    g, v = self.gains, self.vehicle
    m_yaw, y_enter, y_quiet, e, diag = self._yaw_channel(inputs, usable, vx, ref, dt)
    fm = self._forces
    front, rear = fm.update(inputs, usable, delta, dt)
    m, iz, a, b, L = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    r_ref, dr_ref = ref.yaw_rate_ref, ref.yaw_accel_ref
    f_req = (m * b * vx * r_ref + iz * dr_ref) / L
    r_req = (m * a * vx * r_ref - iz * dr_ref) / L
    fq, rq = self._required.update(f_req, r_req, dt)
    ef, er = fq - front, rq - rear
    fg = fm.g
    band = fg.force_deadband_factor * 2.0 * fg.force_error_per_wheel
    exit_band = g.force_exit_fraction * band
    m_enter = (a * (ef - band if ef > band else (ef + band if ef < -band else 0.0))
               - b * (er - band if er > band else (er + band if er < -band else 0.0)))
    m_force = g.moment_gain * (
        a * (ef - exit_band if ef > exit_band else (ef + exit_band if ef < -exit_band else 0.0))
        - b * (er - exit_band if er > exit_band else (er + exit_band if er < -exit_band else 0.0)))
    f_enter = m_enter != 0.0
    f_quiet = abs(ef) < exit_band and abs(er) < exit_band
    fz = inputs.normal_force if "normal_force" in usable else None
    fy = inputs.lateral_force
    diag.update({"front_force": front, "rear_force": rear,
                 "front_force_required": f_req, "rear_force_required": r_req,
                 "front_force_error": ef, "rear_force_error": er,
                 "tyre_yaw_moment": a * front - b * rear,
                 "required_yaw_moment": a * f_req - b * r_req, "force_deadband": band,
                 "yaw_moment_force": m_force, "yaw_moment_force_entry": m_enter})
    return _tuple_new(Law, (m_yaw + m_force + self._integral, y_enter or f_enter,
                            y_quiet and f_quiet, 1.0 if y_enter else 2.0, inputs.yaw_rate,
                            g.error_base, fz, fy, e, diag))


def inputs_sequence(seed, n=900):
    rnd = random.Random(seed)
    seq = []
    for k in range(n):
        t = k * 0.005
        amp = rnd.choice([3.0, 4.7])
        swa = amp * math.sin(2 * math.pi * 0.7 * t) if t > 0.4 else rnd.choice([0.0, -0.0, 0.01])
        ws = tuple(24.0 - 0.5 * t + rnd.gauss(0, 0.03) for _ in range(4))
        r = 0.4 * math.sin(2 * math.pi * 0.7 * (t - 0.12)) if t > 0.5 else 0.0
        fy = tuple(4500.0 * r * rnd.uniform(0.6, 1.4) + rnd.gauss(0, 300) for _ in range(4))
        fx = rnd.choice([(0.0,) * 4, tuple(rnd.uniform(-3e3, 1e3) for _ in range(4)), None])
        fz = rnd.choice([(5000.0,) * 4, tuple(rnd.uniform(2e3, 8e3) for _ in range(4)), None])
        faults = frozenset({"fault_lateral_force"}) if 600 <= k < 603 else frozenset()
        seq.append(EscInputs(swa, r, 24.0 * r, -0.8, ws, fy, fx, fz, None, faults=faults))
    return seq


GAINS = [{}, {"force_filter_time": 0.0}, {"force_sensor_lag": 0.0},
         {"force_filter_time": 0.0, "force_sensor_lag": 0.0, "force_deadband_factor": 0.3}]
LF_GAINS = GAINS + [{"force_gain": 3.0},
                    {"expected_front_relaxation": 0.0, "expected_rear_relaxation": 0.0},
                    {"exit_on_expected": True, "front_excess_at_bound": False},
                    {"expected_steer_scale": False, "expected_rear_limit": 0.95}]


def replay(ctrl, seq):
    out = []
    for k, inp in enumerate(seq):
        if k == 450:       # a calibration write between two steps
            ctrl.retune(gains=dataclasses.replace(ctrl.gains))
        c = ctrl.step(inp, 0.005 if k % 50 else 0.0049)
        out.append(deep((c.target_pressure_bar, int(c.control_mode), c.active, int(c.steer_state),
                         c.yaw_moment_demand, c.fault, c.diagnostics, c.motor_torque)))
    return out


@pytest.mark.parametrize("opts", LF_GAINS, ids=repr)
def test_the_lateral_force_law_is_the_old_one(vehicle, opts, monkeypatch):
    seq = inputs_sequence(repr(opts))
    fast = replay(make_controller("lateral-force", vehicle, **opts), seq)
    assert any(c[1][2][1] for c in fast[:600])                                # it intervenes
    monkeypatch.setattr(C.LateralForceEsc, "_law", old_lateral_force_law)
    _old_filters(monkeypatch)
    assert replay(make_controller("lateral-force", vehicle, **opts), seq) == fast


@pytest.mark.parametrize("opts", GAINS + [{"moment_gain": 2.0, "integral_time": 0.0}], ids=repr)
def test_the_combined_law_is_the_old_one(vehicle, opts, monkeypatch):
    seq = inputs_sequence("c" + repr(opts))
    fast = replay(make_controller("combined", vehicle, **opts), seq)
    assert any(c[1][2][1] for c in fast[:600])                                # it intervenes
    monkeypatch.setattr(C.CombinedEsc, "_law", old_combined_law)
    _old_filters(monkeypatch)
    assert replay(make_controller("combined", vehicle, **opts), seq) == fast


def test_the_diagnostics_keep_the_step_keys_first_and_the_law_keys_after(vehicle):
    ctrl = make_controller("lateral-force", vehicle)
    c = ctrl.step(inputs_sequence("k", 1)[0], 0.005)
    keys = list(c.diagnostics)
    assert keys[:13] == ["speed", "road_wheel_angle", "yaw_rate_ref", "yaw_rate_ref_linear",
                         "yaw_rate_limit", "yaw_accel_ref", "sideslip_ref", "sideslip_limit",
                         "yaw_moment_realised", "intervention", "allocation_iterations",
                         "turn_in_guard", "trigger"]
    assert keys[13] == "front_force" and keys[-1] == "yaw_moment_force"


# -- ForceReference's kept terms ---------------------------------------------------------------

class OldKeyForceReference(ForceReference):
    """ForceReference.update as it read before: the kept terms against a key tuple (!=)."""

    def update(self, delta, vx, dt):
        v = self.v
        if vx < 5.0:
            self.reset()
            return 0.0, 0.0
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        key = (vx, self.cfg, v, self.front_limit, self.rear_limit, self.steer_scale)
        kept = self._kept
        if kept is None or kept[0] != key:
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


def test_force_reference_keeps_its_terms_as_the_key_tuple_did(vehicle):
    rnd = random.Random(5)
    cfg = ReferenceConfig()
    args = (0.85, math.inf, 0.358, 0.549, True)
    fast, old = ForceReference(vehicle, cfg, *args), OldKeyForceReference(vehicle, cfg, *args)
    vx = 22.0
    for i in range(3000):
        if rnd.random() < 0.4:
            vx = rnd.choice([22.0, 22.0000001, 30.0, 5.0, math.nan, math.inf, rnd.uniform(4.0, 40.0)])
        if i % 300 == 299:          # equal objects, not the same ones; then a really new value
            choice = rnd.randrange(5)
            if choice == 0:
                fast.cfg = old.cfg = dataclasses.replace(fast.cfg)
            elif choice == 1:
                fast.cfg = old.cfg = dataclasses.replace(fast.cfg, friction=rnd.choice([0.5, 1.0]))
            elif choice == 2:
                fast.front_limit = old.front_limit = float(str(fast.front_limit))
            elif choice == 3:
                fast.v = old.v = dataclasses.replace(fast.v)
            else:
                fast.steer_scale = old.steer_scale = rnd.choice([True, False, 1, 0.0])
        delta = rnd.uniform(-0.2, 0.2)
        try:
            a = fast.update(delta, vx, 0.005)
        except ArithmeticError as err:
            a = ("raises", type(err))
        try:
            b = old.update(delta, vx, 0.005)
        except ArithmeticError as err:
            b = ("raises", type(err))
        assert deep(a) == deep(b), i
        assert deep((fast._vy, fast._r, fast._af, fast._ar)) == deep((old._vy, old._r, old._af, old._ar))
        assert (fast._kept is None) == (old._kept is None)
        if fast._kept is not None:
            assert deep(fast._kept[1]) == deep(old._kept[1])
            assert all(x is y for x, y in zip(fast._kept[0], old._kept[0]))
