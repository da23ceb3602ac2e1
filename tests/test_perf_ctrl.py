"""The controllers' fast paths (issue 14, fourth round) against the general code they replace:
the same results to the last bit, the same errors.

- ReferenceModel.update with its constants and per-speed terms kept, against the model computed
  from scratch every step (the expressions as they were before any caching);
- screen_inputs' per-plan screener, against the general loop (_screen_planned);
- interface.command(), against EscCommand's constructor;
- estimated_normal_loads with its vehicle constants kept, against the plain formula;
- the written-out steer-state test of the laws, against _EscBase._classify;
- a controller replay with the general screening loop, against the screener.
"""
from __future__ import annotations

import dataclasses
import math
import random
import struct
from types import MappingProxyType, SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcp_gateway.algorithms import ControllerVehicleParams, make_controller
from rcp_gateway.algorithms import controllers as C
from rcp_gateway.algorithms import interface as I
from rcp_gateway.algorithms.interface import EscCommand, EscInputs
from rcp_gateway.algorithms.reference import (G, ForceReference, ReferenceConfig, ReferenceModel,
                                              ReferenceState)
from rcp_gateway.wire.codec import ControlMode, SteerState


def bits(x):
    """A float's exact bits (NaN payloads and signed zeros included); other values as they are."""
    return struct.pack("<d", x) if isinstance(x, float) else x


def same(a, b) -> bool:
    return type(a) is type(b) and [bits(x) for x in a] == [bits(x) for x in b]


@pytest.fixture(scope="module")
def vehicle():
    return ControllerVehicleParams.from_toml()


# -- ReferenceModel ---------------------------------------------------------------------------

class PlainReference:
    """ReferenceModel.update as it read before any term was kept: everything from the speed,
    the config and the vehicle computed every step (the oracle)."""

    def __init__(self, vehicle, cfg):
        self.v, self.cfg = vehicle, cfg
        self._vy = self._r = 0.0
        self._prev_ref = None
        self._init = False
        self._delta = None

    def _matrices(self, vx):
        v = self.v
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        cf, cr = v.cornering_stiffness_front, v.cornering_stiffness_rear
        return (-(cf + cr) / (m * vx), (b * cr - a * cf) / (m * vx) - vx,
                (b * cr - a * cf) / (iz * vx), -(a * a * cf + b * b * cr) / (iz * vx),
                cf / m, a * cf / iz)

    def update(self, delta, vx, dt):
        cfg, v = self.cfg, self.v
        L = v.wheelbase
        mu_g = cfg.friction * G
        vxc = max(vx, cfg.min_speed)
        r_limit = cfg.yaw_limit_factor * mu_g / vxc
        beta_limit = math.atan(cfg.sideslip_limit_factor * mu_g)
        r_ss = vx * delta / max(L + v.understeer_gradient * vx * vx, 0.1 * L)
        tau = cfg.tyre_relaxation_length / vxc
        if self._delta is None:
            self._delta = delta
        else:
            self._delta += dt / (tau + dt) * (delta - self._delta)
        delta = self._delta
        if vx < cfg.min_speed:
            self._vy, self._r = 0.0, vx * delta / L
            r_lin, beta_lin = r_ss, 0.0
        else:
            a11, a12, a21, a22, b1, b2 = self._matrices(vx)
            if not self._init:
                det = a11 * a22 - a12 * a21
                self._vy = -(a22 * b1 - a12 * b2) * delta / det
                self._r = -(-a21 * b1 + a11 * b2) * delta / det
            else:
                h = 0.5 * dt
                m11, m12, m21, m22 = 1 - h * a11, -h * a12, -h * a21, 1 - h * a22
                r1 = (1 + h * a11) * self._vy + h * a12 * self._r + dt * b1 * delta
                r2 = h * a21 * self._vy + (1 + h * a22) * self._r + dt * b2 * delta
                det = m11 * m22 - m12 * m21
                self._vy = (m22 * r1 - m12 * r2) / det
                self._r = (-m21 * r1 + m11 * r2) / det
            k_model = v.mass / L * (v.cg_to_rear_axle / v.cornering_stiffness_front
                                    - v.cg_to_front_axle / v.cornering_stiffness_rear)
            scale = (L + k_model * vx * vx) / max(L + v.understeer_gradient * vx * vx, 0.1 * L)
            r_lin = self._r * scale
            beta_lin = math.atan2(self._vy * scale, vx)
        self._init = True
        k = cfg.limit_knee * r_limit
        if abs(r_lin) <= k:
            r_ref = r_lin
        else:
            w = r_limit - k
            r_ref = math.copysign(k + w * math.tanh((abs(r_lin) - k) / w), r_lin)
        dr = 0.0 if self._prev_ref is None or dt <= 0 else (r_ref - self._prev_ref) / dt
        self._prev_ref = r_ref
        return ReferenceState(r_ref, dr, r_lin, r_limit, beta_lin, beta_limit, r_ss)


@pytest.mark.parametrize("seed", range(6))
def test_reference_model_is_the_plain_model_bit_for_bit(vehicle, seed):
    rnd = random.Random(seed)
    cfg = ReferenceConfig()
    fast, plain = ReferenceModel(vehicle, cfg), PlainReference(vehicle, cfg)
    speeds = [rnd.uniform(0.0, 40.0) for _ in range(20)] + [0.0, -0.0, 0.5, 1.0, 5.0, 22.2]
    dts = [0.005, 0.0049999, 0.0050001, 0.001, 0.1, 0.0, -0.0]
    vx = 22.2
    for i in range(3000):
        if rnd.random() < 0.3:              # the speed holds for a few steps, comes back, moves
            vx = rnd.choice(speeds) if rnd.random() < 0.7 else rnd.uniform(0.0, 40.0)
        dt = rnd.choice(dts) if rnd.random() < 0.2 else 0.005
        delta = rnd.choice([0.0, -0.0, rnd.uniform(-0.6, 0.6), rnd.gauss(0.0, 0.02)])
        if i % 700 == 699:                  # a calibration write: a new config object
            cfg = dataclasses.replace(cfg, friction=rnd.choice([0.3, 0.8, 1.0]))
            fast.cfg = plain.cfg = cfg
        if i % 1100 == 1099:
            fast.reset()
            plain = PlainReference(vehicle, cfg)
        a, b = fast.update(delta, vx, dt), plain.update(delta, vx, dt)
        assert same(a, b), (i, a, b)
        assert type(a) is ReferenceState and a == ReferenceState(*a)


def test_reference_model_follows_a_new_vehicle_object(vehicle):
    other = dataclasses.replace(vehicle, understeer_gradient=2 * vehicle.understeer_gradient)
    fast, plain = ReferenceModel(vehicle, ReferenceConfig()), PlainReference(vehicle, ReferenceConfig())
    for i in range(200):
        if i == 100:
            fast.v = plain.v = other
        assert same(fast.update(0.02, 20.0, 0.005), plain.update(0.02, 20.0, 0.005))


def test_reference_model_non_finite_speed_is_the_plain_model(vehicle):
    fast, plain = ReferenceModel(vehicle, ReferenceConfig()), PlainReference(vehicle, ReferenceConfig())
    def outcome(model, vx):
        try:
            return model.update(0.01, vx, 0.005)
        except ArithmeticError as err:       # the soft limit at r_limit 0: both raise
            return ("raises", type(err), str(err))

    for vx in (20.0, math.nan, 20.0, math.inf, 20.0, math.nan, math.nan, 0.0, -math.inf, 20.0):
        a, b = outcome(fast, vx), outcome(plain, vx)
        assert (a == b) if a[0] == "raises" else same(a, b)
        assert same((fast._vy, fast._r, fast._delta, fast._prev_ref),
                    (plain._vy, plain._r, plain._delta, plain._prev_ref))


class PlainForceReference(ForceReference):
    """ForceReference.update as it read before its constants were kept apart from the speed."""

    def update(self, delta, vx, dt):
        v = self.v
        if vx < 5.0:
            self.reset()
            return 0.0, 0.0
        m, iz, a, b = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle
        L = v.wheelbase
        scale = 1.0
        if self.steer_scale:
            k_model = m / L * (b / v.cornering_stiffness_front - a / v.cornering_stiffness_rear)
            scale = (L + k_model * vx * vx) / max(L + v.understeer_gradient * vx * vx, 0.1 * L)
        mu_g_m = self.cfg.friction * G * m
        ff_max = self.front_limit * mu_g_m * b / L
        fr_max = self.rear_limit * mu_g_m * a / L
        af = delta * scale - (self._vy + a * self._r) / vx
        ar = -(self._vy - b * self._r) / vx
        if self._af is None:
            self._af, self._ar = af, ar
        self._af = self._relax(self._af, af, vx, dt, self.front_relaxation)
        self._ar = self._relax(self._ar, ar, vx, dt, self.rear_relaxation)
        ff = ff_max * math.tanh(v.cornering_stiffness_front * self._af / ff_max)
        fr = (v.cornering_stiffness_rear * self._ar if math.isinf(fr_max) else
              fr_max * math.tanh(v.cornering_stiffness_rear * self._ar / fr_max))
        self._vy += dt * ((ff + fr) / m - vx * self._r)
        self._r += dt * (a * ff - b * fr) / iz
        self.front, self.rear = ff, fr
        return ff, fr


@pytest.mark.parametrize("limits", [(0.85, math.inf, 0.358, 0.549, True), (0.85, 0.95, 0.0, 0.0, True),
                                    (0.7, 0.9, 0.5, 0.0, False)])
def test_force_reference_is_the_plain_model_bit_for_bit(vehicle, limits):
    rnd = random.Random(repr(limits))
    cfg = ReferenceConfig()
    fast, plain = ForceReference(vehicle, cfg, *limits), PlainForceReference(vehicle, cfg, *limits)
    speeds = [rnd.uniform(3.0, 40.0) for _ in range(15)] + [5.0, 4.999, 22.2]
    vx = 22.2
    for i in range(3000):
        if rnd.random() < 0.4:
            vx = rnd.choice(speeds) if rnd.random() < 0.7 else rnd.uniform(3.0, 40.0)
        dt = rnd.choice([0.005, 0.0049, 0.001]) if rnd.random() < 0.2 else 0.005
        delta = rnd.choice([0.0, -0.0, rnd.uniform(-0.3, 0.3), rnd.gauss(0.0, 0.05)])
        if i % 800 == 799:              # a new config, new limits (calibration writes)
            cfg = dataclasses.replace(cfg, friction=rnd.choice([0.3, 1.0]))
            fast.cfg = plain.cfg = cfg
            fast.front_limit = plain.front_limit = rnd.choice([0.6, 0.85])
            fast.steer_scale = plain.steer_scale = not fast.steer_scale
        if i == 1500:
            other = dataclasses.replace(vehicle, understeer_gradient=1.5 * vehicle.understeer_gradient)
            fast.v = plain.v = other
        a, b = fast.update(delta, vx, dt), plain.update(delta, vx, dt)
        assert same(a, b), (i, a, b)
        assert same((fast._vy, fast._r, fast._af, fast._ar), (plain._vy, plain._r, plain._af, plain._ar))


# -- screen_inputs ----------------------------------------------------------------------------

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e4, 2e4, -2e4, 150.0]))
scalars = st.one_of(floats, floats, floats, st.integers(-10**5, 10**5), st.booleans(), st.none(),
                    st.text(max_size=2))
values = st.one_of(scalars, st.tuples(floats, floats, floats, floats),
                   st.tuples(scalars, scalars, scalars, scalars),
                   st.lists(floats, max_size=6).map(tuple), st.lists(floats, min_size=4, max_size=4))
fault_names = st.sampled_from(sorted(I.INPUT_FAULTS) + ["fault_yaw_rate_stale", "nonsense", "fault_x"])
FIELDS = I.INPUT_FIELDS
SETS = [(frozenset(c.required_inputs), frozenset(c.optional_inputs))
        for c in (C.YawRateEsc, C.LateralForceEsc, C.CombinedEsc)] + [
    (frozenset({"yaw_rate"}), None), (frozenset(), frozenset()), (frozenset(FIELDS), frozenset()),
    (frozenset({"wheel_speed", "yaw_rate"}), frozenset(FIELDS) - {"wheel_speed", "yaw_rate"})]


def screened(fn, *args):
    try:
        fault, usable = fn(*args)
    except Exception as err:                 # the same error, the same message
        return ("raises", type(err), str(err))
    return fault, usable, list(usable)       # the same set, iterated in the same order


@settings(max_examples=3000, deadline=None)
@given(sets=st.sampled_from(SETS), picked=st.dictionaries(st.sampled_from(FIELDS), values),
       faults=st.frozensets(fault_names, max_size=3),
       dt=st.one_of(st.just(0.005), floats, st.integers(-1, 1), st.booleans()),
       drop=st.sampled_from([None] + list(FIELDS)))
def test_the_screener_is_the_general_loop(sets, picked, faults, dt, drop):
    required, optional = sets
    kw = {name: 0.01 for name in ("steering_wheel_angle", "yaw_rate", "lateral_accel",
                                  "longitudinal_accel")}
    kw.update(wheel_speed=(20.0,) * 4, lateral_force=(1000.0,) * 4, longitudinal_force=(0.0,) * 4,
              normal_force=(5000.0,) * 4, wheel_pressure_bar=(0.0,) * 4, steering_wheel_rate=0.0)
    kw.update(picked)
    kw["faults"] = faults
    if drop is not None:
        del kw[drop]                          # an object without the field: AttributeError
    inputs = SimpleNamespace(**kw)

    def general(inputs, required, dt, optional):
        if not isinstance(dt, (int, float)) or not math.isfinite(dt) or not 0.0 < dt <= 0.1:
            return "bad_dt", frozenset()
        flagged = set()
        for fault in inputs.faults:
            flagged |= I.fields_concerned(fault)
        return I._screen_planned(inputs, flagged, I._make_plan(required, optional))

    assert screened(I.screen_inputs, inputs, required, dt, optional) == \
        screened(general, inputs, required, dt, optional)


def test_the_screener_takes_plain_sets_and_keeps_one_per_pair():
    inputs = EscInputs(0.1, 0.2, 1.0, 0.0, (20.0,) * 4, None, None, None, None)
    req, opt = {"yaw_rate", "wheel_speed"}, {"lateral_accel", "lateral_force"}
    assert I.screen_inputs(inputs, req, 0.005, opt) == (None, frozenset({"lateral_accel"}))
    a = I.screen_inputs(inputs, frozenset(req), 0.005, frozenset(opt))
    assert a == (None, frozenset({"lateral_accel"}))
    assert I._SCREENERS[frozenset(req), frozenset(opt)] is I._SCREENERS[frozenset(req), frozenset(opt)]
    assert I.screen_inputs(inputs, frozenset(req), 0.2, frozenset(opt)) == ("bad_dt", frozenset())


# -- interface.command ------------------------------------------------------------------------

def test_command_is_the_constructor():
    diag = MappingProxyType({"a": 1.0, "b": -0.0})
    cases = [((0.0, 0.0, 0.0, 0.0), ControlMode.PASSIVE, False, SteerState.NEUTRAL, 0.0, None, diag),
             ((1.0, 2.0, 0.0, 3.5), ControlMode.PRESSURE_CONTROL, True, SteerState.OVERSTEER,
              -1234.5, None, diag, (10.0, -5.0, 0.0, 0.0)),
             ((0.0,) * 4, ControlMode.PASSIVE, False, SteerState.NEUTRAL, 0.0, "stale_yaw_rate", diag)]
    for args in cases:
        fast, ref = I.command(*args), EscCommand(*args)
        assert type(fast) is EscCommand and fast == ref and repr(fast) == repr(ref)
        assert list(vars(fast).items()) == list(vars(ref).items())
        assert fast.motor_torque is ref.motor_torque or len(args) == 8
        with pytest.raises(dataclasses.FrozenInstanceError):
            fast.active = True
        with pytest.raises(TypeError) as e1:
            hash(fast)
        with pytest.raises(TypeError) as e2:
            hash(ref)
        assert str(e1.value) == str(e2.value)
        assert dataclasses.replace(fast) == ref and dataclasses.replace(fast, active=True) == \
            dataclasses.replace(ref, active=True)


def test_passive_command_is_the_constructor():
    for fault, diag in ((None, None), ("missing_lateral_force", None), ("stale_yaw_rate", {"x": 1.0}),
                        ("bad_dt", MappingProxyType({"y": -0.0}))):
        fast = I.passive_command(fault, diag)
        ref = EscCommand((0.0, 0.0, 0.0, 0.0), ControlMode.PASSIVE, False, SteerState.NEUTRAL, 0.0,
                         fault, MappingProxyType(dict(diag or {})))
        assert type(fast) is EscCommand and fast == ref and repr(fast) == repr(ref)
        assert list(vars(fast).items()) == list(vars(ref).items())
        assert fast.motor_torque is ref.motor_torque and fast.diagnostics is not diag
    assert I.PASSIVE_COMMAND == I.passive_command() and I.PASSIVE_COMMAND.fault is None


# -- the laws' written-out pieces ------------------------------------------------------------

special = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, math.inf, -math.inf, math.nan]))


@settings(max_examples=3000, deadline=None)
@given(d=special, t=special, r=special, small=special)
def test_the_written_out_understeer_test_is_classify(d, t, r, small):
    understeer = C._EscBase._classify(d, t, r, small) == SteerState.UNDERSTEER
    assert understeer == (d * (t if abs(t) > small else r) > 0)


def plain_loads(v, ax, ay):
    m, h, L = v.mass, v.cg_height, v.wheelbase
    a, b = v.cg_to_front_axle, v.cg_to_rear_axle
    front = m * G * b / L - m * ax * h / L
    rear = m * G * a / L + m * ax * h / L
    lat = m * ay * h
    d_f = lat * (b / L) / v.track_front
    d_r = lat * (a / L) / v.track_rear
    return tuple(max(x, 0.0) for x in (0.5 * front - d_f, 0.5 * front + d_f,
                                        0.5 * rear - d_r, 0.5 * rear + d_r))


def test_estimated_normal_loads_is_the_plain_formula(vehicle):
    rnd = random.Random(7)
    other = dataclasses.replace(vehicle, cg_height=1.3 * vehicle.cg_height)
    for i in range(5000):
        v = vehicle if i % 3 else other           # the kept constants follow the vehicle object
        ax, ay = rnd.choice([0.0, -0.0, rnd.uniform(-15, 15), rnd.uniform(-40, 40)]), rnd.uniform(-15, 15)
        assert same(C.estimated_normal_loads(v, ax, ay), plain_loads(v, ax, ay))
    for ax, ay in ((math.nan, 1.0), (1.0, math.inf), (math.inf, -math.inf)):
        assert same(C.estimated_normal_loads(vehicle, ax, ay), plain_loads(vehicle, ax, ay))


# -- a whole controller with the general screening loop ----------------------------------------

@pytest.mark.parametrize("name", ["yaw-rate", "lateral-force", "combined"])
def test_a_replay_with_the_general_screening_loop_gives_the_same_commands(vehicle, name, monkeypatch):
    rnd = random.Random(name)
    seq = []
    for k in range(600):
        t = k * 0.005
        swa = 3.0 * math.sin(2 * math.pi * 0.7 * t) if t > 0.5 else 0.0
        ws = tuple(22.0 - 0.3 * t + rnd.gauss(0, 0.02) for _ in range(4))
        r = 0.35 * math.sin(2 * math.pi * 0.7 * (t - 0.1)) if t > 0.6 else 0.0
        fy = tuple(4000.0 * r + rnd.gauss(0, 50) for _ in range(4))
        faults = frozenset({"yaw_rate_stale"}) if 300 <= k < 303 else frozenset()
        seq.append(EscInputs(swa, r, 22.0 * r, -0.5, ws, fy, (0.0,) * 4, (5000.0,) * 4, None,
                             faults=faults))

    def run():
        ctrl = make_controller(name, vehicle)
        out = []
        for inp in seq:
            c = ctrl.step(inp, 0.005)
            out.append((c.target_pressure_bar, c.control_mode, c.active, c.steer_state,
                        c.yaw_moment_demand, c.fault, [(k, bits(v)) for k, v in c.diagnostics.items()],
                        c.motor_torque))
        return out

    fast = run()
    assert any(c[2] for c in fast)            # the record has interventions

    def general_screen(inputs, required, dt, optional=None):
        flagged = set()
        for fault in inputs.faults:
            flagged |= I.fields_concerned(fault)
        return I._screen_planned(inputs, flagged, I._make_plan(required, optional))

    monkeypatch.setattr(C, "screen_inputs", general_screen)
    assert run() == fast


# -- the release of a controller that has released ---------------------------------------------

@pytest.mark.parametrize("name", ["yaw-rate", "lateral-force"])
@pytest.mark.parametrize("rate", [600.0, 0.0, -400.0, math.nan])
@pytest.mark.parametrize("pmax", [None, 0.0, -1.0, math.nan])
def test_the_released_shortcut_is_the_general_release(vehicle, name, rate, pmax):
    veh = vehicle if pmax is None else dataclasses.replace(vehicle, max_pressure_bar=pmax)
    fast, general = make_controller(name, veh), make_controller(name, veh)
    for c in (fast, general):
        c.allocator.cfg = dataclasses.replace(c.allocator.cfg, release_rate_bar_per_s=rate)
    inp = EscInputs(0.0, 0.0, 0.0, 0.0, (20.0,) * 4, (0.0,) * 4, (0.0,) * 4, (5000.0,) * 4, None)
    for k in range(40):
        if k % 10 == 0:     # the shortcut's tuple against an equal one (the general path)
            fast._pressure = C._RELEASED
            general._pressure = tuple([0.0] * 4)
        if k % 10 == 5:     # -0.0 is not released: the general path in both
            fast._pressure = general._pressure = (-0.0, 0.0, 0.0, 0.0)
        a, b = fast.step(inp, 0.005), general.step(inp, 0.005)
        assert same(fast._pressure, general._pressure)
        assert (a.target_pressure_bar, a.control_mode, a.active, a.steer_state, a.fault) == \
            (b.target_pressure_bar, b.control_mode, b.active, b.steer_state, b.fault)
        assert same(a.target_pressure_bar, b.target_pressure_bar)
        assert [(k, bits(v)) for k, v in a.diagnostics.items()] == \
            [(k, bits(v)) for k, v in b.diagnostics.items()]


# -- the yaw row of the effectiveness ----------------------------------------------------------

def test_the_yaw_row_is_effectiveness_bit_for_bit(vehicle):
    from rcp_gateway.algorithms.allocation import effectiveness
    other = dataclasses.replace(vehicle, track_front=1.1 * vehicle.track_front, rolling_radius=0.4)
    rnd = random.Random(3)
    angles = [0.0, -0.0, 1e-300, -1e-300, math.pi, -math.pi / 2, 1e6, math.inf, math.nan] + \
             [rnd.uniform(-1.0, 1.0) for _ in range(3000)] + [rnd.gauss(0, 1e-3) for _ in range(500)]
    for i, d in enumerate(angles):
        v = other if i % 5 == 0 else vehicle
        try:
            want = effectiveness(v, d)[2].tolist()
        except ValueError as err:             # math.cos(inf): both raise the same
            with pytest.raises(ValueError, match=str(err)):
                C._yaw_row(v, d)
            continue
        assert [bits(x) for x in C._yaw_row(v, d)] == [bits(x) for x in want], d


def test_the_moment_capacity_is_unchanged_by_effectiveness_kept_or_not(vehicle):
    """The capacity no longer asks effectiveness() (the allocation works its matrix out itself):
    it is the sum over effectiveness()'s yaw row whatever effectiveness() kept before (a +0.0
    angle kept serves a -0.0 one there)."""
    from rcp_gateway.algorithms import allocation as A
    ctrl = make_controller("yaw-rate", vehicle)
    fz, fy = (5000.0, 6000.0, 4000.0, 4500.0), (3000.0, 3500.0, 2000.0, 2500.0)
    for d in (0.0, -0.0, 0.05, -0.2):
        for kept in (None, 0.0, -0.0, d, 0.3):
            for state in (SteerState.OVERSTEER, SteerState.UNDERSTEER):
                if kept is not None:
                    A.effectiveness(vehicle, kept)
                cap = ctrl._moment_capacity(1.0, d, state, fz, fy)
                up = ctrl.allocator._static_upper(state, fz, fy)
                eff = A.effectiveness(vehicle, d)[2].tolist()
                want = 0.0
                for e, u in zip(eff, up):
                    want += max(0.0, 1.0 * e) * u
                assert bits(cap) == bits(float(want))
